"""The PatchGAN discriminator RNW and STEPS train against night disparities.

STEPS (``models/gan.py``, ``NLayerDiscriminator``) uses the pix2pix PatchGAN with
affine instance normalisation and scores every patch of its input with one raw
number (the LSGAN objective, so no sigmoid). With ``n_layers = 3`` and ``ndf = 64``:

    conv 4x4 /2, bias,    C_in -> 64   LeakyReLU(0.2)
    conv 4x4 /2, no bias,   64 -> 128  InstanceNorm  LeakyReLU(0.2)
    conv 4x4 /2, no bias,  128 -> 256  InstanceNorm  LeakyReLU(0.2)
    conv 4x4 /1, no bias,  256 -> 512  InstanceNorm  LeakyReLU(0.2)
    conv 4x4 /1, bias,     512 -> 1

Every convolution zero-pads one pixel per side, so each stride-2 layer maps a side
``s`` to ``floor((s - 2) / 2) + 1`` and each stride-1 layer shortens it by one.
Activations NHWC, kernels HWIO. STEPS leaves the discriminator at PyTorch's default
``Conv2d`` initialisation, reproduced here in distribution (drawn on the host from the
``rngs`` key, like ``ldc_jax.models.layers``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax import ops
from ldc_jax.estimation.networks.layers import torch_conv2d_init

Dtype = Any

KERNEL_SIZE = 4
PADDING = 1
LEAKY_SLOPE = 0.2
IN_EPS = 1e-5


def instance_norm(x: jax.Array, scale: jax.Array, bias: jax.Array, eps: float = IN_EPS) -> jax.Array:
    """Affine instance normalisation, as torch's ``InstanceNorm2d(C, affine=True)`` in training.

    Each sample's channel is normalised over its own H, W with the biased variance
    (divided by H * W), then scaled and shifted per channel; there are no running
    statistics. The statistics are taken in at least float32.

    Args:
      x: (N, H, W, C).
      scale: (C,) learnable gain (torch ``weight``, 1 at init).
      bias: (C,) learnable shift (0 at init).
      eps: added to the variance under the square root.

    Returns:
      (N, H, W, C) in ``x``'s dtype.
    """
    compute = jnp.promote_types(x.dtype, jnp.float32)
    xf = x.astype(compute)
    mean = jnp.mean(xf, axis=(1, 2), keepdims=True)
    var = jnp.mean(jnp.square(xf - mean), axis=(1, 2), keepdims=True)
    y = (xf - mean) * jax.lax.rsqrt(var + eps)
    y = y * scale.astype(compute) + bias.astype(compute)
    return y.astype(x.dtype)


class _Conv4(nnx.Module):
    """4x4 convolution with one pixel of zero padding per side, optional bias."""

    def __init__(self, cin: int, cout: int, *, stride: int, use_bias: bool, param_dtype: Dtype, rngs: nnx.Rngs):
        kernel, bias = torch_conv2d_init(rngs.params(), (KERNEL_SIZE, KERNEL_SIZE, cin, cout), use_bias, param_dtype)
        self.kernel = nnx.Param(kernel)
        self.bias = nnx.Param(bias) if bias is not None else None
        self.stride = stride

    def __call__(self, x: jax.Array) -> jax.Array:
        y = ops.conv2d(x, self.kernel[...], stride=self.stride, padding=PADDING)
        if self.bias is not None:
            y = y + self.bias[...].astype(y.dtype)
        return y


class _InstanceNorm(nnx.Module):
    """Learnable per-channel scale (1) and bias (0) around ``instance_norm``."""

    def __init__(self, features: int, *, param_dtype: Dtype):
        self.scale = nnx.Param(jnp.ones((features,), param_dtype))
        self.bias = nnx.Param(jnp.zeros((features,), param_dtype))

    def __call__(self, x: jax.Array) -> jax.Array:
        return instance_norm(x, self.scale[...], self.bias[...])


class PatchDiscriminator(nnx.Module):
    """pix2pix PatchGAN with instance norm (STEPS ``NLayerDiscriminator``, ``norm_layer='instance_norm'``).

    Layers: ``convs[0]`` (stride 2, bias) and LeakyReLU; ``convs[1 .. n_layers-1]``
    (stride 2, no bias, ``ndf * min(2**n, 8)`` channels) each followed by
    ``norms[n-1]`` and LeakyReLU; ``convs[n_layers]`` (stride 1, no bias,
    ``ndf * min(2**n_layers, 8)`` channels), ``norms[n_layers-1]``, LeakyReLU; and
    ``convs[n_layers+1]`` (stride 1, bias) to one channel. The convolutions run in the
    input's dtype.

    Args:
      in_channels: input channels (3 for STEPS's [height map, width map, disparity]).
      ndf: channels of the first convolution.
      n_layers: number of stride-2 convolutions.
      param_dtype: dtype of the parameters.
      rngs: ``rngs.params()`` gives one key per convolution.
    """

    def __init__(
        self,
        in_channels: int = 3,
        *,
        ndf: int = 64,
        n_layers: int = 3,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        if n_layers < 1:
            raise ValueError(f"n_layers must be at least 1, got {n_layers}")
        widths = [ndf] + [ndf * min(2 ** n, 8) for n in range(1, n_layers + 1)]
        convs = [_Conv4(in_channels, ndf, stride=2, use_bias=True, param_dtype=param_dtype, rngs=rngs)]
        norms = []
        for n in range(1, n_layers + 1):
            stride = 2 if n < n_layers else 1
            convs.append(_Conv4(widths[n - 1], widths[n], stride=stride, use_bias=False, param_dtype=param_dtype,
                                rngs=rngs))
            norms.append(_InstanceNorm(widths[n], param_dtype=param_dtype))
        convs.append(_Conv4(widths[-1], 1, stride=1, use_bias=True, param_dtype=param_dtype, rngs=rngs))
        self.convs = nnx.List(convs)
        self.norms = nnx.List(norms)
        self.n_layers = n_layers

    def __call__(self, x: jax.Array) -> jax.Array:
        """(N, H, W, C_in) -> (N, H', W', 1) raw patch scores.

        Per side ``s``: ``n_layers`` times ``s -> floor((s - 2) / 2) + 1``, then ``s - 2``
        (e.g. 320 x 576 -> 38 x 70 with ``n_layers = 3``).
        """
        if x.ndim != 4:
            raise ValueError(f"x must be (N, H, W, C), got shape {tuple(x.shape)}")
        y = jax.nn.leaky_relu(self.convs[0](x), LEAKY_SLOPE)
        for n in range(1, self.n_layers + 1):
            y = jax.nn.leaky_relu(self.norms[n - 1](self.convs[n](y)), LEAKY_SLOPE)
        return self.convs[self.n_layers + 1](y)
