"""Which convolution weight gradient a layer uses under ``conv_impl="auto"``.

Both forms compute the same values and gradients (``conv_vjp``, ``conv_fast``); they
differ in speed, and which is faster depends on the backend and the layer's size. On
XLA:CPU ``conv2d_fast_wgrad``'s blocked kernel gradient is 2-8x faster than XLA's own on
LDCNet's full-size layers and slower on small ones (few channels, few pixels), where
XLA's own gradient wins and compiles faster. ``benchmarks/conv_weight_grad.py`` measures
both on every case of its table, the ``demo-*`` cases included, and prints the choice this
rule makes beside them (``benchmarks/README.md``, "Convolution gradients"). Elsewhere
(GPU, TPU) the libraries' own gradients are kept.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import jax
import numpy as np

from ldc_jax.ops.conv import Padding, _pair, conv2d
from ldc_jax.ops.conv_vjp import conv2d_fast_wgrad

ConvImpl = Literal["auto", "xla", "fast_wgrad"]
CONV_IMPLS: tuple[str, ...] = ("auto", "xla", "fast_wgrad")

# Forward multiply-adds above which the blocked kernel gradient wins on XLA:CPU: any
# layer this large, and layers of at least 32 input channels, or strided ones, from
# SMALL_MACS on. Below, XLA's own gradient is as fast or faster, and so it is for layers
# of fewer than FEW_CHANNELS input channels (the image's and the enhancer's) at any size.
LARGE_MACS = 300e6
SMALL_MACS = 30e6
MIN_CHANNELS = 32
FEW_CHANNELS = 8


def _cpu_with_sizes(backend: str | None, *shapes: Sequence) -> bool:
    """True on the CPU backend when every dimension is a concrete int (``jax.export``'s
    dynamic batch is symbolic: nothing to compare, and no gradient is taken there)."""
    if (backend or jax.default_backend()) != "cpu":
        return False
    return all(isinstance(d, (int, np.integer)) for shape in shapes for d in shape)


def conv_macs(x_shape: Sequence[int], kernel_shape: Sequence[int], stride: int | Sequence[int] = 1) -> int:
    """Forward multiply-adds of an NHWC x HWIO convolution, taking its output as the input
    size divided by the stride (rounded up): ``N * ceil(H/s) * ceil(W/s) * kh * kw * C_in * C_out``."""
    n, h, w = (int(d) for d in x_shape[:3])
    kh, kw, cin, cout = (int(d) for d in kernel_shape)
    sh, sw = _pair(stride, "stride")
    return n * -(-h // sh) * -(-w // sw) * kh * kw * cin * cout


def select_conv_impl(
    x_shape: Sequence[int],
    kernel_shape: Sequence[int],
    stride: int | Sequence[int] = 1,
    *,
    backend: str | None = None,
) -> str:
    """``"fast_wgrad"`` or ``"xla"`` for one convolution of (N, H, W, C_in) ``x_shape`` and
    (kh, kw, C_in, C_out) ``kernel_shape`` on ``backend`` (default: JAX's default backend).

    ``"fast_wgrad"`` only on the CPU, for kernels larger than 1x1 (1x1 kernels are one
    matrix product in both forms) with at least ``FEW_CHANNELS`` input channels, and only
    where it was measured faster: at least ``LARGE_MACS`` forward multiply-adds, or at
    least ``SMALL_MACS`` with ``MIN_CHANNELS`` input channels or a stride above 1.
    """
    if not _cpu_with_sizes(backend, x_shape[:3], kernel_shape):
        return "xla"
    kh, kw, cin = (int(d) for d in kernel_shape[:3])
    if kh * kw == 1 or cin < FEW_CHANNELS:
        return "xla"
    macs = conv_macs(x_shape, kernel_shape, stride)
    strided = max(_pair(stride, "stride")) > 1
    if macs >= LARGE_MACS or (macs >= SMALL_MACS and (cin >= MIN_CHANNELS or strided)):
        return "fast_wgrad"
    return "xla"


def select_transpose_wgrad(
    x_shape: Sequence[int],
    kernel_shape: Sequence[int],
    *,
    backend: str | None = None,
) -> str:
    """``ConvTranspose``'s kernel gradient under ``"auto"`` for (N, H, W, C_in) input
    ``x_shape`` and (kh, kw, C_in, C_out) ``kernel_shape``: ``"blocked"`` on the CPU from
    ``SMALL_MACS`` multiply-adds (``conv_macs`` of the input: each input pixel meets every
    tap; 1.7-3x faster at the decoder shapes measured from 4 x 16 x 32 x 64 to
    1 x 160 x 320 x 128), XLA's own (``"xla"``) below, where the two were level and XLA's
    compiles faster, and on other backends."""
    if not _cpu_with_sizes(backend, x_shape[:3], kernel_shape):
        return "xla"
    return "blocked" if conv_macs(x_shape, kernel_shape) >= SMALL_MACS else "xla"


def conv2d_auto(
    x: jax.Array,
    w: jax.Array,
    *,
    stride: int | Sequence[int] = 1,
    padding: Padding = "SAME",
    dilation: int | Sequence[int] = 1,
) -> jax.Array:
    """``ops.conv2d`` (NHWC x HWIO, same arguments and value) whose weight gradient is the one
    ``select_conv_impl`` picks for these shapes, at trace time."""
    impl = select_conv_impl(x.shape, w.shape, stride)
    conv = conv2d_fast_wgrad if impl == "fast_wgrad" else conv2d
    return conv(x, w, stride=stride, padding=padding, dilation=dilation)


def conv_function(impl: str):
    """The convolution ``impl`` names: ``conv2d_auto``, ``ops.conv2d`` or ``conv2d_fast_wgrad``."""
    if impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl must be one of {', '.join(CONV_IMPLS)}; got {impl!r}")
    return {"auto": conv2d_auto, "xla": conv2d, "fast_wgrad": conv2d_fast_wgrad}[impl]


__all__ = [
    "CONV_IMPLS",
    "ConvImpl",
    "conv2d_auto",
    "conv_function",
    "conv_macs",
    "select_conv_impl",
    "select_transpose_wgrad",
]
