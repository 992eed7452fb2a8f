"""Synthetic clips as data: ``SyntheticClipSource``, a picklable grain source of short
clips rendered on the fly (in the item format of the sequence readers), and ``write_clips``, which writes clips to disk in the
STEPS/RNW RobotCar layout, so that ``ldc_jax.data.video.RobotCarSequences`` reads them
back as it reads RobotCar-Night:

    <out>/synthetic-night/rgb/<stamp>.png     night frames
    <out>/synthetic-night/depth/<stamp>.npy   float32 (H, W) metres, every frame
    <out>/synthetic-night/pose/<stamp>.npy    float64 (4, 4) camera-to-world
    <out>/synthetic-night/intrinsic.npy       float64 (3, 3)
    <out>/synthetic-night/<split>_split.txt   stamps, one clip per chunk, chunks
                                              separated by a line of dashes
    <out>/synthetic-day/...                   the same views by day (no depth/)
    <out>/synthetic-<split>.json, preview-<split>.png

A stamp is ``<clip name>_<frame:03d>``. Each file is written to a temporary name and
renamed, and the split files come last, so an interrupted run leaves no list that names
a missing frame.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from ldc_jax.data.image_io import item_index, write_rgb
from ldc_jax.data.synthetic.clips import SyntheticClip, render_clip
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.preview import colour_depth
from ldc_jax.data.synthetic.samples import _split_id

NIGHT_PACKAGE = "synthetic-night"
DAY_PACKAGE = "synthetic-day"
CHUNK_SEPARATOR = "-" * 30


class SyntheticClipSource:
    """``num`` clips of (``seed``, ``split``) as a grain ``RandomAccessDataSource`` in the item
    format of the sequence readers (``ldc_jax.data.video``): item i is clip i, rendered with
    the frames ``frame_ids`` need (ids relative to the centre frame: ``(0, -1, 1)`` renders
    three frames, the centre being the second), seen by ``view`` ("night" or "day"):

    ``frames`` uint8 (F, H, W, 3) in ``frame_ids`` order, ``K`` float32 (4, 4), ``depth``
    float32 (H, W) metres of the centre frame, ``pose`` float64 (F, 4, 4) camera-to-world in
    ``frame_ids`` order, ``name``. Picklable: it holds plain values.
    """

    def __init__(self, num: int, seed: int = 0, split: str = "train",
                 frame_ids: tuple[int, ...] = (0, -1, 1), view: str = "night",
                 config: SyntheticNightConfig | None = None):
        if int(num) < 0:
            raise ValueError(f"num must be non-negative, got {num}")
        if not frame_ids or 0 not in frame_ids:
            raise ValueError(f"frame_ids must include 0 (the centre frame), got {frame_ids}")
        if view not in ("night", "day"):
            raise ValueError(f"view must be 'night' or 'day', got {view!r}")
        _split_id(split)
        self.num, self.seed, self.split, self.view = int(num), int(seed), split, view
        self.frame_ids = tuple(int(f) for f in frame_ids)
        self.config = config or SyntheticNightConfig()

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, index) -> dict:
        i = item_index(index, self.num, self)
        lo = min(self.frame_ids)
        clip = render_clip(i, self.seed, self.split, max(self.frame_ids) - lo + 1, self.config)
        order = [f - lo for f in self.frame_ids]
        K = np.eye(4, dtype=np.float32)
        K[:3, :3] = clip.K
        images = clip.night if self.view == "night" else clip.day
        return {"frames": images[order], "K": K, "depth": clip.depth[-lo],
                "pose": clip.poses[order], "name": f"{clip.name}_{-lo:03d}"}

    def __repr__(self) -> str:
        c = self.config
        return (f"SyntheticClipSource(num={self.num}, seed={self.seed}, split={self.split!r}, "
                f"frame_ids={self.frame_ids}, view={self.view!r}, size={c.width}x{c.height})")


def _save_npy(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.save(f, array)
    os.replace(tmp, path)


def _write_png(path: Path, image: np.ndarray) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    write_rgb(tmp, image)
    os.replace(tmp, path)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def clip_preview(clip: SyntheticClip, max_frames: int = 4, max_range: float = 80.0) -> np.ndarray:
    """uint8 RGB picture of a clip: night, day and depth rows, one column per frame."""
    f = min(max_frames, len(clip.night))
    rows = [np.concatenate(list(clip.night[:f]), 1), np.concatenate(list(clip.day[:f]), 1),
            np.concatenate([colour_depth(d, max_range) for d in clip.depth[:f]], 1)]
    return np.concatenate(rows, 0)


def write_clips(out: str | Path, num: int, frames: int, split: str = "train", seed: int = 0,
                config: SyntheticNightConfig | None = None, preview: bool = True,
                log=print) -> Path:
    """Write clips 0..num-1 of (``seed``, ``split``) under ``out`` in the RobotCar layout."""
    cfg = config or SyntheticNightConfig()
    _split_id(split)
    if num < 0 or frames < 1:
        raise ValueError(f"need --clips >= 0 and --frames >= 1, got {num}, {frames}")
    root = Path(out)
    night_dir, day_dir = root / NIGHT_PACKAGE, root / DAY_PACKAGE
    chunks = []
    t0 = time.perf_counter()
    every = max(1, num // 20)
    for c in range(num):
        clip = render_clip(c, seed, split, frames, cfg)
        stamps = [f"{clip.name}_{t:03d}" for t in range(frames)]
        for t, stamp in enumerate(stamps):
            _write_png(night_dir / "rgb" / f"{stamp}.png", clip.night[t])
            _write_png(day_dir / "rgb" / f"{stamp}.png", clip.day[t])
            _save_npy(night_dir / "depth" / f"{stamp}.npy", clip.depth[t])
            for d in (night_dir, day_dir):
                _save_npy(d / "pose" / f"{stamp}.npy", clip.poses[t])
        chunks.append(stamps)
        if c == 0 and preview:
            _write_png(root / f"preview-{split}.png", clip_preview(clip, max_range=cfg.max_range))
        if (c + 1) % every == 0 or c + 1 == num:
            dt = time.perf_counter() - t0
            log(f"[{split}] {c + 1}/{num} clips of {frames} frames, {(c + 1) / dt:.2f} clips/s")
    listing = f"\n{CHUNK_SEPARATOR}\n".join("\n".join(ch) for ch in chunks) + "\n"
    for d in (night_dir, day_dir):
        _save_npy(d / "intrinsic.npy", cfg.intrinsics())
        _write_text(d / f"{split}_split.txt", f"# synthetic clips, seed {seed}\n" + listing)
    meta = {"generator": "ldc_jax.data.synthetic", "task": "estimation", "seed": seed,
            "split": split, "clips": num, "frames": frames, "config": dataclasses.asdict(cfg),
            "K": cfg.intrinsics().tolist(), "night_package": NIGHT_PACKAGE,
            "day_package": DAY_PACKAGE}
    _write_text(root / f"synthetic-{split}.json", json.dumps(meta, indent=2))
    return root
