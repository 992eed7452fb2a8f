"""What a night image looks like, in numbers: the statistics that calibrate the synthetic
night renderer against real night frames (NumPy / OpenCV, float64).

Per image, on its BT.601 luma Y in [0, 1]:

- the luma distribution: mean and the 5, 25, 50, 75 and 95 % quantiles;
- ``dark_share`` / ``bright_share``: the pixels with Y below ``dark`` (0.1) and above
  ``bright`` (0.9), the thresholds of the night-aware breakdown (``eval.dark_threshold``,
  ``eval.bright_threshold``);
- ``dark_noise``: the sensor noise in dark flat regions, in 8-bit grey levels: Immerkaer's
  estimator (a 3x3 kernel that cancels planes, ``sqrt(pi / 2) / 6 * mean |Y * M|``) over the
  pixels whose blurred luma is below ``dark`` and whose blurred gradient is in the lowest
  30 % of those, so that edges do not count as noise;
- ``lamps_per_mpix``: saturated blobs (Y >= 0.98, at least 4 pixels) per megapixel: lamps,
  headlights, lit windows;
- ``glare_share``: pixels of mid-bright luma (0.3 <= Y < 0.9) within a glare radius (2 % of
  the image diagonal) of a saturated blob, as a share of the image: the halo around lights.

Images are (H, W, 3) RGB, uint8 or float in [0, 1].
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike

from ldc_jax.metrics.illumination import luma

QUANTILES = (5, 25, 50, 75, 95)
SATURATED = 0.98
MIN_LAMP_PIXELS = 4
GLARE_LUMA = (0.3, 0.9)
GLARE_RADIUS = 0.02  # of the image diagonal
FLAT_SHARE = 0.3
_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)


def as_float_rgb(image: ArrayLike) -> np.ndarray:
    """(H, W, 3) float64 in [0, 1] from uint8 (divided by 255) or float input."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"night statistics want an (H, W, 3) RGB image, got shape {a.shape}")
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    return np.clip(a.astype(np.float64), 0.0, 1.0)


def immerkaer_sigma(y: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Gaussian noise std of a (H, W) image (same unit as ``y``) by Immerkaer's estimator,
    averaged over ``mask`` (the interior pixels where it is True; all interior pixels without
    one). NaN when the mask holds no interior pixel."""
    response = np.abs(cv2.filter2D(np.asarray(y, np.float64), cv2.CV_64F, _IMMERKAER,
                                   borderType=cv2.BORDER_REPLICATE))[1:-1, 1:-1]
    if mask is not None:
        response = response[np.asarray(mask, bool)[1:-1, 1:-1]]
    if response.size == 0:
        return float("nan")
    return float(math.sqrt(math.pi / 2.0) / 6.0 * response.mean())


def dark_flat_mask(y: np.ndarray, dark: float = 0.1) -> np.ndarray:
    """Pixels whose Gaussian-blurred luma (sigma 2 px) is below ``dark`` and whose blurred
    gradient magnitude is within the lowest ``FLAT_SHARE`` of those dark pixels."""
    blurred = cv2.GaussianBlur(np.asarray(y, np.float64), (0, 0), 2.0)
    gx = cv2.Sobel(blurred, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(blurred, cv2.CV_64F, 0, 1, ksize=3)
    grad = np.hypot(gx, gy)
    dark_px = blurred < dark
    if not dark_px.any():
        return dark_px
    return dark_px & (grad <= np.quantile(grad[dark_px], FLAT_SHARE))


def night_statistics(image: ArrayLike, *, dark: float = 0.1, bright: float = 0.9) -> dict[str, float]:
    """The module docstring's statistics of one (H, W, 3) RGB image, as a flat dict."""
    y = luma(as_float_rgb(image))
    h, w = y.shape
    stats = {"mean": float(y.mean())}
    stats.update({f"q{q}": float(v) for q, v in zip(QUANTILES, np.percentile(y, QUANTILES))})
    stats["dark_share"] = float((y < dark).mean())
    stats["bright_share"] = float((y > bright).mean())
    stats["dark_noise"] = 255.0 * immerkaer_sigma(y, dark_flat_mask(y, dark))

    saturated = (y >= SATURATED).astype(np.uint8)
    _, labels, blob_stats, _ = cv2.connectedComponentsWithStats(saturated, connectivity=8)
    lamps = blob_stats[1:, cv2.CC_STAT_AREA] >= MIN_LAMP_PIXELS
    stats["lamps_per_mpix"] = float(lamps.sum() / (h * w / 1e6))
    radius = max(1, round(GLARE_RADIUS * math.hypot(h, w)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    lamp_px = np.isin(labels, 1 + np.flatnonzero(lamps)).astype(np.uint8)
    near = cv2.dilate(lamp_px, kernel).astype(bool)
    stats["glare_share"] = float((near & (y >= GLARE_LUMA[0]) & (y < GLARE_LUMA[1])).mean())
    return stats


def mean_statistics(rows: list[dict[str, float]]) -> dict[str, float]:
    """Per-key mean over images (NaN entries, e.g. no dark flat pixel, left out)."""
    if not rows:
        raise ValueError("no images to average")
    out = {}
    for key in rows[0]:
        values = np.array([r[key] for r in rows], np.float64)
        finite = values[np.isfinite(values)]
        out[key] = float(finite.mean()) if finite.size else float("nan")
    return out


__all__ = ["QUANTILES", "as_float_rgb", "dark_flat_mask", "immerkaer_sigma", "mean_statistics", "night_statistics"]
