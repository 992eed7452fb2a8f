"""Nearest-neighbour and linear interpolation of the sparse depth, with SciPy.

The simplest classical baselines: the valid pixels (depth > 0) are scattered
samples at their integer ``(row, col)`` coordinates, and every pixel of the
frame is interpolated from them.

* ``method="nearest"``: each pixel takes the depth of the nearest valid pixel
  in Euclidean pixel distance (:class:`scipy.interpolate.NearestNDInterpolator`,
  a k-d tree; ties at exactly equal distances go to whichever point the tree
  returns first).
* ``method="linear"``: piecewise-linear interpolation on the Delaunay
  triangulation of the valid pixels
  (:class:`scipy.interpolate.LinearNDInterpolator`), so depths sampled from a
  plane are reproduced exactly inside the convex hull of the samples. Pixels
  outside the hull are filled by nearest neighbour (``fill="nearest"``, the
  default) or left 0 (``fill="zero"``).

Special cases: an input with no valid pixel gives all zeros. With fewer than
three valid pixels, or all of them on one line, the hull has no interior, so
in linear mode only the valid pixels themselves count as "inside": they keep
their values and every other pixel is handled by ``fill`` (a single point thus
gives a constant map with ``fill="nearest"``, as in nearest mode).

Valid pixels always keep their input value exactly. The output is float32
metres with the input's shape, never negative (both interpolants stay within
the range of the input depths).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from scipy.spatial import QhullError

from ldc_jax.baselines.ip_basic import _check_depth, map_images

METHODS = ("nearest", "linear")
FILLS = ("nearest", "zero")


def _check_options(method: str, fill: str) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")
    if fill not in FILLS:
        raise ValueError(f"unknown fill {fill!r}; expected one of {FILLS}")


def _nearest(points: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    return NearestNDInterpolator(points, values)(query)


def _linear(points: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Linear interpolation at ``query``; NaN outside the hull (everywhere but the points if it is flat)."""
    if len(points) >= 3:
        try:
            return LinearNDInterpolator(points, values, fill_value=np.nan)(query)
        except QhullError:
            pass  # all points collinear: a hull with no interior
    return np.full(len(query), np.nan)


def complete_depth(sparse, *, method: str = "nearest", fill: str = "nearest") -> np.ndarray:
    """Complete a sparse depth map by interpolation; float32 metres with the input's shape.

    ``sparse``: (H, W) or (H, W, 1) depth in metres, 0 = missing; finite and
    non-negative. ``method``: ``"nearest"`` or ``"linear"`` (see the module
    docstring). ``fill``: what linear mode does outside the convex hull of the
    valid pixels, ``"nearest"`` (nearest-neighbour value) or ``"zero"`` (leave
    0); ignored in nearest mode.

    Raises ``ValueError`` for a wrong shape or dtype, negative or non-finite
    depths, or an unknown method or fill.
    """
    _check_options(method, fill)
    in_shape = np.shape(sparse)
    depth = _check_depth(sparse)
    h, w = depth.shape

    valid = depth > 0
    if not valid.any():
        return np.zeros(in_shape, np.float32)

    rows, cols = np.nonzero(valid)
    points = np.stack([rows, cols], axis=1).astype(np.float64)
    values = depth[valid].astype(np.float64)
    grid_r, grid_c = np.mgrid[0:h, 0:w]
    query = np.stack([grid_r.ravel(), grid_c.ravel()], axis=1).astype(np.float64)

    if method == "nearest":
        out = _nearest(points, values, query)
    else:
        out = _linear(points, values, query)
        outside = np.isnan(out)
        if outside.any():
            if fill == "nearest":
                out[outside] = _nearest(points, values, query[outside])
            else:
                out[outside] = 0.0

    out = out.reshape(h, w)
    out[valid] = depth[valid]  # the samples keep their values exactly
    out = np.maximum(out, 0.0).astype(np.float32)
    return out.reshape(in_shape)


@dataclass(frozen=True)
class Interpolation:
    """Interpolation with fixed options: ``model(sparse)`` for one map, ``model.predict_batch(sparse_nhw1)`` for a batch."""

    method: str = "nearest"
    fill: str = "nearest"

    def __post_init__(self):
        _check_options(self.method, self.fill)

    def __call__(self, sparse) -> np.ndarray:
        return complete_depth(sparse, method=self.method, fill=self.fill)

    def predict_batch(self, sparse_nhw1) -> np.ndarray:
        return predict_batch(sparse_nhw1, method=self.method, fill=self.fill)


def predict_batch(sparse_nhw1, *, method: str = "nearest", **options) -> np.ndarray:
    """Complete a batch (N, H, W, 1) (or (N, H, W)) image by image; float32 of the same shape.

    ``method`` and ``options`` (``fill``) are those of :func:`complete_depth`.
    Errors name the image index.
    """
    _check_options(method, options.get("fill", "nearest"))
    return map_images(complete_depth, sparse_nhw1, method=method, **options)
