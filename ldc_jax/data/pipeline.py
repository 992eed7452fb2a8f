"""grain input pipelines: training (shuffled, augmented, batched) and evaluation (every sample, padded).

A source is any random-access object (``__len__``, ``__getitem__``) whose
examples follow the common format: ``rgb`` uint8 (H, W, 3), ``sparse`` and
``gt`` float32 metres (H, W, 1), ``name`` str (``gray`` is recomputed after
augmentation). Batches are dicts of NumPy arrays, NHWC float32:
``rgb`` in [0, 1], ``gray`` (luma / 255 as the released loader), ``sparse``,
``gt`` in metres, and for evaluation a ``mask`` (N,) marking real samples.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any, Protocol

import grain
import jax
import numpy as np

from ldc_jax.data.image_io import gray_of

# The released Jitter: PCA lighting noise with ImageNet's eigenvectors (0..255 scale).
_PCA_EIGVAL = np.array([0.2175, 0.0188, 0.0045], np.float32)
_PCA_EIGVEC = np.array(
    [[-0.5675, 0.7192, 0.4009], [-0.5808, -0.0045, -0.8140], [-0.5836, -0.6948, 0.4203]], np.float32
)


class Source(Protocol):
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> dict[str, Any]: ...


@dataclasses.dataclass(frozen=True)
class TrainAugment:
    """Random crop to (height, width), horizontal flip, optional PCA colour jitter."""

    height: int
    width: int
    flip: bool = True
    jitter: float = 0.0  # std of the PCA lighting coefficients; 0 = off (released: 0.1)


def _crop_flip_jitter(example: dict[str, Any], rng: np.random.Generator, aug: TrainAugment) -> dict[str, Any]:
    rgb, sparse, gt = example["rgb"], example["sparse"], example["gt"]
    h, w = rgb.shape[:2]
    if h < aug.height or w < aug.width:
        raise ValueError(
            f"{example.get('name', '?')}: image {w}x{h} is smaller than the crop {aug.width}x{aug.height}"
        )
    y0 = int(rng.integers(0, h - aug.height + 1))
    x0 = int(rng.integers(0, w - aug.width + 1))
    window = (slice(y0, y0 + aug.height), slice(x0, x0 + aug.width))
    rgb, sparse, gt = rgb[window], sparse[window], gt[window]
    if aug.flip and rng.random() < 0.5:
        rgb, sparse, gt = rgb[:, ::-1], sparse[:, ::-1], gt[:, ::-1]
    if aug.jitter > 0:
        alpha = rng.normal(0.0, aug.jitter, 3).astype(np.float32)
        shift = _PCA_EIGVEC @ (alpha * _PCA_EIGVAL) * 255.0
        rgb = np.clip(rgb.astype(np.float32) + shift, 0, 255).round().astype(np.uint8)
    return {**example, "rgb": np.ascontiguousarray(rgb), "sparse": np.ascontiguousarray(sparse), "gt": np.ascontiguousarray(gt)}


def to_model_inputs(example: dict[str, Any]) -> dict[str, np.ndarray]:
    """Common format -> float32 arrays the model takes (names dropped)."""
    rgb = example["rgb"]
    return {
        "rgb": rgb.astype(np.float32) / 255.0,
        "gray": gray_of(rgb),
        "sparse": example["sparse"].astype(np.float32),
        "gt": example["gt"].astype(np.float32),
    }


class _Augment(grain.transforms.RandomMap):
    def __init__(self, aug: TrainAugment):
        self.aug = aug

    def random_map(self, example, rng: np.random.Generator):
        return to_model_inputs(_crop_flip_jitter(example, rng, self.aug))


def train_dataset(
    source: Source,
    *,
    batch_size: int,
    augment: TrainAugment,
    seed: int,
    shard_index: int | None = None,
    shard_count: int | None = None,
) -> grain.MapDataset:
    """Shuffled, repeated, augmented batches of ``batch_size`` (per process).

    Every process walks the same shuffled and augmented sequence of global batches
    (``shard_count * batch_size`` samples, remainder of an epoch dropped) and takes
    its own ``batch_size`` rows of each, rows ``shard_index * batch_size`` on: the
    global batches, and so a run's losses, do not depend on the process count.
    Defaults: this JAX process of all of them.
    """
    if len(source) == 0:
        raise ValueError("the training source is empty")
    shard_index = jax.process_index() if shard_index is None else shard_index
    shard_count = jax.process_count() if shard_count is None else shard_count
    if len(source) < batch_size * shard_count:
        raise ValueError(f"{len(source)} samples cannot fill a global batch of {shard_count} x {batch_size}")
    ds = grain.MapDataset.source(source)
    epoch = len(ds) // (batch_size * shard_count) * batch_size * shard_count
    # Each epoch's shuffle cut to whole global batches, then the process's rows of each.
    per_epoch = ds.seed(seed).shuffle()[:epoch]
    return (
        per_epoch.repeat()
        .random_map(_Augment(augment))
        .batch(batch_size, drop_remainder=True)[shard_index::shard_count]
    )


def train_iterator(
    ds: grain.MapDataset, *, workers: int = 0, read_threads: int = 1, prefetch_batches: int = 2
) -> grain.DatasetIterator:
    """A checkpointable iterator; ``workers`` > 0 prefetches in that many processes.

    In each process ``read_threads`` threads read at most ``prefetch_batches``
    batches ahead of the consumer (0 for either: read on demand). With grain's
    own defaults (16 threads, 500 elements) the iterator kept generating batches
    in the background until 500 were held: gigabytes of host memory at full
    size, and threads competing with the train step for the CPU.
    """
    if read_threads < 0 or prefetch_batches < 0:
        raise ValueError(f"read_threads={read_threads} and prefetch_batches={prefetch_batches} must be >= 0")
    options = grain.ReadOptions(num_threads=read_threads, prefetch_buffer_size=prefetch_batches)
    it_ds = ds.to_iter_dataset(read_options=options)
    if workers > 0:
        from absl import flags

        if not flags.FLAGS.is_parsed():  # grain's workers read absl flags; outside an absl app
            flags.FLAGS.mark_as_parsed()
        it_ds = it_ds.mp_prefetch(grain.MultiprocessingOptions(num_workers=workers))
    return iter(it_ds)


def padded_indices(n: int, batch_size: int) -> Iterator[tuple[list[int], int]]:
    """Every index of ``range(n)`` once, in order, in batches of ``batch_size``, the last
    padded by repeating its last index: ``(indices, real)``, ``real`` the unpadded count."""
    if n == 0:
        raise ValueError("the evaluation source is empty")
    for start in range(0, n, batch_size):
        idx = list(range(start, min(start + batch_size, n)))
        real = len(idx)
        yield idx + [idx[-1]] * (batch_size - real), real


def eval_batches(source: Source, *, batch_size: int) -> Iterator[dict[str, np.ndarray]]:
    """Every sample once, in order; the last batch padded by repeating its last sample,
    with ``mask`` 0 for the padding so that shapes never change. Adds ``names``.

    A batch's images must share one size (``ValueError`` naming two that differ: KITTI's
    dates, for one, have images of five sizes; evaluate those with ``batch_size=1``)."""
    for idx, real in padded_indices(len(source), batch_size):
        examples = [source[i] for i in idx]
        sizes = {e["rgb"].shape[:2]: e.get("name", i) for e, i in zip(examples, idx)}
        if len(sizes) > 1:
            (a, na), (b, nb) = list(sizes.items())[:2]
            raise ValueError(f"evaluation batch of {batch_size}: {na} is {a[1]}x{a[0]} but {nb} is {b[1]}x{b[0]}; "
                             f"images of several sizes need eval.batch_size=1")
        batch = {k: np.stack([to_model_inputs(e)[k] for e in examples]) for k in ("rgb", "gray", "sparse", "gt")}
        batch["mask"] = np.array([1.0] * real + [0.0] * (batch_size - real), np.float32)
        batch["names"] = [str(e.get("name", i)) for e, i in zip(examples, idx)][:real]
        yield batch
