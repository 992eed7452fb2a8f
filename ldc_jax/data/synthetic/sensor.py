"""The sensor models: the pinhole camera (its ray bundle, vignetting, Poisson-Gaussian
noise drawn as a window of one fixed pool of standard normals, and the gamma tone map),
the spinning LiDAR (its beams and its scan of a scene with range noise, dropout and a
z-buffered projection into the camera) and the cached pixel mask of the semi-dense
ground truth's virtual beams.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.raycast import _cast, _Rays
from ldc_jax.data.synthetic.scene import GLASS, _Scene


@functools.lru_cache(maxsize=16)
def _camera_rays(cfg: SyntheticNightConfig) -> _Rays:
    cx, cy = cfg.principal_point
    dx = (np.arange(cfg.width, dtype=np.float64) - cx) / cfg.focal
    dy = (np.arange(cfg.height, dtype=np.float64) - cy) / cfg.focal
    dx[dx == 0] = 1e-9  # no 0/0 in the slab tests
    dy[dy == 0] = 1e-9
    return _Rays((0.0, 0.0, 0.0), dx, dy, np.ones(cfg.width))


def _posed_camera_rays(cfg: SyntheticNightConfig, origin, yaw: float) -> _Rays:
    """The camera at ``origin`` (world, m) turned by ``yaw`` (radians) about the vertical."""
    base = _camera_rays(cfg)
    if yaw == 0.0 and not any(origin):
        return base
    c, s = math.cos(yaw), math.sin(yaw)
    a = base.dx.astype(np.float64)
    return _Rays(origin, c * a + s, base.dy, c - s * a, yaw=yaw)


def _azimuth_limits(cfg: SyntheticNightConfig) -> tuple[float, float]:
    cx, _ = cfg.principal_point
    margin = math.radians(1.0)
    return math.atan2(-cx - 1, cfg.focal) - margin, math.atan2(cfg.width - cx, cfg.focal) + margin


def _elevations(cfg: SyntheticNightConfig, n: int) -> np.ndarray:
    return np.radians(np.linspace(cfg.elevation_max_deg, cfg.elevation_min_deg, n))


def _lidar_rays(cfg: SyntheticNightConfig, phase: float) -> _Rays:
    a0, a1 = _azimuth_limits(cfg)
    step = math.radians(cfg.azimuth_step_deg)
    az = a0 + (np.arange(int((a1 - a0) / step) + 1) + phase) * step
    el = _elevations(cfg, cfg.beams)
    return _Rays(cfg.lidar_offset, np.sin(az), -np.tan(el), np.cos(az))


def _lidar(rng: np.random.Generator, cfg: SyntheticNightConfig, sc: _Scene) -> np.ndarray:
    rays = _lidar_rays(cfg, float(rng.random()))
    s, pid, _ = _cast(rays, sc, with_face=False)
    ok = np.isfinite(s)
    # s is the horizontal range; the range along the beam is s * |(dx, dy, dz)|.
    norm = np.sqrt(1.0 + rays.dy.astype(np.float64) ** 2)[:, None]
    dist = np.broadcast_to(norm, s.shape)[ok] * s[ok]
    pid = pid[ok]
    rows, cols = np.nonzero(ok)
    dist = dist + cfg.range_noise * rng.standard_normal(dist.size)
    p_drop = np.where(sc.mat[pid] == GLASS, cfg.glass_dropout, cfg.lidar_dropout)
    drop = rng.random(dist.size) < p_drop
    keep = (~drop) & (dist <= cfg.max_range) & (dist >= cfg.min_range)
    rows, cols, t = rows[keep], cols[keep], dist[keep] / norm[rows[keep], 0]
    ox, oy, oz = rays.o
    px = ox + t * rays.dx[cols]
    py = oy + t * rays.dy[rows]
    pz = oz + t * rays.dz[cols]
    front = pz > 0.1
    px, py, pz = px[front], py[front], pz[front]
    cx, cy = cfg.principal_point
    u = np.rint(cx + cfg.focal * px / pz).astype(np.int64)
    v = np.rint(cy + cfg.focal * py / pz).astype(np.int64)
    inside = (u >= 0) & (u < cfg.width) & (v >= 0) & (v < cfg.height) & (pz <= cfg.max_range)
    flat = v[inside] * cfg.width + u[inside]
    z = pz[inside]
    out = np.full(cfg.height * cfg.width, np.inf, np.float32)
    np.minimum.at(out, flat, z.astype(np.float32))  # z-buffer: the nearest point of a pixel wins
    out[np.isinf(out)] = 0.0
    return out.reshape(cfg.height, cfg.width)


def _drop_in_shadow(rng: np.random.Generator, cfg: SyntheticNightConfig, sparse: np.ndarray,
                    gray: np.ndarray) -> np.ndarray:
    """``sparse`` (H, W) metres without ``cfg.shadow_dropout`` of its returns where ``gray``
    (H, W) in [0, 1], box-blurred over 5 x 5, is below ``cfg.shadow_luma``."""
    shadow = cv2.blur(gray.astype(np.float32), (5, 5), borderType=cv2.BORDER_REFLECT) < cfg.shadow_luma
    drop = shadow & (sparse > 0) & (rng.random(sparse.shape) < cfg.shadow_dropout)
    return np.where(drop, np.float32(0), sparse).astype(np.float32)


@functools.lru_cache(maxsize=16)
def _gt_mask(cfg: SyntheticNightConfig) -> tuple[np.ndarray, int]:
    """Pixels hit by the virtual GT beams from the camera centre, on a canvas with a margin."""
    m = 4
    cx, cy = cfg.principal_point
    a0, a1 = _azimuth_limits(cfg)
    step = math.radians(cfg.gt_azimuth_step_deg)
    az = a0 - m / cfg.focal + np.arange(int((a1 - a0 + 2 * m / cfg.focal) / step) + 1) * step
    el = _elevations(cfg, cfg.gt_beams)
    u = np.rint(cx + cfg.focal * np.tan(az))[None, :] + m
    v = np.rint(cy - cfg.focal * np.tan(el)[:, None] / np.cos(az)[None, :]) + m
    u = np.broadcast_to(u, v.shape)
    mask = np.zeros((cfg.height + 2 * m, cfg.width + 2 * m), bool)
    inside = (u >= 0) & (u < mask.shape[1]) & (v >= 0) & (v < mask.shape[0])
    mask[v[inside].astype(np.int64), u[inside].astype(np.int64)] = True
    return mask, m


@functools.lru_cache(maxsize=4)
def _noise_pool(size: int) -> np.ndarray:
    return np.random.default_rng(0x5EED).standard_normal(size, dtype=np.float32)


def _noise(rng: np.random.Generator, n: int) -> np.ndarray:
    size = 1 << max(21, int(math.ceil(math.log2(2 * n))))
    off = int(rng.integers(0, size - n))
    return _noise_pool(size)[off:off + n]


@functools.lru_cache(maxsize=16)
def _vignette(cfg: SyntheticNightConfig) -> np.ndarray:
    cx, cy = cfg.principal_point
    u = (np.arange(cfg.width) - cx) / cfg.focal
    v = (np.arange(cfg.height) - cy) / cfg.focal
    r2 = v[:, None] ** 2 + u[None, :] ** 2
    return (r2 / r2.max()).astype(np.float32)


def _tonemap(x: np.ndarray) -> np.ndarray:
    """Linear (3, H, W) float32, in place -> uint8 RGB (H, W, 3) with gamma 1/2.2."""
    np.clip(x, 1e-7, 1.0, out=x)
    c, hh, ww = x.shape
    g = cv2.log(x.reshape(c * hh, ww))  # x ** (1 / 2.2) as exp(log(x) / 2.2): twice as fast as pow
    g *= np.float32(1.0 / 2.2)
    g = cv2.exp(g)
    g *= np.float32(255.0)
    g += np.float32(0.5)
    u8 = g.astype(np.uint8).reshape(c, hh, ww)
    return cv2.merge([u8[0], u8[1], u8[2]])
