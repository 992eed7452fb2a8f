"""A KITTI raw calibration and Velodyne sweeps built with known geometry, for the tests of
``predict --velodyne`` and of the ``kitti_raw`` reader: a point placed at pixel (u, v) with
depth d in rectified camera 2 is written in the Velodyne frame by the inverse of
``P_rect_02 @ R_rect_00 @ [R | T]``, written out step by step."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ldc_jax.data import image_io

H, W = 40, 70  # not multiples of 16: the model pads and crops back

# Rectified camera 2: K [I | b], b the offset from camera 0 (metres).
K = np.array([[52.0, 0.0, 34.5], [0.0, 51.0, 19.25], [0.0, 0.0, 1.0]])
B = np.array([0.06, -0.002, 0.003])
P_RECT_02 = np.c_[K, K @ B]


def _rotation(axis: int, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = [k for k in range(3) if k != axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


# Rectification turns camera 0 by 3 degrees (2.7 px at this focal length: leaving it out moves every point).
R_RECT_00 = _rotation(1, 3.0) @ _rotation(0, -1.0)
# Velodyne (x forward, y left, z up) to camera 0 (x right, y down, z forward), slightly off.
R_VELO = _rotation(2, 0.5) @ np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_VELO = np.array([-0.004, -0.076, -0.27])

# Hand-placed points: (column, row, depth in metres in rectified camera 2).
POINTS = [(0, 0, 2.0), (69, 39, 12.5), (34, 19, 40.0), (5, 30, 7.25), (50, 10, 80.0)]
OCCLUDED = (5, 30, 9.0)  # behind (5, 30, 7.25): the nearest wins
OUTSIDE = [(-3, 10, 5.0), (20, 45, 5.0)]  # off the image
BEHIND = (-10.0, 0.0, 0.0)  # a Velodyne-frame point behind camera 2 (x is forward)


def _fmt(a: np.ndarray) -> str:
    return " ".join(f"{x:.12e}" for x in np.ravel(a))


def write_calibration(folder: Path, *, drop: str = "") -> tuple[Path, Path]:
    """KITTI raw's calib_cam_to_cam.txt and calib_velo_to_cam.txt (``drop``: leave that entry out)."""
    c2c_entries = {"R_rect_00": R_RECT_00, "P_rect_00": np.c_[K, np.zeros(3)], "P_rect_02": P_RECT_02}
    v2c_entries = {"R": R_VELO, "T": T_VELO}
    c2c, v2c = folder / "calib_cam_to_cam.txt", folder / "calib_velo_to_cam.txt"
    c2c.write_text("calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
                   + "".join(f"{k}: {_fmt(v)}\n" for k, v in c2c_entries.items() if k != drop))
    v2c.write_text("calib_time: 15-Mar-2012 11:37:16\n"
                   + "".join(f"{k}: {_fmt(v)}\n" for k, v in v2c_entries.items() if k != drop) + "delta_f: 0 0\n")
    return c2c, v2c


def velodyne_from_camera(pixels: list[tuple[float, float, float]]) -> np.ndarray:
    """(u, v, depth) in rectified camera 2 -> (N, 3) Velodyne-frame points, by the inverse of
    ``P_rect_02 @ R_rect_00 @ [R | T]`` written out."""
    uvd = np.asarray(pixels, np.float64)
    cam2 = (np.linalg.inv(K) @ np.c_[uvd[:, :2], np.ones(len(uvd))].T * uvd[:, 2]).T  # rectified camera 2
    rect0 = cam2 - B  # rectified camera 0
    cam0 = rect0 @ R_RECT_00  # R_rect_00^-1 = R_rect_00^T
    return (cam0 - T_VELO) @ R_VELO


def random_pixels(seed: int, n: int, height: int = H, width: int = W) -> list[tuple[int, int, float]]:
    """``n`` distinct pixels, away from the hand-placed ones, each with a depth of 1-60 m."""
    rng = np.random.default_rng(seed)
    taken = {(u, v) for u, v, _ in POINTS}
    flat = [f for f in rng.permutation(height * width) if (f % width, f // width) not in taken][:n]
    return [(int(f % width), int(f // width), float(d)) for f, d in zip(flat, rng.uniform(1.0, 60.0, n), strict=True)]


def write_sweep(path: Path, pixels: list, extra_velo: list | None = None) -> Path:
    """A KITTI ``.bin``: float32 (x, y, z, reflectance) of the points at ``pixels`` (u, v, depth)."""
    xyz = velodyne_from_camera(pixels)
    if extra_velo:
        xyz = np.vstack([xyz, np.asarray(extra_velo, np.float64)])
    refl = np.linspace(0.0, 1.0, len(xyz))
    np.c_[xyz, refl].astype("<f4").tofile(path)
    return path


def write_rgb(path: Path, seed: int, height: int = H, width: int = W) -> Path:
    return image_io.write_rgb(path, np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8))
