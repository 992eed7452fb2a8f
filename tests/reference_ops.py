"""Slow NumPy references for the operators: explicit loops over every window.

Written independently of ``ldc_jax.ops`` (no lax, no padding helpers): each
output pixel visits its window tap by tap and checks bounds by hand. All
arithmetic in float64.
"""

from __future__ import annotations

import jax
import numpy as np

OFFSETS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]


def conv2d_loops(x, w, stride=1, dilation=1):
    """Zero-padded, centred convolution: output pixel i samples input s*i + d*(t - k//2)."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    n, h, wd, _ = x.shape
    kh, kw, _, co = w.shape
    ho, wo = (h - 1) // stride + 1, (wd - 1) // stride + 1
    y = np.zeros((n, ho, wo, co))
    for i in range(ho):
        for j in range(wo):
            for ty in range(kh):
                for tx in range(kw):
                    yy = stride * i + dilation * (ty - kh // 2)
                    xx = stride * j + dilation * (tx - kw // 2)
                    if 0 <= yy < h and 0 <= xx < wd:
                        y[:, i, j, :] += x[:, yy, xx, :] @ w[ty, tx]
    return y


def cdc_loops(x, w, theta):
    """Eq. 6, first line: theta * sum w (x[p0+pn] - x[p0]) + (1 - theta) * sum w x[p0+pn]."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    n, h, wd, _ = x.shape
    kh, kw, _, co = w.shape
    y = np.zeros((n, h, wd, co))
    for i in range(h):
        for j in range(wd):
            for ty in range(kh):
                for tx in range(kw):
                    yy, xx = i + ty - kh // 2, j + tx - kw // 2
                    # Outside the image the neighbour is zero, but the centre is not.
                    nb = x[:, yy, xx, :] if (0 <= yy < h and 0 <= xx < wd) else np.zeros_like(x[:, i, j, :])
                    diff = nb - x[:, i, j, :]
                    y[:, i, j, :] += theta * (diff @ w[ty, tx]) + (1 - theta) * (nb @ w[ty, tx])
    return y


def ricd_loops(x, w_large, w_small):
    """Eq. 7: two windows of different sizes around the same p0, subtracted."""
    return conv2d_loops(x, w_large) - conv2d_loops(x, w_small)


def _border_index(i, size, mode):
    if 0 <= i < size:
        return i
    if mode == "zero":
        return None
    if mode == "edge":
        return 0 if i < 0 else size - 1
    # reflect without repeating the edge pixel: -1 -> 1, size -> size - 2
    return -i if i < 0 else 2 * (size - 1) - i


def neighbour_centre_loops(x, affinity, pad="reflect"):
    x, a = np.asarray(x, np.float64), np.asarray(affinity, np.float64)
    n, h, wd, c = x.shape
    out = np.zeros_like(x)
    for b in range(n):
        for i in range(h):
            for j in range(wd):
                for k, (dy, dx) in enumerate(OFFSETS):
                    yy, xx = _border_index(i + dy, h, pad), _border_index(j + dx, wd, pad)
                    if yy is None or xx is None:
                        continue
                    weight = {2: lambda: a[b, k], 4: lambda: a[b, i, j, k], 5: lambda: a[b, i, j, :, k]}[a.ndim]()
                    out[b, i, j, :] += weight * x[b, yy, xx, :]
    return out


def iaicd_input_loops(x, w, affinity, theta, pad="reflect"):
    """Eq. 8 with theta: y[p0] = sum_n w[pn] (x[p0+pn] - theta * c[p0])."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    centre = neighbour_centre_loops(x, affinity, pad)
    n, h, wd, _ = x.shape
    kh, kw, _, co = w.shape
    y = np.zeros((n, h, wd, co))
    for i in range(h):
        for j in range(wd):
            for ty in range(kh):
                for tx in range(kw):
                    yy, xx = i + ty - kh // 2, j + tx - kw // 2
                    nb = x[:, yy, xx, :] if (0 <= yy < h and 0 <= xx < wd) else np.zeros_like(x[:, i, j, :])
                    y[:, i, j, :] += (nb - theta * centre[:, i, j, :]) @ w[ty, tx]
    return y


def conv_transpose_loops(x, w, stride=2, padding=1, output_padding=1):
    """Scatter form: input pixel (i, j) adds x[i, j] @ w[ty, tx] at (s*i - p + ty, s*j - p + tx)."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    n, h, wd, _ = x.shape
    kh, kw, _, co = w.shape
    ho = (h - 1) * stride - 2 * padding + kh + output_padding
    wo = (wd - 1) * stride - 2 * padding + kw + output_padding
    y = np.zeros((n, ho, wo, co))
    for i in range(h):
        for j in range(wd):
            for ty in range(kh):
                for tx in range(kw):
                    yy, xx = stride * i - padding + ty, stride * j - padding + tx
                    if 0 <= yy < ho and 0 <= xx < wo:
                        y[:, yy, xx, :] += x[:, i, j, :] @ w[ty, tx]
    return y


def max_rel(a, b) -> float:
    """max |a - b| / max |b| in float64."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


def assert_close(got, want, tol: float, what: str) -> None:
    """Same shape and dtype, and ``max_rel(got, want) <= tol``."""
    assert got.shape == want.shape, (what, got.shape, want.shape)
    assert got.dtype == want.dtype, (what, got.dtype, want.dtype)
    err = max_rel(got, want)
    assert err <= tol, f"{what}: max relative error {err:.3g} > {tol:.1g}"


def tree_norm_errors(got, want) -> tuple[float, list[float]]:
    """Float32 gradient trees compared by norms, in float64.

    Returns the error of the whole tree, ``||got - want|| / ||want||`` over all leaves
    together, and per leaf ``||got_l - want_l|| / max(||want_l||, 1e-2 * rms)``, where
    ``rms`` is the root mean square of the leaves' norms: a leaf whose gradient is near
    zero by cancellation (a bias before batch norm) is judged against a typical leaf,
    not against its own rounding noise. Element-wise or per-leaf maxima of float32
    results summed in different orders are dominated by the smallest entries and move
    with the CPU's vector width; norms do not.
    """
    a = [np.asarray(x, np.float64) for x in jax.tree.leaves(got)]
    b = [np.asarray(x, np.float64) for x in jax.tree.leaves(want)]
    assert len(a) == len(b), (len(a), len(b))
    diffs = [float(np.linalg.norm((x - y).ravel())) for x, y in zip(a, b)]
    norms = [float(np.linalg.norm(y.ravel())) for y in b]
    whole = float(np.sqrt(sum(d * d for d in diffs)) / max(np.sqrt(sum(n * n for n in norms)), 1e-300))
    rms = float(np.sqrt(np.mean(np.square(norms)))) if norms else 0.0
    per_leaf = [d / max(n, 1e-2 * rms, 1e-300) for d, n in zip(diffs, norms)]
    return whole, per_leaf


def assert_trees_close(got, want, *, whole: float, leaf: float, what: str = "gradients") -> None:
    """``tree_norm_errors(got, want)`` within ``whole`` for the tree and ``leaf`` for every leaf."""
    err, per_leaf = tree_norm_errors(got, want)
    worst = int(np.argmax(per_leaf)) if per_leaf else -1
    assert err <= whole, f"{what}: whole-tree relative error {err:.3g} > {whole:.1g}"
    assert not per_leaf or per_leaf[worst] <= leaf, (
        f"{what}: leaf {worst} relative error {per_leaf[worst]:.3g} > {leaf:.1g}")
