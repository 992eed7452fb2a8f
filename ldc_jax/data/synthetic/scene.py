"""Scene layout of the synthetic night streets: the material ids, ``_Builder``, which
collects boxes, vertical cylinders, spheres, point lights, glare sources and lane
markings and packs them into the arrays of a ``_Scene``, the random lighting and
exposure environment of a sample, and ``_layout``, which draws one street (road and
markings, sidewalks, buildings, cars, street lamps, trees and clutter) from a sample's
random generator.
"""

from __future__ import annotations

import math

import numpy as np

from ldc_jax.data.synthetic.config import SyntheticNightConfig

# Materials.
SKY, ROAD, SIDEWALK, FACADE, CAR, GLASS, TYRE, METAL, LAMP, TRUNK, FOLIAGE, CLUTTER = range(12)


_ZFAR = 1000.0  # the ground ends here (beyond: sky)
_NPAR = 14
_MAX_PRIMS = 255  # primitive ids are uint8 (cv2.LUT gathers)


class _Scene:
    """Primitives and lights of one layout, as arrays (built by ``_Builder``).

    ``box_group``, ``light_group`` and ``glare_group`` name the car each box, light and
    glare source belongs to (0: none) and ``group_lane`` that car's lane direction (+1
    with the ego car, -1 oncoming, 0 parked; index 0 unused), so that a clip can move
    the cars; ``ego_light`` is the index of the ego car's headlight cone (-1: none).
    """


class _Builder:
    def __init__(self):
        self.prims: list[tuple] = []
        self.lights: list[tuple] = []
        self.glare: list[tuple] = []
        self.marks: list[tuple] = []
        self.group = 0  # the car being built (0: none)
        self.group_lane = [0]
        self.ego_light = -1

    def begin_car(self, lane: int) -> None:
        self.group = len(self.group_lane)
        self.group_lane.append(lane)

    def end_car(self) -> None:
        self.group = 0

    def _add(self, kind, geom, mat, col, par, emit):
        p = np.zeros(_NPAR)
        p[: len(par)] = par
        self.prims.append((kind, np.asarray(geom, np.float64), mat, np.asarray(col, np.float64), p,
                           np.asarray(emit, np.float64), self.group))

    def box(self, x0, x1, y0, y1, z0, z1, mat, col, par=(), emit=(0, 0, 0)):
        self._add(0, (x0, y0, z0, x1, y1, z1), mat, col, par, emit)

    def cyl(self, cx, cz, r, y0, y1, mat, col, par=()):
        self._add(1, (cx, cz, r, y0, y1), mat, col, par, (0, 0, 0))

    def sph(self, cx, cy, cz, r, mat, col, par=()):
        self._add(2, (cx, cy, cz, r), mat, col, par, (0, 0, 0))

    def light(self, pos, rgb, radius, axis=(0, 0, 1), cos_outer=-2.0, cos_inner=-1.0):
        a = np.asarray(axis, np.float64)
        self.lights.append((pos, rgb, radius, a / np.linalg.norm(a), cos_outer, cos_inner,
                            self.group))

    def flare(self, pos, rgb):
        self.glare.append((pos, rgb, self.group))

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
        for i, (kind, g, mat, col, par, emit, _) in enumerate(prims, start=1):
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
        sc.box_group = np.array([p[6] for p in prims[:nb]], np.int64)
        nl = len(self.lights)
        sc.light_pos = np.array([lt[0] for lt in self.lights], np.float64).reshape(nl, 3)
        sc.light_rgb = np.array([lt[1] for lt in self.lights], np.float64).reshape(nl, 3)
        sc.light_radius = np.array([lt[2] for lt in self.lights], np.float64)
        sc.light_axis = np.array([lt[3] for lt in self.lights], np.float64).reshape(nl, 3)
        sc.light_cos = np.array([(lt[4], lt[5]) for lt in self.lights], np.float64).reshape(nl, 2)
        sc.light_group = np.array([lt[6] for lt in self.lights], np.int64)
        sc.ego_light = self.ego_light
        ng = len(self.glare)
        sc.glare_pos = np.array([g[0] for g in self.glare], np.float64).reshape(ng, 3)
        sc.glare_rgb = np.array([g[1] for g in self.glare], np.float64).reshape(ng, 3)
        sc.glare_group = np.array([g[2] for g in self.glare], np.int64)
        sc.group_lane = np.array(self.group_lane, np.int64)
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


def _car(b: _Builder, rng, h, cx, z0, facing_camera_lights, van=False, lane=0):
    """A car: body, cabin (glass), two axle boxes; lights 1: headlights, 2: taillights, 0: off;
    ``lane`` its direction of travel (+1 with the ego car, -1 oncoming, 0 parked)."""
    b.begin_car(lane)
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
    b.end_car()


def _layout(rng: np.random.Generator, cfg: SyntheticNightConfig) -> _Scene:
    h = cfg.camera_height
    b = _Builder()
    env = _environment(rng)
    asphalt = rng.uniform(0.07, 0.13)
    b.box(-1e4, 1e4, h, h + 1.0, -1e4, _ZFAR, ROAD, (asphalt * 1.02, asphalt, asphalt * 0.98))

    # Ego headlights: a wide cone ahead and slightly down.
    if rng.random() < 0.9:
        b.ego_light = len(b.lights)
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
    def lane_cars(xc, z_lo, z_hi, lights, nmax, lane):
        n = int(rng.integers(0, nmax + 1))
        zs = np.sort(rng.uniform(z_lo, z_hi, n))
        last = -1e9
        for zc in zs:
            if zc - last < 8.0:
                continue
            last = zc
            _car(b, rng, h, xc + rng.uniform(-0.3, 0.3), zc, lights, van=rng.random() < 0.12,
                 lane=lane)

    for i, xc in enumerate(lanes_own):
        lane_cars(xc, 7.0 if i == k else 4.0, 70.0, 2, 2, 1)
    for xc in lanes_on:
        lane_cars(xc, 4.0, 80.0, 1 if rng.random() < 0.95 else 0, 2, -1)
    for side, p, edge in ((-1, park[0], x_left), (1, park[1], x_right)):
        if p > 0 and rng.random() < 0.8:
            lane_cars(edge - side * p / 2, 2.0, 50.0, 0, 4, 0)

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
