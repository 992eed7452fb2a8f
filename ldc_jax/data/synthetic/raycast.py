"""Analytic ray casting: the separable ray bundle ``_Rays`` (with the conservative screen
windows of axis-aligned boxes), the face codes of the z-buffer and their normals, and
``_cast``, which intersects a bundle with the boxes, vertical cylinders and spheres of a
``_Scene``, each inside its window, and keeps the nearest hit of every ray, its
primitive id and the face it entered by; nothing loops over pixels.
"""

from __future__ import annotations

import numpy as np

from ldc_jax.data.synthetic.scene import _Scene

# Face codes of the z-buffer: the axis and sign of the normal of the face a ray entered by.
_NORMALS = np.array(
    [[-1, 1, 0, 0, 0, 0, 0, 0], [0, 0, -1, 1, 0, 0, 0, 0], [0, 0, 0, 0, -1, 1, 0, 0]], np.float32
)
FACE_CYLINDER, FACE_SPHERE = 6, 7
_NORMAL_LUTS = np.zeros((3, 256), np.float32)
_NORMAL_LUTS[:, :8] = _NORMALS


_EPS = 1e-3


class _Rays:
    """A separable ray bundle: ray (r, c) is ``o + s * (dx[c], dy[r], dz[c])``, dz > 0.

    ``dx / dz`` increases with c and ``dy`` with r, so the window of rows and
    columns that can hit an axis-aligned box is two binary searches. A camera
    bundle turned by ``yaw`` (radians, about the y axis: rotating +z towards +x)
    is still separable, and its ray parameter is still the camera's depth.
    """

    def __init__(self, origin, dx, dy, dz, yaw: float = 0.0):
        self.o = tuple(float(t) for t in origin)
        self.yaw = float(yaw)
        self.dx = np.asarray(dx, np.float32)
        self.dy = np.asarray(dy, np.float32)
        self.dz = np.asarray(dz, np.float32)
        self.key = self.dx.astype(np.float64) / self.dz
        self.dy64 = self.dy.astype(np.float64)
        self.dz_min = float(self.dz.min())
        self.dz_max = float(self.dz.max())

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) in the frame of a camera bundle (x right, y down, z forward)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        d = np.asarray(points, np.float64) - np.asarray(self.o)
        return np.stack([c * d[:, 0] - s * d[:, 2], d[:, 1], s * d[:, 0] + c * d[:, 2]], 1)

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
