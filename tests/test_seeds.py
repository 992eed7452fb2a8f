"""Seeds as a vmapped axis: k seeds of the tiny config trained as one program log the
losses of k separate runs, and each seed's model lands in its own run folder."""

from __future__ import annotations

import json

import numpy as np

from configs import tiny
from ldc_jax.train.run import train_and_evaluate
from ldc_jax.train.seeds import stack_trees, train_seeds_vmapped, unstack_tree

SEEDS = (0, 3)


def _config():
    c = tiny.get_config()
    c.train.num_steps = 5
    c.train.checkpoint_every = 5
    c.data.seed = -1  # every seed its own scenes too
    return c


def _losses(path, key="loss"):
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    return [r[key] for r in rows if key in r]


def test_vmapped_seeds_train_as_separate_runs(tmp_path):
    config = _config()
    dirs = [tmp_path / f"seed{s}" for s in SEEDS]
    results = train_seeds_vmapped(config, SEEDS, tmp_path / "vmap", dirs)
    for d in dirs:
        assert (d / "model" / "ldc_jax.json").is_file() and (d / "eval" / "metrics.json").is_file()
    # One separate run, of the second seed in the stack (the first would pass with any
    # slicing that always takes index 0).
    for seed, d, result in list(zip(SEEDS, dirs, results))[1:]:
        c = _config()
        c.seed = seed
        alone = train_and_evaluate(c, tmp_path / f"alone{seed}")
        want = _losses(tmp_path / f"alone{seed}" / "metrics.jsonl")
        got = _losses(tmp_path / "vmap" / "metrics.jsonl", f"loss@{seed}")
        assert len(got) == len(want) == 5
        # float32 sums in another order under vmap (the blocked weight gradients batch their
        # products), grown by Adam's first updates (about +-lr on near-zero gradients); the
        # two seeds' losses differ by tens of percent.
        np.testing.assert_allclose(got, want, rtol=1e-3)
        # The last evaluation follows Adam's last update (+-lr on zero-by-rounding gradients).
        np.testing.assert_allclose(result["per_image_mean"]["rmse"], alone["per_image_mean"]["rmse"],
                                   rtol=1e-3)
        assert json.loads((d / "config.json").read_text())["seed"] == seed
    a, b = (_losses(tmp_path / "vmap" / "metrics.jsonl", f"loss@{s}") for s in SEEDS)
    assert a != b  # the seeds differ


def test_stack_and_unstack_are_inverse():
    trees = [{"w": np.full((2, 3), i, np.float32), "n": np.int32(i)} for i in range(3)]
    stacked = stack_trees(trees)
    assert stacked["w"].shape == (3, 2, 3) and stacked["n"].shape == (3,)
    for t, u in zip(trees, unstack_tree(stacked, 3)):
        np.testing.assert_array_equal(u["w"], t["w"])
        assert int(u["n"]) == int(t["n"])
