"""Transposed convolutions whose backward pass avoids XLA:CPU's naive convolution.

``ops.conv_transpose2d`` runs PyTorch's ``ConvTranspose2d`` as a convolution of
the stride-dilated input (``lhs_dilation``) with the flipped kernel. Its
forward pass and input gradient are fast, but the kernel gradient that
``jax.vjp`` produces is a convolution with ``lhs_dilation`` again; XLA
rewrites it ("convolution-base-dilated") into one with window dilation *and*
window reversal (``rhs_dilate=2x2 rhs_reversal=1x1``), a form that neither
XNNPACK/YNNPACK nor Eigen accept on XLA:CPU, so it falls back to XLA's
generic emitted loop nest, orders of magnitude slower than the forward
convolutions (``benchmarks/backward_profile.py``). In LDCNet's two decoders (eight transposed
convolutions) those eight weight gradients alone are most of a train step
(``benchmarks/backward_profile.py``).

Two exact replacements, same arguments and semantics as
``ops.conv_transpose2d``:

- ``conv_transpose2d_subpixel``: the sub-pixel (phase) form. Output pixel
  ``s*m + r`` (per axis) only receives input pixels ``m + d`` through kernel
  tap ``r + p - s*d``, so the whole transposed convolution is ONE ordinary
  stride-1 VALID convolution of the (edge-zero-padded) undilated input with a
  small ``D x D`` kernel (``D = 2`` for k=3, s=2, p=1) that has ``s*s*C_out``
  outputs, gathered from ``w`` (zeros where a phase has no tap), followed by a
  depth-to-space reshuffle. Forward and backward are then plain
  convolutions (fast paths), the input is not dilated (k=3, s=2: 16 instead
  of 36 multiply-adds per input pixel and channel pair), and the kernel
  gradient flows back through the gather as a small scatter-add.
- ``conv_transpose2d_fast_wgrad``: a ``jax.custom_vjp`` that keeps
  ``ops.conv_transpose2d``'s forward and input gradient and computes the
  kernel gradient as what it is, the weight gradient of a *strided* ordinary
  convolution: ``dW[t] = sum_i x[i]^T g_pad[s*i + t]`` (``g`` padded by
  ``padding`` at the start), by default with ``conv_vjp``'s blocked im2col
  matrix products (``wgrad="blocked"``), or JAX's own transpose of that
  strided convolution (``"xla"``; no reversal, no base dilation). This is the
  fastest form measured (``benchmarks/backward_profile.py``): the forward is
  XLA's (XLA:CPU runs the dilated forward natively at full speed), and the
  subpixel forward is slower than it.

Both agree with ``jax.vjp`` of ``ops.conv_transpose2d`` up to floating-point
summation order (``tests/test_conv_fast.py``, float64).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ldc_jax.ops.conv import _DIMENSION_NUMBERS, _check_pair
from ldc_jax.ops.conv import conv_transpose2d as _conv_transpose2d
from ldc_jax.ops.conv_vjp import _weight_grad


def _check_transpose_args(w: jax.Array, stride: int, padding: int, output_padding: int) -> None:
    kh, kw = w.shape[:2]
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if not 0 <= output_padding < stride or not 0 <= padding < min(kh, kw):
        raise ValueError(
            f"need 0 <= output_padding < stride and 0 <= padding < k, got stride={stride}, "
            f"padding={padding}, output_padding={output_padding}, k={kh}x{kw}"
        )


def _phase_plan(k: int, s: int, p: int, op: int, n_in: int):
    """Per spatial axis: the sub-pixel decomposition of a transposed convolution.

    Output ``o = s*m + r`` gets ``x[m + d] * w[r + p - s*d]`` for the offsets
    ``d`` in ``[d_min, d_max]`` whose tap lies in ``[0, k)``.

    Returns ``(n_out, m, lo, hi, taps, valid)``: output length, phase length
    ``ceil(n_out / s)``, the padding of ``x`` (negative crops) for a VALID
    window of ``D = d_max - d_min + 1``, and (D, s) tap indices (clipped) with
    their validity mask.
    """
    n_out = (n_in - 1) * s - 2 * p + k + op
    d_min = -((k - 1 - p) // s)  # ceil((p - k + 1) / s)
    d_max = (s - 1 + p) // s
    size = d_max - d_min + 1
    m = -(-n_out // s)
    lo = -d_min
    hi = m + size - 1 - n_in - lo
    d = np.arange(d_min, d_max + 1)[:, None]
    r = np.arange(s)[None, :]
    t = r + p - s * d  # (D, s)
    valid = (t >= 0) & (t < k)
    return n_out, m, lo, hi, np.clip(t, 0, k - 1), valid


def subpixel_kernel(w: jax.Array, stride: int = 2, padding: int = 1) -> jax.Array:
    """The (Dh, Dw, C_in, s*s*C_out) kernel of ``conv_transpose2d_subpixel``.

    Output channel ``(rh * s + rw) * C_out + co`` is phase (rh, rw) of output
    channel ``co``; taps that phase does not use are zero.
    """
    kh, kw, cin, cout = w.shape
    s = stride
    _, _, _, _, th, vh = _phase_plan(kh, s, padding, 0, 1)
    _, _, _, _, tw, vw = _phase_plan(kw, s, padding, 0, 1)
    # (Dh, Dw, s, s) index grids -> (Dh, Dw, s, s, C_in, C_out)
    ih = th[:, None, :, None]
    iw = tw[None, :, None, :]
    taps = w[ih, iw]
    mask = (vh[:, None, :, None] & vw[None, :, None, :])[..., None, None]
    taps = jnp.where(mask, taps, jnp.zeros((), w.dtype))
    dh, dw = th.shape[0], tw.shape[0]
    return taps.transpose(0, 1, 4, 2, 3, 5).reshape(dh, dw, cin, s * s * cout)


def conv_transpose2d_subpixel(
    x: jax.Array,
    w: jax.Array,
    *,
    stride: int = 2,
    padding: int = 1,
    output_padding: int = 1,
) -> jax.Array:
    """``ops.conv_transpose2d`` as one stride-1 convolution plus depth-to-space.

    Same arguments, semantics and output as ``ops.conv_transpose2d``
    (PyTorch ``ConvTranspose2d``, kernel (k, k', C_in, C_out) not flipped),
    equal up to summation order. Differentiable by ordinary autodiff (also
    forward mode); the backward pass consists of a plain convolution's input
    and kernel gradients and a scatter-add into the small kernel.

    Args:
      x: (N, H, W, C_in).
      w: (k, k', C_in, C_out).
      stride, padding, output_padding: as ``ops.conv_transpose2d``.

    Returns:
      (N, (H-1)s - 2p + k + op, (W-1)s - 2p + k' + op, C_out) in ``x``'s dtype.
    """
    _check_pair(x, w)
    _check_transpose_args(w, stride, padding, output_padding)
    kh, kw, _, cout = w.shape
    n, h, wd, _ = x.shape
    s = stride
    ho, mh, loh, hih, _, _ = _phase_plan(kh, s, padding, output_padding, h)
    wo, mw, low, hiw, _, _ = _phase_plan(kw, s, padding, output_padding, wd)
    k2 = subpixel_kernel(w, s, padding).astype(x.dtype)
    zero = jnp.zeros((), x.dtype)
    xp = lax.pad(x, zero, ((0, 0, 0), (loh, hih, 0), (low, hiw, 0), (0, 0, 0)))
    y = lax.conv_general_dilated(
        xp, k2, window_strides=(1, 1), padding="VALID", dimension_numbers=_DIMENSION_NUMBERS
    )  # (N, mh, mw, s*s*C_out)
    y = y.reshape(n, mh, mw, s, s, cout).transpose(0, 1, 3, 2, 4, 5)
    y = y.reshape(n, mh * s, mw * s, cout)
    if (mh * s, mw * s) != (ho, wo):
        y = y[:, :ho, :wo]
    return y


def _transpose_weight_grad(x, g, kernel, stride, padding, out_dtype, method="blocked"):
    """dW (k, k', C_in, C_out) of ``conv_transpose2d(x, w)`` for output gradient ``g``.

    ``dW[t] = sum_i x[i]^T g[s*i - p + t]`` (zero outside ``g``) is the kernel
    gradient of the strided VALID convolution of ``g`` padded by ``p`` in
    front, evaluated at output gradient ``x``. ``method="blocked"``:
    ``conv_vjp._weight_grad``'s blocked im2col matrix products (accumulated in
    float32, float64 for float64); ``"xla"``: JAX's transpose of that ordinary
    strided convolution (XLA:CPU's ordinary weight-gradient path: slower than
    blocked on the decoder's shapes, far faster than the reversed form;
    ``benchmarks/backward_profile.py``).
    """
    kh, kw = kernel
    s, p = stride, padding
    h, wd = x.shape[1:3]
    ho, wo = g.shape[1:3]
    need_h, need_w = (h - 1) * s + kh, (wd - 1) * s + kw
    if method == "blocked":
        pads = ((p, need_h - ho - p), (p, need_w - wo - p))
        dv = _weight_grad(g, x, (kh, kw), (s, s), pads, (1, 1), out_dtype)  # (kh, kw, C_out, C_in)
        return dv.transpose(0, 1, 3, 2)
    if method != "xla":
        raise ValueError(f"method must be 'blocked' or 'xla', got {method!r}")
    zero = jnp.zeros((), g.dtype)
    gp = lax.pad(g, zero, ((0, 0, 0), (p, need_h - ho - p, 0), (p, need_w - wo - p, 0), (0, 0, 0)))
    cin, cout = x.shape[3], g.shape[3]

    def conv(v):  # v: (kh, kw, C_out, C_in)
        return lax.conv_general_dilated(
            gp, v, window_strides=(s, s), padding="VALID", dimension_numbers=_DIMENSION_NUMBERS
        )

    v0 = jax.ShapeDtypeStruct((kh, kw, cout, cin), x.dtype)
    (dv,) = jax.linear_transpose(conv, v0)(x)
    return dv.transpose(0, 1, 3, 2).astype(out_dtype)


@partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4, 5))
def _fast_wgrad(x, w, stride, padding, output_padding, method):
    return _conv_transpose2d(x, w, stride=stride, padding=padding, output_padding=output_padding)


def _fast_wgrad_fwd(x, w, stride, padding, output_padding, method):
    return _fast_wgrad(x, w, stride, padding, output_padding, method), (x, w)


def _fast_wgrad_bwd(stride, padding, output_padding, method, res, g):
    x, w = res

    def fwd(x_):
        return _conv_transpose2d(
            x_, w, stride=stride, padding=padding, output_padding=output_padding
        )

    (dx,) = jax.linear_transpose(fwd, x)(g)
    dw = _transpose_weight_grad(
        x, g.astype(x.dtype), tuple(w.shape[:2]), stride, padding, w.dtype, method
    )
    return dx, dw


_fast_wgrad.defvjp(_fast_wgrad_fwd, _fast_wgrad_bwd)


def conv_transpose2d_fast_wgrad(
    x: jax.Array,
    w: jax.Array,
    *,
    stride: int = 2,
    padding: int = 1,
    output_padding: int = 1,
    wgrad: str = "blocked",
) -> jax.Array:
    """``ops.conv_transpose2d`` with the same forward and input gradient, fast kernel gradient.

    A ``jax.custom_vjp`` (reverse mode only, like any custom VJP; works under
    ``jit``, ``vmap``, ``grad``): the kernel gradient is computed as an
    ordinary strided convolution's weight gradient (``_transpose_weight_grad``:
    ``wgrad="blocked"``, the default and fastest, or ``"xla"``) instead of the
    reversed, base-dilated convolution XLA:CPU runs in its slow generic loop.
    The input gradient is JAX's own (the transpose of the forward in ``x``).
    The kernel gradient is returned in ``w``'s dtype.
    """
    _check_pair(x, w)
    _check_transpose_args(w, stride, padding, output_padding)
    if wgrad not in ("blocked", "xla"):
        raise ValueError(f"wgrad must be 'blocked' or 'xla', got {wgrad!r}")
    return _fast_wgrad(x, w, int(stride), int(padding), int(output_padding), wgrad)


__all__ = ["conv_transpose2d_fast_wgrad", "conv_transpose2d_subpixel", "subpixel_kernel"]
