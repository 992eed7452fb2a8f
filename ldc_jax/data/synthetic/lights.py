"""Night lighting by point sources: ``_accumulate_lights`` adds each light's Lambertian
inverse-square irradiance (reaching zero at a finite radius, optionally in a cone)
inside its screen window, narrowed to the 16x16 tiles whose depth range can reach it,
and ``_glare`` adds the lens glare halos around the light sources visible on screen.
"""

from __future__ import annotations

import math

import numpy as np

from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.raycast import _Rays
from ldc_jax.data.synthetic.scene import _Scene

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

    From the tile's depth range and its rays (P = o + s * (dx, dy, dz), each
    component monotonic across a tile, so its extremes are at the corners); an
    all-sky tile is empty (lo > hi).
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
    last_c, last_r = np.minimum(cols + _TILE - 1, W - 1), np.minimum(rows + _TILE - 1, H - 1)
    lo, hi = [], []
    for k, (d, a, b) in enumerate(((cam.dx, cols, last_c), (cam.dy, rows, last_r),
                                   (cam.dz, cols, last_c))):
        da, db = (d[a][None, :], d[b][None, :]) if k != 1 else (d[a][:, None], d[b][:, None])
        corners = [smin * da, smax * da, smin * db, smax * db]
        lo.append(np.minimum.reduce(corners) + cam.o[k])
        hi.append(np.maximum.reduce(corners) + cam.o[k])
    lo, hi = np.stack(lo), np.stack(hi)
    empty = smax < smin
    lo[:, empty], hi[:, empty] = np.inf, -np.inf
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


def _glare(rad: np.ndarray, cfg: SyntheticNightConfig, sc: _Scene, s: np.ndarray,
           cam: _Rays) -> np.ndarray:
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
    for (x, y, z), rgb in zip(cam.to_camera(sc.glare_pos), sc.glare_rgb):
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
        rw = max(1, int(min(160 * scale, max(3 * sig_c, 6 * sig_t))))  # >= 1: tiny images have glare too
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
