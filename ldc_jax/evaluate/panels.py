"""Pictures: colour-mapped depth with a legend in metres, and per-sample evaluation panels."""

from __future__ import annotations

import cv2
import numpy as np


def colorize_depth(depth_m: np.ndarray, vmax: float, *, cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """(H, W) or (H, W, 1) metres -> BGR uint8; 0 (no depth) stays black."""
    d = np.asarray(depth_m, np.float32).reshape(depth_m.shape[:2])
    u8 = (np.clip(d / max(vmax, 1e-6), 0, 1) * 255).astype(np.uint8)
    out = cv2.applyColorMap(u8, cmap)
    out[d <= 0] = 0
    return out


def _dilate_points(bgr: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Make sparse LiDAR dots visible: grow each valid pixel to 3x3."""
    grown = cv2.dilate(bgr, np.ones((3, 3), np.uint8))
    mask = cv2.dilate(valid.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    out = np.zeros_like(bgr)
    out[mask] = grown[mask]
    return out


def legend(width: int, vmax: float, label: str, *, cmap: int = cv2.COLORMAP_TURBO, height: int = 40) -> np.ndarray:
    """A horizontal colour bar from 0 to ``vmax`` with ticks and a label."""
    bar = cv2.applyColorMap(np.tile(np.linspace(0, 255, width).astype(np.uint8), (12, 1)), cmap)
    canvas = np.zeros((height, width, 3), np.uint8)
    canvas[:12] = bar
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        x = int(frac * (width - 1))
        text = f"{frac * vmax:.0f}"
        tx = min(max(x - 6, 0), width - 8 * len(text))
        cv2.putText(canvas, text, (tx, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(canvas, label, (width // 2 - 4 * len(label), 37), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (200, 200, 200), 1, cv2.LINE_AA)
    return canvas


def _titled(tile: np.ndarray, title: str) -> np.ndarray:
    bar = np.zeros((16, tile.shape[1], 3), np.uint8)
    cv2.putText(bar, title, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, tile], axis=0)


def _rgb_to_bgr8(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float32)
    if x.shape[-1] == 1:
        x = np.repeat(x, 3, axis=-1)
    return cv2.cvtColor((np.clip(x, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)


def sample_panel(
    rgb: np.ndarray,
    enhanced: np.ndarray,
    illumination: np.ndarray,
    sparse: np.ndarray,
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    vmax: float | None = None,
    err_max: float | None = None,
    title: str = "",
) -> np.ndarray:
    """One evaluation sample as a BGR picture: a row of images and a row of depth maps.

    Inputs HWC float: rgb and enhanced in [0, 1], illumination (H, W, 1), depth maps in metres.
    Top: rgb, enhanced, illumination. Bottom: sparse input, prediction, ground
    truth, |prediction - gt| on valid pixels; legends in metres.
    """
    valid = gt[..., 0] > 0
    vmax = float(vmax or max(np.percentile(gt[valid], 99) if valid.any() else 1.0, 1.0))
    err = np.where(valid, np.abs(pred[..., 0] - gt[..., 0]), 0.0)
    err_max = float(err_max or max(np.percentile(err[valid], 99) if valid.any() else 1.0, 0.1))
    top = [
        _titled(_rgb_to_bgr8(rgb), f"input {title}"),
        _titled(_rgb_to_bgr8(enhanced), "enhanced"),
        _titled(_rgb_to_bgr8(illumination), "illumination"),
    ]
    bottom = [
        _titled(_dilate_points(colorize_depth(sparse, vmax), sparse[..., 0] > 0), "sparse LiDAR"),
        _titled(colorize_depth(np.maximum(pred, 1e-3), vmax), "prediction"),
        _titled(_dilate_points(colorize_depth(gt, vmax), valid), "ground truth"),
        _titled(colorize_depth(err, err_max, cmap=cv2.COLORMAP_INFERNO), "|error|"),
    ]
    w = rgb.shape[1]
    top.append(np.zeros_like(top[0]))
    row1 = np.concatenate(top, axis=1)
    row2 = np.concatenate(bottom, axis=1)
    legends = np.concatenate(
        [np.zeros((40, w, 3), np.uint8), legend(2 * w, vmax, "depth (m)"), legend(w, err_max, "error (m)", cmap=cv2.COLORMAP_INFERNO)],
        axis=1,
    )
    return np.concatenate([row1, row2, legends], axis=0)
