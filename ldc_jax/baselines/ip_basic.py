"""IP-Basic: classical depth completion by image processing on inverted depth.

After Ku, Harakeh and Waslander, "In Defense of Classical Image Processing:
Fast Depth Completion on the CPU" (CRV 2018). Written here from the paper's
description with OpenCV morphology; no learned parts, no RGB.

The pipeline (:func:`complete_depth`) works on *inverted* depth
``d' = max_depth - d`` on the valid pixels (0 stays "empty"), so that a
grey-level dilation (a local maximum) lets the *nearer* of two competing
depths win, which keeps the edges of foreground objects sharp:

1. **Invert** the valid depths: ``d' = max_depth - d`` (empty pixels stay 0).
   Valid depths are first clipped to ``max_depth - 0.2`` so none of them
   becomes "empty" by inversion.
2. **Dilate** to fill the gaps between LiDAR points:

   * ``mode="fast"``: one dilation with a 5x5 diamond kernel;
   * ``mode="multiscale"``: the near (< 15 m), medium (15-30 m) and far
     (>= 30 m) depths are dilated separately, near with a 7x7 diamond, medium
     with a 5x5 diamond and far with a 3x3 cross (near surfaces have their
     scan lines further apart in the image), and combined preferring near,
     then medium, then far: a pixel takes the near layer's value where that
     layer reaches it, else the medium one's, else the far one's.
3. **Small hole closure**: a morphological close with a full 5x5 kernel.
4. **Small hole fill**: empty pixels take the dilation of the map by a full
   7x7 kernel.
5. **Extension to the top of the frame** (``extrapolate=True``, the default,
   for KITTI-like data whose LiDAR does not reach the top of the image): in
   every column, the pixels above its top-most valid pixel take that pixel's
   value.
6. **Large hole fill**: empty pixels take the dilation of the map by a full
   31x31 kernel.
7. **Median blur** 5x5 to remove outliers (on valid pixels only; a pixel
   whose median would be "empty" keeps its value, so the blur opens no holes).
8. **Blur** to smooth the local planes, on the valid pixels only:

   * ``blur="gaussian"`` (the fast setting): a 5x5 Gaussian as a normalised
     convolution, ``G * (d' m) / G * m`` with ``m`` the valid mask, so empty
     pixels do not drag the borders of the filled area towards "far";
   * ``blur="bilateral"``: a 5x5 bilateral filter (range sigma 1.5 m, space
     sigma 2 px), which keeps depth edges better; empty pixels are given a
     value far outside the range of the valid ones so they get no weight.
9. **Re-invert**: ``d = max_depth - d'`` where ``d' > 0.1``, else 0.

Step 5 off, pixels a few rows above the top-most input point can still be
reached by the fills of steps 2-6 (the 31x31 fill reaches 15 rows): about 20
rows above it at most; everything beyond that stays 0.

The output is float32 metres with the input's shape, 0 where nothing could be
filled (an all-empty input gives all zeros), never negative and never above
``max_depth``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

MODES = ("fast", "multiscale")
BLURS = ("gaussian", "bilateral")

#: Inverted values at or below this are "empty" (the paper's 0.1 m threshold).
VALID_THRESHOLD = 0.1
#: Valid input depths are clipped to ``max_depth - INVERT_MARGIN`` before inversion.
INVERT_MARGIN = 0.2

BILATERAL_DIAMETER = 5
BILATERAL_SIGMA_COLOR = 1.5
BILATERAL_SIGMA_SPACE = 2.0


def full_kernel(size: int) -> np.ndarray:
    """A ``size`` x ``size`` structuring element of ones (uint8)."""
    return np.ones((size, size), np.uint8)


def diamond_kernel(size: int) -> np.ndarray:
    """An odd ``size`` x ``size`` diamond: the pixels within L1 distance ``size // 2`` of the centre."""
    if size < 1 or size % 2 == 0:
        raise ValueError(f"a diamond kernel needs an odd positive size, got {size}")
    r = size // 2
    i, j = np.mgrid[-r:r + 1, -r:r + 1]
    return (np.abs(i) + np.abs(j) <= r).astype(np.uint8)


def cross_kernel(size: int) -> np.ndarray:
    """An odd ``size`` x ``size`` cross: the centre row and column."""
    if size < 1 or size % 2 == 0:
        raise ValueError(f"a cross kernel needs an odd positive size, got {size}")
    k = np.zeros((size, size), np.uint8)
    k[size // 2, :] = 1
    k[:, size // 2] = 1
    return k


FAST_DILATION = diamond_kernel(5)
MULTISCALE_DILATION = {"near": diamond_kernel(7), "medium": diamond_kernel(5), "far": cross_kernel(3)}
CLOSE_KERNEL = full_kernel(5)
SMALL_FILL_KERNEL = full_kernel(7)
LARGE_FILL_KERNEL = full_kernel(31)
MEDIAN_SIZE = 5
GAUSSIAN_SIZE = 5


def _check_depth(sparse, name: str = "sparse") -> np.ndarray:
    """``sparse`` as a C-contiguous float32 (H, W) copy, or ValueError saying what is wrong."""
    arr = np.asarray(sparse)
    if arr.dtype == np.bool_ or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise ValueError(f"{name} must be a real-valued depth map in metres, got dtype {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W) or (H, W, 1), got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} holds non-finite values (NaN or inf); use 0 for missing depth")
    if np.any(arr < 0):
        raise ValueError(f"{name} holds negative depths (min {float(arr.min()):.4g}); use 0 for missing depth")
    return arr


def _check_options(mode: str, blur: str, max_depth: float, bins: tuple[float, float]) -> tuple[float, float, float]:
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
    if blur not in BLURS:
        raise ValueError(f"unknown blur {blur!r}; expected one of {BLURS}")
    max_depth = float(max_depth)
    if not np.isfinite(max_depth) or max_depth <= 2 * INVERT_MARGIN:
        raise ValueError(f"max_depth must be a finite depth above {2 * INVERT_MARGIN} m, got {max_depth}")
    if len(bins) != 2:
        raise ValueError(f"bins must be (near_limit, far_limit) in metres, got {bins!r}")
    near, far = float(bins[0]), float(bins[1])
    if not (0 < near < far < max_depth):
        raise ValueError(f"bins must satisfy 0 < near < far < max_depth={max_depth}, got {bins!r}")
    return max_depth, near, far


def _dilate(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    return cv2.dilate(img, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)


def _multiscale_dilate(inv: np.ndarray, max_depth: float, near: float, far: float) -> np.ndarray:
    """Dilate the near / medium / far layers with their own kernels, combined preferring near."""
    valid = inv > VALID_THRESHOLD
    # In inverted units a depth below ``near`` is a value above ``max_depth - near``.
    near_mask = valid & (inv > max_depth - near)
    medium_mask = valid & ~near_mask & (inv > max_depth - far)
    far_mask = valid & ~near_mask & ~medium_mask
    out = np.zeros_like(inv)
    for mask, key in ((far_mask, "far"), (medium_mask, "medium"), (near_mask, "near")):
        layer = _dilate(np.where(mask, inv, 0).astype(np.float32), MULTISCALE_DILATION[key])
        out = np.where(layer > VALID_THRESHOLD, layer, out)  # later (nearer) layers win
    return out.astype(np.float32)


def _extend_to_top(inv: np.ndarray) -> np.ndarray:
    """Every column's pixels above its top-most valid pixel take that pixel's value."""
    valid = inv > VALID_THRESHOLD
    has = valid.any(axis=0)
    top = np.argmax(valid, axis=0)  # first valid row (0 where the column is empty)
    top_val = inv[top, np.arange(inv.shape[1])]
    above = (np.arange(inv.shape[0])[:, None] < top[None, :]) & has[None, :]
    return np.where(above, top_val[None, :], inv).astype(np.float32)


def _fill_empty(inv: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    dilated = _dilate(inv, kernel)
    return np.where(inv > VALID_THRESHOLD, inv, dilated).astype(np.float32)


def _median(inv: np.ndarray) -> np.ndarray:
    med = cv2.medianBlur(inv, MEDIAN_SIZE)
    keep = (inv > VALID_THRESHOLD) & (med > VALID_THRESHOLD)
    return np.where(keep, med, inv).astype(np.float32)


def _gaussian(inv: np.ndarray) -> np.ndarray:
    valid = inv > VALID_THRESHOLD
    m = valid.astype(np.float32)
    k = (GAUSSIAN_SIZE, GAUSSIAN_SIZE)
    num = cv2.GaussianBlur(inv * m, k, 0, borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(m, k, 0, borderType=cv2.BORDER_REFLECT)
    smooth = num / np.maximum(den, 1e-12)
    return np.where(valid, smooth, 0).astype(np.float32)


def _bilateral(inv: np.ndarray) -> np.ndarray:
    valid = inv > VALID_THRESHOLD
    if not valid.any():
        return inv
    # Empty pixels sit far below every valid value: a range weight of ~exp(-89), i.e. none.
    sentinel = float(inv[valid].min()) - 20.0 * BILATERAL_SIGMA_COLOR
    src = np.where(valid, inv, sentinel).astype(np.float32)
    smooth = cv2.bilateralFilter(src, BILATERAL_DIAMETER, BILATERAL_SIGMA_COLOR, BILATERAL_SIGMA_SPACE,
                                 borderType=cv2.BORDER_REFLECT)
    return np.where(valid, smooth, 0).astype(np.float32)


def complete_depth(sparse, *, mode: str = "fast", max_depth: float = 100.0, extrapolate: bool = True,
                   blur: str = "gaussian", bins: tuple[float, float] = (15.0, 30.0)) -> np.ndarray:
    """Complete a sparse depth map with IP-Basic; float32 metres with the input's shape.

    ``sparse``: (H, W) or (H, W, 1) depth in metres, 0 = missing; finite and
    non-negative. ``mode``: ``"fast"`` (one 5x5 diamond dilation) or
    ``"multiscale"`` (near / medium / far dilated separately, split at
    ``bins`` metres). ``max_depth``: the inversion constant; depths beyond
    ``max_depth - 0.2`` are clipped to it. ``extrapolate``: extend each
    column's top-most value to the top of the frame. ``blur``: the final
    smoothing, ``"gaussian"`` or ``"bilateral"``.

    Steps (see the module docstring for details): invert ``d' = max_depth - d``;
    dilate (5x5 diamond, or per depth range); close (full 5x5); fill small
    holes (full 7x7 dilation on empty pixels); extend to the top (optional);
    fill large holes (full 31x31 dilation on empty pixels); median blur 5x5;
    Gaussian or bilateral blur; re-invert where ``d' > 0.1``.

    Raises ``ValueError`` for a wrong shape or dtype, negative or non-finite
    depths, an unknown mode or blur, or a bad ``max_depth`` / ``bins``.
    """
    max_depth, near, far = _check_options(mode, blur, max_depth, bins)
    in_shape = np.shape(sparse)
    depth = _check_depth(sparse)

    # 1. invert
    valid = depth > 0
    inv = np.where(valid, max_depth - np.minimum(depth, max_depth - INVERT_MARGIN), 0).astype(np.float32)
    if not valid.any():
        return np.zeros(in_shape, np.float32)

    # 2. dilate
    if mode == "fast":
        inv = _dilate(inv, FAST_DILATION)
    else:
        inv = _multiscale_dilate(inv, max_depth, near, far)
    # 3. small hole closure
    inv = cv2.morphologyEx(inv, cv2.MORPH_CLOSE, CLOSE_KERNEL)
    # 4. small hole fill
    inv = _fill_empty(inv, SMALL_FILL_KERNEL)
    # 5. extension to the top of the frame
    if extrapolate:
        inv = _extend_to_top(inv)
    # 6. large hole fill
    inv = _fill_empty(inv, LARGE_FILL_KERNEL)
    # 7. median blur (outliers)
    inv = _median(inv)
    # 8. smoothing blur
    inv = _gaussian(inv) if blur == "gaussian" else _bilateral(inv)
    # 9. re-invert
    inv = np.clip(inv, 0, max_depth)
    out = np.where(inv > VALID_THRESHOLD, max_depth - inv, 0).astype(np.float32)
    return out.reshape(in_shape)


@dataclass(frozen=True)
class IPBasic:
    """IP-Basic with fixed options: ``model(sparse)`` for one map, ``model.predict_batch(sparse_nhw1)`` for a batch."""

    mode: str = "fast"
    max_depth: float = 100.0
    extrapolate: bool = True
    blur: str = "gaussian"
    bins: tuple[float, float] = (15.0, 30.0)

    def __post_init__(self):
        _check_options(self.mode, self.blur, self.max_depth, self.bins)

    def __call__(self, sparse) -> np.ndarray:
        return complete_depth(sparse, mode=self.mode, max_depth=self.max_depth,
                              extrapolate=self.extrapolate, blur=self.blur, bins=self.bins)

    def predict_batch(self, sparse_nhw1) -> np.ndarray:
        return predict_batch(sparse_nhw1, mode=self.mode, max_depth=self.max_depth,
                             extrapolate=self.extrapolate, blur=self.blur, bins=self.bins)


def predict_batch(sparse_nhw1, **options) -> np.ndarray:
    """Complete a batch (N, H, W, 1) (or (N, H, W)) image by image; float32 of the same shape.

    ``options`` are those of :func:`complete_depth`. Errors name the image index.
    """
    return map_images(complete_depth, sparse_nhw1, **options)


def map_images(complete: Callable[..., np.ndarray], sparse_nhw1, **options) -> np.ndarray:
    """``complete(image, **options)`` on each image of a batch (N, H, W, 1) or (N, H, W);
    float32 of the batch's shape, errors naming the image index."""
    batch = np.asarray(sparse_nhw1)
    if batch.ndim == 4 and batch.shape[3] != 1 or batch.ndim not in (3, 4):
        raise ValueError(f"sparse_nhw1 must have shape (N, H, W, 1) or (N, H, W), got {batch.shape}")
    out = np.empty(batch.shape, np.float32)
    for i in range(batch.shape[0]):
        try:
            out[i] = complete(batch[i], **options)
        except ValueError as err:
            raise ValueError(f"image {i} of the batch: {err}") from err
    return out
