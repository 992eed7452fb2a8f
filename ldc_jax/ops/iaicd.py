"""The learnable differencing centre and IAICD (paper Eq. 8).

Activations NHWC, kernels HWIO. The 3x3 neighbourhood is indexed row-major:
``k = 3 * (dy + 1) + (dx + 1)`` for offsets ``dy, dx`` in ``{-1, 0, 1}``, so
``k = 0`` is the upper-left neighbour, ``k = 4`` the pixel itself and ``k = 8``
the lower-right one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp

from ldc_jax.ops.conv import _check_odd, _check_pair, _check_rank4, _scalar, conv2d, window_sum

BorderMode = Literal["reflect", "zero", "edge"]
CentreOn = Literal["input", "output"]

NEIGHBOUR_OFFSETS: tuple[tuple[int, int], ...] = tuple(
    (dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
)
_PAD_MODES = {"reflect": "reflect", "zero": "constant", "edge": "edge"}


def normalise_affinity(g: jax.Array, eps: float = 1e-8) -> jax.Array:
    """``g / (sum_k |g_k| + eps)`` over the last axis (the paper's M, the released gates)."""
    return g / (jnp.sum(jnp.abs(g), axis=-1, keepdims=True) + jnp.asarray(eps, g.dtype))


def neighbour_centre_one(x: jax.Array, affinity: jax.Array, *, pad: BorderMode = "reflect") -> jax.Array:
    """Affinity-weighted centre of each pixel's 3x3 neighbourhood, for one image.

    ``c[y, x, :] = sum_k affinity[(y, x,) k] * x[y + dy_k, x + dx_k, :]``.

    Args:
      x: (H, W, C) activations.
      affinity: (9,) weights for the whole image (the released per-image gates),
        (H, W, 9) per pixel (the paper's M), shared over channels, or (H, W, C, 9) per
        pixel and channel (a per-pixel depthwise 3x3 kernel, GuideNet's guided
        convolution); index ``k`` as in the module docstring.
      pad: border handling for neighbours outside the image: ``"reflect"``
        (mirror without repeating the edge, PyTorch's ReflectionPad2d, as the
        released code), ``"zero"`` or ``"edge"`` (replicate).

    Returns:
      (H, W, C) in the dtype of ``x``.
    """
    if x.ndim != 3:
        raise ValueError(f"x must be (H, W, C), got shape {tuple(x.shape)}")
    if pad not in _PAD_MODES:
        raise ValueError(f"pad must be one of {sorted(_PAD_MODES)}, got {pad!r}")
    h, w, c = x.shape
    if affinity.shape == (9,):
        a = affinity
    elif affinity.shape == (h, w, 9):
        a = affinity[..., None, :]
    elif affinity.shape == (h, w, c, 9):
        a = affinity
    else:
        raise ValueError(f"affinity must be (9,), (H, W, 9) = {(h, w, 9)} or (H, W, C, 9) = "
                         f"{(h, w, c, 9)}, got {tuple(affinity.shape)}")
    if pad == "reflect" and (h < 2 or w < 2):
        raise ValueError(f"reflect padding needs H, W >= 2, got {h}x{w}")
    a = a.astype(x.dtype)
    padded = jnp.pad(x, ((1, 1), (1, 1), (0, 0)), mode=_PAD_MODES[pad])
    centre = jnp.zeros_like(x)
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        centre = centre + a[..., k] * padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
    return centre


def neighbour_centre(x: jax.Array, affinity: jax.Array, *, pad: BorderMode = "reflect") -> jax.Array:
    """Affinity-weighted centre of each pixel's 3x3 neighbourhood, over the whole batch.

    ``c[n, y, x, :] = sum_k affinity[n, (y, x,) k] * x[n, y + dy_k, x + dx_k, :]``: per
    image the same as ``neighbour_centre_one``, ``vmap``ped. Written over the batch axis
    because that runs the forward about 1.5x faster on XLA:CPU, with the same backward
    (``benchmarks/iaicd_vmap.py``; the tests hold it to the vmapped form).

    Args:
      x: (N, H, W, C) activations.
      affinity: (N, 9) per image (the released gates), (N, H, W, 9) per pixel (the
        paper's M), shared over channels, or (N, H, W, C, 9) per pixel and channel (see
        ``neighbour_centre_one``).
      pad: ``"reflect"``, ``"zero"`` or ``"edge"``.

    Returns:
      (N, H, W, C) in the dtype of ``x``.
    """
    _check_rank4("x (N, H, W, C)", x)
    if pad not in _PAD_MODES:
        raise ValueError(f"pad must be one of {sorted(_PAD_MODES)}, got {pad!r}")
    n, h, w, _ = x.shape
    if affinity.shape == (n, 9):
        a = affinity[:, None, None, None, :]
    elif affinity.shape == (n, h, w, 9):
        a = affinity[..., None, :]
    elif affinity.shape == (n, h, w, x.shape[3], 9):
        a = affinity
    else:
        raise ValueError(
            f"affinity must be (N, 9) = {(n, 9)}, (N, H, W, 9) = {(n, h, w, 9)} or "
            f"(N, H, W, C, 9) = {(n, h, w, x.shape[3], 9)}, got {tuple(affinity.shape)}"
        )
    if pad == "reflect" and (h < 2 or w < 2):
        raise ValueError(f"reflect padding needs H, W >= 2, got {h}x{w}")
    a = a.astype(x.dtype)
    padded = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), mode=_PAD_MODES[pad])
    centre = jnp.zeros_like(x)
    for k, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        shifted = jax.lax.dynamic_slice_in_dim(
            jax.lax.dynamic_slice_in_dim(padded, 1 + dy, h, axis=1), 1 + dx, w, axis=2
        )
        centre = centre + a[..., k] * shifted
    return centre


def iaicd(
    x: jax.Array,
    w: jax.Array,
    affinity: jax.Array,
    theta: jax.Array | float,
    *,
    centre_on: CentreOn = "input",
    pad: BorderMode = "reflect",
    conv: Callable[[jax.Array, jax.Array], jax.Array] = conv2d,
) -> jax.Array:
    """Illumination-affinitive intra-convolution differencing (paper Eq. 8), stride 1.

    ``centre_on="input"`` (the paper): each window is differenced against a
    learned centre ``c = neighbour_centre(x, affinity)``,
    ``y = conv2d(x, w) - theta * conv2d(c, window_sum(w))``.

    ``centre_on="output"`` (the released code): the centre is taken on the
    convolution output, ``n = conv2d(x, w)``,
    ``y = n - theta * conv2d(neighbour_centre(n, affinity), window_sum(w))``;
    this needs C_in == C_out. The released code runs nine 1x1 convolutions of
    shifted copies and weights them; by linearity that equals this single 1x1
    convolution of the weighted sum.

    Args:
      x: (N, H, W, C_in).
      w: (k, k', C_in, C_out), odd sizes.
      affinity: (N, H, W, 9) or (N, 9) centre weights (see ``neighbour_centre``);
        normalise them first with ``normalise_affinity`` for the paper's M.
      theta: scalar weight of the differencing term.
      centre_on: ``"input"`` or ``"output"``.
      pad: border handling of the neighbourhood.
      conv: the SAME, stride-1 convolution used for both terms (``conv2d``, or
        ``ops.conv_vjp.conv2d_fast_wgrad`` for its faster weight gradient on a CPU).

    Returns:
      (N, H, W, C_out) in the dtype of ``x``.
    """
    _check_pair(x, w)
    _check_odd(w)
    theta = _scalar(theta, x.dtype)
    kd = window_sum(w)
    if centre_on == "input":
        centre = neighbour_centre(x, affinity, pad=pad)
        return conv(x, w) - theta * conv(centre, kd)
    if centre_on == "output":
        if w.shape[2] != w.shape[3]:
            raise ValueError(
                f"centre_on='output' needs C_in == C_out, got w of shape {tuple(w.shape)}"
            )
        out = conv(x, w)
        return out - theta * conv(neighbour_centre(out, affinity, pad=pad), kd)
    raise ValueError(f"centre_on must be 'input' or 'output', got {centre_on!r}")
