"""Image-only sources and grain pipelines for the self-supervised enhancement task.

A source yields ``{"rgb": float32 (H, W, 3) in [0, 1], "name": str}`` (and
``day_rgb`` alongside for the synthetic pairs); batches are
``{"rgb": float32 (N, h, w, 3)}``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import cv2
import grain
import jax
import numpy as np

from ldc_jax.data import synthetic
from ldc_jax.data.image_io import list_images, read_rgb, to_float


class ImageFolderSource:
    """Every PNG/JPEG/BMP file directly inside ``root`` (sorted by name), any size and mix."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.paths = list_images(self.root)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> dict[str, Any]:
        path = self.paths[index]
        return {"rgb": to_float(read_rgb(path)), "name": path.stem}


class SyntheticNightImages:
    """The synthetic night renders (``rgb``) with their day renders (``day_rgb``) as references.

    ``noise_scale`` multiplies the night camera's shot and read noise (1: the renderer's own);
    ``darkness`` dims the night's light by ``2 ** -darkness`` (``SyntheticNightConfig``)."""

    def __init__(self, num: int, seed: int, split: str, height: int, width: int, noise_scale: float = 1.0,
                 darkness: float = 0.0):
        cfg = synthetic.SyntheticNightConfig.night(height, width, darkness=darkness, noise_scale=noise_scale)
        self.source = synthetic.SyntheticNightSource(num, seed, split, cfg)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> dict[str, Any]:
        ex = self.source[index]
        return {
            "rgb": ex["rgb"].astype(np.float32) / np.float32(255.0),
            "day_rgb": ex["day_rgb"].astype(np.float32) / np.float32(255.0),
            "name": str(ex.get("name", index)),
        }


@dataclasses.dataclass(frozen=True)
class CropFlip:
    """Random crop to (height, width) and horizontal flip; images smaller than the crop are
    first enlarged (bilinear, aspect kept) to cover it. height = width = 0: whole images."""

    height: int
    width: int
    flip: bool = True


def crop_flip(rgb: np.ndarray, rng: np.random.Generator, aug: CropFlip) -> np.ndarray:
    """One (H, W, 3) image -> (aug.height, aug.width, 3) (or unchanged size when both are 0)."""
    if aug.height and aug.width:
        h, w = rgb.shape[:2]
        scale = max(aug.height / h, aug.width / w)
        if scale > 1:
            size = (max(aug.width, round(w * scale)), max(aug.height, round(h * scale)))
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_LINEAR)
            h, w = rgb.shape[:2]
        y0 = int(rng.integers(0, h - aug.height + 1))
        x0 = int(rng.integers(0, w - aug.width + 1))
        rgb = rgb[y0:y0 + aug.height, x0:x0 + aug.width]
    if aug.flip and rng.random() < 0.5:
        rgb = rgb[:, ::-1]
    return np.ascontiguousarray(rgb, dtype=np.float32)


class _CropFlip(grain.transforms.RandomMap):
    def __init__(self, aug: CropFlip):
        self.aug = aug

    def random_map(self, example, rng: np.random.Generator):
        return {"rgb": crop_flip(example["rgb"], rng, self.aug)}


def image_dataset(source: Any, *, batch_size: int, augment: CropFlip, seed: int) -> grain.MapDataset:
    """Shuffled, repeated, cropped and flipped batches (this process's shard), remainder dropped.

    Whole images (``augment`` 0 x 0) need ``batch_size`` 1 unless all images share a size.
    """
    ds = grain.MapDataset.source(source)[jax.process_index()::jax.process_count()]
    if len(ds) < batch_size:
        raise ValueError(f"{len(ds)} images cannot fill a batch of {batch_size}")
    return ds.seed(seed).shuffle().repeat().random_map(_CropFlip(augment)).batch(batch_size, drop_remainder=True)
