"""Does an illumination estimator learn? Three diagnostics of a Retinex enhancer (NumPy, float64).

A Retinex enhancer (SCI, SCI+RICD) estimates an illumination map m from a
night image x and outputs ``clamp(x / m, 0, 1)``. One that has collapsed to
the identity has m = 1 everywhere: it brightens nothing (gain 1), its map does
not follow the scene's light (rank correlation ~0, or undefined for a constant
map) and has no spread (ratio 1). One that learns brightens (gain > 1), puts
low m where the image is dark (correlation with the blurred luma near 1) and
varies across the image (ratio > 1).

Images are float RGB, (H, W, 3), values in [0, 1]; illumination maps are
(H, W) or (H, W, C) in (0, 1]. All results are unitless floats.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike

LUMA_WEIGHTS = (0.299, 0.587, 0.114)  # ITU-R BT.601


def luma(rgb: ArrayLike) -> np.ndarray:
    """BT.601 luma ``0.299 R + 0.587 G + 0.114 B`` of an (H, W, 3) image, as (H, W) float64."""
    rgb = np.asarray(rgb, dtype=np.float64)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"luma wants an (H, W, 3) RGB image, got shape {rgb.shape}")
    return rgb @ np.asarray(LUMA_WEIGHTS, np.float64)


def _illumination_2d(illumination: ArrayLike) -> np.ndarray:
    m = np.asarray(illumination, dtype=np.float64)
    if m.ndim == 3:
        m = m.mean(axis=2)
    if m.ndim != 2:
        raise ValueError(f"an illumination map is (H, W) or (H, W, C), got shape {m.shape}")
    return m


def brightening_gain(input_rgb: ArrayLike, enhanced_rgb: ArrayLike) -> float:
    """Mean luma of the enhanced image over mean luma of the input (1.0: no brightening).

    Args:
      input_rgb, enhanced_rgb: (H, W, 3) float RGB in [0, 1], the same shape.

    Returns:
      The ratio; ``inf`` for a black input with a non-black output, ``nan`` for both black.
    """
    x, y = luma(input_rgb), luma(enhanced_rgb)
    if x.shape != y.shape:
        raise ValueError(f"input {x.shape} and enhanced {y.shape} images differ in size")
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.mean(y) / np.mean(x))


def rank_average(values: ArrayLike) -> np.ndarray:
    """Ranks 1..n of a 1-D array, tied values sharing the mean of their ranks (float64)."""
    v = np.asarray(values).ravel()
    order = np.argsort(v, kind="stable")
    sorted_v = v[order]
    starts = np.flatnonzero(np.r_[True, sorted_v[1:] != sorted_v[:-1]])
    ends = np.r_[starts[1:], v.size]  # exclusive
    mean_rank = (starts + ends + 1) / 2.0  # mean of the 1-based ranks starts+1 .. ends
    ranks = np.empty(v.size, np.float64)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def spearman(a: ArrayLike, b: ArrayLike) -> float:
    """Spearman's rank correlation of two equally long samples: Pearson's r of their
    tie-averaged ranks. ``nan`` when either sample is constant."""
    ra, rb = rank_average(a), rank_average(b)
    if ra.size != rb.size:
        raise ValueError(f"samples of {ra.size} and {rb.size} values")
    ra -= ra.mean()
    rb -= rb.mean()
    denom = np.sqrt(np.sum(ra * ra) * np.sum(rb * rb))
    if denom == 0.0:
        return float("nan")
    return float(np.sum(ra * rb) / denom)


def light_following(illumination: ArrayLike, input_rgb: ArrayLike, sigma_frac: float = 0.02) -> float:
    """Spearman rank correlation between the illumination map and the blurred input luma.

    Args:
      illumination: (H, W) or (H, W, C) map (the mean over C is used).
      input_rgb: (H, W, 3) float RGB in [0, 1], the image the map was estimated from.
      sigma_frac: the Gaussian blur's sigma as a fraction of max(H, W) (in pixels:
        ``sigma_frac * max(H, W)``; OpenCV picks the kernel size from sigma).

    Returns:
      rho in [-1, 1]: near 1 when the map is low where the scene is dark and high where
      it is lit; ``nan`` for a constant map (a fully collapsed estimator).
    """
    m = _illumination_2d(illumination)
    y = luma(input_rgb)
    if m.shape != y.shape:
        raise ValueError(f"illumination {m.shape} and input {y.shape} differ in size")
    sigma = float(sigma_frac) * max(y.shape)
    if sigma <= 0:
        raise ValueError(f"sigma_frac must be positive, got {sigma_frac}")
    blurred = cv2.GaussianBlur(y, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101)
    return spearman(m, blurred)


def illumination_spread(illumination: ArrayLike) -> float:
    """95th over 5th percentile of the illumination map (linear interpolation); 1.0 for a
    constant map. Args: illumination (H, W) or (H, W, C), every value of it counted."""
    m = np.asarray(illumination, dtype=np.float64)
    p5, p95 = np.percentile(m, [5.0, 95.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(p95 / p5)


def illumination_metrics(input_rgb: ArrayLike, illumination: ArrayLike, enhanced_rgb: ArrayLike,
                         sigma_frac: float = 0.02) -> dict[str, float]:
    """``{"gain", "rho", "spread"}`` of one image: the three functions above."""
    return {
        "gain": brightening_gain(input_rgb, enhanced_rgb),
        "rho": light_following(illumination, input_rgb, sigma_frac),
        "spread": illumination_spread(illumination),
    }


def mean_of_defined(values: ArrayLike) -> float:
    """The mean of the finite values (a constant map's rho is nan); nan if none is."""
    v = np.asarray(values, np.float64)
    defined = v[np.isfinite(v)]
    return float(defined.mean()) if defined.size else float("nan")


def mean_illumination_metrics(rows: list[dict[str, float]]) -> dict[str, float]:
    """Means over images of ``illumination_metrics`` rows (plus any other keys they share); a
    key's nan values (rho of a constant map) are left out, and ``rho_undefined`` counts them."""
    if not rows:
        return {}
    out: dict[str, float] = {key: mean_of_defined([r[key] for r in rows]) for key in rows[0]}
    out["rho_undefined"] = int(sum(not np.isfinite(r.get("rho", 0.0)) for r in rows))
    out["images"] = len(rows)
    return out


def illumination_markdown(summary: dict[str, float]) -> str:
    """A one-row Markdown table of ``mean_illumination_metrics`` (with the map's mean and
    5 / 95 % percentiles when the rows had ``map_mean``, ``map_p5``, ``map_p95``)."""
    cols = [("gain", "brightening gain"), ("rho", "ρ (map vs blurred luma)"), ("spread", "spread (p95 / p5)"),
            ("map_mean", "map mean"), ("map_p5", "map p5"), ("map_p95", "map p95")]
    cols = [(k, label) for k, label in cols if k in summary]
    cells = [f"{summary[k]:.3f}" if np.isfinite(summary[k]) else "-" for k, _ in cols]
    return "\n".join([
        "### Illumination", "",
        f"The enhancer's first-stage map on {summary['images']} images (means; "
        f"ρ undefined for {summary['rho_undefined']} constant maps).", "",
        "| " + " | ".join(label for _, label in cols) + " |", "|" + "---:|" * len(cols),
        "| " + " | ".join(cells) + " |",
    ])


def map_percentiles(illumination: ArrayLike) -> dict[str, float]:
    """``map_mean``, ``map_p5``, ``map_p95`` of an illumination map (every value counted)."""
    m = np.asarray(illumination, dtype=np.float64)
    p5, p95 = np.percentile(m, [5.0, 95.0])
    return {"map_mean": float(m.mean()), "map_p5": float(p5), "map_p95": float(p95)}


__all__ = [
    "brightening_gain",
    "illumination_markdown",
    "illumination_metrics",
    "illumination_spread",
    "light_following",
    "luma",
    "map_percentiles",
    "mean_illumination_metrics",
    "mean_of_defined",
    "rank_average",
    "spearman",
]
