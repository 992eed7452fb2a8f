"""The synthetic samples as a dataset: ``SyntheticNightSource``, a picklable grain
``RandomAccessDataSource``, and ``write_dataset``, which writes samples in the KITTI
depth-completion layout (night and day images, LiDAR and ground-truth depth PNGs,
``synthetic.json`` and ``preview.png``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from ldc_jax.data.image_io import item_index, write_depth, write_rgb
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.preview import preview_grid
from ldc_jax.data.synthetic.samples import _split_id, generate


class SyntheticNightSource:
    """``num`` synthetic samples of (``seed``, ``split``): a grain ``RandomAccessDataSource``.

    Only ``__len__`` and ``__getitem__``; picklable (it holds plain values), so
    grain workers can render their own records.
    """

    def __init__(self, num: int, seed: int = 0, split: str = "train",
                 config: SyntheticNightConfig | None = None):
        if int(num) < 0:
            raise ValueError(f"num must be non-negative, got {num}")
        _split_id(split)
        self.num = int(num)
        self.seed = int(seed)
        self.split = split
        self.config = config or SyntheticNightConfig()

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, index) -> dict:
        i = item_index(index, self.num, self)
        return generate(i, self.seed, self.split, self.config)

    def __repr__(self) -> str:
        c = self.config
        return (f"SyntheticNightSource(num={self.num}, seed={self.seed}, split={self.split!r}, "
                f"size={c.width}x{c.height})")


def write_dataset(out: str | Path, num: int, split: str = "train", seed: int = 0,
                  config: SyntheticNightConfig | None = None, start: int = 0, preview: int = 4,
                  log=print) -> Path:
    """Write samples start..start+num-1 in the KITTI depth-completion layout under ``out/split``."""
    cfg = config or SyntheticNightConfig()
    _split_id(split)
    root = Path(out) / split
    kept = []
    t0 = time.perf_counter()
    every = max(1, num // 20)
    for k in range(num):
        ex = generate(start + k, seed, split, cfg)
        name = ex["name"]
        write_rgb(root / "image" / f"{name}.png", ex["rgb"])
        write_rgb(root / "day" / f"{name}.png", ex["day_rgb"])
        write_depth(root / "velodyne_raw" / f"{name}.png", ex["sparse"])
        write_depth(root / "groundtruth" / f"{name}.png", ex["gt"])
        if len(kept) < preview:
            kept.append(ex)
        if (k + 1) % every == 0 or k + 1 == num:
            dt = time.perf_counter() - t0
            log(f"[{split}] {k + 1}/{num} samples, {(k + 1) / dt:.1f} samples/s")
    root.mkdir(parents=True, exist_ok=True)
    meta = {"generator": "ldc_jax.data.synthetic", "seed": seed, "split": split, "start": start,
            "num": num, "config": dataclasses.asdict(cfg), "K": cfg.intrinsics().tolist(),
            "depth_png_scale": 256.0}
    (root / "synthetic.json").write_text(json.dumps(meta, indent=2))
    if kept:
        write_rgb(root / "preview.png", preview_grid(kept, cfg.max_range))
    return root
