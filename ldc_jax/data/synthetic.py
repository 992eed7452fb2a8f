"""Procedural night street scenes with exact depth: the project's built-in default dataset.

Every sample is a street seen from a car at night, rendered twice (night and
day) from one random layout, with a simulated 64-beam LiDAR scan and a
semi-dense ground truth, all from the same analytic geometry.

Coordinates are the camera's: x right, y down, z forward, metres; the camera
sits at the origin ``camera_height`` above the road (the road is the plane
y = camera_height) and looks along +z. Pixel (u, v) has its centre at integer
coordinates; its ray is ((u - cx) / f, (v - cy) / f, 1), so the ray parameter
is the depth z itself.

Geometry: analytic ray casting, vectorised in NumPy. The scene is a modest set
of primitives: axis-aligned boxes (road/ground, raised sidewalks with kerbs,
building blocks, car bodies, cabins and wheels, lamp arms and heads, clutter),
vertical cylinders (lamp poles, tree trunks) and spheres (tree crowns). A ray
bundle is *separable*: ray (r, c) is ``o + s * (dx[c], dy[r], dz[c])``, which
holds both for the pinhole camera (dz = 1, s = depth) and for a spinning LiDAR
(dx, dz = sin, cos of the azimuth, dy = -tan of the beam elevation, s = the
horizontal range). For a box the x and z slabs then depend on the column only
and the y slab on the row only, so the slab test is two outer max / min of 1-D
arrays computed for all boxes at once; a vertical cylinder is a per-column
quadratic plus a per-row height test. Each primitive is intersected only inside
its conservative screen window (its bounding box projected into the bundle), and
a z-buffer keeps the nearest hit, its primitive id and the face it entered by
(the normal). Nothing loops over pixels.

Night rendering: very low ambient light; point lights with inverse-square
falloff (reaching zero at a finite radius, so a light only costs its screen
window, further narrowed to the 16x16 tiles whose depth range can reach it)
and a Lambertian cosine term — street lamps (cut-off luminaires aimed down;
sodium orange / LED white, mixed per scene), the ego car's headlights (a cone),
oncoming cars' headlights (cones) and the taillights of cars ahead; emissive
lamp heads, head/taillight patches and lit windows (a hashed window grid in
the facade albedo); no shadows. Then additive glare halos around the visible
lights on screen, a partial auto-exposure towards a random dark target (more
exposure, more gain, more noise), vignetting, Poisson-Gaussian sensor noise
(the Poisson part in its Gaussian approximation, variance ``shot * x +
read**2``), clipping and gamma 1/2.2: so the images have under-exposed,
over-exposed and terminator (light-to-dark falloff) regions. The day rendering
of the same scene has a sun (Lambert, no shadows), a hemispherical sky ambient,
automatic exposure, a blue sky and mild noise: a full-reference target for
enhancement metrics. The sensor noise is drawn as a random window of one fixed
pool of standard normals (generated once per process from a fixed seed): an
order of magnitude cheaper than drawing 2 x 3 x H x W normals per sample, and
just as deterministic.

Speed: about 29 samples/s per core at 320x576 and 95 at 160x288 (CPU time,
``benchmarks/synthetic_data.py``, on a 2-core Xeon shared with other jobs).
At other image sizes ``SyntheticNightConfig`` scales the focal length and the
beams, keeping the field of view and the densities.

LiDAR (``sparse``): a spinning pattern of ``beams`` elevations evenly spaced
from ``elevation_max_deg`` to ``elevation_min_deg`` (HDL-64-like +2..-24.8 deg)
and azimuths every ``azimuth_step_deg`` with a random start phase, covering the
camera's field of view. The rays leave a LiDAR origin ``lidar_offset`` from the
camera (default 0.1 m above it), hit the same scene, get Gaussian range noise
and a small random dropout (more on glass), are kept up to ``max_range`` and
projected into the camera with a z-buffer (the nearest point of a pixel wins).
Because of the parallax between the two origins a few points near silhouettes
see what the camera does not, as in real data. The defaults give about 4-7 % of
the pixels at 320x576.

Ground truth (``gt``, semi-dense, ~16 %): the exact depth image sampled along a
denser set of virtual beams (``gt_beams`` elevations over the same range,
``gt_azimuth_step_deg``) cast from the camera centre, shifted by a random
sub-pattern offset per sample, cut at ``max_range``. Rays from the camera centre
land on fixed pixels whatever the scene, so the pattern is a cached mask and
the values are exactly the visible surface's depth: no occluded points to
reject, which is what accumulating neighbouring scans needs a second z-buffer
(and KITTI a stereo check) for, and no cost per sample beyond one multiply. It
keeps the LiDAR's coverage (nothing above the top beam, nothing on the sky or
beyond the range), and it agrees with ``sparse`` up to the range noise and the
parallax near edges.

Samples are deterministic and random-access: sample ``index`` of ``seed`` and
``split`` draws everything from ``np.random.default_rng([seed, split_id,
index])``; the splits have different ids, so train and test never share a
sample. ``generate`` returns the common example format of
``ldc_jax.data.depth_io.check_example`` plus ``day_rgb``;
``SyntheticNightSource`` is a picklable grain ``RandomAccessDataSource``.

    python -m ldc_jax.data.synthetic --out DIR --num N --split train --seed 0

writes the KITTI depth-completion layout (see ``main``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ldc_jax.data.depth_io import DataError, gray_of, write_depth, write_rgb

SPLIT_IDS = {"train": 0, "val": 1, "test": 2}

# Materials.
SKY, ROAD, SIDEWALK, FACADE, CAR, GLASS, TYRE, METAL, LAMP, TRUNK, FOLIAGE, CLUTTER = range(12)

# Face codes of the z-buffer: the axis and sign of the normal of the face a ray entered by.
_NORMALS = np.array(
    [[-1, 1, 0, 0, 0, 0, 0, 0], [0, 0, -1, 1, 0, 0, 0, 0], [0, 0, 0, 0, -1, 1, 0, 0]], np.float32
)
FACE_CYLINDER, FACE_SPHERE = 6, 7
_NORMAL_LUTS = np.zeros((3, 256), np.float32)
_NORMAL_LUTS[:, :8] = _NORMALS

_ZFAR = 1000.0  # the ground ends here (beyond: sky)
_EPS = 1e-3
_NPAR = 14
_MAX_PRIMS = 255  # primitive ids are uint8 (cv2.LUT gathers)


@dataclass(frozen=True)
class SyntheticNightConfig:
    """Camera, LiDAR, ground truth and sensor settings of the synthetic scenes.

    The fields left ``None`` are derived from the image size, scaled from the
    320x576 reference (focal 440 px, 64 beams every 0.32 deg, ground truth 128
    virtual beams every 0.22 deg), so any size keeps that field of view and
    about the same sparse (~5.5 %) and ground-truth (~16 %) densities; they
    are resolved at construction. ``cx`` / ``cy`` default to ``width / 2`` /
    ``height / 2``. ``lidar_offset`` is the LiDAR origin in camera coordinates
    (x right, y down, z forward, m). ``empty`` renders the bare road (no
    sidewalks, buildings, cars, poles or trees): the analytic-depth check of
    the tests.
    """

    height: int = 320
    width: int = 576
    focal: float | None = None
    cx: float | None = None
    cy: float | None = None
    camera_height: float = 1.6
    lidar_offset: tuple[float, float, float] = (0.0, -0.1, 0.0)
    beams: int | None = None
    elevation_max_deg: float = 2.0
    elevation_min_deg: float = -24.8
    azimuth_step_deg: float | None = None
    range_noise: float = 0.02
    lidar_dropout: float = 0.02
    glass_dropout: float = 0.5
    gt_beams: int | None = None
    gt_azimuth_step_deg: float | None = None
    max_range: float = 80.0
    min_range: float = 0.5
    shot_noise: float = 0.003
    read_noise: float = 0.004
    day_noise: float = 0.001
    empty: bool = False

    def __post_init__(self):
        if self.height < 8 or self.width < 8:
            raise ValueError(f"image size {self.width}x{self.height} is too small (at least 8x8)")
        sw, sh = self.width / 576.0, self.height / 320.0
        derived = {"focal": 440.0 * sw, "beams": max(4, round(64 * sh)),
                   "azimuth_step_deg": 0.32 / sw, "gt_beams": max(8, round(128 * sh)),
                   "gt_azimuth_step_deg": 0.22 / sw}
        for key, value in derived.items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)
        if self.focal <= 0 or self.camera_height <= 0 or self.max_range <= 0:
            raise ValueError("focal, camera_height and max_range must be positive")
        if self.beams < 1 or self.gt_beams < 1:
            raise ValueError("beams and gt_beams must be at least 1")
        if not self.elevation_max_deg > self.elevation_min_deg:
            raise ValueError("elevation_max_deg must exceed elevation_min_deg")
        if self.azimuth_step_deg <= 0 or self.gt_azimuth_step_deg <= 0:
            raise ValueError("azimuth steps must be positive")

    @classmethod
    def for_size(cls, height: int, width: int, **overrides) -> "SyntheticNightConfig":
        """The default camera and LiDAR at another image size (the same as the constructor)."""
        return cls(height=height, width=width, **overrides)

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = self.width / 2.0 if self.cx is None else float(self.cx)
        cy = self.height / 2.0 if self.cy is None else float(self.cy)
        return cx, cy

    def intrinsics(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        cx, cy = self.principal_point
        return np.array([[self.focal, 0, cx], [0, self.focal, cy], [0, 0, 1]], np.float64)


# --------------------------------------------------------------------------- rays


class _Rays:
    """A separable ray bundle: ray (r, c) is ``o + s * (dx[c], dy[r], dz[c])``, dz > 0.

    ``dx / dz`` increases with c and ``dy`` with r, so the window of rows and
    columns that can hit an axis-aligned box is two binary searches.
    """

    def __init__(self, origin, dx, dy, dz):
        self.o = tuple(float(t) for t in origin)
        self.dx = np.asarray(dx, np.float32)
        self.dy = np.asarray(dy, np.float32)
        self.dz = np.asarray(dz, np.float32)
        self.key = self.dx.astype(np.float64) / self.dz
        self.dy64 = self.dy.astype(np.float64)
        self.dz_min = float(self.dz.min())
        self.dz_max = float(self.dz.max())

    @property
    def shape(self) -> tuple[int, int]:
        return self.dy.size, self.dx.size

    def windows(self, lo: np.ndarray, hi: np.ndarray, near: float = 0.05):
        """Conservative row and column ranges [r0, r1) x [c0, c1) of the rays that can hit
        each axis-aligned box [lo, hi] (N, 3), and ``ok``: the range is not empty."""
        ox, oy, oz = self.o
        lo = np.asarray(lo, np.float64).reshape(-1, 3)
        hi = np.asarray(hi, np.float64).reshape(-1, 3)
        zlo = np.maximum(lo[:, 2] - oz, near)
        zhi = np.maximum(hi[:, 2] - oz, near)
        ok = hi[:, 2] - oz > near
        xlo, xhi = lo[:, 0] - ox, hi[:, 0] - ox
        k = np.stack([xlo / zlo, xlo / zhi, xhi / zlo, xhi / zhi])
        kmin = k.min(0) - 1e-6
        kmax = k.max(0) + 1e-6
        c0 = np.searchsorted(self.key, kmin, "left")
        c1 = np.searchsorted(self.key, kmax, "right")
        smin = zlo / self.dz_max
        smax = zhi / self.dz_min
        ylo, yhi = lo[:, 1] - oy, hi[:, 1] - oy
        dymin = np.where(ylo >= 0, ylo / smax, ylo / smin) - 1e-6
        dymax = np.where(yhi >= 0, yhi / smin, yhi / smax) + 1e-6
        r0 = np.searchsorted(self.dy64, dymin, "left")
        r1 = np.searchsorted(self.dy64, dymax, "right")
        ok &= (c1 > c0) & (r1 > r0)
        return r0, r1, c0, c1, ok


@functools.lru_cache(maxsize=16)
def _camera_rays(cfg: SyntheticNightConfig) -> _Rays:
    cx, cy = cfg.principal_point
    dx = (np.arange(cfg.width, dtype=np.float64) - cx) / cfg.focal
    dy = (np.arange(cfg.height, dtype=np.float64) - cy) / cfg.focal
    dx[dx == 0] = 1e-9  # no 0/0 in the slab tests
    dy[dy == 0] = 1e-9
    return _Rays((0.0, 0.0, 0.0), dx, dy, np.ones(cfg.width))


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


# --------------------------------------------------------------------------- scene


class _Scene:
    """Primitives and lights of one layout, as arrays (built by ``_Builder``)."""


class _Builder:
    def __init__(self):
        self.prims: list[tuple] = []
        self.lights: list[tuple] = []
        self.glare: list[tuple] = []
        self.marks: list[tuple] = []

    def _add(self, kind, geom, mat, col, par, emit):
        p = np.zeros(_NPAR)
        p[: len(par)] = par
        self.prims.append((kind, np.asarray(geom, np.float64), mat, np.asarray(col, np.float64), p,
                           np.asarray(emit, np.float64)))

    def box(self, x0, x1, y0, y1, z0, z1, mat, col, par=(), emit=(0, 0, 0)):
        self._add(0, (x0, y0, z0, x1, y1, z1), mat, col, par, emit)

    def cyl(self, cx, cz, r, y0, y1, mat, col, par=()):
        self._add(1, (cx, cz, r, y0, y1), mat, col, par, (0, 0, 0))

    def sph(self, cx, cy, cz, r, mat, col, par=()):
        self._add(2, (cx, cy, cz, r), mat, col, par, (0, 0, 0))

    def light(self, pos, rgb, radius, axis=(0, 0, 1), cos_outer=-2.0, cos_inner=-1.0):
        a = np.asarray(axis, np.float64)
        self.lights.append((pos, rgb, radius, a / np.linalg.norm(a), cos_outer, cos_inner))

    def flare(self, pos, rgb):
        self.glare.append((pos, rgb))

    def build(self, env: dict) -> _Scene:
        sc = _Scene()
        order = sorted(range(len(self.prims)), key=lambda i: self.prims[i][0])
        prims = [self.prims[i] for i in order]
        n = len(prims) + 1
        sc.mat = np.zeros(n, np.uint8)
        sc.col = np.zeros((3, n), np.float32)
        sc.par = np.zeros((n, _NPAR), np.float64)
        sc.emit = np.zeros((3, n), np.float32)
        sc.geo = np.zeros((n, 4), np.float32)
        if n - 1 > _MAX_PRIMS:
            raise RuntimeError(f"layout has {n - 1} primitives, at most {_MAX_PRIMS} are supported")
        kinds = np.array([p[0] for p in prims], np.int64)
        for i, (kind, g, mat, col, par, emit) in enumerate(prims, start=1):
            sc.mat[i] = mat
            sc.col[:, i] = col
            sc.par[i] = par
            sc.emit[:, i] = emit
            if kind == 1:
                sc.geo[i] = (g[0], g[1], g[2], 0.0)
            elif kind == 2:
                sc.geo[i] = g
        sc.mat_lut = np.zeros(256, np.uint8)
        sc.mat_lut[:n] = sc.mat
        sc.col_lut = np.zeros((3, 256), np.float32)
        sc.col_lut[:, :n] = sc.col
        sc.par32 = sc.par.astype(np.float32)
        sc.par32T = np.ascontiguousarray(sc.par32.T)
        geoms = [p[1] for p in prims]
        nb, nc = int((kinds == 0).sum()), int((kinds == 1).sum())
        sc.box_id0, sc.cyl_id0, sc.sph_id0 = 1, 1 + nb, 1 + nb + nc
        sc.boxes = np.array(geoms[:nb], np.float64).reshape(-1, 6)
        sc.cyls = np.array(geoms[nb:nb + nc], np.float64).reshape(-1, 5)
        sc.sphs = np.array(geoms[nb + nc:], np.float64).reshape(-1, 4)
        nl = len(self.lights)
        sc.light_pos = np.array([lt[0] for lt in self.lights], np.float64).reshape(nl, 3)
        sc.light_rgb = np.array([lt[1] for lt in self.lights], np.float64).reshape(nl, 3)
        sc.light_radius = np.array([lt[2] for lt in self.lights], np.float64)
        sc.light_axis = np.array([lt[3] for lt in self.lights], np.float64).reshape(nl, 3)
        sc.light_cos = np.array([(lt[4], lt[5]) for lt in self.lights], np.float64).reshape(nl, 2)
        ng = len(self.glare)
        sc.glare_pos = np.array([g[0] for g in self.glare], np.float64).reshape(ng, 3)
        sc.glare_rgb = np.array([g[1] for g in self.glare], np.float64).reshape(ng, 3)
        sc.marks = self.marks
        sc.env = env
        return sc


_FACADE_COLOURS = np.array([
    (0.42, 0.22, 0.15), (0.50, 0.30, 0.20), (0.62, 0.55, 0.45), (0.70, 0.66, 0.58),
    (0.45, 0.45, 0.46), (0.30, 0.30, 0.32), (0.78, 0.76, 0.70), (0.55, 0.48, 0.38),
    (0.35, 0.38, 0.42), (0.60, 0.40, 0.30),
])
_CAR_COLOURS = np.array([
    (0.80, 0.80, 0.80), (0.05, 0.05, 0.05), (0.55, 0.56, 0.58), (0.30, 0.31, 0.33),
    (0.55, 0.06, 0.05), (0.08, 0.15, 0.40), (0.10, 0.25, 0.15), (0.70, 0.60, 0.40),
    (0.85, 0.85, 0.88), (0.20, 0.05, 0.05),
])
_SODIUM = np.array([1.0, 0.55, 0.18])
_LED_COOL = np.array([0.85, 0.92, 1.0])
_LED_WARM = np.array([1.0, 0.86, 0.66])


def _environment(rng: np.random.Generator) -> dict:
    sun_el = math.radians(rng.uniform(18, 60))
    sun_az = rng.uniform(-math.pi, math.pi)
    sun = np.array([math.cos(sun_el) * math.sin(sun_az), -math.sin(sun_el),
                    math.cos(sun_el) * math.cos(sun_az)])
    haze = rng.uniform(0.0, 1.0)
    return {
        "ambient": rng.uniform(0.0015, 0.006) * np.array([0.75, 0.8, 1.0]),
        "night_exposure": rng.uniform(0.7, 1.4),
        "night_target": rng.uniform(0.08, 0.2),
        "gain": rng.uniform(0.7, 1.4),
        "sky_glow": rng.uniform(0.006, 0.03) * np.array([1.0, 0.72, 0.5]),
        "sky_zenith": rng.uniform(0.0006, 0.002) * np.array([0.5, 0.6, 1.0]),
        "sun": sun,
        "sun_rgb": rng.uniform(2.4, 3.4) * np.array([1.0, 0.95, 0.86]),
        "sky_rgb": rng.uniform(0.6, 0.9) * np.array([0.62, 0.75, 1.0]),
        "day_horizon": np.array([0.78, 0.84, 0.92]) * (1.3 + 0.3 * haze),
        "day_zenith": np.array([0.22, 0.42, 0.85]) * (1.1 + 0.6 * haze),
        "day_target": rng.uniform(0.18, 0.26),
        "vignette": rng.uniform(0.2, 0.45),
    }


def _car(b: _Builder, rng, h, cx, z0, facing_camera_lights, van=False):
    """A car: body, cabin (glass), two axle boxes; lights 1: headlights, 2: taillights, 0: off."""
    length = rng.uniform(4.6, 5.6) if van else rng.uniform(3.8, 4.8)
    hw = rng.uniform(0.95, 1.05) if van else rng.uniform(0.85, 0.95)
    top = rng.uniform(1.9, 2.4) if van else rng.uniform(0.95, 1.1)
    col = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] * rng.uniform(0.85, 1.1)
    b.box(cx - hw, cx + hw, h - top, h - 0.3, z0, z0 + length, CAR, col,
          par=(facing_camera_lights, cx, hw, h - 0.92, float(van), h - top))
    if not van:
        roof = rng.uniform(1.4, 1.55)
        a = rng.uniform(0.25, 0.35)
        bl = rng.uniform(0.42, 0.55)
        b.box(cx - hw * 0.86, cx + hw * 0.86, h - roof, h - top + 0.01, z0 + length * a,
              z0 + length * (a + bl), GLASS, (0.07, 0.08, 0.09))
    for za in (z0 + 0.6, z0 + length - 1.25):
        b.box(cx - hw + 0.05, cx + hw - 0.05, h - 0.62, h + 0.01, za, za + 0.65, TYRE,
              (0.04, 0.04, 0.04))
    ylamp = h - 0.83  # lamp band centre, 0.83 m above the road
    if facing_camera_lights == 1:
        pos = (cx, ylamp, z0 - 0.3)
        b.light(pos, rng.uniform(100, 200) * np.array([1.0, 0.97, 0.9]), 30.0,
                axis=(0, 0.1, -1), cos_outer=0.85, cos_inner=0.98)
        for sx in (-1, 1):
            b.flare((cx + sx * (hw - 0.25), ylamp, z0 - 0.02), 60.0 * np.array([1.0, 0.97, 0.92]))
    elif facing_camera_lights == 2:
        k = rng.uniform(1.0, 3.0)
        b.light((cx, ylamp, z0 - 0.3), 4.0 * k * np.array([1.0, 0.08, 0.03]), 7.0,
                axis=(0, 0.3, -1), cos_outer=0.1, cos_inner=0.7)  # away from the car itself
        for sx in (-1, 1):
            b.flare((cx + sx * (hw - 0.25), ylamp, z0 - 0.02),
                    1.2 * k * np.array([1.0, 0.06, 0.02]))


def _layout(rng: np.random.Generator, cfg: SyntheticNightConfig) -> _Scene:
    h = cfg.camera_height
    b = _Builder()
    env = _environment(rng)
    asphalt = rng.uniform(0.07, 0.13)
    b.box(-1e4, 1e4, h, h + 1.0, -1e4, _ZFAR, ROAD, (asphalt * 1.02, asphalt, asphalt * 0.98))

    # Ego headlights: a wide cone ahead and slightly down.
    if rng.random() < 0.9:
        b.light((0.0, h - 0.7, 1.5), rng.uniform(120, 260) * np.array([1.0, 0.97, 0.92]), 40.0,
                axis=(0, 0.12, 1), cos_outer=0.84, cos_inner=0.99)

    lane_w = rng.uniform(3.0, 3.7)
    n_own = 1 if rng.random() < 0.75 else 2
    n_on = 1 if rng.random() < 0.7 else 2
    k = int(rng.integers(n_own))
    # UK traffic: the own lanes are left of the centre line.
    x_cl = (n_own - k - 0.5) * lane_w + rng.uniform(-0.3, 0.3)
    lanes_own = [x_cl - (i + 0.5) * lane_w for i in range(n_own)]
    lanes_on = [x_cl + (i + 0.5) * lane_w for i in range(n_on)]
    park = [rng.uniform(1.8, 2.3) if rng.random() < 0.35 else 0.0 for _ in range(2)]
    x_left = x_cl - n_own * lane_w - park[0]
    x_right = x_cl + n_on * lane_w + park[1]

    # Lane markings: (x centre, width, dash length, period, phase, colour).
    white = np.array([0.75, 0.75, 0.72])
    b.marks.append((x_cl, 0.12, 3.0, 9.0, rng.uniform(0, 9), white))
    for i in range(1, n_own):
        b.marks.append((x_cl - i * lane_w, 0.1, 2.0, 9.0, rng.uniform(0, 9), white))
    for i in range(1, n_on):
        b.marks.append((x_cl + i * lane_w, 0.1, 2.0, 9.0, rng.uniform(0, 9), white))
    if rng.random() < 0.5:
        b.marks.append((x_left + park[0] + 0.25, 0.1, 1.0, 1.0, 0.0, white))
        b.marks.append((x_right - park[1] - 0.25, 0.1, 1.0, 1.0, 0.0, white))
    if rng.random() < 0.3:
        yellow = np.array([0.7, 0.55, 0.1])
        for x in (x_left + 0.2, x_left + 0.35):
            b.marks.append((x, 0.08, 1.0, 1.0, 0.0, yellow))
    if rng.random() < 0.2:  # zebra crossing: stripes along x
        b.marks.append(("zebra", rng.uniform(12, 40), 3.0, x_left, x_right))

    if cfg.empty:
        return b.build(env)

    # Side road (a gap in sidewalks and buildings).
    junction = None
    if rng.random() < 0.35:
        zj = rng.uniform(20, 70)
        jside = 1 if rng.random() < 0.5 else -1 if rng.random() < 0.7 else 0  # 0: both sides
        junction = (zj, zj + rng.uniform(8, 12), jside)

    def in_junction(z0, z1, side):
        return (junction is not None and junction[2] in (0, side)
                and z1 > junction[0] and z0 < junction[1])

    curb = rng.uniform(0.1, 0.16)
    sides = []
    for side, edge in ((-1, x_left), (1, x_right)):
        width = rng.uniform(1.8, 4.5)
        slab = rng.uniform(0.5, 0.9)
        shade = rng.uniform(0.25, 0.4)
        col = (shade, shade * 0.98, shade * 0.94)
        x0, x1 = (edge - 80.0, edge) if side < 0 else (edge, edge + 80.0)
        spans = [(-30.0, _ZFAR)]
        if junction is not None and junction[2] in (0, side):
            spans = [(-30.0, junction[0]), (junction[1], _ZFAR)]
        for z0, z1 in spans:
            b.box(x0, x1, h - curb, h + 0.5, z0, z1, SIDEWALK, col, par=(edge, side, width, slab))
        sides.append((side, edge, width))

    # Buildings along both sides.
    suburban = rng.random() < 0.4
    for side, edge, width in sides:
        z = rng.uniform(-25, -3)
        count = 0
        while z < 160 and count < 10:
            length = rng.uniform(8, 28)
            if in_junction(z, z + length, side):
                z = junction[1] + rng.uniform(0.5, 3)
                continue
            gap = 0.0 if rng.random() < 0.55 else rng.uniform(2, 10)
            height = rng.uniform(5, 9) if suburban else rng.uniform(8, 24)
            setback = rng.uniform(0, 1) if rng.random() < 0.7 else rng.uniform(2, 8)
            xf = edge + side * (width + setback)
            depth = rng.uniform(8, 20)
            x0, x1 = (xf - depth, xf) if side < 0 else (xf, xf + depth)
            col = _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))] * rng.uniform(0.8, 1.1)
            sx = rng.uniform(2.2, 4.0)
            fh = rng.uniform(2.8, 3.6)
            par = (sx, fh, rng.uniform(0.35, 0.7), rng.uniform(0.4, 0.65), rng.uniform(0.08, 0.45),
                   float(rng.integers(1, 1 << 24)), float(rng.random() < 0.4), height, x0 + z,
                   z, z + length, x0, x1)
            b.box(x0, x1, h - height, h + 0.01, z, z + length, FACADE, col, par=par)
            count += 1
            z += length + gap
    if rng.random() < 0.5:  # the end of the street
        ze = rng.uniform(100, 220)
        height = rng.uniform(8, 30)
        col = _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))] * rng.uniform(0.8, 1.1)
        par = (rng.uniform(2.5, 4), rng.uniform(2.8, 3.6), 0.5, 0.5, rng.uniform(0.1, 0.4),
               float(rng.integers(1, 1 << 24)), 0.0, height, ze - 150.0, ze, ze + 20, -150.0, 150.0)
        b.box(-150, 150, h - height, h + 0.01, ze, ze + 20, FACADE, col, par=par)

    # Cars: ahead in own lanes (taillights), oncoming (headlights), parked (off).
    def lane_cars(xc, z_lo, z_hi, lights, nmax):
        n = int(rng.integers(0, nmax + 1))
        zs = np.sort(rng.uniform(z_lo, z_hi, n))
        last = -1e9
        for zc in zs:
            if zc - last < 8.0:
                continue
            last = zc
            _car(b, rng, h, xc + rng.uniform(-0.3, 0.3), zc, lights, van=rng.random() < 0.12)

    for i, xc in enumerate(lanes_own):
        lane_cars(xc, 7.0 if i == k else 4.0, 70.0, 2, 2)
    for xc in lanes_on:
        lane_cars(xc, 4.0, 80.0, 1 if rng.random() < 0.95 else 0, 2)
    for side, p, edge in ((-1, park[0], x_left), (1, park[1], x_right)):
        if p > 0 and rng.random() < 0.8:
            lane_cars(edge - side * p / 2, 2.0, 50.0, 0, 4)

    # Street lamps: pole (cylinder), arm and head (boxes) on the kerb side of the sidewalks.
    p_sodium = float(rng.choice([0.0, 0.3, 0.7, 1.0]))
    both = rng.random() < 0.6
    first_side = -1 if rng.random() < 0.5 else 1
    for side, edge, width in sides:
        if not both and side != first_side:
            continue
        spacing = rng.uniform(22, 36)
        z = rng.uniform(-5, spacing - 5)
        pole_h = rng.uniform(6.0, 9.0)
        arm = rng.uniform(0.8, 2.2)
        count = 0
        while z < 150 and count < 7:
            zc = z
            z += spacing * rng.uniform(0.9, 1.1)
            if in_junction(zc - 1, zc + 1, side):
                continue
            count += 1
            xp = edge + side * 0.5
            yt = h - pole_h
            b.cyl(xp, zc, rng.uniform(0.08, 0.11), yt, h + 0.01, METAL, (0.22, 0.22, 0.23))
            xh = xp - side * arm
            b.box(min(xp, xh), max(xp, xh), yt - 0.06, yt + 0.06, zc - 0.05, zc + 0.05, METAL,
                  (0.22, 0.22, 0.23))
            sodium = rng.random() < p_sodium
            colour = _SODIUM if sodium else (_LED_COOL if rng.random() < 0.6 else _LED_WARM)
            on = rng.random() > 0.07
            emit = colour * rng.uniform(30, 60) if on else np.zeros(3)
            b.box(xh - 0.35, xh + 0.35, yt - 0.02, yt + 0.18, zc - 0.16, zc + 0.16, LAMP,
                  (0.15, 0.15, 0.16), emit=emit)
            if on:
                inten = rng.uniform(40, 90) if sodium else rng.uniform(50, 110)
                pos = (xh, yt + 0.3, zc)
                # Cut-off luminaire: full below, fading out towards the horizontal.
                b.light(pos, inten * colour, 22.0, axis=(0, 1, 0), cos_outer=0.1, cos_inner=0.6)
                b.flare(pos, inten * colour)

    # Trees: trunk + crown; and a little clutter (bins, boxes).
    for side, edge, width in sides:
        if rng.random() < 0.5:
            n = int(rng.integers(1, 6))
            for zc in rng.uniform(0, 90, n):
                if in_junction(zc - 3, zc + 3, side):
                    continue
                xt = edge + side * rng.uniform(0.9, max(1.0, width - 0.6))
                th = rng.uniform(2.0, 3.5)
                r = rng.uniform(1.2, 2.6)
                b.cyl(xt, zc, rng.uniform(0.12, 0.22), h - th - 0.3, h + 0.01, TRUNK,
                      (0.20, 0.14, 0.09))
                green = np.array([0.10, 0.20, 0.07]) * rng.uniform(0.7, 1.3)
                b.sph(xt, h - th - 0.7 * r, zc, r, FOLIAGE, green)
        for _ in range(int(rng.integers(0, 3))):
            zc = rng.uniform(3, 60)
            if in_junction(zc - 1, zc + 1, side):
                continue
            xc = edge + side * rng.uniform(0.6, max(0.7, width - 0.4))
            s = rng.uniform(0.3, 0.6)
            ht = rng.uniform(0.7, 1.3)
            c = rng.uniform(0.1, 0.5) * rng.uniform(0.6, 1.0, 3)
            b.box(xc - s, xc + s, h - curb - ht, h - curb + 0.01, zc - s, zc + s, CLUTTER, c)
    return b.build(env)


# --------------------------------------------------------------------------- ray casting


def _cast(rays: _Rays, sc: _Scene, with_face: bool = True):
    """Nearest hit of every ray: ray parameter s (inf: none), primitive id (0: sky), face code."""
    R, C = rays.shape
    ox, oy, oz = (np.float32(t) for t in rays.o)
    dx, dy, dz = rays.dx, rays.dy, rays.dz
    s = np.full((R, C), np.inf, np.float32)
    pid = np.zeros((R, C), np.uint8)
    face = np.zeros((R, C), np.uint8) if with_face else None
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if len(sc.boxes):
            bx = sc.boxes.astype(np.float32)
            ax_ = (bx[:, 0:1] - ox) / dx
            bx_ = (bx[:, 3:4] - ox) / dx
            xn, xf = np.minimum(ax_, bx_), np.maximum(ax_, bx_)
            zn, zf = (bx[:, 2:3] - oz) / dz, (bx[:, 5:6] - oz) / dz
            cn, cf = np.maximum(xn, zn), np.minimum(xf, zf)
            ay_ = (bx[:, 1:2] - oy) / dy
            by_ = (bx[:, 4:5] - oy) / dy
            yn, yf = np.minimum(ay_, by_), np.maximum(ay_, by_)
            if with_face:
                cface = np.where(xn > zn, np.where(dx > 0, 0, 1).astype(np.uint8), np.uint8(4))
                rface = np.where(dy > 0, 2, 3).astype(np.uint8)
            r0, r1, c0, c1, ok = rays.windows(sc.boxes[:, :3], sc.boxes[:, 3:])
            for i in np.flatnonzero(ok):
                a, bb, c, d = r0[i], r1[i], c0[i], c1[i]
                rn = yn[i, a:bb, None]
                cni = cn[i, None, c:d]
                tn = np.maximum(rn, cni)
                hit = tn < np.minimum(yf[i, a:bb, None], cf[i, None, c:d])
                hit &= tn > _EPS
                sw = s[a:bb, c:d]
                hit &= tn < sw
                if not hit.any():
                    continue
                sw[hit] = tn[hit]
                pid[a:bb, c:d][hit] = sc.box_id0 + i
                if with_face:
                    fw = np.where(rn > cni, rface[a:bb, None], cface[i, None, c:d])
                    face[a:bb, c:d][hit] = fw[hit]
        if len(sc.cyls):
            cy_ = sc.cyls.astype(np.float32)
            X = ox - cy_[:, 0:1]
            Z = oz - cy_[:, 1:2]
            qa = dx * dx + dz * dz
            qb = 2 * (dx * X + dz * Z)
            qc = X * X + Z * Z - cy_[:, 2:3] ** 2
            disc = qb * qb - 4 * qa * qc
            sc_ = (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa)
            sc_[disc <= 0] = np.inf
            cc, cr = sc.cyls, sc.cyls[:, 2]
            lo = np.stack([cc[:, 0] - cr, cc[:, 3], cc[:, 1] - cr], 1)
            hi = np.stack([cc[:, 0] + cr, cc[:, 4], cc[:, 1] + cr], 1)
            r0, r1, c0, c1, ok = rays.windows(lo, hi)
            for i in np.flatnonzero(ok):
                a, bb, c, d = r0[i], r1[i], c0[i], c1[i]
                si = sc_[i, None, c:d]
                y = oy + si * dy[a:bb, None]
                sw = s[a:bb, c:d]
                hit = (y >= cy_[i, 3]) & (y <= cy_[i, 4]) & (si > _EPS) & (si < sw)
                if not hit.any():
                    continue
                tn = np.broadcast_to(si, hit.shape)
                sw[hit] = tn[hit]
                pid[a:bb, c:d][hit] = sc.cyl_id0 + i
                if with_face:
                    face[a:bb, c:d][hit] = FACE_CYLINDER
        if len(sc.sphs):
            sp = sc.sphs
            r0, r1, c0, c1, ok = rays.windows(sp[:, :3] - sp[:, 3:], sp[:, :3] + sp[:, 3:])
            for i in np.flatnonzero(ok):
                a, bb, c, d = r0[i], r1[i], c0[i], c1[i]
                ocx, ocy, ocz = (np.float32(rays.o[k] - sp[i, k]) for k in range(3))
                cc = np.float32(ocx * ocx + ocy * ocy + ocz * ocz - sp[i, 3] ** 2)
                dxw, dzw, dyw = dx[None, c:d], dz[None, c:d], dy[a:bb, None]
                A = (dxw * dxw + dzw * dzw) + dyw * dyw
                B = 2 * (dxw * ocx + dzw * ocz) + 2 * ocy * dyw
                disc = B * B - 4 * A * cc
                hit = disc > 0
                if not hit.any():
                    continue
                t = (-B - np.sqrt(np.maximum(disc, 0))) / (2 * A)
                sw = s[a:bb, c:d]
                hit &= (t > _EPS) & (t < sw)
                sw[hit] = t[hit]
                pid[a:bb, c:d][hit] = sc.sph_id0 + i
                if with_face:
                    face[a:bb, c:d][hit] = FACE_SPHERE
    return s, pid, face


# --------------------------------------------------------------------------- shading helpers


@functools.lru_cache(maxsize=1)
def _texture() -> np.ndarray:
    """A fixed 256x256 periodic value-noise texture in [0, 1] (flattened)."""
    g = np.random.default_rng(0x7E47)
    base = g.random((256, 256), dtype=np.float32)
    out = np.zeros_like(base)
    for sigma, weight in ((0.8, 0.5), (3.0, 0.35), (10.0, 0.3)):
        big = np.tile(base, (3, 3))
        out += weight * cv2.GaussianBlur(big, (0, 0), sigma)[256:512, 256:512]
    out -= out.min()
    out /= out.max()
    return out.ravel()


def _tex(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ia = a.astype(np.int32) & 255
    ib = b.astype(np.int32) & 255
    return _texture().take((ia << 8) | ib)


def _hash(*xs: np.ndarray) -> np.ndarray:
    h = np.full(np.shape(xs[0]), 0x811C9DC5, np.uint32)
    for x in xs:
        h ^= np.asarray(x).astype(np.int64).astype(np.uint32)
        h *= np.uint32(0x01000193)
        h ^= h >> np.uint32(15)
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h


def _unit(h: np.ndarray) -> np.ndarray:
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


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


# --------------------------------------------------------------------------- rendering


@dataclass
class SyntheticSample:
    """One rendered sample with the extras the generator knows (tests, previews)."""

    rgb: np.ndarray        # night, uint8 (H, W, 3)
    day_rgb: np.ndarray    # day, uint8 (H, W, 3)
    sparse: np.ndarray     # float32 (H, W, 1) metres, 0 = none
    gt: np.ndarray         # float32 (H, W, 1) metres, 0 = none
    depth: np.ndarray      # exact dense depth, float32 (H, W), inf on the sky
    material: np.ndarray   # uint8 (H, W) material per pixel (SKY, ROAD, ...)
    lights_uv: np.ndarray  # (K, 2) float pixel positions of the visible light sources (glare)
    name: str

    def example(self) -> dict:
        return {"rgb": self.rgb, "day_rgb": self.day_rgb, "gray": gray_of(self.rgb),
                "sparse": self.sparse, "gt": self.gt, "name": self.name}


def _split_id(split) -> int:
    if split not in SPLIT_IDS:
        raise DataError(f"unknown split {split!r}: expected one of {', '.join(SPLIT_IDS)}")
    return SPLIT_IDS[split]


def sample_name(index: int, seed: int) -> str:
    return f"synth_s{seed}_{index:06d}"


def render(index: int, seed: int = 0, split: str = "train",
           config: SyntheticNightConfig | None = None) -> SyntheticSample:
    """Render sample ``index`` of (``seed``, ``split``) with all its extras."""
    cfg = config or SyntheticNightConfig()
    index, seed = int(index), int(seed)
    if index < 0 or seed < 0:
        raise ValueError(f"index and seed must be non-negative, got {index}, {seed}")
    rng = np.random.default_rng([seed, _split_id(split), index])
    sc = _layout(rng, cfg)
    cam = _camera_rays(cfg)
    s, pid, face = _cast(cam, sc)
    sparse = _lidar(rng, cfg, sc)
    depth = s
    valid = depth <= cfg.max_range
    mask, m = _gt_mask(cfg)
    du, dv = (int(t) for t in rng.integers(0, 2 * m + 1, 2))
    gmask = mask[dv:dv + cfg.height, du:du + cfg.width] & valid
    gt = np.where(gmask, depth, np.float32(0)).astype(np.float32)
    rgb, day, mat, luv = _shade(rng, cfg, sc, cam, s, pid, face)
    return SyntheticSample(rgb=rgb, day_rgb=day, sparse=sparse[..., None], gt=gt[..., None],
                           depth=depth, material=mat, lights_uv=luv, name=sample_name(index, seed))


def generate(index: int, seed: int = 0, split: str = "train",
             config: SyntheticNightConfig | None = None) -> dict:
    """Sample ``index`` of (``seed``, ``split``) as a dict. Deterministic.

    ``rgb`` (night) and ``day_rgb``: uint8 (H, W, 3); ``gray``: float32 (H, W, 1),
    ``depth_io.gray_of(rgb)``; ``sparse`` and ``gt``: float32 (H, W, 1) metres, 0 = no
    depth; ``name``: ``synth_s{seed}_{index:06d}``.
    """
    return render(index, seed, split, config).example()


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


def _shade(rng, cfg: SyntheticNightConfig, sc: _Scene, cam: _Rays, s, pid, face):
    H, W = s.shape
    env = sc.env
    h = cfg.camera_height
    f32 = np.float32
    sky = pid == 0
    ss = s.copy()
    ss[sky] = 1e4
    Px = ss * cam.dx[None, :]
    Py = ss * cam.dy[:, None]
    Pz = ss
    N = np.empty((3, H, W), f32)
    for c in range(3):
        cv2.LUT(face, _NORMAL_LUTS[c], dst=N[c])
    mat = cv2.LUT(pid, sc.mat_lut)
    alb = np.empty((3, H, W), f32)
    for c in range(3):
        cv2.LUT(pid, sc.col_lut[c], dst=alb[c])
    amul = np.ones((H, W), f32)  # texture multiplier of the albedo
    pidf, facef, matf = pid.ravel(), face.ravel(), mat.ravel()
    Pxf, Pyf, Pzf = Px.ravel(), Py.ravel(), Pz.ravel()
    albf, Nf, amulf = alb.reshape(3, -1), N.reshape(3, -1), amul.reshape(-1)
    emis_idx, emis_val = [], []  # night emission, scattered at the end

    # Curved normals.
    for code in (FACE_CYLINDER, FACE_SPHERE):
        idx = np.flatnonzero(facef == code)
        if idx.size == 0:
            continue
        g = sc.geo[pidf[idx]]
        if code == FACE_CYLINDER:
            nx, ny, nz = Pxf[idx] - g[:, 0], np.zeros(idx.size, f32), Pzf[idx] - g[:, 1]
        else:
            nx, ny, nz = Pxf[idx] - g[:, 0], Pyf[idx] - g[:, 1], Pzf[idx] - g[:, 2]
        inv = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz + f32(1e-12))
        Nf[0, idx], Nf[1, idx], Nf[2, idx] = nx * inv, ny * inv, nz * inv

    # Road: asphalt texture and markings.
    idx = np.flatnonzero(matf == ROAD)
    if idx.size:
        x, z = Pxf[idx], Pzf[idx]
        t = _tex(z * f32(25.0), x * f32(25.0))
        t += _tex(z * f32(0.7) + f32(91.0), x * f32(0.7) + f32(17.0))
        t *= f32(0.3)
        t += f32(0.7)
        amulf[idx] = t
        for mk in sc.marks:
            if mk[0] == "zebra":
                _, z0, zl, xl, xr = mk
                sel = np.flatnonzero((z >= z0) & (z < z0 + zl) & (x > xl + 0.5) & (x < xr - 0.5))
                sel = sel[(np.floor(x[sel] / f32(0.6)).astype(np.int64) & 1) == 0]
                albf[:, idx[sel]] = np.array([0.72, 0.72, 0.7], f32)[:, None]
                continue
            xc, w, dash, period, phase, col = mk
            sel = np.flatnonzero(np.abs(x - f32(xc)) < f32(w / 2))
            if dash < period:
                zz = z[sel] + f32(phase)
                sel = sel[(zz - np.floor(zz / f32(period)) * f32(period)) < f32(dash)]
            albf[:, idx[sel]] = col.astype(f32)[:, None]

    # Sidewalks: kerb stones, paving joints, verge beyond the sidewalk.
    idx = np.flatnonzero(matf == SIDEWALK)
    if idx.size:
        p = sc.par32[pidf[idx]]
        x, z = Pxf[idx], Pzf[idx]
        d = (x - p[:, 0]) * p[:, 1]
        top = facef[idx] == 2
        fu = d / p[:, 3]
        fz = z / p[:, 3]
        joint = ((fu - np.floor(fu)) < 0.06) | ((fz - np.floor(fz)) < 0.06)
        t = _tex(z * f32(20.0), x * f32(20.0))
        k = (f32(0.8) + f32(0.4) * t) * np.where(joint, f32(0.6), f32(1.0))
        kerb = (d < 0.3) | ~top
        k[kerb] = f32(1.3)
        amulf[idx] = k
        verge = np.flatnonzero(top & (d > p[:, 2]))
        if verge.size:
            vi = idx[verge]
            tv = _tex(z[verge] * f32(6.0) + f32(33), x[verge] * f32(6.0))
            albf[:, vi] = np.array([0.06, 0.09, 0.045], f32)[:, None]
            amulf[vi] = f32(0.6) + f32(0.8) * tv

    # Facades: a window grid, some windows lit (night emission).
    idx = np.flatnonzero(matf == FACADE)
    if idx.size:
        pids = pidf[idx].astype(np.intp)
        par = sc.par32T
        x, y, z = Pxf[idx], Pyf[idx], Pzf[idx]
        fc = facef[idx]
        hc = x + z
        hc -= par[8].take(pids)
        # Distance to the nearest vertical edge along the face (one of the two terms is 0).
        edge = np.minimum(z - par[9].take(pids), par[10].take(pids) - z)
        edge += np.minimum(x - par[11].take(pids), par[12].take(pids) - x)
        hg = f32(h) - y
        fu = hc / par[0].take(pids)
        ci = np.floor(fu)
        fu -= ci
        fv = hg / par[1].take(pids)
        ri = np.floor(fv)
        fv -= ri
        shop = (ri == 0) & (par[6].take(pids) > 0)
        ww = par[2].take(pids)
        wh = par[3].take(pids)
        ww[shop] = f32(0.85)
        wh[shop] = f32(0.7)
        win = (np.abs(fu - f32(0.5)) * 2 < ww) & (np.abs(fv - f32(0.55)) * 2 < wh)
        win &= (ri >= 1) | shop
        win &= (hg < par[7].take(pids) - f32(0.7)) & (edge > f32(0.4)) & (fc != 3)
        t = _tex(hc * f32(8.0), hg * f32(8.0))
        t *= f32(0.3)
        t += f32(0.85)
        t[fv < 0.05] *= f32(0.75)
        amulf[idx] = t
        wi = np.flatnonzero(win)
        if wi.size:
            gi = idx[wi]
            albf[:, gi] = np.array([0.09, 0.10, 0.12], f32)[:, None]
            amulf[gi] = f32(0.8) + f32(0.4) * fv[wi]
            pw = pids[wi]
            hsh = _hash(par[5].take(pw), ci[wi], ri[wi], fc[wi])
            lit = _unit(hsh) < np.where(shop[wi], f32(0.6), par[4].take(pw))
            li = np.flatnonzero(lit)
            if li.size:
                h2 = _hash(hsh[li], 7)
                kind = _unit(h2)
                bright = f32(0.08) + f32(0.5) * _unit(_hash(h2, 3)) ** 2
                warm = np.array([1.0, 0.7, 0.38], f32)
                cool = np.array([0.8, 0.88, 1.0], f32)
                tv = np.array([0.45, 0.6, 1.0], f32)
                colr = np.where((kind < 0.9)[:, None], cool, tv)
                colr = np.where((kind < 0.65)[:, None], warm, colr)
                shade = bright * (f32(0.7) + f32(0.3) * fv[wi][li])
                shade[shop[wi][li]] *= f32(3.0)
                emis_idx.append(gi[li])
                emis_val.append((colr * shade[:, None]).T)

    # Cars: head/taillight patches on the face towards the camera.
    idx = np.flatnonzero((matf == CAR) & (facef == 4))
    if idx.size:
        p = sc.par32[pidf[idx]]
        ax = np.abs(Pxf[idx] - p[:, 1])
        y = Pyf[idx]
        patch = (ax > p[:, 2] - 0.42) & (ax < p[:, 2] - 0.08) & (y > p[:, 3]) & (y < p[:, 3] + 0.18)
        screen = (p[:, 4] > 0) & (ax < p[:, 2] - 0.12) & (y > p[:, 5] + 0.15) & (y < p[:, 5] + 0.8)
        albf[:, idx[screen]] = np.array([0.07, 0.08, 0.09], f32)[:, None]  # a van's windscreen
        head = idx[patch & (p[:, 0] == 1)]
        tail = idx[patch & (p[:, 0] == 2)]
        off = idx[patch & (p[:, 0] == 0)]
        albf[:, np.concatenate([head, off])] = np.array([0.7, 0.7, 0.7], f32)[:, None]
        albf[:, tail] = np.array([0.5, 0.04, 0.03], f32)[:, None]
        emis_idx += [head, tail]
        emis_val += [np.broadcast_to(np.array([60.0, 58.0, 54.0], f32)[:, None], (3, head.size)),
                     np.broadcast_to(np.array([5.0, 0.3, 0.1], f32)[:, None], (3, tail.size))]

    # Lamp heads glow on their underside; foliage texture.
    idx = np.flatnonzero((matf == LAMP) & (facef == 3))
    if idx.size:
        emis_idx.append(idx)
        emis_val.append(sc.emit[:, pidf[idx]])
    idx = np.flatnonzero(matf == FOLIAGE)
    if idx.size:
        x, y, z = Pxf[idx], Pyf[idx], Pzf[idx]
        t = _tex(x * f32(9.0) + y * f32(5.0), z * f32(9.0) - y * f32(4.0))
        amulf[idx] = f32(0.5) + t
    alb *= amul[None]

    # ---- night: ambient + point lights + emission + sky + glare, then the sensor
    Nx, Ny, Nz = N[0], N[1], N[2]
    hemi = Ny * f32(-0.4)
    hemi += f32(0.6)
    E = np.empty((3, H, W), f32)
    for c in range(3):
        np.multiply(hemi, f32(env["ambient"][c]), out=E[c])
    if len(sc.light_pos):
        _accumulate_lights(E, sc, cam, Px, Py, Pz, Nx, Ny, Nz, s, sky)
    rad = E
    rad *= alb
    radf = rad.reshape(3, -1)
    for i, v in zip(emis_idx, emis_val):
        if i.size:
            radf[:, i] += v
    elev = np.maximum(-cam.dy, 0)
    glow = np.exp(-elev / 0.15).astype(f32)
    zen = env["sky_zenith"].astype(f32)[:, None]
    skyrow = zen + (env["sky_glow"].astype(f32)[:, None] - zen) * glow[None]
    np.copyto(rad, skyrow[:, :, None], where=sky[None])
    luv = _glare(rad, cfg, sc, s)
    # Partial auto-exposure: pull the mean brightness (sqrt of the clipped linear value, on a
    # subsample) 70 % of the way (in log) towards a dark target; more exposure means more gain,
    # hence more noise.
    k0 = env["night_exposure"]
    sub = np.minimum(rad[1, ::4, ::4] * f32(k0), f32(1.0))
    m0 = float(np.sqrt(sub).mean())
    k = k0 * float(np.clip((env["night_target"] / max(m0, 1e-4)) ** (2 * 0.7), 0.25, 4.0))
    vig = _vignette(cfg) * f32(-env["vignette"])
    vig += f32(1.0)
    vig *= f32(k)
    rad *= vig[None]
    gain = env["gain"] * max(1.0, k)
    sd = rad * f32(cfg.shot_noise * gain)
    sd += f32((cfg.read_noise * gain) ** 2)
    np.sqrt(sd, out=sd)
    sd *= _noise(rng, rad.size).reshape(rad.shape)
    rad += sd
    night = _tonemap(rad)

    # ---- day: sun (Lambert) + hemispherical sky, automatic exposure, mild noise
    sun = env["sun"]
    nds = Nx * f32(-sun[0])
    nds += Ny * f32(-sun[1])
    nds += Nz * f32(-sun[2])
    np.maximum(nds, 0, out=nds)
    radd = np.empty((3, H, W), f32)
    for c in range(3):
        np.multiply(nds, f32(env["sun_rgb"][c]), out=radd[c])
        radd[c] += hemi * f32(env["sky_rgb"][c])
    radd *= alb
    dz = env["day_zenith"].astype(f32)[:, None]
    dglow = np.exp(-elev / 0.35).astype(f32)[None]
    dskyrow = dz + (env["day_horizon"].astype(f32)[:, None] - dz) * dglow
    np.copyto(radd, dskyrow[:, :, None], where=sky[None])
    mean = float(radd[1, ::4, ::4].mean())
    radd *= f32(env["day_target"] / max(mean, 1e-6))
    radd += _noise(rng, radd.size).reshape(radd.shape) * f32(cfg.day_noise)
    day = _tonemap(radd)
    return night, day, mat, luv


_TILE = 16


def _tile_reduce(a: np.ndarray, op, fill: float) -> np.ndarray:
    """``op`` (np.minimum / np.maximum) over the 16x16 tiles of a (H, W) array."""
    H, W = a.shape
    th, tw = -(-H // _TILE), -(-W // _TILE)
    if (th * _TILE, tw * _TILE) != (H, W):
        a = np.pad(a, ((0, th * _TILE - H), (0, tw * _TILE - W)), constant_values=fill)
    r = op.reduce(a.reshape(th, _TILE, tw * _TILE), axis=1)
    out = r[:, 0::_TILE].copy()
    for k in range(1, _TILE):
        op(out, r[:, k::_TILE], out=out)
    return out


def _tile_bounds(cam: _Rays, s: np.ndarray, sky: np.ndarray):
    """Per 16x16 tile, a bounding box of its visible surface points: lo, hi (3, tiles_y, tiles_x).

    From the tile's depth range and its rays (P = s * (dx, dy, 1)); an all-sky tile is
    empty (lo > hi).
    """
    smin = _tile_reduce(s, np.minimum, np.inf)
    s0 = s.copy()
    s0[sky] = 0.0
    smax = _tile_reduce(s0, np.maximum, 0.0)
    smin = np.minimum(smin, 1e6)
    th, tw = smin.shape
    cols = np.arange(tw) * _TILE
    rows = np.arange(th) * _TILE
    H, W = s.shape
    dxa, dxb = cam.dx[cols][None, :], cam.dx[np.minimum(cols + _TILE - 1, W - 1)][None, :]
    dya, dyb = cam.dy[rows][:, None], cam.dy[np.minimum(rows + _TILE - 1, H - 1)][:, None]
    lo = np.stack([np.minimum(smin * dxa, smax * dxa), np.minimum(smin * dya, smax * dya), smin])
    hi = np.stack([np.maximum(smin * dxb, smax * dxb), np.maximum(smin * dyb, smax * dyb), smax])
    return lo, hi


def _accumulate_lights(E, sc: _Scene, cam: _Rays, Px, Py, Pz, Nx, Ny, Nz, s, sky):
    """E += each light's Lambertian inverse-square irradiance, inside its screen window.

    A light's window is its sphere of influence projected on the screen,
    narrowed to the rectangle of 16x16 tiles whose surface points can lie in
    that sphere (and below the light, for lamps aimed down).
    """
    f32 = np.float32
    H, W = Px.shape
    lo = sc.light_pos - sc.light_radius[:, None]
    hi = sc.light_pos + sc.light_radius[:, None]
    r0, r1, c0, c1, ok = cam.windows(lo, hi)
    todo = np.flatnonzero(ok)
    if todo.size == 0:
        return
    tlo, thi = _tile_bounds(cam, s, sky)
    scratch = np.empty((7, H * W), f32)
    for i in todo:
        L = sc.light_pos[i]
        R = sc.light_radius[i]
        gap = np.maximum(np.maximum(tlo - L[:, None, None], L[:, None, None] - thi), 0)
        near = (gap * gap).sum(0) < R * R
        co, ci = sc.light_cos[i]
        if co >= 0 and sc.light_axis[i][1] == 1:
            near &= thi[1] > L[1]  # nothing above a lamp aimed down
        if not near.any():
            continue
        tr = np.flatnonzero(near.any(1))
        tc = np.flatnonzero(near.any(0))
        a = max(r0[i], tr[0] * _TILE)
        b = min(r1[i], (tr[-1] + 1) * _TILE)
        c = max(c0[i], tc[0] * _TILE)
        d = min(c1[i], (tc[-1] + 1) * _TILE)
        if b <= a or d <= c:
            continue
        if d - c > 0.7 * W:
            c, d = 0, W  # whole rows are faster
        sl = (slice(a, b), slice(c, d))
        shape = (b - a, d - c)
        n = shape[0] * shape[1]
        ex, ey, ez, d2, ndl, tmp, invd = (scratch[k, :n].reshape(shape) for k in range(7))
        lx, ly, lz = (f32(v) for v in L)
        np.subtract(lx, Px[sl], out=ex)
        np.subtract(ly, Py[sl], out=ey)
        np.subtract(lz, Pz[sl], out=ez)
        np.multiply(ex, ex, out=d2)
        np.multiply(ey, ey, out=tmp)
        d2 += tmp
        np.multiply(ez, ez, out=tmp)
        d2 += tmp
        np.multiply(Nx[sl], ex, out=ndl)
        np.multiply(Ny[sl], ey, out=tmp)
        ndl += tmp
        np.multiply(Nz[sl], ez, out=tmp)
        ndl += tmp
        np.maximum(ndl, 0, out=ndl)
        d2 += f32(0.05)
        inv = np.reciprocal(d2, out=d2)      # 1 / d^2
        np.sqrt(inv, out=invd)                # 1 / d
        ndl *= invd                           # cos(theta)
        inv -= f32(1.0 / (R * R + 0.05))      # inverse square reaching 0 at the radius
        np.maximum(inv, 0, out=inv)
        inv *= ndl
        if co > -1.5:  # a cone: a linear ramp from the outer to the inner cosine of the angle
            ax_, ay_, az_ = sc.light_axis[i]
            if ax_ == 0 and az_ == 0:
                np.multiply(ey, invd, out=tmp)
                tmp *= f32(-ay_ / (ci - co))
            else:
                np.multiply(ey, f32(-ay_), out=tmp)
                tmp += ez * f32(-az_)
                if ax_ != 0:
                    tmp += ex * f32(-ax_)
                tmp *= invd
                tmp *= f32(1.0 / (ci - co))
            tmp -= f32(co / (ci - co))
            np.clip(tmp, 0, 1, out=tmp)
            inv *= tmp
        for ch in range(3):
            np.multiply(inv, f32(sc.light_rgb[i, ch]), out=tmp)
            E[ch][sl] += tmp


def _glare(rad: np.ndarray, cfg: SyntheticNightConfig, sc: _Scene, s: np.ndarray) -> np.ndarray:
    """Add lens glare around the visible light sources (in place); return their pixel positions.

    A source of strength I at depth z has apparent brightness A = 200 I / z^2 (in
    units of the sensor's full scale): a Gaussian core of peak A (saturated for
    all but far or weak sources) plus a long Lorentzian tail of peak 0.004 A,
    tapered to zero at the edge of its window. A source is visible when the
    depth buffer at its pixel is not in front of it.
    """
    H, W = s.shape
    if not len(sc.glare_pos):
        return np.zeros((0, 2))
    cx, cy = cfg.principal_point
    f = cfg.focal
    scale = f / 440.0
    f32 = np.float32
    out = []
    for (x, y, z), rgb in zip(sc.glare_pos, sc.glare_rgb):
        if z < 0.5:
            continue
        u, v = cx + f * x / z, cy + f * y / z
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < W and 0 <= iv < H) or s[iv, iu] < z - 0.6:
            continue
        out.append((u, v))
        amp = 200.0 * rgb / (z * z)
        peak = float(amp.max())
        sig_c = (0.8 + min(2.5, 0.3 * math.sqrt(peak))) * scale
        sig_t = (4.0 + min(12.0, 1.5 * math.sqrt(peak))) * scale
        rw = int(min(160 * scale, max(3 * sig_c, 6 * sig_t)))
        v0, v1, u0, u1 = max(iv - rw, 0), min(iv + rw + 1, H), max(iu - rw, 0), min(iu + rw + 1, W)
        if v1 <= v0 or u1 <= u0:
            continue
        dv2 = ((np.arange(v0, v1, dtype=f32) - f32(v)) ** 2)[:, None]
        du2 = ((np.arange(u0, u1, dtype=f32) - f32(u)) ** 2)[None, :]
        r2 = dv2 + du2
        taper = np.maximum(f32(1.0) - r2 * f32(1.0 / rw ** 2), 0)
        taper *= taper
        prof = f32(0.004) * taper / (f32(1.0) + r2 * f32(1.0 / sig_t ** 2))
        prof += np.exp(r2 * f32(-0.5 / sig_c ** 2))
        for c in range(3):
            rad[c, v0:v1, u0:u1] += prof * f32(amp[c])
    return np.array(out, np.float64).reshape(-1, 2)


# --------------------------------------------------------------------------- data source


class SyntheticNightSource:
    """``num`` synthetic samples of (``seed``, ``split``): a grain ``RandomAccessDataSource``.

    Only ``__len__`` and ``__getitem__``; picklable (it holds plain values), so
    grain workers can render their own records.
    """

    def __init__(self, num: int, seed: int = 0, split: str = "train",
                 config: SyntheticNightConfig | None = None):
        if int(num) < 0:
            raise ValueError(f"num must be non-negative, got {num}")
        _split_id(split)
        self.num = int(num)
        self.seed = int(seed)
        self.split = split
        self.config = config or SyntheticNightConfig()

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, index) -> dict:
        i = int(index)
        if i < 0:
            i += self.num
        if not 0 <= i < self.num:
            raise IndexError(f"index {index} out of range for {self.num} synthetic samples")
        return generate(i, self.seed, self.split, self.config)

    def __repr__(self) -> str:
        c = self.config
        return (f"SyntheticNightSource(num={self.num}, seed={self.seed}, split={self.split!r}, "
                f"size={c.width}x{c.height})")


# --------------------------------------------------------------------------- preview and CLI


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


def write_dataset(out: str | Path, num: int, split: str = "train", seed: int = 0,
                  config: SyntheticNightConfig | None = None, start: int = 0, preview: int = 4,
                  log=print) -> Path:
    """Write samples start..start+num-1 in the KITTI depth-completion layout under ``out/split``."""
    cfg = config or SyntheticNightConfig()
    _split_id(split)
    root = Path(out) / split
    kept = []
    t0 = time.perf_counter()
    every = max(1, num // 20)
    for k in range(num):
        ex = generate(start + k, seed, split, cfg)
        name = ex["name"]
        write_rgb(root / "image" / f"{name}.png", ex["rgb"])
        write_rgb(root / "day" / f"{name}.png", ex["day_rgb"])
        write_depth(root / "velodyne_raw" / f"{name}.png", ex["sparse"])
        write_depth(root / "groundtruth" / f"{name}.png", ex["gt"])
        if len(kept) < preview:
            kept.append(ex)
        if (k + 1) % every == 0 or k + 1 == num:
            dt = time.perf_counter() - t0
            log(f"[{split}] {k + 1}/{num} samples, {(k + 1) / dt:.1f} samples/s")
    root.mkdir(parents=True, exist_ok=True)
    meta = {"generator": "ldc_jax.data.synthetic", "seed": seed, "split": split, "start": start,
            "num": num, "config": dataclasses.asdict(cfg), "K": cfg.intrinsics().tolist(),
            "depth_png_scale": 256.0}
    (root / "synthetic.json").write_text(json.dumps(meta, indent=2))
    if kept:
        write_rgb(root / "preview.png", preview_grid(kept, cfg.max_range))
    return root


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m ldc_jax.data.synthetic",
        description="Write synthetic night street scenes in the KITTI depth-completion layout: "
                    "DIR/<split>/{image,day,velodyne_raw,groundtruth}/<name>.png and preview.png.")
    ap.add_argument("--out", required=True, help="output folder DIR")
    ap.add_argument("--num", type=int, required=True, help="number of samples")
    ap.add_argument("--split", default="train", choices=sorted(SPLIT_IDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first sample index")
    ap.add_argument("--height", type=int, default=SyntheticNightConfig.height)
    ap.add_argument("--width", type=int, default=SyntheticNightConfig.width)
    ap.add_argument("--focal", type=float, default=None,
                    help="focal length in pixels (default: 440 at width 576, scaled with it)")
    ap.add_argument("--preview", type=int, default=4, help="samples in preview.png (0: none)")
    args = ap.parse_args(argv)
    if args.num < 0:
        ap.error("--num must be non-negative")
    try:
        extra = {} if args.focal is None else {"focal": args.focal}
        cfg = SyntheticNightConfig.for_size(args.height, args.width, **extra)
        root = write_dataset(args.out, args.num, args.split, args.seed, cfg, args.start,
                             args.preview)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.num} samples to {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
