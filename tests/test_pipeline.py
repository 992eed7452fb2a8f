"""grain pipelines: augmentation consistency, exact iterator restore, padded evaluation batches."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ldc_jax.data.pipeline import TrainAugment, eval_batches, train_dataset, train_iterator


class ColumnSource:
    """Examples whose pixels encode their column: rgb = column, sparse = gt = column + 1."""

    def __init__(self, n=10, h=8, w=12):
        self.n, self.h, self.w = n, h, w

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        col = np.tile(np.arange(self.w, dtype=np.float32), (self.h, 1))[..., None]
        rgb = np.repeat((col * 10 + i).astype(np.uint8), 3, axis=-1)
        return {"rgb": rgb, "sparse": col + 1, "gt": col + 1, "name": f"s{i}"}


def test_crop_and_flip_move_all_arrays_together():
    ds = train_dataset(ColumnSource(), batch_size=4, augment=TrainAugment(4, 6), seed=1, shard_index=0, shard_count=1)
    flips = 0
    for b in range(6):
        batch = ds[b]
        assert batch["rgb"].shape == (4, 4, 6, 3) and batch["gt"].shape == (4, 4, 6, 1)
        for k in range(4):
            col_from_rgb = np.round(batch["rgb"][k, ..., 0] * 255) // 10
            np.testing.assert_array_equal(col_from_rgb + 1, batch["sparse"][k, ..., 0])
            np.testing.assert_array_equal(batch["sparse"][k], batch["gt"][k])
            flips += int(batch["gt"][k, 0, 0, 0] > batch["gt"][k, 0, -1, 0])
    assert 0 < flips < 24  # both orientations occur


def test_restoring_iterator_state_reproduces_the_batches():
    ds = train_dataset(ColumnSource(), batch_size=3, augment=TrainAugment(4, 6, jitter=0.1), seed=7, shard_index=0, shard_count=1)
    it = train_iterator(ds)
    for _ in range(4):
        next(it)
    state = it.get_state()
    expected = [next(it) for _ in range(5)]
    fresh = train_iterator(ds)
    fresh.set_state(state)
    for want in expected:
        got = next(fresh)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])


def test_shards_are_disjoint_and_cover_the_source():
    seen = []
    for shard in range(2):
        ds = train_dataset(ColumnSource(n=8), batch_size=1, augment=TrainAugment(8, 12, flip=False), seed=0, shard_index=shard, shard_count=2)
        seen.append({int(ds[i]["rgb"][0, 0, 0, 0] * 255) % 10 for i in range(4)})
    assert seen[0].isdisjoint(seen[1]) and seen[0] | seen[1] == set(range(8))


def test_the_processes_rows_make_up_the_one_process_global_batches():
    """Two processes of 2 rows each see, together, exactly the batches of 4 that one process
    sees, epoch after epoch (10 samples: each epoch cut to two global batches)."""
    aug = TrainAugment(4, 6, jitter=0.1)
    whole = train_dataset(ColumnSource(n=10), batch_size=4, augment=aug, seed=5, shard_index=0, shard_count=1)
    parts = [train_dataset(ColumnSource(n=10), batch_size=2, augment=aug, seed=5, shard_index=p, shard_count=2)
             for p in range(2)]
    for k in range(6):
        for key in ("rgb", "gt"):
            np.testing.assert_array_equal(np.concatenate([parts[0][k][key], parts[1][k][key]]), whole[k][key])


def test_eval_batches_keep_every_sample_with_a_mask():
    batches = list(eval_batches(ColumnSource(n=5), batch_size=2))
    assert [b["mask"].tolist() for b in batches] == [[1, 1], [1, 1], [1, 0]]
    assert sum(len(b["names"]) for b in batches) == 5
    assert all(b["rgb"].shape == (2, 8, 12, 3) for b in batches)


class TwoSizeSource(ColumnSource):
    """Samples 0-2 of 8 x 12, sample 3 on of 8 x 10 (as KITTI's dates differ)."""

    def __getitem__(self, i):
        ex = super().__getitem__(i)
        return ex if i < 3 else {k: (v[:, :10] if isinstance(v, np.ndarray) else v) for k, v in ex.items()}


def test_eval_batches_of_mixed_sizes_name_two_samples():
    assert len(list(eval_batches(TwoSizeSource(n=5), batch_size=1))) == 5
    batches = eval_batches(TwoSizeSource(n=5), batch_size=2)
    next(batches)
    with pytest.raises(ValueError, match=r"s2 is 12x8 but s3 is 10x8; .*eval.batch_size=1"):
        next(batches)


def test_worker_processes_give_the_same_batches():
    ds = train_dataset(ColumnSource(), batch_size=2, augment=TrainAugment(4, 6), seed=3, shard_index=0, shard_count=1)
    inline, workers = train_iterator(ds), train_iterator(ds, workers=2)
    for _ in range(4):
        a, b = next(inline), next(workers)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


class CountingSource(ColumnSource):
    """ColumnSource that counts the examples read (from any thread)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.reads = 0

    def __getitem__(self, i):
        self.reads += 1
        return super().__getitem__(i)


def _reads_once_idle(source: CountingSource, timeout_s: float = 5.0) -> int:
    """The read count once the background threads have stopped reading for 0.3 s."""
    deadline, last = time.monotonic() + timeout_s, -1
    while source.reads != last and time.monotonic() < deadline:
        last = source.reads
        time.sleep(0.3)
    return source.reads


@pytest.mark.parametrize("threads, prefetch, ahead", [(1, 2, 2), (2, 3, 3), (0, 2, 0), (1, 0, 0)])
def test_read_ahead_is_bounded_by_prefetch_batches(threads, prefetch, ahead):
    source = CountingSource(n=400)
    ds = train_dataset(source, batch_size=2, augment=TrainAugment(4, 6), seed=0, shard_index=0, shard_count=1)
    it = train_iterator(ds, read_threads=threads, prefetch_batches=prefetch)
    first = next(it)
    assert _reads_once_idle(source) == 2 * (1 + ahead)
    np.testing.assert_array_equal(first["gt"], ds[0]["gt"])  # the order is unchanged
    for i in range(1, 4):
        np.testing.assert_array_equal(next(it)["gt"], ds[i]["gt"])


def test_negative_read_options_are_refused():
    ds = train_dataset(ColumnSource(), batch_size=2, augment=TrainAugment(4, 6), seed=0, shard_index=0, shard_count=1)
    with pytest.raises(ValueError, match="prefetch_batches=-1"):
        train_iterator(ds, prefetch_batches=-1)
