"""Fusion of image guidance into the depth branch, one module per level.

Every module takes ``(depth_feat, image_feat, illumination)``: (N, h, w, C),
(N, h, w, C) and the full-resolution illumination (N, H, W, 1) with
H = level * h, and returns the fused depth feature (N, h, w, C).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax import ops
from ldc_jax.models.layers import BatchNorm, Conv, ConvBN


class PositionAttention(nnx.Module):
    """The released PAM: per-channel attention from width- and height-pooled projections.

    ``q = mean_w(conv1x1(f))`` (N, h, 1, C), ``k = mean_h(conv1x1(f))`` (N, 1, w, C),
    ``energy = q * k`` (N, h, w, C), softmax over the h*w positions of each channel,
    ``out = gamma * conv1x1(f) * attention + f``. The released code fixes the
    pooling windows for a 320 x 640 input; here they cover whatever arrives.

    A 1x1 convolution with bias is affine per pixel, so it commutes with the
    mean: ``q`` and ``k`` are computed as ``conv1x1(mean_w(f))`` and
    ``conv1x1(mean_h(f))``. Same value up to summation order, but two 1x1
    convolutions of h + w pixels instead of h * w. The pooling sums and the
    energy's gradient go through ``ops.pooling``, which keeps them off XLA:CPU's
    slow single-axis reductions, and the softmax is taken over the two spatial
    axes in place (``benchmarks/attention_pooling.py``).
    """

    def __init__(self, channels: int, *, dtype=None, param_dtype=jnp.float32, rngs: nnx.Rngs):
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.query = Conv(channels, channels, 1, **kw)
        self.key = Conv(channels, channels, 1, **kw)
        self.value = Conv(channels, channels, 1, **kw)
        self.gamma = nnx.Param(jnp.zeros((1,), param_dtype))

    def __call__(self, f: jax.Array) -> jax.Array:
        n, h, w, c = f.shape
        q = self.query((ops.sum_over_width(f) / w)[:, :, None, :])  # (N, h, 1, C)
        k = self.key((ops.sum_over_height(f) / h)[:, None, :, :])  # (N, 1, w, C)
        energy = ops.row_column_product(q[:, :, 0], k[:, 0])  # (N, h, w, C)
        softmax_dtype = jnp.promote_types(energy.dtype, jnp.float32)  # at least float32
        # Over both spatial axes of the 4-d map: the same softmax as over a (N, h*w, C)
        # reshape, whose gradient XLA:CPU runs several times slower.
        attention = jax.nn.softmax(energy.astype(softmax_dtype), axis=(1, 2)).astype(f.dtype)
        return self.gamma[...].astype(f.dtype) * (self.value(f) * attention) + f


class IlluminationGates(nnx.Module):
    """The released ``transfer``: illumination -> 9 gates at the level's resolution.

    A 3x3 conv 1 -> 9 (stride 1 at level 1, else stride 2), then stride-2 3x3
    convs 9 -> 9 down to 1/level, then BN + ReLU. ``pool=True`` averages over
    the image (released: per-image gates, (N, 9)); ``pool=False`` keeps them
    per pixel (paper: (N, h, w, 9)). Gates are normalised by ``sum_k |g_k|``.
    """

    def __init__(self, level: int, *, pool: bool, dtype=None, param_dtype=jnp.float32, rngs: nnx.Rngs):
        if level < 1 or level & (level - 1):
            raise ValueError(f"level must be a power of two, got {level}")
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        steps = int(math.log2(level))
        convs = [Conv(1, 9, 3, stride=1 if level == 1 else 2, **kw)]
        convs += [Conv(9, 9, 3, stride=2, **kw) for _ in range(max(steps - 1, 0))]
        self.convs = nnx.List(convs)
        self.bn = BatchNorm(9, **kw)
        self.pool = pool

    def __call__(self, illumination: jax.Array) -> jax.Array:
        g = illumination
        for conv in self.convs:
            g = conv(g)
        g = jax.nn.relu(self.bn(g))
        if self.pool:
            g = jnp.mean(g, axis=(1, 2))
        return ops.normalise_affinity(g)


class IAICDFusion(nnx.Module):
    """IAICD fusion (released ``my_IAICD``, or the paper's Eq. 8 form).

    1. ``n' = iaicd(image_feat, W, gates, theta)`` — released: centre on the conv
       output with per-image gates; paper: centre on the input with per-pixel gates.
    2. ``f = ReLU(BN(conv3x3(concat(n', depth_feat))))``.
    3. position attention on ``f`` (optional for the paper form).
    """

    def __init__(
        self,
        channels: int,
        level: int,
        *,
        form: str = "released",
        attention: bool = True,
        dtype=None,
        param_dtype=jnp.float32,
        rngs: nnx.Rngs,
    ):
        if form not in ("released", "paper"):
            raise ValueError(f"form must be 'released' or 'paper', got {form!r}")
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.conv = Conv(channels, channels, 3, use_bias=False, **kw)
        self.theta = nnx.Param(jnp.zeros((1,), param_dtype))
        self.gates = IlluminationGates(level, pool=form == "released", **kw)
        self.conv_rgbd = ConvBN(2 * channels, channels, 3, use_bias=True, **kw)
        self.att = PositionAttention(channels, **kw) if attention else None
        self.form, self.level = form, level

    def __call__(self, depth_feat: jax.Array, image_feat: jax.Array, illumination: jax.Array) -> jax.Array:
        gates = self.gates(illumination.astype(image_feat.dtype))
        if gates.ndim == 4 and gates.shape[1:3] != image_feat.shape[1:3]:
            raise ValueError(
                f"illumination gates at {gates.shape[1:3]} do not match the level-{self.level} "
                f"feature {image_feat.shape[1:3]}"
            )
        centre_on = "output" if self.form == "released" else "input"
        x = image_feat.astype(self.conv.dtype or image_feat.dtype)
        fused = ops.iaicd(x, self.conv.kernel[...], gates, self.theta[...], centre_on=centre_on,
                          conv=self.conv.conv_op)
        f = self.conv_rgbd(jnp.concatenate([fused, depth_feat.astype(fused.dtype)], axis=-1))
        return f if self.att is None else self.att(f)


class GuideFusion(nnx.Module):
    """GuideNet's guided convolution (Tang et al. 2020), fusion (i) of the ablation.

    From ``w = concat(depth_feat, image_feat)``: per-pixel depthwise 3x3 kernels
    ``conv(ReLU(conv3x3(w)))`` (a ``kernel_size`` conv, 1 in GNS) applied to the
    depth feature with zero padding, then BN + ReLU; a per-image C x C channel
    mix from ``conv1x1(mean_hw(ReLU(conv3x3(w))))``; then BN + ReLU and a
    conv3x3 + BN + ReLU.
    """

    def __init__(self, channels: int, *, kernel_size: int = 1, dtype=None, param_dtype=jnp.float32, rngs: nnx.Rngs):
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.conv11 = Conv(2 * channels, channels, 3, **kw)
        self.conv12 = Conv(channels, 9 * channels, kernel_size, **kw)
        self.conv21 = Conv(2 * channels, channels, 3, **kw)
        self.conv22 = Conv(channels, channels * channels, 1, **kw)
        self.local_bn = BatchNorm(channels, **kw)
        self.br = BatchNorm(channels, **kw)
        self.conv3 = ConvBN(channels, channels, 3, **kw)
        self.channels = channels

    def __call__(self, depth_feat: jax.Array, image_feat: jax.Array, illumination: jax.Array) -> jax.Array:
        del illumination
        n, h, w, c = depth_feat.shape
        both = jnp.concatenate([depth_feat, image_feat], axis=-1)
        # GuideNet lays the 9C kernel channels out channel-major: index c * 9 + tap.
        kernels = self.conv12(jax.nn.relu(self.conv11(both))).reshape(n, h, w, c, 9)
        local = ops.neighbour_centre(depth_feat, kernels, pad="zero")
        local = jax.nn.relu(self.local_bn(local))
        pooled = jnp.mean(jax.nn.relu(self.conv21(both)), axis=(1, 2), keepdims=True)
        # PyTorch views the C*C vector as (C_out, C_in) and left-multiplies.
        mix = self.conv22(pooled).reshape(n, c, c)
        mixed = jnp.einsum("noi,nhwi->nhwo", mix, local)
        return self.conv3(jax.nn.relu(self.br(mixed)))


class AddFusion(nnx.Module):
    """Plain addition of the image feature to the depth feature (ablation baseline)."""

    def __call__(self, depth_feat: jax.Array, image_feat: jax.Array, illumination: jax.Array) -> jax.Array:
        del illumination
        return depth_feat + image_feat
