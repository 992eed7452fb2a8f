"""Monocular depth-estimation metrics with STEPS's evaluation protocol (NumPy, float64).

Per image (``evaluation/eval_robotcar.py`` of STEPS): the valid pixels are those with
``min_depth < gt < max_depth`` (1e-5 and 60 m); the prediction is median-scaled,
``pred *= median(gt) / median(pred)`` over those pixels (``np.median``: the mean of the
two middle values for an even count), then clipped to ``[min_depth, max_depth]``; then
Abs Rel, Sq Rel (Eigen's ``(g - p)^2 / g``, not the KITTI devkit's ``/ g^2``), RMSE,
RMSE log (natural log) and the strict ``delta < 1.25^n`` accuracies. The score of a
set is the mean of the per-image values. On RobotCar the ground truth is first
centre-cropped to 1152 x 640 and the prediction resized to it by nearest neighbour.
Depths are metres, arrays (H, W) or (H, W, 1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from ldc_jax.data.image_io import DataError

METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")

ROBOTCAR_CROP = (1152, 640)  # (width, height) of STEPS's centre crop


def _as_2d(x: np.ndarray, what: str) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim == 3 and x.shape[-1] == 1:
        x = x[..., 0]
    if x.ndim != 2:
        raise DataError(f"{what} must be (H, W) or (H, W, 1), got shape {x.shape}")
    return x


def estimation_image_metrics(pred: np.ndarray, gt: np.ndarray, *, min_depth: float = 1e-5,
                             max_depth: float = 60.0, median_scaling: bool = True) -> dict:
    """The metrics of one predicted depth map against its ground truth, same size, metres.

    Returns ``METRIC_KEYS`` as floats, ``ratio`` (the median-scaling factor
    ``median(gt) / median(pred)`` over the valid pixels; 1.0 without scaling) and
    ``n_pixels`` (valid pixels). Raises ``DataError`` (a ``ValueError``) with a one-line
    message when the shapes differ, no ground-truth pixel is valid, a valid pixel's
    prediction is not finite, or a median is not positive.
    """
    pred = _as_2d(pred, "prediction")
    gt = _as_2d(gt, "ground truth")
    if pred.shape != gt.shape:
        raise DataError(f"prediction is {pred.shape[1]}x{pred.shape[0]} but the ground truth is "
                        f"{gt.shape[1]}x{gt.shape[0]}")
    with np.errstate(invalid="ignore"):
        mask = (gt > min_depth) & (gt < max_depth)
    n = int(mask.sum())
    if n == 0:
        raise DataError(f"no valid ground-truth pixel ({min_depth:g} < gt < {max_depth:g} m)")
    p = pred[mask]
    g = gt[mask]
    if not np.all(np.isfinite(p)):
        raise DataError(f"the prediction holds {int((~np.isfinite(p)).sum())} non-finite value(s) "
                        "at valid pixels")
    ratio = 1.0
    if median_scaling:
        median_pred = float(np.median(p))
        if median_pred <= 0:
            raise DataError(f"the median predicted depth is not positive ({median_pred:g})")
        ratio = float(np.median(g)) / median_pred
        p = p * ratio
    p = np.clip(p, min_depth, max_depth)

    thresh = np.maximum(g / p, p / g)
    diff = g - p
    return {
        "abs_rel": float(np.mean(np.abs(diff) / g)),
        "sq_rel": float(np.mean(diff ** 2 / g)),
        "rmse": float(np.sqrt(np.mean(diff ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "delta1": float(np.mean(thresh < 1.25)),
        "delta2": float(np.mean(thresh < 1.25 ** 2)),
        "delta3": float(np.mean(thresh < 1.25 ** 3)),
        "ratio": ratio,
        "n_pixels": n,
    }


def centre_crop_gt(gt: np.ndarray, width: int = ROBOTCAR_CROP[0], height: int = ROBOTCAR_CROP[1]
                   ) -> np.ndarray:
    """The centre ``width`` x ``height`` of ``gt`` (H, W, ...), as STEPS's ``CenterCrop``:
    the window starts at ``(W - width) // 2``, ``(H - height) // 2``, and a side already
    smaller than the crop is kept whole. Returns a copy."""
    h, w = gt.shape[:2]
    x0 = max((w - width) // 2, 0)
    y0 = max((h - height) // 2, 0)
    return np.array(gt[y0:min(y0 + height, h), x0:min(x0 + width, w)])


def resize_prediction(pred: np.ndarray, shape: Sequence[int]) -> np.ndarray:
    """``pred`` (h, w) or (h, w, 1) resized to ``shape = (H, W)`` as STEPS's evaluation does:
    ``cv2.resize(..., interpolation=cv2.INTER_NEAREST)`` (OpenCV's nearest neighbour,
    source index ``floor(dst * src / dst_size)``). -> (H, W) float64."""
    pred = _as_2d(pred, "prediction")
    height, width = int(shape[0]), int(shape[1])
    if pred.shape == (height, width):
        return pred.copy()
    return cv2.resize(pred, (width, height), interpolation=cv2.INTER_NEAREST)


def robotcar_image_metrics(pred: np.ndarray, gt: np.ndarray, *, crop: Sequence[int] = ROBOTCAR_CROP,
                           min_depth: float = 1e-5, max_depth: float = 60.0,
                           median_scaling: bool = True) -> dict:
    """STEPS's RobotCar evaluation of one image: ``gt`` centre-cropped to ``crop = (width,
    height)``, ``pred`` resized to it (:func:`resize_prediction`), then
    :func:`estimation_image_metrics`."""
    gt = centre_crop_gt(_as_2d(gt, "ground truth"), int(crop[0]), int(crop[1]))
    pred = resize_prediction(pred, gt.shape)
    return estimation_image_metrics(pred, gt, min_depth=min_depth, max_depth=max_depth,
                                    median_scaling=median_scaling)


def mean_metrics(per_image: Sequence[Mapping[str, float]]) -> dict:
    """The mean over images of each of ``METRIC_KEYS`` (every image weighs the same, as in
    STEPS). Raises ``DataError`` for an empty list."""
    if not per_image:
        raise DataError("no images to average")
    return {k: float(np.mean([m[k] for m in per_image])) for k in METRIC_KEYS}


__all__ = ["METRIC_KEYS", "ROBOTCAR_CROP", "centre_crop_gt", "estimation_image_metrics", "mean_metrics",
           "resize_prediction", "robotcar_image_metrics"]
