"""Illumination estimators: SCI (Ma et al. 2022) and SCI with RICD (LDCNet as released).

Images NHWC in [0, 1]; the illumination m has the image's channel count and
lies in (0, 1]; the enhanced image is ``clamp(x / m, 0, 1)`` (Retinex, Eq. 1).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.models.layers import BatchNorm, Conv, ConvBN, PReLU, _host_rng
from ldc_jax.ops.conv import ricd_step
from ldc_jax.ops.recurrence import ricd_recurrence

IlluOut = Literal["sigmoid", "clamp"]
RICDForm = Literal["official", "paper"]


def _bn_scale_init(key, shape, dtype):
    """SCI's BN init: weight ~ N(1, 0.02)."""
    rng = _host_rng(key)
    if rng is None:
        return (1.0 + 0.02 * jax.random.normal(key, shape, jnp.float32)).astype(dtype)
    return jnp.asarray(1.0 + 0.02 * rng.standard_normal(shape), dtype)


class RICD(nnx.Module):
    """One RICD difference of two convolutions on the same centre (paper Eq. 7).

    ``form="official"`` (released): ``sigmoid(PReLU(conv_k1(u)) - PReLU(conv_k2(u)))``,
    each convolution through its own one-slope PReLU before the difference.
    ``form="paper"``: Eq. 7 as written, ``sigmoid(conv_k1(u) - conv_k2(u))``, computed as
    one convolution (``ops.ricd_step``: w_k1 minus w_k2 zero-padded to k1 x k1) plus the
    difference of the biases; it has no PReLUs.
    """

    def __init__(self, channels: int, kernels: tuple[int, int] = (5, 3), *, form: RICDForm = "official",
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        k1, k2 = kernels
        if not (k1 > k2 >= 1 and k1 % 2 == 1 and k2 % 2 == 1):
            raise ValueError(f"RICD kernels must be odd with k1 > k2, got {kernels}")
        if form not in ("official", "paper"):
            raise ValueError(f"RICD form must be 'official' or 'paper', got {form!r}")
        self.form = form
        self.conv_large = Conv(channels, channels, k1, param_dtype=param_dtype, rngs=rngs)
        self.conv_small = Conv(channels, channels, k2, param_dtype=param_dtype, rngs=rngs)
        if form == "official":
            self.act_large = PReLU(param_dtype=param_dtype)
            self.act_small = PReLU(param_dtype=param_dtype)

    def __call__(self, u: jax.Array) -> jax.Array:
        if self.form == "paper":
            large, small = self.conv_large, self.conv_small
            d = ricd_step(u, large.kernel[...].astype(u.dtype), small.kernel[...].astype(u.dtype))
            return jax.nn.sigmoid(d + (large.bias[...] - small.bias[...]).astype(u.dtype))
        return jax.nn.sigmoid(self.act_large(self.conv_large(u)) - self.act_small(self.conv_small(u)))


class EnhanceNetwork(nnx.Module):
    """SCI's illumination estimator, optionally with the RICD branch.

    ``f = ReLU(conv(u))``; ``layers`` times ``f = f + block(f)`` with ONE shared
    conv+BN+ReLU block; ``f = sigmoid(conv(f))``. With RICD:
    ``f = sigmoid(conv(concat(f, RICD(u))))``. Output ``sigmoid(f + u)``
    (``illu_out="sigmoid"``, LDCNet as released) or ``clamp(f + u, 1e-4, 1)``
    (``"clamp"``, SCI).

    Args:
      in_channels: image channels (1 for LDCNet's grey input, 3 for SCI).
      channels: hidden width.
    """

    def __init__(
        self,
        in_channels: int,
        channels: int,
        layers: int,
        *,
        ricd: bool,
        ricd_kernels: tuple[int, int] = (5, 3),
        ricd_form: RICDForm = "official",
        illu_out: IlluOut = "sigmoid",
        param_dtype=jnp.float32,
        rngs: nnx.Rngs,
    ):
        kw = dict(param_dtype=param_dtype, rngs=rngs)
        self.in_conv = Conv(in_channels, channels, 3, **kw)
        self.block = ConvBN(channels, channels, 3, use_bias=True, bn_scale_init=_bn_scale_init, **kw)
        self.layers = layers
        self.out_conv = Conv(channels, in_channels, 3, **kw)
        if ricd:
            self.ricd = RICD(in_channels, ricd_kernels, form=ricd_form, **kw)
            self.final_out_conv = Conv(2 * in_channels, in_channels, 3, **kw)
        else:
            self.ricd = None
            self.final_out_conv = None
        self.illu_out = illu_out

    def __call__(self, u: jax.Array) -> jax.Array:
        f = jax.nn.relu(self.in_conv(u))
        for _ in range(self.layers):
            f = f + self.block(f)
        f = jax.nn.sigmoid(self.out_conv(f))
        if self.ricd is not None:
            f = jax.nn.sigmoid(self.final_out_conv(jnp.concatenate([f, self.ricd(u)], axis=-1)))
        if self.illu_out == "sigmoid":
            return jax.nn.sigmoid(f + u)
        return jnp.clip(f + u, 1e-4, 1.0)


class CalibrateNetwork(nnx.Module):
    """SCI's self-calibration: ``f = ReLU(BN(conv(v)))``; ``layers`` times
    ``f = f + pair(f)`` with ONE shared pair of conv+BN+ReLU; returns
    ``v - sigmoid(conv(f))``."""

    def __init__(self, in_channels: int, channels: int, layers: int, *, param_dtype=jnp.float32, rngs: nnx.Rngs):
        kw = dict(param_dtype=param_dtype, rngs=rngs)
        bn = dict(use_bias=True, bn_scale_init=_bn_scale_init)
        self.in_conv = ConvBN(in_channels, channels, 3, **bn, **kw)
        self.block_a = ConvBN(channels, channels, 3, **bn, **kw)
        self.block_b = ConvBN(channels, channels, 3, **bn, **kw)
        self.layers = layers
        self.out_conv = Conv(channels, in_channels, 3, **kw)

    def __call__(self, v: jax.Array) -> jax.Array:
        f = self.in_conv(v)
        for _ in range(self.layers):
            f = f + self.block_b(self.block_a(f))
        return v - jax.nn.sigmoid(self.out_conv(f))


class StagedEnhancer(nnx.Module):
    """SCI's weight-shared cascade of stages (the RICD recurrence of LDCNet).

    For each stage s: ``m_s = Enhance(u_s)``; ``r = squash(x / m_s)``;
    ``u_{s+1} = x + Calibrate(r)`` with ``u_0 = x``. ``squash`` is a sigmoid
    in LDCNet as released and ``clamp(., 0, 1)`` in SCI.

    The stages are ``ops.ricd_recurrence`` over this module's ``nnx.split`` state,
    unrolled or as a rolled ``lax.scan`` (``use_scan``); both give the same numbers.
    Batch-norm running statistics are updated once per stage, as the released code does.
    """

    def __init__(
        self,
        enhance: EnhanceNetwork,
        calibrate: CalibrateNetwork,
        *,
        stages: int = 3,
        r_squash: Literal["sigmoid", "clamp"] = "sigmoid",
        use_scan: bool = False,
    ):
        if stages < 1:
            raise ValueError(f"stages must be >= 1, got {stages}")
        self.enhance, self.calibrate = enhance, calibrate
        self.stages, self.r_squash, self.use_scan = stages, r_squash, use_scan

    def _stage(self, x: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
        m = self.enhance(u)
        r = x / m
        r = jax.nn.sigmoid(r) if self.r_squash == "sigmoid" else jnp.clip(r, 0.0, 1.0)
        return m, x + self.calibrate(r)

    def __call__(self, x: jax.Array) -> tuple[list[jax.Array], list[jax.Array]]:
        """x: (N, H, W, C). Returns (stage inputs u_s, stage illuminations m_s), ``stages`` each."""
        graphdef, state = nnx.split(self)

        def stage(state, u):
            module = nnx.merge(graphdef, state)
            m, u_next = module._stage(x, u)
            return m, u_next, nnx.state(module)

        illus, inputs, state = ricd_recurrence(stage, state, x, self.stages, unroll=not self.use_scan)
        nnx.update(self, state)
        return list(inputs), list(illus)


def ldcnet_enhancer(
    kind: Literal["sci_ricd", "sci"],
    *,
    ricd_kernels: tuple[int, int] = (5, 3),
    ricd_form: RICDForm = "official",
    stages: int = 3,
    illu_out: IlluOut | None = None,
    use_scan: bool = False,
    param_dtype=jnp.float32,
    rngs: nnx.Rngs,
) -> StagedEnhancer:
    """LDCNet's grey-image enhancer: released SCI+RICD, or SCI's own form for ablation (i);
    ``ricd_form`` picks the RICD difference (``RICD``); ``illu_out`` the output
    (``EnhanceNetwork``; ``None``: ``"sigmoid"`` with RICD, as released, else ``"clamp"``)."""
    kw = dict(param_dtype=param_dtype, rngs=rngs)
    ricd = kind == "sci_ricd"
    if illu_out is None:
        illu_out = "sigmoid" if ricd else "clamp"
    enhance = EnhanceNetwork(
        1, 1, 3, ricd=ricd, ricd_kernels=ricd_kernels, ricd_form=ricd_form, illu_out=illu_out, **kw
    )
    return StagedEnhancer(enhance, CalibrateNetwork(1, 1, 3, **kw), stages=stages, r_squash="sigmoid", use_scan=use_scan)


def sci_enhancer(
    *, ricd: bool = False, ricd_kernels: tuple[int, int] = (5, 3), stages: int = 3, use_scan: bool = False,
    param_dtype=jnp.float32, rngs: nnx.Rngs,
) -> StagedEnhancer:
    """SCI as its authors publish it (RGB, ``EnhanceNetwork(layers=1, channels=3)``,
    ``CalibrateNetwork(layers=3, channels=16)``), optionally with RICD (the paper's
    generalisation study)."""
    kw = dict(param_dtype=param_dtype, rngs=rngs)
    enhance = EnhanceNetwork(3, 3, 1, ricd=ricd, ricd_kernels=ricd_kernels, illu_out="clamp", **kw)
    return StagedEnhancer(enhance, CalibrateNetwork(3, 16, 3, **kw), stages=stages, r_squash="clamp", use_scan=use_scan)


def sci_init_(model: StagedEnhancer, seed: int) -> None:
    """SCI's ``weights_init`` on the modules its ``train.py`` applies it to: conv kernels
    N(0, 0.02), biases 0 (BN scales are drawn N(1, 0.02) at construction)."""
    rng = np.random.default_rng(seed + 7919)
    e, c = model.enhance, model.calibrate
    for conv in (e.in_conv, e.block.conv, e.out_conv, c.in_conv.conv, c.block_a.conv, c.block_b.conv, c.out_conv):
        kernel = conv.kernel[...]
        conv.kernel[...] = jnp.asarray(rng.normal(0.0, 0.02, kernel.shape), kernel.dtype)
        if conv.bias is not None:
            conv.bias[...] = jnp.zeros_like(conv.bias[...])


class SCITestModel(nnx.Module):
    """SCI's test-time network (``Finetunemodel``): the enhance network alone.

    ``model(image)`` with (N, H, W, 3) in [0, 1] returns ``(illumination, enhanced)``.
    """

    def __init__(self, enhance: EnhanceNetwork):
        self.enhance = enhance

    def __call__(self, image: jax.Array) -> tuple[jax.Array, jax.Array]:
        m = self.enhance(image)
        return m, jnp.clip(image / m, 0.0, 1.0)


def sci_test_model(
    channels: int = 3, layers: int = 1, *, ricd: bool = False, ricd_kernels: tuple[int, int] = (5, 3),
    rngs: nnx.Rngs,
) -> SCITestModel:
    """SCI's test-time network for 3-channel images (``EnhanceNetwork(layers, channels)``),
    with the RICD branch for SCI+RICD."""
    return SCITestModel(
        EnhanceNetwork(3, channels, layers, ricd=ricd, ricd_kernels=ricd_kernels, illu_out="clamp", rngs=rngs)
    )


__all__ = [
    "BatchNorm",
    "CalibrateNetwork",
    "EnhanceNetwork",
    "RICD",
    "SCITestModel",
    "StagedEnhancer",
    "ldcnet_enhancer",
    "sci_enhancer",
    "sci_init_",
]
