"""A pitched camera from the separable ray caster: render the level camera on a larger
canvas, then resample it through the rotation's homography.

The ray caster needs a separable bundle (``raycast._Rays``), which a turn about the
vertical keeps and a pitch does not. A camera pitched by ``p`` about its x axis sees, along
its ray ``d' = K^-1 (u', v', 1)``, what the level camera at the same centre sees along
``d = R_x(p) d'``: the pixel ``(u, v) = K d / d_z`` of the level view. So
``PitchWarp(cfg, p)`` gives the level camera a canvas with enough margin for every such
``(u, v)`` (``canvas``: the config to render with, the same focal, the principal point
moved by the margin), and maps what was rendered there back to the pitched camera's
``cfg.height`` x ``cfg.width`` pixels:

- ``linear``: bilinear, for linear radiance (before exposure, noise and the tone map, so
  the sensor noise of the output is drawn per output pixel and keeps its level);
- ``nearest``: for labels (materials);
- ``depth``: the pitched camera's depth, ``z' = z / d_z`` with ``z`` the level camera's
  depth along ``d``. ``z`` is interpolated bilinearly in inverse depth (exact on a plane)
  where the four neighbours hit the same face of the same primitive, else taken from the
  nearest pixel (depth edges, the sky at inf).

Positive pitch lifts the camera's forward axis (+z towards -y, y pointing down).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from ldc_jax.data.synthetic.config import SyntheticNightConfig

_MARGIN = 2  # px beyond the extreme source coordinates (bilinear needs one more pixel)


def pitch_rotation(pitch: float) -> np.ndarray:
    """3x3 mapping the pitched camera's coordinates into the level camera's (radians)."""
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


class PitchWarp:
    """The canvas to render a pitched camera's view on, and the maps back (module doc)."""

    def __init__(self, cfg: SyntheticNightConfig, pitch: float):
        self.cfg, self.pitch = cfg, float(pitch)
        f = cfg.focal
        cx, cy = cfg.principal_point
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        # A turn about x keeps rows: row v' of the pitched view is one row of the level view,
        # its columns scaled about cx by 1 / d_z (d = R_x(p) (x', y', 1)).
        y = (np.arange(cfg.height, dtype=np.float64) - cy) / f
        x = (np.arange(cfg.width, dtype=np.float64) - cx) / f
        dz = s * y + c
        vs = f * (c * y - s) / dz + cy  # (H,)
        us = f * x[None, :] / dz[:, None] + cx  # (H, W)
        self.dz = np.broadcast_to(dz[:, None], (cfg.height, cfg.width)).astype(np.float32)
        left = max(0, math.ceil(-us.min())) + _MARGIN
        top = max(0, math.ceil(-vs.min())) + _MARGIN
        width = max(cfg.width, math.ceil(us.max()) + 1) + left + _MARGIN
        height = max(cfg.height, math.ceil(vs.max()) + 1) + top + _MARGIN
        self.canvas = dataclasses.replace(cfg, height=height, width=width, cx=cx + left, cy=cy + top)
        self.map_x = (us + left).astype(np.float32)
        self.map_y = np.broadcast_to((vs + top)[:, None], us.shape).astype(np.float32)
        r0, c0 = np.floor(self.map_y).astype(np.intp), np.floor(self.map_x).astype(np.intp)
        self._nearest_index = np.rint(self.map_y).astype(np.intp) * width + np.rint(self.map_x).astype(np.intp)
        self._index = r0 * width + c0  # flat canvas index of the top-left neighbour
        a, b = (self.map_y - r0).astype(np.float32), (self.map_x - c0).astype(np.float32)
        self._weights = ((1 - a) * (1 - b), (1 - a) * b, a * (1 - b), a * b)

    def linear(self, x: np.ndarray) -> np.ndarray:
        """(C, canvas H, canvas W) float32 -> (C, H, W), bilinear."""
        return np.stack([cv2.remap(ch, self.map_x, self.map_y, cv2.INTER_LINEAR) for ch in x])

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """(canvas H, canvas W) labels -> (H, W)."""
        return x.reshape(-1)[self._nearest_index]

    def depth(self, s: np.ndarray, pid: np.ndarray, face: np.ndarray) -> np.ndarray:
        """The level canvas's depth (metres, inf = nothing hit), primitive ids and face codes
        (``raycast._cast``'s) -> the pitched camera's depth (H, W) float32 metres."""
        width = s.shape[1]
        same = np.isfinite(s) & (pid == np.roll(pid, -1, 1)) & (face == np.roll(face, -1, 1))
        same[:, -1] = False
        # same[r, c]: (r, c) and (r, c + 1) are one face; both rows of a 2x2 block must be.
        block = same & np.roll(same, -1, 0) & (pid == np.roll(pid, -1, 0)) & (face == np.roll(face, -1, 0))
        block[-1] = False
        i = self._index
        smooth = block.reshape(-1)[i]
        flat = s.reshape(-1)
        inv = [1.0 / np.where(smooth, flat[j], np.float32(1.0)) for j in (i, i + 1, i + width, i + width + 1)]
        z = 1.0 / sum(w * v for w, v in zip(self._weights, inv))
        z = np.where(smooth, z, flat[self._nearest_index])
        return (z / self.dz).astype(np.float32)
