"""Preview images of samples: depth colour-coded with the turbo map (``colour_depth``)
and a grid of night, day, sparse and ground-truth tiles with titles and a depth legend
(``preview_grid``), which ``write_dataset`` saves as ``preview.png``.
"""

from __future__ import annotations

import cv2
import numpy as np


def _depth_code(d: np.ndarray, max_range: float) -> np.ndarray:
    """Depth -> 0..255 code for the colour map (sqrt scale: near = 255)."""
    code = 255.0 * (1.0 - np.sqrt(np.clip(d, 0, max_range) / max_range))
    return np.clip(code, 0, 255).astype(np.uint8)


def colour_depth(depth: np.ndarray, max_range: float = 80.0, dilate: int = 0) -> np.ndarray:
    """Depth (H, W[, 1]) metres -> uint8 RGB (turbo, near red, far blue), black where 0."""
    d = np.asarray(depth, np.float32).reshape(depth.shape[0], depth.shape[1])
    valid = d > 0
    if dilate > 0:
        inv = np.where(valid, 1.0 / np.maximum(d, 1e-3), 0).astype(np.float32)
        inv = cv2.dilate(inv, np.ones((dilate, dilate), np.uint8))  # nearest wins
        valid = inv > 0
        d = np.where(valid, 1.0 / np.maximum(inv, 1e-6), 0)
    bgr = cv2.applyColorMap(_depth_code(d, max_range), cv2.COLORMAP_TURBO)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


def preview_grid(samples: list[dict], max_range: float = 80.0, tile_width: int = 384) -> np.ndarray:
    """A grid, one row per sample: night, day, sparse (dots), gt; titles and a depth legend."""
    h, w = samples[0]["rgb"].shape[:2]
    scale = tile_width / w
    tw, th = int(round(w * scale)), int(round(h * scale))
    dil = max(1, int(round(1.0 / scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST
    titles = ("night rgb", "day rgb", "sparse LiDAR", "semi-dense gt")
    head = 22
    rows = []
    for smp in samples:
        tiles = [smp["rgb"], smp["day_rgb"], colour_depth(smp["sparse"], max_range, dilate=dil),
                 colour_depth(smp["gt"], max_range)]
        tiles = [cv2.resize(t, (tw, th), interpolation=interp) for t in tiles]
        rows.append(np.concatenate(tiles, 1))
    grid = np.concatenate(rows, 0)
    top = np.zeros((head, grid.shape[1], 3), np.uint8)
    for i, t in enumerate(titles):
        cv2.putText(top, t, (i * tw + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    legend = np.zeros((40, grid.shape[1], 3), np.uint8)
    bar_w = min(grid.shape[1] - 40, 600)
    ramp = np.linspace(0, max_range, bar_w)
    bar = cv2.cvtColor(cv2.applyColorMap(_depth_code(ramp, max_range)[None, :], cv2.COLORMAP_TURBO),
                       cv2.COLOR_BGR2RGB)
    legend[4:16, 20:20 + bar_w] = np.repeat(bar, 12, 0)
    for m in np.linspace(0, max_range, 5):
        x = 20 + int(round(m / max_range * (bar_w - 1)))
        cv2.line(legend, (x, 16), (x, 20), (255, 255, 255), 1)
        cv2.putText(legend, f"{m:g} m", (max(0, x - 12), 34), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(legend, "depth (black: none)", (min(grid.shape[1] - 170, 40 + bar_w), 16),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([top, grid, legend], 0)
