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
        v, u = np.mgrid[0:cfg.height, 0:cfg.width].astype(np.float64)
        rays = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], -1) @ pitch_rotation(pitch).T
        self.dz = rays[..., 2].astype(np.float32)  # d_z of each output pixel's ray in the level camera
        us, vs = f * rays[..., 0] / rays[..., 2] + cx, f * rays[..., 1] / rays[..., 2] + cy
        left = max(0, math.ceil(-us.min())) + _MARGIN
        top = max(0, math.ceil(-vs.min())) + _MARGIN
        width = max(cfg.width, math.ceil(us.max()) + 1) + left + _MARGIN
        height = max(cfg.height, math.ceil(vs.max()) + 1) + top + _MARGIN
        self.canvas = dataclasses.replace(cfg, height=height, width=width, cx=cx + left, cy=cy + top)
        self.map_x = (us + left).astype(np.float32)
        self.map_y = (vs + top).astype(np.float32)
        self._near = (np.rint(self.map_y).astype(np.intp), np.rint(self.map_x).astype(np.intp))
        r0, c0 = np.floor(self.map_y).astype(np.intp), np.floor(self.map_x).astype(np.intp)
        self._corners = (r0, c0, (self.map_y - r0).astype(np.float32), (self.map_x - c0).astype(np.float32))

    def linear(self, x: np.ndarray) -> np.ndarray:
        """(C, canvas H, canvas W) float32 -> (C, H, W), bilinear."""
        return np.stack([cv2.remap(ch, self.map_x, self.map_y, cv2.INTER_LINEAR) for ch in x])

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """(canvas H, canvas W) labels -> (H, W)."""
        return x[self._near]

    def depth(self, s: np.ndarray, pid: np.ndarray, face: np.ndarray) -> np.ndarray:
        """The level canvas's depth (metres, inf = nothing hit), primitive ids and face codes
        (``raycast._cast``'s) -> the pitched camera's depth (H, W) float32 metres."""
        r0, c0, a, b = self._corners

        def four(x: np.ndarray) -> np.ndarray:
            return np.stack([x[r0, c0], x[r0, c0 + 1], x[r0 + 1, c0], x[r0 + 1, c0 + 1]])

        q, ids, faces = four(s), four(pid), four(face)
        smooth = np.isfinite(q).all(0) & (ids == ids[0]).all(0) & (faces == faces[0]).all(0)
        inv = 1.0 / np.where(smooth, q, np.float32(1.0))
        w = np.stack([(1 - a) * (1 - b), (1 - a) * b, a * (1 - b), a * b])
        z = np.where(smooth, 1.0 / (w * inv).sum(0), s[self._near])
        return (z / self.dz).astype(np.float32)
