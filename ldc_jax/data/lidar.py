"""LiDAR points to sparse depth maps: z-buffered projection, KITTI raw files, scan accumulation.

Conventions (the same as ``ldc_jax.data.synthetic``): camera coordinates are
x right, y down, z forward, metres; the depth of a pixel is the camera-frame
``z`` of its point (not the range); pixel (u, v) has its centre at integer
coordinates, so a point projecting to (u, v) lands in column ``floor(u + 0.5)``
and row ``floor(v + 0.5)``; 0 means no depth. Poses are 4 x 4 homogeneous
matrices ``T_a_b`` mapping points of frame b into frame a (``x_a = T_a_b x_b``);
a 3 x 4 ``[R | t]`` is accepted too.

Point arrays are (N, 3) xyz or (N, 4) xyz + reflectance (KITTI ``.bin``); extra
columns after the third are ignored.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ldc_jax.data.image_io import DataError

KITTI_CAMERA = 2  # the left colour camera, whose images KITTI's depth completion uses


def _points(points) -> np.ndarray:
    """(N, 3) float64 xyz of an (N, 3) or (N, >=4) array."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points must be an (N, 3) or (N, 4) array, got shape {p.shape}")
    return p[:, :3].astype(np.float64, copy=False)


def _pose(T, what: str) -> np.ndarray:
    """A 4 x 4 float64 pose from a 4 x 4 or 3 x 4 matrix."""
    m = np.asarray(T, np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise ValueError(f"{what} must be a 4x4 (or 3x4) matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{what} holds non-finite values")
    return m


def _intrinsics(K) -> np.ndarray:
    k = np.asarray(K, np.float64)
    if k.shape != (3, 3):
        raise ValueError(f"K must be a 3x3 matrix, got shape {k.shape}")
    return k


def transform_points(points, T) -> np.ndarray:
    """Points (N, 3|4) mapped by the pose ``T`` (4 x 4 or 3 x 4): (N, 3) float64."""
    p = _points(points)
    m = _pose(T, "T")
    return p @ m[:3, :3].T + m[:3, 3]


def project_points(points_xyz, K, T_cam_lidar, height: int, width: int, *,
                   max_depth: float | None = None, min_depth: float = 0.0) -> np.ndarray:
    """Project LiDAR points into a camera: an (H, W) float32 sparse depth map in metres.

    ``points_xyz`` (N, 3) or (N, 4) in the LiDAR frame, ``K`` the 3 x 3 camera
    matrix, ``T_cam_lidar`` the pose mapping LiDAR points into the camera.
    Points at or behind the camera (z <= ``min_depth``, and always z <= 0),
    beyond ``max_depth``, non-finite or outside the image are dropped; where
    several points fall on one pixel the nearest wins (a z-buffer:
    deterministic, whatever the order of the points).
    """
    height, width = int(height), int(width)
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    k = _intrinsics(K)
    cam = transform_points(points_xyz, T_cam_lidar)
    z = cam[:, 2]
    keep = np.isfinite(cam).all(axis=1) & (z > max(float(min_depth), 0.0))
    if max_depth is not None:
        keep &= z <= float(max_depth)
    cam, z = cam[keep], z[keep]
    uvw = cam @ k.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u = uvw[:, 0] / uvw[:, 2]
        v = uvw[:, 1] / uvw[:, 2]
    inside = (np.isfinite(u) & np.isfinite(v) & (uvw[:, 2] > 0)
              & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5))
    col = np.floor(u[inside] + 0.5).astype(np.int64)
    row = np.floor(v[inside] + 0.5).astype(np.int64)
    z = z[inside]
    # floor(u + 0.5) <= width - 1 already; the clip only guards float rounding at the edge.
    np.clip(col, 0, width - 1, out=col)
    np.clip(row, 0, height - 1, out=row)
    flat = row * width + col
    out = np.zeros(height * width, np.float32)
    if flat.size:
        order = np.lexsort((z, flat))  # by pixel, then nearest first
        flat_s = flat[order]
        first = np.ones(flat_s.size, bool)
        first[1:] = flat_s[1:] != flat_s[:-1]
        out[flat_s[first]] = z[order][first].astype(np.float32)
    return out.reshape(height, width)


def read_kitti_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI Velodyne scan (``.bin``: float32 x, y, z, reflectance per point): (N, 4) float32."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: velodyne scan does not exist")
    size = path.stat().st_size
    if size % 16:  # np.fromfile would silently drop a trailing partial float
        raise DataError(f"{path}: velodyne scan is {size} bytes, not a multiple of 4 float32 values "
                        f"(16 bytes a point: truncated, or not a KITTI .bin)")
    raw = np.fromfile(path, dtype="<f4")
    return raw.reshape(-1, 4).astype(np.float32, copy=False)


def _read_calib_txt(path: Path) -> dict[str, np.ndarray]:
    """The numeric ``key: v1 v2 ...`` lines of a KITTI calibration file (calib_time skipped)."""
    if not path.is_file():
        raise DataError(f"{path}: calibration file does not exist")
    out: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        key, sep, rest = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array([float(t) for t in rest.split()], np.float64)
        except ValueError:
            continue  # a date or another non-numeric entry
    return out


def _calib_entry(values: dict, key: str, size: int, path: Path) -> np.ndarray:
    if key not in values:
        keys = list(values)
        found = ", ".join(keys[:8]) + (f" and {len(keys) - 8} more" if len(keys) > 8 else "")
        found = found or "no numeric entries"
        raise DataError(f"{path}: no {key} entry (is this a KITTI raw calibration file? it holds {found})")
    v = values[key]
    if v.size != size:
        raise DataError(f"{path}: {key} has {v.size} values, expected {size}")
    return v


def read_kitti_calib(calib_cam_to_cam: str | Path, calib_velo_to_cam: str | Path,
                     cam: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``(K, T_cam_lidar)`` of rectified camera ``cam`` from the KITTI raw calibration files.

    KITTI projects a Velodyne point as ``P_rect_0c @ R_rect_00 @ [R | T] @ x``;
    ``P_rect_0c = K [I | t]`` (the rectified camera's offset from camera 0), so
    ``K = P[:, :3]`` and ``T_cam_lidar = [I | K^-1 P[:, 3]] @ R_rect_00 @ [R | T]``:
    ``project_points(x, K, T)`` then gives exactly KITTI's pixels and the
    rectified camera's depth.
    """
    if cam not in (0, 1, 2, 3):
        raise ValueError(f"cam must be 0..3, got {cam}")
    c2c, v2c = Path(calib_cam_to_cam), Path(calib_velo_to_cam)
    cv, vv = _read_calib_txt(c2c), _read_calib_txt(v2c)
    P = _calib_entry(cv, f"P_rect_0{cam}", 12, c2c).reshape(3, 4)
    R_rect = _calib_entry(cv, "R_rect_00", 9, c2c).reshape(3, 3)
    R = _calib_entry(vv, "R", 9, v2c).reshape(3, 3)
    t = _calib_entry(vv, "T", 3, v2c)
    K = P[:, :3].copy()
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(K, P[:, 3])
    rect = np.eye(4)
    rect[:3, :3] = R_rect
    velo = np.eye(4)
    velo[:3, :3] = R
    velo[:3, 3] = t
    return K, offset @ rect @ velo


def project_sweep(points: np.ndarray, K: np.ndarray, T_cam_lidar: np.ndarray, height: int, width: int, *,
                  source: str | Path) -> np.ndarray:
    """A sweep's points (N, 3|4), LiDAR frame, metres, z-buffered into the camera ``K``
    (3 x 3) posed by ``T_cam_lidar`` (4 x 4): (H, W, 1) float32 metres, 0 = no point.

    ``DataError`` naming ``source`` when no point lands in the ``width`` x ``height`` image.
    """
    depth = project_points(points, K, T_cam_lidar, height, width)
    if not np.any(depth > 0):
        raise DataError(f"{source}: none of its {len(points)} points projects into the {width}x{height} image "
                        f"(do the sweep, the calibration and the image belong together?)")
    return depth[..., None]


def sparse_from_velodyne(velodyne: str | Path, calib_cam_to_cam: str | Path, calib_velo_to_cam: str | Path,
                         height: int, width: int, *, cam: int = KITTI_CAMERA) -> np.ndarray:
    """A KITTI Velodyne sweep as the sparse depth of rectified camera ``cam`` (default 2):
    (H, W, 1) float32 metres.

    ``velodyne`` is a ``.bin`` of float32 (x, y, z, reflectance) per point, metres in
    the Velodyne frame; the calibration files are KITTI raw's ``calib_cam_to_cam.txt``
    (``P_rect_0<cam>``, ``R_rect_00``) and ``calib_velo_to_cam.txt`` (``R``, ``T``). A point
    ``x`` goes to pixel ``P_rect_0<cam> @ R_rect_00 @ [R | T] @ x`` (column ``floor(u + 0.5)``,
    row ``floor(v + 0.5)``) with the rectified camera's z as its depth; the nearest point
    of a pixel wins; points behind the camera or outside the ``width`` x ``height``
    image are dropped; 0 = no point. ``DataError`` naming the file for a missing or
    truncated sweep, a calibration file without one of its entries, or a sweep of
    which no point lands in the image.
    """
    K, T_cam_lidar = read_kitti_calib(calib_cam_to_cam, calib_velo_to_cam, cam=cam)
    return project_sweep(read_kitti_velodyne(velodyne), K, T_cam_lidar, height, width, source=velodyne)


def accumulate_scans(scans: Sequence, T_world_cam_ref, K, T_cam_lidar, height: int, width: int, *,
                     max_depth: float | None = None, min_depth: float = 0.0) -> np.ndarray:
    """Several LiDAR scans z-buffered into one reference camera: a semi-dense (H, W) float32 map.

    ``scans``: each item is ``(points, T_world_lidar)`` (the scan's points in
    its LiDAR frame and that LiDAR's pose at the scan), or a plain (N, 3|4)
    array (points already in the reference frame's LiDAR, i.e. ``T_cam_lidar``
    maps them into the reference camera). ``T_world_cam_ref`` is the
    reference camera's pose; ``None`` takes the camera of the first posed scan
    (``T_world_lidar @ inv(T_cam_lidar)``). Every point goes to the reference
    camera by ``inv(T_world_cam_ref) @ T_world_lidar``; the nearest point of
    each pixel wins, so a surface seen from one pose hides what another pose
    saw behind it only where it is itself sampled (no occlusion reasoning
    beyond the z-buffer).
    """
    T_cl = _pose(T_cam_lidar, "T_cam_lidar")
    items = []
    for i, scan in enumerate(scans):
        if isinstance(scan, np.ndarray):
            items.append((scan, None))
        elif isinstance(scan, (tuple, list)) and len(scan) == 2:
            pts, pose = scan
            items.append((pts, None if pose is None else _pose(pose, f"scan {i} T_world_lidar")))
        else:
            raise ValueError(f"scan {i}: expected (points, T_world_lidar) or an (N, 3|4) array")
    if T_world_cam_ref is None:
        posed = [pose for _, pose in items if pose is not None]
        if not posed:
            T_ref_world = None  # every scan is in the reference LiDAR frame
        else:
            T_ref_world = T_cl @ np.linalg.inv(posed[0])
    else:
        T_ref_world = np.linalg.inv(_pose(T_world_cam_ref, "T_world_cam_ref"))
    cams = [np.zeros((0, 3))]
    for pts, pose in items:
        if pose is None:
            cams.append(transform_points(pts, T_cl))
        else:  # a posed scan exists, so T_ref_world is set
            cams.append(transform_points(pts, T_ref_world @ pose))
    return project_points(np.concatenate(cams, 0), K, np.eye(4), height, width,
                          max_depth=max_depth, min_depth=min_depth)
