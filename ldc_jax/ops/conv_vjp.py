"""``conv2d`` with a faster, exact weight gradient on XLA:CPU.

The kernel gradient that ``jax.vjp`` of ``lax.conv_general_dilated`` produces
runs several times slower on XLA:CPU than the forward convolution: XLA lowers
it to a "convolution" whose window is the whole (Ho, Wo) output gradient, with
the batch and channel axes of both operands transposed, and that form has no
fast kernel.

The weight gradient is a sum of matrix products over shifted views of the
padded input::

    dW[i, j] = sum_{n, h, w} x_pad[n, h*s + i*d, w*s + j*d, :]^T  g[n, h, w, :]

``conv2d_fast_wgrad`` keeps the forward and the input gradient of ``conv2d``
as they are and computes the weight gradient in that form. Done naively
(one (N*Ho*Wo, C_in)^T @ (N*Ho*Wo, C_out) product per tap, or one product
with all taps stacked) it is no faster than XLA's: a GEMM with a huge
contraction axis and a small (C_out, C_in) output is memory-bound, and stacking
every tap of the whole image writes and reads kh*kw copies of the input.
What is fast is im2col *in blocks*: a ``lax.scan`` over blocks of a few output
rows (``_CHUNK_BYTES`` of stacked taps, about one 640-pixel row at 64
channels), each block gathering its (rows*Wo, kh*kw*C_in) tap matrix (one
gather with constant indices) while it fits in cache and adding
``g_block^T @ taps`` (C_out, kh*kw*C_in) to a float32 accumulator. Memory: one
padded copy of x (plus a zero-padded copy of g when the blocks do not divide
the output evenly) and one block of taps, about ``_CHUNK_BYTES``; XLA's own
weight gradient also copies x and g (transposed). The speed-ups are measured
by ``benchmarks/conv_weight_grad.py`` (``benchmarks/README.md``, "Convolution
gradients"); they depend on the layer's size, which is why the default,
``conv_impl="auto"``, picks this form per layer (``ops.conv_select``).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ldc_jax.ops.conv import (
    _DIMENSION_NUMBERS,
    Padding,
    _check_odd,
    _check_pair,
    _explicit_padding,
    _pair,
    pointwise_conv,
)

# Target size in bytes of one block's stacked-tap matrix (rows of the output
# per scan step are chosen so that it stays about this big; at least one row).
_CHUNK_BYTES = 2 << 20

_Pairs = tuple[tuple[int, int], tuple[int, int]]


def _forward(x: jax.Array, w: jax.Array, strides, pads, dilations) -> jax.Array:
    """Exactly ``conv2d``'s convolution (the kernel cast to ``x``'s dtype)."""
    return lax.conv_general_dilated(
        x,
        w.astype(x.dtype),
        window_strides=strides,
        padding=pads,
        rhs_dilation=dilations,
        dimension_numbers=_DIMENSION_NUMBERS,
    )


def _weight_grad(
    x: jax.Array,
    g: jax.Array,
    kernel: tuple[int, int],
    strides: tuple[int, int],
    pads: _Pairs,
    dilations: tuple[int, int],
    out_dtype,
    *,
    chunk_bytes: int | None = None,
) -> jax.Array:
    """The kernel gradient as blocked im2col matrix products.

    Args:
      x: (N, H, W, C_in) input of the convolution.
      g: (N, Ho, Wo, C_out) gradient of its output.
      kernel: (kh, kw).
      strides, dilations: pairs of positive ints.
      pads: ((top, bottom), (left, right)), any signs (negative crops).
      out_dtype: dtype of the result (the kernel's).
      chunk_bytes: target size of one block's stacked-tap matrix (default
        ``_CHUNK_BYTES``, read at trace time).

    Returns:
      (kh, kw, C_in, C_out) in ``out_dtype``, accumulated in float32 (float64
      for float64 inputs).
    """
    kh, kw = kernel
    sh, sw = strides
    dh, dw = dilations
    n, _, _, cin = x.shape
    _, ho, wo, cout = g.shape
    taps = kh * kw
    chunk_bytes = _CHUNK_BYTES if chunk_bytes is None else chunk_bytes
    acc_dtype = jnp.promote_types(jnp.promote_types(x.dtype, g.dtype), jnp.float32)
    if n * ho * wo == 0:
        return jnp.zeros((kh, kw, cin, cout), out_dtype)
    g = g.astype(x.dtype)

    # Block = `imgs` images x `rows` output rows; whole images are grouped only
    # once a block spans every row.
    row_bytes = wo * taps * cin * jnp.dtype(x.dtype).itemsize
    rows = max(1, min(ho, chunk_bytes // row_bytes))
    imgs = max(1, min(n, chunk_bytes // (ho * row_bytes))) if rows == ho else 1
    n_blocks, r_blocks = -(-n // imgs), -(-ho // rows)
    n_pad, ho_pad = n_blocks * imgs, r_blocks * rows

    # Zero rows/images of g contribute nothing, so ragged ends are padded away.
    if (n_pad, ho_pad) != (n, ho):
        g = jnp.pad(g, ((0, n_pad - n), (0, ho_pad - ho), (0, 0), (0, 0)))
    (pt, pb), (pl, pr) = pads
    span_h = (rows - 1) * sh + (kh - 1) * dh + 1
    need_h = (ho_pad - 1) * sh + (kh - 1) * dh + 1
    extra_h = max(0, need_h - (x.shape[1] + pt + pb))
    zero = jnp.zeros((), x.dtype)
    xp = lax.pad(x, zero, ((0, n_pad - n, 0), (pt, pb + extra_h, 0), (pl, pr, 0), (0, 0, 0)))
    wp = xp.shape[2]
    hi = np.arange(rows)[:, None] * sh + np.arange(kh)[None, :] * dh  # (rows, kh)
    wi = np.arange(wo)[:, None] * sw + np.arange(kw)[None, :] * dw  # (wo, kw)

    def block(b, r, zero_index=0):
        z = zero_index  # int32 zero under scan: index types must match (also with x64)
        xb = lax.dynamic_slice(xp, (b * imgs, r * rows * sh, z, z), (imgs, span_h, wp, cin))
        gb = lax.dynamic_slice(g, (b * imgs, r * rows, z, z), (imgs, rows, wo, cout))
        if taps == 1:
            limit = (imgs, (rows - 1) * sh + 1, (wo - 1) * sw + 1, cin)
            cols = lax.slice(xb, (0, 0, 0, 0), limit, (1, sh, sw, 1))
        else:
            # One gather with constant indices: (imgs, rows, wo, kh, kw, C_in). As
            # kh*kw strided slices and a concatenate it runs as fast but compiles
            # one fusion per tap (about 1 s for 7x7).
            cols = xb.at[:, hi[:, None, :, None], wi[None, :, None, :], :].get(
                mode="promise_in_bounds"
            )
            cols = cols.reshape(imgs, rows, wo, taps * cin)
        # (C_out, kh*kw*C_in): g^T @ taps is faster here than taps^T @ g.
        return lax.dot_general(
            gb, cols, (((0, 1, 2), (0, 1, 2)), ((), ())), preferred_element_type=acc_dtype
        )

    if n_blocks * r_blocks == 1:
        acc = block(0, 0)
    else:
        bs = jnp.repeat(jnp.arange(n_blocks, dtype=jnp.int32), r_blocks)
        rs = jnp.tile(jnp.arange(r_blocks, dtype=jnp.int32), n_blocks)

        def body(acc, idx):
            return acc + block(*idx, jnp.zeros((), jnp.int32)), None

        acc, _ = lax.scan(body, jnp.zeros((cout, taps * cin), acc_dtype), (bs, rs))
    return acc.reshape(cout, kh, kw, cin).transpose(1, 2, 3, 0).astype(out_dtype)


@partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _conv(x, w, strides, pads, dilations):
    return _forward(x, w, strides, pads, dilations)


def _conv_fwd(x, w, strides, pads, dilations):
    return _forward(x, w, strides, pads, dilations), (x, w)


def _conv_bwd(strides, pads, dilations, res, g):
    x, w = res
    # The input gradient exactly as JAX's own (the transpose of the convolution
    # in x), without evaluating the forward again.
    (dx,) = jax.linear_transpose(lambda x_: _forward(x_, w, strides, pads, dilations), x)(g)
    dw = _weight_grad(x, g, tuple(w.shape[:2]), strides, pads, dilations, w.dtype)
    return dx, dw


_conv.defvjp(_conv_fwd, _conv_bwd)


def conv2d_fast_wgrad(
    x: jax.Array,
    w: jax.Array,
    *,
    stride: int | Sequence[int] = 1,
    padding: Padding = "SAME",
    dilation: int | Sequence[int] = 1,
) -> jax.Array:
    """``ldc_jax.ops.conv2d`` with the same value and input gradient, faster weight gradient.

    A ``jax.custom_vjp``: forward is ``conv2d``'s ``lax.conv_general_dilated``;
    the backward pass returns JAX's own input gradient and computes the kernel
    gradient ``dW[i, j] = sum_{n,h,w} x_pad[n, h*s + i*d, w*s + j*d]^T g[n, h, w]``
    as blocked im2col matrix products (module docstring), accumulated in
    float32 (float64 for float64) and returned in ``w``'s dtype. Exact up to
    floating-point summation order. Works under ``jit``, ``vmap``, ``grad``
    and ``vjp``; as any ``custom_vjp``, not under forward mode (``jvp``,
    ``jacfwd``).

    Args:
      x: (N, H, W, C_in) activations, float32, bfloat16 or float64.
      w: (kh, kw, C_in, C_out) kernel (cast to ``x``'s dtype for the forward).
      stride: step of the output grid over the input (int or pair).
      padding: ``"SAME"`` pads ``(k - 1) * dilation // 2`` on every side
        (PyTorch's ``padding=k//2``, odd kernels only); ``"VALID"``; an int for
        all sides; or ``((top, bottom), (left, right))``.
      dilation: spacing between kernel taps (int or pair).

    Returns:
      (N, H', W', C_out) in the dtype of ``x``; its gradients are (N, H, W,
      C_in) in ``x``'s dtype and (kh, kw, C_in, C_out) in ``w``'s dtype. A 1x1
      kernel goes through ``ops.conv.pointwise_conv`` instead (a ``dot_general``,
      differentiated by JAX; no custom VJP needed).
    """
    _check_pair(x, w)
    strides = _pair(stride, "stride")
    dilations = _pair(dilation, "dilation")
    if isinstance(padding, str) and padding.upper() == "SAME":
        _check_odd(w)
    pads = _explicit_padding(padding, tuple(w.shape[:2]), dilations)
    if isinstance(pads, str):  # "VALID"
        pads = [(0, 0), (0, 0)]
    pads = tuple((int(lo), int(hi)) for lo, hi in pads)
    if w.shape[:2] == (1, 1):  # a plain dot_general, whose own gradients are fast already
        return pointwise_conv(x, w, strides, pads)
    return _conv(x, w, strides, pads, dilations)


__all__ = ["conv2d_fast_wgrad"]
