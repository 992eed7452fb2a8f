"""Vanilla, central-differencing and inter-convolution-differencing convolutions.

Pure functions over arrays. Activations are NHWC, kernels HWIO
(kh, kw, C_in, C_out). Every function keeps the dtype of its input ``x``
(float32 or bfloat16): kernels and scalars are cast to it.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

Padding = str | int | Sequence[tuple[int, int]]

_DIMENSION_NUMBERS = ("NHWC", "HWIO", "NHWC")


def _check_rank4(name: str, a: jax.Array) -> None:
    if a.ndim != 4:
        raise ValueError(f"{name} must have rank 4, got shape {tuple(a.shape)}")


def _check_pair(x: jax.Array, w: jax.Array, w_name: str = "w") -> None:
    _check_rank4("x (N, H, W, C)", x)
    _check_rank4(f"{w_name} (kh, kw, C_in, C_out)", w)
    if w.shape[2] != x.shape[3]:
        raise ValueError(
            f"{w_name} expects C_in={w.shape[2]} input channels but x has {x.shape[3]} "
            f"(x {tuple(x.shape)}, {w_name} {tuple(w.shape)})"
        )


def _check_odd(w: jax.Array, w_name: str = "w") -> None:
    kh, kw = w.shape[:2]
    if kh % 2 == 0 or kw % 2 == 0:
        raise ValueError(
            f"{w_name} must have odd spatial sizes so that its window has a centre, "
            f"got {kh}x{kw}"
        )


def _explicit_padding(
    padding: Padding, kernel: tuple[int, int], dilation: tuple[int, int]
) -> str | list[tuple[int, int]]:
    if isinstance(padding, str):
        mode = padding.upper()
        if mode == "VALID":
            return "VALID"
        if mode != "SAME":
            raise ValueError(f"padding must be 'SAME', 'VALID', an int or pairs, got {padding!r}")
        # Symmetric, as PyTorch's padding=k//2: the window stays centred on the
        # sampled pixel at any stride (XLA's "SAME" pads (0, 1) on even sizes at
        # stride 2, which shifts the grid by one pixel).
        return [((k - 1) * d // 2, (k - 1) * d // 2) for k, d in zip(kernel, dilation)]
    if isinstance(padding, int):
        return [(padding, padding), (padding, padding)]
    pairs = [tuple(int(v) for v in p) for p in padding]
    if len(pairs) != 2 or any(len(p) != 2 for p in pairs):
        raise ValueError(f"padding pairs must be ((top, bottom), (left, right)), got {padding!r}")
    return pairs  # type: ignore[return-value]


def _pair(v: int | Sequence[int], name: str) -> tuple[int, int]:
    if isinstance(v, int):
        out = (v, v)
    else:
        out = tuple(int(e) for e in v)
    if len(out) != 2 or min(out) < 1:
        raise ValueError(f"{name} must be a positive int or a pair of them, got {v!r}")
    return out  # type: ignore[return-value]


def pointwise_conv(
    x: jax.Array, w: jax.Array, strides: tuple[int, int], pads: str | Sequence[tuple[int, int]]
) -> jax.Array:
    """A 1x1 convolution written as what it is, a contraction over the channels.

    XLA:CPU runs a 1x1 ``conv_general_dilated`` slower than the same
    ``dot_general``, and its gradients much slower (LDCNet's 1x1 layers at
    full size: up to 3x forward, 3-7x forward+backward;
    ``benchmarks/pointwise_conv.py``).
    Zero padding (negative crops) and the stride become a pad and a strided
    slice, which give exactly the convolution's output grid.

    Args:
      x: (N, H, W, C_in).
      w: (1, 1, C_in, C_out), cast to ``x``'s dtype.
      strides: (sh, sw).
      pads: ``"VALID"`` or ((top, bottom), (left, right)).

    Returns:
      (N, H', W', C_out) in ``x``'s dtype.
    """
    if w.shape[:2] != (1, 1):
        raise ValueError(f"pointwise_conv needs a 1x1 kernel, got {tuple(w.shape)}")
    if not isinstance(pads, str):
        (pt, pb), (pl, pr) = pads
        if (pt, pb, pl, pr) != (0, 0, 0, 0):
            zero = jnp.zeros((), x.dtype)
            x = jax.lax.pad(x, zero, ((0, 0, 0), (pt, pb, 0), (pl, pr, 0), (0, 0, 0)))
    if strides != (1, 1):
        x = x[:, :: strides[0], :: strides[1]]
    n, h, wd, c = x.shape
    # As a (pixels, C_in) @ (C_in, C_out) product: the kernel gradient JAX derives from it,
    # x^T g over the flattened pixels, ran faster here than one contracting (N, H, W) axes.
    y = jax.lax.dot_general(x.reshape(n * h * wd, c), w[0, 0].astype(x.dtype), (((1,), (0,)), ((), ())))
    return y.reshape(n, h, wd, w.shape[3])


def conv2d(
    x: jax.Array,
    w: jax.Array,
    *,
    stride: int | Sequence[int] = 1,
    padding: Padding = "SAME",
    dilation: int | Sequence[int] = 1,
) -> jax.Array:
    """Vanilla convolution (paper Eq. 3): ``y[p0] = sum_n w[pn] x[p0 + pn]``.

    Args:
      x: (N, H, W, C_in) activations.
      w: (kh, kw, C_in, C_out) kernel.
      stride: step of the output grid over the input.
      padding: ``"SAME"`` pads ``(k - 1) * dilation // 2`` on every side, i.e.
        PyTorch's ``padding=k//2`` (odd kernels only, so the window is centred);
        ``"VALID"``; an int for all sides; or ``((top, bottom), (left, right))``.
      dilation: spacing between kernel taps.

    Returns:
      (N, H', W', C_out) in the dtype of ``x``. A 1x1 kernel goes through
      ``pointwise_conv`` (same value up to summation order, faster on XLA:CPU).
    """
    _check_pair(x, w)
    strides = _pair(stride, "stride")
    dilations = _pair(dilation, "dilation")
    if isinstance(padding, str) and padding.upper() == "SAME":
        _check_odd(w)
    pads = _explicit_padding(padding, tuple(w.shape[:2]), dilations)
    if w.shape[:2] == (1, 1):
        return pointwise_conv(x, w, strides, pads)
    return jax.lax.conv_general_dilated(
        x,
        w.astype(x.dtype),
        window_strides=strides,
        padding=pads,
        rhs_dilation=dilations,
        dimension_numbers=_DIMENSION_NUMBERS,
    )


def window_sum(w: jax.Array) -> jax.Array:
    """The kernel summed over its spatial window: (kh, kw, I, O) -> (1, 1, I, O)."""
    _check_rank4("w (kh, kw, C_in, C_out)", w)
    return jnp.sum(w, axis=(0, 1), keepdims=True)


def _scalar(theta: jax.Array | float, dtype: jnp.dtype) -> jax.Array:
    theta = jnp.asarray(theta)
    if theta.size != 1:
        raise ValueError(f"theta must be a scalar, got shape {tuple(theta.shape)}")
    return theta.reshape(()).astype(dtype)


def cdc(x: jax.Array, w: jax.Array, theta: jax.Array | float) -> jax.Array:
    """Central differencing convolution (paper Eq. 4-6), stride 1, centred window.

    ``y[p0] = sum_n w[pn] x[p0 + pn] - theta * x[p0] * sum_n w[pn]``: the
    vanilla convolution minus ``theta`` times a 1x1 convolution of ``x`` with
    the window-summed kernel.

    Args:
      x: (N, H, W, C_in).
      w: (k, k', C_in, C_out), odd sizes.
      theta: scalar weight of the differencing term (0 gives ``conv2d``).

    Returns:
      (N, H, W, C_out) in the dtype of ``x``.
    """
    _check_pair(x, w)
    _check_odd(w)
    centre_term = conv2d(x, window_sum(w))
    return conv2d(x, w) - _scalar(theta, x.dtype) * centre_term


def ricd_step(x: jax.Array, w_large: jax.Array, w_small: jax.Array) -> jax.Array:
    """One inter-convolution difference (paper Eq. 7), stride 1.

    ``y[p0] = sum_{pn in R} w_large[pn] x[p0 + pn] - sum_{pn in R'} w_small[pn] x[p0 + pn]``
    with both windows centred on ``p0``. The two convolutions are linear in
    ``x``, so they run as one convolution with ``w_large`` minus ``w_small``
    zero-padded to the large window.

    Args:
      x: (N, H, W, C_in).
      w_large: (k1, k1', C_in, C_out), odd sizes.
      w_small: (k2, k2', C_in, C_out), odd sizes, each no larger than ``w_large``'s
        and at least one strictly smaller.

    Returns:
      (N, H, W, C_out) in the dtype of ``x``.
    """
    _check_pair(x, w_large, "w_large")
    _check_pair(x, w_small, "w_small")
    _check_odd(w_large, "w_large")
    _check_odd(w_small, "w_small")
    if w_large.shape[3] != w_small.shape[3]:
        raise ValueError(
            f"w_large and w_small must have the same C_out, got {w_large.shape[3]} "
            f"and {w_small.shape[3]}"
        )
    (k1h, k1w), (k2h, k2w) = w_large.shape[:2], w_small.shape[:2]
    if k2h > k1h or k2w > k1w or (k2h, k2w) == (k1h, k1w):
        raise ValueError(
            f"w_large's window must contain w_small's and be larger: got {k1h}x{k1w} "
            f"and {k2h}x{k2w}"
        )
    ph, pw = (k1h - k2h) // 2, (k1w - k2w) // 2
    w_small_padded = jnp.pad(w_small.astype(w_large.dtype), ((ph, ph), (pw, pw), (0, 0), (0, 0)))
    return conv2d(x, w_large - w_small_padded)


def conv_transpose2d(
    x: jax.Array,
    w: jax.Array,
    *,
    stride: int = 2,
    padding: int = 1,
    output_padding: int = 1,
) -> jax.Array:
    """Transposed convolution with PyTorch's ``ConvTranspose2d`` semantics.

    Every input pixel ``x[i, j]`` scatters ``x[i, j] @ w[ty, tx]`` to output
    ``(stride * i - padding + ty, stride * j - padding + tx)``; the output is
    ``(H - 1) * stride - 2 * padding + k + output_padding`` high (``2 H`` for the
    decoder's k=3, stride 2, padding 1, output_padding 1). Run as a convolution
    of the stride-dilated input with the spatially flipped kernel.

    Args:
      x: (N, H, W, C_in).
      w: (k, k', C_in, C_out): PyTorch's (C_in, C_out, k, k') weight with its
        axes moved, not flipped.

    Returns:
      (N, H', W', C_out) in the dtype of ``x``.
    """
    _check_pair(x, w)
    kh, kw = w.shape[:2]
    if not 0 <= output_padding < stride or not 0 <= padding < min(kh, kw):
        raise ValueError(
            f"need 0 <= output_padding < stride and 0 <= padding < k, got stride={stride}, "
            f"padding={padding}, output_padding={output_padding}, k={kh}x{kw}"
        )
    pads = [(k - 1 - padding, k - 1 - padding + output_padding) for k in (kh, kw)]
    return jax.lax.conv_general_dilated(
        x,
        w[::-1, ::-1].astype(x.dtype),
        window_strides=(1, 1),
        padding=pads,
        lhs_dilation=(stride, stride),
        dimension_numbers=_DIMENSION_NUMBERS,
    )
