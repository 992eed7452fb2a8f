"""The night-video training pipeline: day and night drawn together (master: night), flips
that carry K, the pyramid and its intrinsics, sharding, and an iterator that resumes
exactly from an orbax checkpoint."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from ldc_jax.data.pipeline import train_iterator
from ldc_jax.data.synthetic import SyntheticClipSource, SyntheticNightConfig
from ldc_jax.data.video.pipeline import (
    SequenceAugment,
    sequence_eval_batches,
    sequence_train_dataset,
)
from ldc_jax.train.checkpoint import TrainCheckpointer

H, W = 8, 12
K0 = np.array([[10.0, 0, 5.0, 0], [0, 11.0, 3.0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)


class Tagged:
    """Items whose frames encode (tag, index): pixel value = 100 * tag + index, plus a
    left-to-right ramp in the green channel that shows a flip."""

    def __init__(self, n: int, tag: int):
        self.n, self.tag = n, tag

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        frames = np.zeros((3, H, W, 3), np.uint8)
        frames[..., 0] = 100 * self.tag + i
        frames[..., 1] = np.arange(W, dtype=np.uint8)[None, None, :] * 10
        frames[..., 2] = np.array([0, 1, 2], np.uint8)[:, None, None]  # frame id order
        return {"frames": frames, "K": K0.copy(), "name": f"{self.tag}-{i}"}


def _ids(batch, key):
    return np.rint(batch[key][:, 0, 0, 0, 0] * 255).astype(int) % 100


def test_day_and_night_drawn_together_each_epoch_its_own_pairing():
    night, day = Tagged(6, 1), Tagged(4, 2)
    ds = sequence_train_dataset(night, day, batch_size=2, seed=3,
                                augment=SequenceAugment(flip=False), shard_index=0, shard_count=1)
    epochs = []
    for e in range(3):
        batches = [ds[3 * e + k] for k in range(3)]
        n_ids = np.concatenate([_ids(b, "night") for b in batches])
        d_ids = np.concatenate([_ids(b, "day") for b in batches])
        assert sorted(n_ids) == list(range(6))  # every night item once an epoch
        # The day set, shorter, is shuffled per epoch and repeated within it.
        assert sorted(d_ids[:4]) == list(range(4)) and set(d_ids) <= set(range(4))
        epochs.append((tuple(n_ids), tuple(d_ids)))
    assert len({e[1] for e in epochs}) > 1 and len({e[0] for e in epochs}) > 1
    b = ds[0]
    np.testing.assert_array_equal(b["night"][0, :, 0, 0, 2] * 255, [0, 1, 2])  # frame order kept


def test_flip_mirrors_frames_and_moves_cx():
    ds = sequence_train_dataset(Tagged(8, 1), None, batch_size=8, seed=0,
                                augment=SequenceAugment(num_scales=2), shard_index=0,
                                shard_count=1)
    b = ds[0]
    ramp = np.rint(b["night"][:, 0, 0, :, 1] * 255)
    flipped = ramp[:, 0] > ramp[:, -1]
    assert 0 < flipped.sum() < 8
    np.testing.assert_array_equal(ramp[flipped], np.tile(np.arange(W)[::-1] * 10, (flipped.sum(), 1)))
    cx = b["K"][:, 0, 0, 2]
    np.testing.assert_allclose(cx[flipped], W - 5.0)
    np.testing.assert_allclose(cx[~flipped], 5.0)
    # Scale 1: K's first row times 6/12, second row times 4/8 (STEPS's pack_data).
    np.testing.assert_allclose(b["K"][~flipped][:, 1, 0, 0], 5.0)
    np.testing.assert_allclose(b["K"][~flipped][:, 1, 1, 2], 1.5)
    np.testing.assert_allclose(b["inv_K"] @ b["K"], np.broadcast_to(np.eye(4), b["K"].shape),
                               atol=1e-6)
    assert b["night_1"].shape == (8, 3, H // 2, W // 2, 3)
    # Area average: the ramp's pairs (0, 10), (20, 30), ... average to 5, 25, ...
    first = np.rint(b["night_1"][~flipped][0, 0, 0, :, 1] * 255)
    np.testing.assert_array_equal(first, np.arange(W // 2) * 20 + 5)
    assert "day" not in b


def test_shards_are_rows_of_the_global_batch():
    night, day = Tagged(8, 1), Tagged(5, 2)
    whole = sequence_train_dataset(night, day, batch_size=4, seed=1, shard_index=0, shard_count=1)
    parts = [sequence_train_dataset(night, day, batch_size=2, seed=1, shard_index=i,
                                    shard_count=2) for i in range(2)]
    for step in range(3):
        for key in ("night", "day", "K", "day_K"):
            np.testing.assert_array_equal(
                whole[step][key], np.concatenate([parts[0][step][key], parts[1][step][key]]))


class SameFrames(Tagged):
    def __getitem__(self, i):
        item = super().__getitem__(i)
        item["frames"][..., 2] = 40
        return item


def test_colour_jitter_is_one_draw_per_item():
    src = SameFrames(4, 1)
    ds = sequence_train_dataset(src, None, batch_size=4, seed=2, shard_index=0, shard_count=1,
                                augment=SequenceAugment(flip=False, colour_jitter=0.2))
    b = ds[0]
    plain = sequence_train_dataset(src, None, batch_size=4, seed=2, shard_index=0,
                                   shard_count=1, augment=SequenceAugment(flip=False))[0]
    changed = np.abs(b["night"] - plain["night"]).reshape(4, -1).max(1) > 0.01
    assert changed.any()
    for item in b["night"]:  # the same draw for every frame of an item
        np.testing.assert_array_equal(item[1:], np.broadcast_to(item[:1], item[1:].shape))
    with pytest.raises(ValueError, match="colour_jitter"):
        SequenceAugment(colour_jitter=1.5)


def test_iterator_resumes_exactly_from_a_checkpoint(tmp_path):
    cfg = SyntheticNightConfig(height=16, width=24)
    night = SyntheticClipSource(6, seed=0, split="train", config=cfg)
    day = SyntheticClipSource(4, seed=1, split="train", view="day", config=cfg)
    ds = sequence_train_dataset(night, day, batch_size=2, seed=5,
                                augment=SequenceAugment(colour_jitter=0.2, num_scales=2),
                                shard_index=0, shard_count=1)
    it = train_iterator(ds)
    for _ in range(4):
        next(it)
    ckpt = TrainCheckpointer(tmp_path / "ckpt")
    state = {"w": jnp.arange(3.0)}
    ckpt.save(4, state, it)
    ckpt.wait()
    expected = [next(it) for _ in range(3)]
    fresh = train_iterator(ds)
    step, restored = TrainCheckpointer(tmp_path / "ckpt").restore(state, fresh)
    assert step == 4
    np.testing.assert_array_equal(restored["w"], state["w"])
    for want in expected:
        got = next(fresh)
        assert set(got) == set(want)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
    ckpt.close()


def test_eval_batches_pad_and_mask():
    cfg = SyntheticNightConfig(height=16, width=24)
    src = SyntheticClipSource(3, seed=0, split="test", frame_ids=(0,), config=cfg)
    batches = list(sequence_eval_batches(src, batch_size=2))
    assert [b["frames"].shape for b in batches] == [(2, 1, 16, 24, 3)] * 2
    assert batches[1]["mask"].tolist() == [1.0, 0.0]
    assert batches[1]["depth"].shape == (2, 16, 24) and len(batches[1]["names"]) == 1


def test_errors():
    with pytest.raises(ValueError, match="night training source is empty"):
        sequence_train_dataset(Tagged(0, 1), None, batch_size=1, seed=0)
    with pytest.raises(ValueError, match="day training source is empty"):
        sequence_train_dataset(Tagged(2, 1), Tagged(0, 2), batch_size=1, seed=0)
    with pytest.raises(ValueError, match="cannot fill"):
        sequence_train_dataset(Tagged(2, 1), None, batch_size=3, seed=0, shard_index=0,
                               shard_count=1)
