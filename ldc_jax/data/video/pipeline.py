"""grain pipelines of night video for self-supervised depth estimation.

Sources are the sequence readers of this package (or ``SyntheticClipSource``): items
with ``frames`` uint8 (F, H, W, 3) in frame-id order (the centre frame first, as STEPS's
``[0, -1, 1]``) and ``K`` (4, 4) for that size. Training batches pair every night item
with a day item, as STEPS's ``multiple_robotcar`` dataset does with ``master: night``:
an epoch is the night set, shuffled, and each epoch pairs it with its own shuffle of the
day set (repeated when the day set is shorter). Each of the two is flipped on its own
with STEPS's ``RandomHorizontalFlipWithIntrinsic`` (p = 0.5) and optionally colour
jittered (``colour_jitter``; STEPS's RobotCar and nuScenes loaders have none: their
``color_aug`` is ``color``; the jitter here is Monodepth2's, brightness, contrast and
saturation within ``1 ± colour_jitter`` and hue within ``± colour_jitter / 2``, applied
with probability 0.5, the same to every frame of an item).

A training batch (NumPy, float32; B the per-process batch, F frames, S ``num_scales``):

- ``night``, ``day``: (B, F, H, W, 3) in [0, 1], RGB;
- ``night_<s>``, ``day_<s>`` for s in 1..S-1: (B, F, H // 2**s, W // 2**s, 3), area
  averages (STEPS's ``F.interpolate(mode="area")``);
- ``K``, ``inv_K``: (B, S, 4, 4) of the night frames per scale (STEPS's ``pack_data``);
  ``day_K``, ``day_inv_K`` the same for the day frames.

The iterator (``train_iterator`` of ``ldc_jax.data.pipeline``) is checkpointed with
the train state exactly as depth completion's is.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterator
from typing import Any

import cv2
import grain
import jax
import numpy as np

from ldc_jax.data.pipeline import Source, padded_indices
from ldc_jax.data.video.intrinsics import hflip, inverse, scale_intrinsics


@dataclasses.dataclass(frozen=True)
class SequenceAugment:
    """Augmentation and pyramid of the training batches."""

    flip: bool = True
    colour_jitter: float = 0.0  # Monodepth2's 0.2 when on; STEPS: 0 (none)
    num_scales: int = 1

    def __post_init__(self):
        if self.num_scales < 1:
            raise ValueError(f"num_scales must be at least 1, got {self.num_scales}")
        if not 0 <= self.colour_jitter < 1:
            raise ValueError(f"colour_jitter must be in [0, 1), got {self.colour_jitter}")


def _jitter(frames: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """Monodepth2-style colour jitter of uint8 frames (F, H, W, 3), one draw for all frames."""
    b, c, s = (np.float32(v) for v in rng.uniform(1 - strength, 1 + strength, 3))
    hue = float(rng.uniform(-strength / 2, strength / 2))
    order = rng.permutation(4)
    x = frames.astype(np.float32) / 255.0
    for op in order:
        if op == 0:
            x = x * b
        elif op == 1:
            grey = (x @ np.array([0.299, 0.587, 0.114], np.float32)).mean(axis=(1, 2))
            x = (x - grey[:, None, None, None]) * c + grey[:, None, None, None]
        elif op == 2:
            grey = (x @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
            x = (x - grey) * s + grey
        else:
            hsv = np.stack([cv2.cvtColor(np.clip(f, 0, 1), cv2.COLOR_RGB2HSV) for f in x])
            hsv[..., 0] = (hsv[..., 0] + hue * 360.0) % 360.0
            x = np.stack([cv2.cvtColor(f, cv2.COLOR_HSV2RGB) for f in hsv])
        x = np.clip(x, 0, 1).astype(np.float32)
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


def _area_halves(x: np.ndarray, s: int) -> np.ndarray:
    """(F, H, W, 3) float -> (F, H // 2**s, W // 2**s, 3) area averages."""
    F, H, W, C = x.shape
    h, w = H // 2 ** s, W // 2 ** s
    if h * 2 ** s == H and w * 2 ** s == W:
        return x.reshape(F, h, 2 ** s, w, 2 ** s, C).mean(axis=(2, 4))
    return np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in x])


def prepare(item: dict[str, Any], rng: np.random.Generator, aug: SequenceAugment,
            prefix: str) -> dict[str, np.ndarray]:
    """One item -> its arrays of a training batch (flip, jitter, pyramid, K per scale)."""
    frames, K = item["frames"], item["K"]
    if aug.flip and rng.random() < 0.5:
        flipped, K = hflip(list(frames), K)
        frames = np.stack(flipped)
    if aug.colour_jitter > 0 and rng.random() < 0.5:
        frames = _jitter(frames, rng, aug.colour_jitter)
    x = frames.astype(np.float32) / 255.0
    _, H, W, _ = x.shape
    out = {prefix: x}
    for s in range(1, aug.num_scales):
        out[f"{prefix}_{s}"] = _area_halves(x, s)
    Ks = np.stack([scale_intrinsics(K, H, W, s) for s in range(aug.num_scales)]).astype(np.float32)
    k_name = "K" if prefix == "night" else f"{prefix}_K"
    out[k_name] = Ks
    out[f"{prefix}_inv_K" if prefix != "night" else "inv_K"] = np.stack([inverse(k) for k in Ks])
    return out


@functools.lru_cache(maxsize=4)
def _day_order(seed: int, epoch: int, n_day: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch, 1]).permutation(n_day)


class _PairWithDay(grain.transforms.MapWithIndex):
    """Attach to the night item at global position g the day item of g's epoch."""

    def __init__(self, day: Source, epoch_len: int, seed: int):
        self.day, self.epoch_len, self.seed = day, epoch_len, seed

    def map_with_index(self, index: int, night_item):
        epoch, k = divmod(int(index), self.epoch_len)
        order = _day_order(self.seed, epoch, len(self.day))
        return {"night": night_item, "day": self.day[int(order[k % len(order)])]}


class _Prepare(grain.transforms.RandomMap):
    def __init__(self, aug: SequenceAugment):
        self.aug = aug

    def random_map(self, pair, rng: np.random.Generator):
        out = prepare(pair["night"], rng, self.aug, "night")
        if pair.get("day") is not None:
            out.update(prepare(pair["day"], rng, self.aug, "day"))
        return out


class _NightOnly(grain.transforms.Map):
    def map(self, night_item):
        return {"night": night_item}


def sequence_train_dataset(
    night: Source,
    day: Source | None = None,
    *,
    batch_size: int,
    augment: SequenceAugment = SequenceAugment(),
    seed: int,
    shard_index: int | None = None,
    shard_count: int | None = None,
) -> grain.MapDataset:
    """Shuffled, repeated, augmented batches of night items (paired with day items when
    ``day`` is given), ``batch_size`` per process.

    As ``ldc_jax.data.pipeline.train_dataset``: every process walks the same global
    batches (``shard_count * batch_size``, an epoch's remainder dropped) and takes its
    own rows, so the batches do not depend on the process count.
    """
    if len(night) == 0:
        raise ValueError("the night training source is empty")
    if day is not None and len(day) == 0:
        raise ValueError("the day training source is empty")
    shard_index = jax.process_index() if shard_index is None else shard_index
    shard_count = jax.process_count() if shard_count is None else shard_count
    per_step = batch_size * shard_count
    if len(night) < per_step:
        raise ValueError(f"{len(night)} night samples cannot fill a global batch of "
                         f"{shard_count} x {batch_size}")
    epoch = len(night) // per_step * per_step
    ds = grain.MapDataset.source(night).seed(seed).shuffle()[:epoch].repeat()
    ds = ds.map_with_index(_PairWithDay(day, epoch, seed)) if day is not None else ds.map(_NightOnly())
    return (ds.random_map(_Prepare(augment))
            .batch(batch_size, drop_remainder=True)[shard_index::shard_count])


def sequence_eval_batches(source: Source, *, batch_size: int) -> Iterator[dict[str, Any]]:
    """Every item once, in order: ``frames`` (B, F, H, W, 3) float32 in [0, 1], ``depth``
    (B, Hd, Wd) metres where the items have it, ``K`` (B, 4, 4) where they have it, ``mask``
    (B,) 0 on the padding (the last batch repeats its last item) and ``names``."""
    for idx, real in padded_indices(len(source), batch_size):
        items = [source[i] for i in idx]
        batch: dict[str, Any] = {
            "frames": np.stack([it["frames"] for it in items]).astype(np.float32) / 255.0}
        for key in ("depth", "K"):
            if all(key in it for it in items):
                batch[key] = np.stack([it[key] for it in items]).astype(np.float32)
        batch["mask"] = np.array([1.0] * real + [0.0] * (batch_size - real), np.float32)
        batch["names"] = [str(it.get("name", i)) for it, i in zip(items, idx)][:real]
        yield batch
