"""Shading of one cast camera view into the night and day images: a fixed value-noise
texture and an integer hash for the procedural materials (asphalt and lane markings,
paving and kerbs, facade window grids with lit windows, head/taillight patches, lamp
heads, foliage), then in ``_shade`` the night rendering (ambient, point lights,
emission, sky glow, glare, partial auto-exposure, vignetting and sensor noise) and the
day rendering (sun, hemispherical sky, automatic exposure, mild noise) of the same
surfaces.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.lights import _accumulate_lights, _glare
from ldc_jax.data.synthetic.pitch import PitchWarp
from ldc_jax.data.synthetic.raycast import _NORMAL_LUTS, FACE_CYLINDER, FACE_SPHERE, _Rays
from ldc_jax.data.synthetic.scene import CAR, FACADE, FOLIAGE, LAMP, ROAD, SIDEWALK, _Scene
from ldc_jax.data.synthetic.sensor import _noise, _tonemap, _vignette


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


def _shade(rng, cfg: SyntheticNightConfig, sc: _Scene, cam: _Rays, s, pid, face,
           exposure: tuple[float, float] | None = None, warp: PitchWarp | None = None):
    """Night and day images (uint8 (H, W, 3)), materials, glare positions and the
    (night, day) exposure used: the auto-exposure of this view, or ``exposure`` when
    given (a clip locks its first frame's).

    With ``warp`` (a pitched camera: ``cfg`` and ``cam`` are its level canvas), the linear
    radiance and the materials are resampled to ``warp.cfg``'s pixels before exposure,
    vignetting, noise and the tone map; the glare positions stay in canvas pixels."""
    H, W = s.shape
    env = sc.env
    h = cfg.camera_height
    f32 = np.float32
    sky = pid == 0
    ss = s.copy()
    ss[sky] = 1e4
    ox, oy, oz = (f32(t) for t in cam.o)
    Px = ss * cam.dx[None, :] + ox
    Py = ss * cam.dy[:, None] + oy
    Pz = ss * cam.dz[None, :] + oz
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
    luv = _glare(rad, cfg, sc, s, cam)
    sensor = cfg
    if warp is not None:
        rad, mat, sensor = warp.linear(rad), warp.nearest(mat), warp.cfg
    if cfg.darkness:
        rad *= f32(2.0 ** -cfg.darkness)
    # Partial auto-exposure: pull the mean brightness (sqrt of the clipped linear value, on a
    # subsample) 70 % of the way (in log) towards a dark target; more exposure means more gain,
    # hence more noise.
    k0 = env["night_exposure"]
    sub = np.minimum(rad[1, ::4, ::4] * f32(k0), f32(1.0))
    m0 = float(np.sqrt(sub).mean())
    k = k0 * float(np.clip((env["night_target"] / max(m0, 1e-4)) ** (2 * 0.7), 0.25, 4.0))
    if exposure is not None:
        k = exposure[0]
    vig = _vignette(sensor) * f32(-env["vignette"])
    vig += f32(1.0)
    vig *= f32(k)
    rad *= vig[None]
    gain = env["gain"] * max(1.0, k)
    sd = rad * f32(sensor.shot_noise * gain)
    sd += f32((sensor.read_noise * gain) ** 2)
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
    if warp is not None:
        radd = warp.linear(radd)
    mean = float(radd[1, ::4, ::4].mean())
    kd = env["day_target"] / max(mean, 1e-6) if exposure is None else exposure[1]
    radd *= f32(kd)
    radd += _noise(rng, radd.size).reshape(radd.shape) * f32(sensor.day_noise)
    day = _tonemap(radd)
    return night, day, mat, luv, (k, kd)
