"""Oxford RobotCar sequences in the STEPS/RNW layout (RobotCar-Night), and the readers of the
``.npy`` depth and pose files of the video layouts.

Layout of one recording (a "package", e.g. ``2014-12-16-18-44-24``) under ``<root>``::

    <root>/<package>/rgb/<stamp>.png       colour frames
    <root>/<package>/depth/<stamp>.npy     float metres, (H, W), the test ground truth
    <root>/<package>/intrinsic.npy         3x3 or 4x4, at the stored image size
    <root>/<package>/pose/<stamp>.npy      4x4 camera-to-world (optional; only
                                           ldc_jax.data.synthetic writes it)
    <root>/<package>/<split>_split.txt     optional; else STEPS's packaged split

Frames are centre-cropped to ``crop`` then resized to ``size``, in that order, as STEPS does
(1280x960 -> 1152x640 -> 576x320 by default).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ldc_jax.data.image_io import DataError, item_index, read_rgb
from ldc_jax.data.video.intrinsics import (
    as_size,
    center_crop,
    load_intrinsics,
    resize,
)
from ldc_jax.data.video.splits import (
    missing_error,
    packaged_split,
    read_numbered_chunks,
    sequence_items,
)

DAY_PACKAGE = "2014-12-09-13-21-02"
NIGHT_PACKAGE = "2014-12-16-18-44-24"
PACKAGES = (DAY_PACKAGE, NIGHT_PACKAGE)
CROP = (1152, 640)
# Half of the crop. STEPS's robot_car.py names (768, 384) _HALF_SIZE and resizes its training
# crops to that when down_scale is set, but its RobotCar configs (width 576, height 320) and its
# RobotCar test script use 576x320.
HALF_SIZE = (576, 320)
TRAIN_FRAME_IDS = (0, -1, 1)


def _load_npy(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise DataError(f"{path}: {what} file does not exist")
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        raise DataError(f"{path}: not a readable .npy file ({reason})") from e
    if not isinstance(a, np.ndarray) or a.dtype.kind not in "fiu":
        raise DataError(f"{path}: {what} must be a numeric .npy array")
    return a


def read_depth_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` depth map as float32 metres (H, W) ((H, W, 1) is accepted); ``DataError``
    naming the file when it is missing, unreadable, not 2-D or not finite."""
    path = Path(path)
    d = _load_npy(path, "depth")
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise DataError(f"{path}: depth must be (H, W), got shape {d.shape}")
    d = d.astype(np.float32)
    if not np.all(np.isfinite(d)):
        raise DataError(f"{path}: depth holds non-finite values")
    return d


def read_pose_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` 4x4 camera-to-world pose as float64; ``DataError`` naming the file when it is
    missing, unreadable, not 4x4 or not finite."""
    path = Path(path)
    p = _load_npy(path, "pose")
    if p.shape != (4, 4):
        raise DataError(f"{path}: pose must be 4x4, got shape {p.shape}")
    p = p.astype(np.float64)
    if not np.all(np.isfinite(p)):
        raise DataError(f"{path}: pose holds non-finite values")
    return p


def read_frames(paths: list[Path]) -> list[np.ndarray]:
    """The colour frames at ``paths``, uint8 (H, W, 3) RGB each; ``DataError`` naming the file
    that is missing, unreadable, or of another size than the first."""
    frames = [read_rgb(p) for p in paths]
    h, w = frames[0].shape[:2]
    for p, f in zip(paths[1:], frames[1:], strict=True):
        if f.shape[:2] != (h, w):
            raise DataError(f"{p}: image is {f.shape[1]}x{f.shape[0]} but {paths[0]} is {w}x{h}")
    return frames


def _names_in(folder: Path) -> set[str]:
    """File names directly in ``folder`` (empty when it is missing): one listing instead of a
    stat per frame."""
    try:
        with os.scandir(folder) as it:
            return {e.name for e in it}
    except (FileNotFoundError, NotADirectoryError):
        return set()


def _check_present(split_file: Path, folder: Path, ext: str, what: str,
                   frames: list[tuple[int, str]]) -> None:
    """DataError naming the split file, line and path of each (line, stamp) whose
    ``<folder>/<stamp><ext>`` is missing."""
    present = _names_in(folder)
    missing = [f"line {n}: {folder / (s + ext)}" for n, s in frames if s + ext not in present]
    if missing:
        raise missing_error(split_file, what, missing, len(frames))


class RobotCarSequences:
    """Frame tuples of one RobotCar recording in the STEPS/RNW layout (module docstring).

    ``RobotCarSequences(root, package, split)``: the split file is ``split_file``, else
    ``<root>/<package>/<split>_split.txt``, else STEPS's packaged split of the known packages
    ``DAY_PACKAGE`` and ``NIGHT_PACKAGE`` (splits "train", "test"). ``frame_ids`` default to
    ``(0, -1, 1)``, ``(0,)`` for "test"; items are STEPS's ``make_sequence`` of the split's chunks
    (``splits.sequence_items``), so neighbours never cross a ``-----`` line. ``crop`` and
    ``size`` are (width, height) or None (no crop / no resize). ``with_depth`` (default: split ==
    "test") adds frame 0's ground truth.

    Item: ``frames`` uint8 (F, H, W, 3) RGB in ``frame_ids`` order (STEPS feeds OpenCV's BGR
    order to its networks; these are RGB), ``K`` float32 (4, 4) for the output size, ``name``
    frame 0's stamp; with ``with_depth``, ``depth`` float32 (Hc, Wc) metres, frame 0's ground
    truth centre-cropped with ``crop`` and not resized (STEPS's evaluation resizes the prediction
    to it); when ``<package>/pose/`` exists, ``pose`` float64 (F, 4, 4) camera-to-world.

    Opening checks that the split file and intrinsics are valid and that every frame the split
    names has its image (and depth, pose when they are read); reading raises ``DataError``
    naming the file for anything missing, truncated or corrupt since. The object holds only
    plain values and pickles.
    """

    def __init__(self, root: str | Path, package: str, split: str = "train", *,
                 frame_ids=None, crop=CROP, size=HALF_SIZE, with_depth: bool | None = None,
                 split_file: str | Path | None = None):
        folder = Path(root) / str(package)
        if not folder.is_dir():
            raise DataError(f"{folder}: RobotCar package folder does not exist")
        self.root, self.package, self.split = str(root), str(package), str(split)
        self.folder = str(folder)
        ids = frame_ids if frame_ids is not None else ((0,) if split == "test" else TRAIN_FRAME_IDS)
        self.frame_ids = tuple(int(f) for f in ids)
        if 0 not in self.frame_ids:
            raise ValueError(f"frame_ids must include 0 (the named frame), got {self.frame_ids}")
        self.crop = as_size(crop, "crop")
        self.size = as_size(size, "size")
        self.with_depth = (split == "test") if with_depth is None else bool(with_depth)
        sf = self._split_path(folder, split_file)
        self.split_file = str(sf)
        self.K = load_intrinsics(folder / "intrinsic.npy")

        chunks = read_numbered_chunks(sf)
        _check_present(sf, folder / "rgb", ".png", "image", [f for c in chunks for f in c])
        numbered = sequence_items(chunks, self.frame_ids)
        if not numbered:
            raise DataError(f"{sf}: no chunk holds the {len(self.frame_ids)} frames of "
                            f"frame_ids {self.frame_ids}")
        centre = self.frame_ids.index(0)
        if self.with_depth:
            _check_present(sf, folder / "depth", ".npy", "depth file",
                           [it[centre] for it in numbered])
        self.has_pose = (folder / "pose").is_dir()
        if self.has_pose:
            used = sorted({f for it in numbered for f in it})
            _check_present(sf, folder / "pose", ".npy", "pose file", used)
        self.items = [tuple(s for _, s in it) for it in numbered]
        self.names = [it[centre] for it in self.items]

    def _split_path(self, folder: Path, split_file) -> Path:
        if split_file is not None:
            return Path(split_file)
        local = folder / f"{self.split}_split.txt"
        if local.is_file() or self.package not in PACKAGES or self.split not in ("train", "test"):
            return local  # read_numbered_chunks reports it when missing
        return packaged_split("robotcar", self.package, f"{self.split}_split.txt")

    def _path(self, sub: str, stamp: str, ext: str) -> Path:
        return Path(self.folder) / sub / f"{stamp}{ext}"

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index) -> dict[str, Any]:
        i = item_index(index, len(self.items), self)
        stamps = self.items[i]
        paths = [self._path("rgb", s, ".png") for s in stamps]
        frames = read_frames(paths)
        k = self.K
        if self.crop is not None:
            try:
                frames, k = center_crop(frames, k, *self.crop)
            except ValueError as e:
                raise DataError(f"{paths[0]}: {e}") from e
        if self.size is not None:
            frames, k = resize(frames, k, *self.size)
        item: dict[str, Any] = {"frames": np.stack(frames), "K": k.astype(np.float32),
                                "name": self.names[i]}
        if self.with_depth:
            dpath = self._path("depth", self.names[i], ".npy")
            depth = read_depth_npy(dpath)
            if self.crop is not None:
                try:
                    depth = center_crop([depth], np.eye(4), *self.crop)[0][0]
                except ValueError as e:
                    raise DataError(f"{dpath}: {e}") from e
            item["depth"] = depth
        if self.has_pose:
            item["pose"] = np.stack([read_pose_npy(self._path("pose", s, ".npy")) for s in stamps])
        return item

    def __repr__(self) -> str:
        return (f"RobotCarSequences({self.split_file}: {len(self.items)} items of frames "
                f"{self.frame_ids}, crop={self.crop}, size={self.size}, "
                f"depth={self.with_depth}, pose={self.has_pose})")
