"""Frame triplets listed in a text file, one sample a line, for video sets with no fixed layout
(CARLA-EPE among them).

Line format, whitespace-separated, paths relative to ``root`` (default: the list file's folder)
unless absolute; blank lines and lines starting with ``#`` are skipped::

    <frame t-1> <frame t> <frame t+1> <K file> [<gt file>]

K files are ``.npy`` or whitespace-separated text (``np.loadtxt``), 3x3 or 4x4, at the stored
image size; ground truth is ``.npy`` (float metres) or a 16-bit PNG (value / 256 = metres).
Either every line has a ground-truth field or none has.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ldc_jax.data.image_io import DataError, item_index, read_depth
from ldc_jax.data.video.intrinsics import as_size, load_intrinsics, resize
from ldc_jax.data.video.robotcar import read_depth_npy, read_frames
from ldc_jax.data.video.splits import MAX_LISTED, missing_error, read_lines

LINE_FORMAT = "<frame t-1> <frame t> <frame t+1> <K file> [<gt file>]"
GT_SUFFIXES = (".npy", ".png")
_SLOT = {-1: 0, 0: 1, 1: 2}  # frame id -> field of the line


def _resolve(root: Path, p: str) -> str:
    q = Path(p)
    return str(q if q.is_absolute() else root / q)


class SequenceList:
    """The samples of a list file (module docstring).

    Item: ``frames`` uint8 (F, H, W, 3) RGB in ``frame_ids`` order (0 = t, -1 = t-1, 1 = t+1),
    ``K`` float32 (4, 4) for the output size, ``name`` frame t's path as listed without its
    suffix; with ground truth, ``depth`` float32 (H, W) metres as stored (not resized). ``size``
    (width, height) resizes the frames; None keeps them as stored.

    Opening checks every line's field count (``DataError`` with the file and line numbers),
    that every listed file exists, and every K file; reading raises ``DataError`` naming the
    file for anything missing or corrupt since. Holds only plain values and pickles.
    """

    def __init__(self, list_file: str | Path, root: str | Path | None = None, *,
                 frame_ids=(0, -1, 1), size=None):
        lf = Path(list_file)
        root = lf.parent if root is None else Path(root)
        self.list_file, self.root = str(lf), str(root)
        self.frame_ids = tuple(int(f) for f in frame_ids)
        if not self.frame_ids or any(f not in _SLOT for f in self.frame_ids):
            raise ValueError(f"frame_ids must be taken from -1, 0, 1, got {frame_ids!r}")
        self.size = as_size(size, "size")
        lines = read_lines(lf)
        bad = [f"line {n}: {len(t)} fields" for n, t in lines if len(t) not in (4, 5)]
        if bad:
            more = f"; ... and {len(bad) - MAX_LISTED} more" if len(bad) > MAX_LISTED else ""
            raise DataError(f"{lf}: {len(bad)} line(s) are not '{LINE_FORMAT}': "
                            + "; ".join(bad[:MAX_LISTED]) + more)
        self.has_depth = len(lines[0][1]) == 5
        for n, t in lines:
            if (len(t) == 5) != self.has_depth:
                first = "has" if self.has_depth else "has no"
                raise DataError(f"{lf}: line {n} has {len(t)} fields but line {lines[0][0]} "
                                f"{first} ground-truth field; give it on every line or none")
            if self.has_depth and Path(t[4]).suffix.lower() not in GT_SUFFIXES:
                raise DataError(f"{lf}: line {n}: ground truth must be .npy or .png, got {t[4]}")
        self.frames = [tuple(_resolve(root, p) for p in t[:3]) for _, t in lines]
        self.k_files = [_resolve(root, t[3]) for _, t in lines]
        self.gt_files = [_resolve(root, t[4]) for _, t in lines] if self.has_depth else None
        self.names = [Path(t[1]).with_suffix("").as_posix() for _, t in lines]
        missing = []
        for i, (n, _) in enumerate(lines):
            paths = [*self.frames[i], self.k_files[i]]
            if self.gt_files is not None:
                paths.append(self.gt_files[i])
            missing += [f"line {n}: {p}" for p in paths if not Path(p).is_file()]
        if missing:
            raise missing_error(lf, "file", missing, len(lines))
        # K files are few (one per camera, typically): read and check them once, here
        self.K = {p: load_intrinsics(p) for p in dict.fromkeys(self.k_files)}

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index) -> dict[str, Any]:
        i = item_index(index, len(self.names), self)
        frames = read_frames([Path(self.frames[i][_SLOT[f]]) for f in self.frame_ids])
        k = self.K[self.k_files[i]]
        if self.size is not None:
            frames, k = resize(frames, k, *self.size)
        item: dict[str, Any] = {"frames": np.stack(frames), "K": k.astype(np.float32),
                                "name": self.names[i]}
        if self.gt_files is not None:
            gt = self.gt_files[i]
            item["depth"] = (read_depth_npy(gt) if Path(gt).suffix.lower() == ".npy"
                             else read_depth(gt)[..., 0])
        return item

    def __repr__(self) -> str:
        return (f"SequenceList({self.list_file}: {len(self.names)} items of frames "
                f"{self.frame_ids}, size={self.size}, depth={self.has_depth})")


def carla_epe(list_file: str | Path, root: str | Path | None = None, **kw) -> SequenceList:
    """CARLA-EPE, read through a list file (``SequenceList``; ``kw`` go to it).

    CARLA-EPE (STEPS's photorealism-enhanced CARLA night set, with dense depth) is distributed
    from a Google Drive folder whose layout is not documented in the STEPS repository (which has
    no CARLA loader), so it is read through the list file: write the list for your copy, one
    ``<frame t-1> <frame t> <frame t+1> <K file> [<gt file>]`` a line.
    """
    return SequenceList(list_file, root, **kw)
