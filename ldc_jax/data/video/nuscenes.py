"""nuScenes sequences in STEPS's nuScenes-Night layout.

Layout under ``<root>`` (``<weather>`` is "day" or "night")::

    <root>/splits/<weather>_train_split.txt     scene names, one a line (else STEPS's packaged)
    <root>/sequences/<scene>/file_list.txt      the scene's image file names, one a line
    <root>/sequences/<scene>/<file>             its images (e.g. .jpg)
    <root>/sequences/<scene>/intrinsic.npy      3x3 or 4x4, at the stored image size
    <root>/splits/<weather>_test_split.txt      test tokens, one a line (else STEPS's packaged)
    <root>/test/color/<token>.jpg (or .png)     test images
    <root>/test/gt/<token>.npy                  their ground truth, float metres (H, W)

STEPS (``datasets/common.py``) points the test images and ground truth at
``test_night/color_denoise/`` and ``test_night/gt/`` of its data folder; link or move them to
``test/color`` and ``test/gt``.
STEPS trains on the images as stored (its configuration gives 768x384, ``FULL_SIZE``);
``size`` resizes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ldc_jax.data.image_io import DataError, item_index, read_rgb
from ldc_jax.data.video.intrinsics import as_size, load_intrinsics, resize
from ldc_jax.data.video.robotcar import TRAIN_FRAME_IDS, read_depth_npy, read_frames
from ldc_jax.data.video.splits import (
    SPLIT_DIR,
    missing_error,
    read_lines,
    sequence_items,
)

FULL_SIZE = (768, 384)
TEST_IMAGE_SUFFIXES = (".jpg", ".png")


def _split_path(root: Path, weather: str, split: str) -> Path:
    """``<root>/splits/<weather>_<split>_split.txt``, else STEPS's packaged file of that name;
    a path that does not exist when neither does (``read_lines`` reports it)."""
    local = root / "splits" / f"{weather}_{split}_split.txt"
    packaged = SPLIT_DIR / "nuscenes" / local.name
    return local if local.is_file() or not packaged.is_file() else packaged


class NuScenesSequences:
    """Frame tuples of STEPS's nuScenes-Night layout (module docstring), or its test images.

    ``split`` "train": the scenes of ``<weather>_train_split.txt``; each scene's files are sorted
    by name, as STEPS sorts them, and cut into ``frame_ids`` tuples (default ``(0, -1, 1)``,
    ``splits.sequence_items``) that never cross scenes. Item: ``frames`` uint8 (F, H, W, 3) RGB,
    ``K`` float32 (4, 4) for the output size, ``name`` ``<scene>/<file stem>`` of frame 0.

    ``split`` "test": the tokens of ``<weather>_test_split.txt``, sorted as STEPS's test and
    evaluation scripts sort them. Item: ``frames`` uint8 (1, H, W, 3), ``depth`` float32 (H, W)
    metres as stored (not resized), ``name`` the token; no K.

    ``size`` (width, height) resizes the frames; None keeps them as stored. Opening checks the
    split file, every scene's file list, intrinsics and images (or the test images and ground
    truth); reading raises ``DataError`` naming the file for anything missing or corrupt since.
    """

    def __init__(self, root: str | Path, weather: str = "night", split: str = "train", *,
                 frame_ids=None, size=None):
        if split not in ("train", "test"):
            raise ValueError(f"nuScenes split must be 'train' or 'test', got {split!r}")
        root = Path(root)
        if not root.is_dir():
            raise DataError(f"{root}: nuScenes root folder does not exist")
        self.root, self.weather, self.split = str(root), str(weather), split
        self.size = as_size(size, "size")
        sf = _split_path(root, self.weather, split)
        self.split_file = str(sf)
        if split == "test":
            if frame_ids is not None and tuple(frame_ids) != (0,):
                raise ValueError(f"the nuScenes test split has single frames; frame_ids must be "
                                 f"(0,) or None, got {frame_ids!r}")
            self.frame_ids: tuple[int, ...] = (0,)
            self._open_test(root, sf)
        else:
            ids = TRAIN_FRAME_IDS if frame_ids is None else frame_ids
            self.frame_ids = tuple(int(f) for f in ids)
            if 0 not in self.frame_ids:
                raise ValueError(f"frame_ids must include 0 (the named frame), "
                                 f"got {self.frame_ids}")
            self._open_train(root, sf)

    def _open_train(self, root: Path, sf: Path) -> None:
        lines = read_lines(sf)
        seq = root / "sequences"
        scenes = [(n, t[0]) for n, t in lines]
        missing = [f"line {n}: {seq / s / 'file_list.txt'}" for n, s in scenes
                   if not (seq / s / "file_list.txt").is_file()]
        if missing:
            raise missing_error(sf, "scene file list", missing, len(scenes))
        self.scenes = [s for _, s in scenes]
        self.scene_K = [load_intrinsics(seq / s / "intrinsic.npy") for s in self.scenes]
        chunks, missing, total = [], [], 0
        for scene in self.scenes:
            fl = seq / scene / "file_list.txt"
            files = sorted(((t[0], n) for n, t in read_lines(fl)))
            total += len(files)
            missing += [f"{fl} line {n}: {seq / scene / f}" for f, n in files
                        if not (seq / scene / f).is_file()]
            chunks.append([f for f, _ in files])
        if missing:
            raise missing_error(sf, "image", missing, total)
        centre = self.frame_ids.index(0)
        self.items: list[tuple[int, tuple[str, ...]]] = []
        for s, chunk in enumerate(chunks):
            self.items += [(s, it) for it in sequence_items([chunk], self.frame_ids)]
        if not self.items:
            raise DataError(f"{sf}: no scene holds the {len(self.frame_ids)} frames of "
                            f"frame_ids {self.frame_ids}")
        self.names = [f"{self.scenes[s]}/{Path(it[centre]).stem}" for s, it in self.items]

    def _open_test(self, root: Path, sf: Path) -> None:
        tokens = sorted((t[0], n) for n, t in read_lines(sf))
        color, gt = root / "test" / "color", root / "test" / "gt"
        images, missing = [], []
        for token, n in tokens:
            found = [color / f"{token}{ext}" for ext in TEST_IMAGE_SUFFIXES
                     if (color / f"{token}{ext}").is_file()]
            if not found:
                missing.append(f"line {n}: {color / token}.jpg (or .png)")
            elif not (gt / f"{token}.npy").is_file():
                missing.append(f"line {n}: {gt / token}.npy")
            else:
                images.append(str(found[0]))
        if missing:
            raise missing_error(sf, "image or ground truth", missing, len(tokens))
        self.names = [t for t, _ in tokens]
        self.images = images
        self.gt_files = [str(gt / f"{t}.npy") for t in self.names]

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index) -> dict[str, Any]:
        i = item_index(index, len(self.names), self)
        if self.split == "test":
            frame = read_rgb(self.images[i])
            if self.size is not None:
                frame = resize([frame], np.eye(4), *self.size)[0][0]
            return {"frames": frame[None], "depth": read_depth_npy(self.gt_files[i]),
                    "name": self.names[i]}
        s, files = self.items[i]
        folder = Path(self.root) / "sequences" / self.scenes[s]
        frames = read_frames([folder / f for f in files])
        k = self.scene_K[s]
        if self.size is not None:
            frames, k = resize(frames, k, *self.size)
        return {"frames": np.stack(frames), "K": k.astype(np.float32), "name": self.names[i]}

    def __repr__(self) -> str:
        return (f"NuScenesSequences({self.split_file}: {len(self.names)} items of frames "
                f"{self.frame_ids}, size={self.size})")
