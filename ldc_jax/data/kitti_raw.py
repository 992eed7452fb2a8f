"""KITTI raw drives as a depth-completion source: images and Velodyne sweeps, projected on first use.

Layout, as KITTI raw's ``<date>_drive_<n>_sync.zip`` and ``<date>_calib.zip`` unzip::

    <root>/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt
    <root>/<date>/<drive>/<cam>/data/<frame>.png            (cam: image_02, image_03)
    <root>/<date>/<drive>/velodyne_points/data/<frame>.bin

``<date>`` is the drive's first 10 characters (``2011_09_26``). Each sweep is
z-buffered into rectified camera ``cam`` at its image's own size
(``lidar.sparse_from_velodyne``'s projection) and the map is cached, so only the first
epoch reads ``.bin`` files. A cache entry is ``<cache_dir>/<key>/<drive>/<cam>/<frame>.npz``
(the flat indices and depths of the pixels with a point), where ``<key>`` hashes the
calibration files' bytes, the camera and the projection's version; an entry also
records the sweep's size in bytes and the image size, and one that does not match, or
cannot be read, is projected again. Entries are written to a temporary file and renamed,
so concurrent readers (grain workers) and interrupted runs never see half an entry.
``cache_dir`` defaults to ``$XDG_CACHE_HOME/ldc_jax/kitti_raw`` (``~/.cache/...``);
``cache_dir="off"`` projects every time.

Ground truth, two ways:

- ``gt_root``: KITTI depth completion's annotated tree (``data_depth_annotated``),
  ``<gt_root>/<split>/<drive>/proj_depth/groundtruth/<cam>/<frame>.png`` (16-bit,
  / ``depth_scale`` = metres). The samples are its frames (split "test" reads
  ``val``), so this is KITTI depth completion with the input projected here from
  the raw sweep instead of read from ``velodyne_raw``. Drives of the tree that are
  not under ``root`` are skipped with one warning.
- no ``gt_root``: the sweep is its own ground truth (the metrics then measure the fit
  at the points the model was given, and training is supervised by the sweep alone).
  The drives are ``drives`` when given, else those listed one a line in
  ``<root>/<split>_drives.txt`` when it exists, else every drive under ``root``
  (with a warning that the splits then coincide).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ldc_jax.data import lidar
from ldc_jax.data.image_io import KITTI_DEPTH_SCALE, DataError, read_list_lines
from ldc_jax.data.paired import DataWarning, PairedDepthDataset, listing
from ldc_jax.paths import user_cache_dir

PROJECTION_VERSION = 1  # bump when the projection changes, so old cache entries stop matching
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt")
NO_CACHE = "off"


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/ldc_jax/kitti_raw`` (``~/.cache`` when the variable is unset)."""
    return user_cache_dir("kitti_raw")


def camera_index(cam: str) -> int:
    """KITTI's camera number of a folder name: ``image_02`` -> 2."""
    if len(cam) == 8 and cam.startswith("image_0") and cam[-1] in "0123":
        return int(cam[-1])
    raise ValueError(f"camera folder must be image_00 .. image_03, got {cam!r}")


def calibration_key(calib_cam_to_cam: Path, calib_velo_to_cam: Path, cam: str) -> str:
    """16 hex digits naming a cache folder: the calibration files' bytes, the camera, the version."""
    h = hashlib.sha256(f"kitti_raw projection v{PROJECTION_VERSION} {cam}\n".encode())
    for p in (calib_cam_to_cam, calib_velo_to_cam):
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]


def read_cached_sparse(path: Path, *, source_bytes: int, height: int, width: int) -> np.ndarray | None:
    """A cached map, (H, W, 1) float32 metres, or None when absent, unreadable or stale."""
    try:
        with np.load(path) as z:
            if int(z["source_bytes"]) != source_bytes or tuple(z["shape"]) != (height, width):
                return None
            index, depth = z["index"], z["depth"]
    except (OSError, ValueError, KeyError, EOFError):
        return None
    out = np.zeros(height * width, np.float32)
    out[index] = depth
    return out.reshape(height, width, 1)


def write_cached_sparse(path: Path, sparse: np.ndarray, *, source_bytes: int) -> None:
    """Store a (H, W, 1) map at ``path`` through a temporary file renamed into place."""
    flat = sparse.reshape(-1)
    index = np.flatnonzero(flat).astype(np.int32)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    try:
        np.savez(tmp, index=index, depth=flat[index].astype(np.float32),
                 shape=np.array(sparse.shape[:2], np.int64), source_bytes=np.int64(source_bytes))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _drive_dir(root: Path, drive: str) -> Path:
    return root / drive[:10] / drive


def _all_drives(root: Path) -> list[str]:
    return sorted(d.name for date in root.iterdir() if date.is_dir()
                  for d in date.iterdir() if (d / "velodyne_points" / "data").is_dir())


def _frames(folder: Path, suffix: str) -> list[str]:
    return sorted(p.stem for p in folder.iterdir() if p.suffix.lower() == suffix) if folder.is_dir() else []


class KittiRaw(PairedDepthDataset):
    """KITTI raw drives: colour images, Velodyne sweeps projected per frame (see the module doc)."""

    def __init__(self, root: str | Path, split: str = "train", *, gt_root: str | Path | None = None,
                 drives: Sequence[str] | None = None, cameras: Sequence[str] = ("image_02",),
                 cache_dir: str | Path | None = None, depth_scale: float = KITTI_DEPTH_SCALE, **checks):
        self.root, self.split = str(root), str(split)
        root = Path(root)
        cameras = tuple(cameras)
        for cam in cameras:
            camera_index(cam)
        if gt_root:
            samples, desc = self._annotated(root, Path(gt_root), split, cameras)
        else:
            samples, desc = self._sweeps_only(root, split, drives, cameras)
        self.gt_root = str(gt_root) if gt_root else None
        self.cameras = cameras
        # Calibrations are read now, so a bad file fails at opening, not mid-epoch.
        self._calibrations: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, str]] = {}
        self._calibration_of: list[tuple[str, str]] = []
        for _name, _rgb, sweep, _gt in samples:
            date, cam = Path(sweep).parents[3].name, Path(_rgb).parents[1].name
            if (date, cam) not in self._calibrations:
                files = [root / date / f for f in CALIB_FILES]
                missing = [str(f) for f in files if not f.is_file()]
                if missing:
                    raise DataError(f"{root / date}: KITTI raw calibration missing:" + listing(missing))
                K, T = lidar.read_kitti_calib(*files, cam=camera_index(cam))
                self._calibrations[(date, cam)] = (K, T, calibration_key(*files, cam))
            self._calibration_of.append((date, cam))
        if cache_dir == NO_CACHE:
            self.cache_dir = None
        else:
            self.cache_dir = str(Path(cache_dir) if cache_dir else default_cache_dir())
        self._cache_warned = False
        super().__init__(samples, depth_scale=depth_scale, description=desc, **checks)

    @staticmethod
    def _annotated(root: Path, gt_root: Path, split: str, cameras: tuple[str, ...]):
        tree = "val" if split == "test" else split
        base = gt_root / tree
        if not base.is_dir():
            raise DataError(f"{base}: split folder of the annotated depth does not exist (expected "
                            f"<gt_root>/{tree}/<drive>/proj_depth/groundtruth/<cam>/)")
        drives = sorted(d.name for d in base.iterdir() if d.is_dir())
        absent = [str(_drive_dir(root, d)) for d in drives if not _drive_dir(root, d).is_dir()]
        if len(absent) == len(drives):
            raise DataError(f"{base}: none of its {len(drives)} drive(s) is under {root} (looked for "
                            f"<root>/<date>/<drive>/, e.g. {absent[0] if absent else root / '<date>/<drive>'})")
        if absent:
            warnings.warn(f"{base}: {len(absent)} of {len(drives)} drives are not under {root} and are "
                          f"skipped:" + listing(absent), DataWarning, stacklevel=3)
        samples = []
        for drive in drives:
            raw = _drive_dir(root, drive)
            if not raw.is_dir():
                continue
            for cam in cameras:
                gt_dir = base / drive / "proj_depth" / "groundtruth" / cam
                for f in _frames(gt_dir, ".png"):
                    samples.append((f"{drive}_{cam}_{f}", str(raw / cam / "data" / f"{f}.png"),
                                    str(raw / "velodyne_points" / "data" / f"{f}.bin"), str(gt_dir / f"{f}.png")))
        if not samples:
            raise DataError(f"{base}: no ground-truth PNGs under <drive>/proj_depth/groundtruth/"
                            f"{{{','.join(cameras)}}}/ for the drives under {root}")
        return samples, f"KITTI raw at {root} with {tree} ground truth from {base}"

    @staticmethod
    def _sweeps_only(root: Path, split: str, drives: Sequence[str] | None, cameras: tuple[str, ...]):
        list_file = root / f"{split}_drives.txt"
        if drives:
            chosen, source = [str(d) for d in drives], "the given drives"
        elif list_file.is_file():
            chosen, source = [line for _, line in read_list_lines(list_file)], str(list_file)
            if not chosen:
                raise DataError(f"{list_file}: drive list is empty")
        else:
            chosen, source = _all_drives(root), "every drive"
            if not chosen:
                raise DataError(f"{root}: no KITTI raw drive (<date>/<drive>/velodyne_points/data/) found")
            warnings.warn(f"{root}: no {list_file.name} and no ground truth (gt_root): split {split!r} is "
                          f"every drive, the sweeps are their own ground truth", DataWarning, stacklevel=3)
        absent = [str(_drive_dir(root, d)) for d in chosen if not _drive_dir(root, d).is_dir()]
        if absent:
            raise DataError(f"{source}: {len(absent)} drive folder(s) missing under {root}:" + listing(absent))
        samples = []
        for drive in chosen:
            raw = _drive_dir(root, drive)
            for cam in cameras:
                for f in _frames(raw / cam / "data", ".png"):
                    samples.append((f"{drive}_{cam}_{f}", str(raw / cam / "data" / f"{f}.png"),
                                    str(raw / "velodyne_points" / "data" / f"{f}.bin"), ""))
        if not samples:
            raise DataError(f"{root}: no images under <date>/<drive>/{{{','.join(cameras)}}}/data/ for "
                            f"{source}")
        return samples, f"KITTI raw {split} at {root} ({source}; the sweeps as ground truth)"

    def _cache_path(self, index: int) -> Path | None:
        if self.cache_dir is None:
            return None
        key = self._calibrations[self._calibration_of[index]][2]
        sweep = Path(self.sparse_paths[index])
        drive, cam = sweep.parents[2].name, self._calibration_of[index][1]
        return Path(self.cache_dir) / key / drive / cam / f"{sweep.stem}.npz"

    def _read_sparse(self, index: int, height: int, width: int) -> np.ndarray:
        sweep = self.sparse_paths[index]
        size = os.stat(sweep).st_size
        cache = self._cache_path(index)
        if cache is not None:
            cached = read_cached_sparse(cache, source_bytes=size, height=height, width=width)
            if cached is not None:
                return cached
        K, T, _ = self._calibrations[self._calibration_of[index]]
        sparse = lidar.project_sweep(lidar.read_kitti_velodyne(sweep), K, T, height, width, source=sweep)
        if cache is not None:
            try:
                write_cached_sparse(cache, sparse, source_bytes=size)
            except OSError as e:  # a read-only cache: go on projecting every time
                if not self._cache_warned:
                    self._cache_warned = True
                    warnings.warn(f"{cache}: cannot write the projection cache ({e.strerror}); "
                                  f"sweeps are projected on every read", DataWarning, stacklevel=3)
        return sparse

    def _read_gt(self, index: int, sparse: np.ndarray) -> np.ndarray:
        return sparse if not self.gt_paths[index] else self._read_depth(self.gt_paths[index])
