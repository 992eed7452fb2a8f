"""Training: smoke run, non-finite skipping, exact resume after a hard kill, best model, remat settings.

The resume test runs ``train.py`` in subprocesses; the persistent compilation
cache keeps the repeats cheap. Several devices and processes: ``test_distributed.py``.
"""

from __future__ import annotations

import collections
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import tiny
from ldc_jax import sharding
from ldc_jax.models import checkpoint
from ldc_jax.train import step as ts
from ldc_jax.train.run import TrainingStopped, build, initial_state, train_and_evaluate
from tests.conftest import run_python


def _losses(workdir) -> dict[int, float]:
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    return {r["step"]: r["loss"] for r in rows}


def test_one_step_smokerun_python(tmp_path):
    config = tiny.get_config()
    config.train.num_steps = 1
    result = train_and_evaluate(config, tmp_path)
    record = json.loads((tmp_path / "metrics.jsonl").read_text().splitlines()[0])
    for key in ("step", "loss", "depth_l2", "sci_fidelity", "sci_smoothness", "lr", "images_per_s"):
        assert key in record
    assert record["step"] == 1 and np.isfinite(record["loss"])
    assert np.isfinite(result["per_image_mean"]["rmse"])
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["per_image_mean"]["count"] > 0
    assert list((tmp_path / "eval" / "panels").glob("*.png"))
    assert len(list((tmp_path / "eval" / "pred").glob("*.png"))) == config.data.test_size
    assert list((tmp_path / "tb").glob("events.*"))
    model = checkpoint.load_model(tmp_path / "model")
    assert model.config.bc == config.model.bc

    # The main job's second command, on this workdir: the exported model gives the same numbers.
    proc = run_python(["eval.py", "--config", "configs/tiny.py", "--workdir", str(tmp_path)])
    report = tmp_path / "report"
    again = json.loads((report / "metrics.json").read_text())
    assert again["per_image"] == metrics["per_image"]
    assert "IP-Basic (fast)" in json.loads((report / "comparison.json").read_text())
    assert (report / "report.md").exists() and f"report: {report / 'report.md'}" in proc.stdout


def test_norm_and_finite_by_hand():
    """One reduction for the metric and the gate: sqrt(3^2 + 4^2 + 12^2) = 13; any NaN or
    infinity, or a sum of squares past float32's range, is not finite; float16 leaves are
    summed in float32 (300^2 overflows float16, not float32)."""
    tree = {"a": jnp.array([3.0, 4.0]), "b": {"c": jnp.array([[12.0]])}}
    norm, finite = jax.jit(ts.norm_and_finite)(tree)
    assert float(norm) == pytest.approx(13.0) and bool(finite)
    for bad in (jnp.nan, jnp.inf, -jnp.inf, 2e19):
        assert not bool(ts.norm_and_finite({**tree, "d": jnp.array([1.0, bad])})[1]), bad
    norm16, finite16 = ts.norm_and_finite({"h": jnp.array([300.0, 400.0], jnp.float16)})
    assert float(norm16) == pytest.approx(500.0) and bool(finite16)


def test_non_finite_updates_are_skipped_and_counted():
    config = tiny.get_config()
    run = build(config)
    state = initial_state(config, run)
    before = jax.device_get(state.params)
    rng = np.random.default_rng(0)
    bad = {
        "rgb": rng.random((2, 32, 64, 3), np.float32), "gray": rng.random((2, 32, 64, 1), np.float32),
        "sparse": np.zeros((2, 32, 64, 1), np.float32), "gt": np.full((2, 32, 64, 1), np.inf, np.float32),
    }
    for expected in (1, 2):
        state, metrics = run.step(state, sharding.global_batch(run.mesh, bad), jax.random.key(0))
        assert float(metrics["finite"]) == 0.0
        assert int(state.skipped) == expected and int(state.skipped_total) == expected
    after = jax.device_get(state.params)
    for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(after)):
        np.testing.assert_array_equal(a, b)


def test_training_stops_after_k_consecutive_skips(tmp_path, monkeypatch):
    import ldc_jax.train.run as train_lib

    original = train_lib.make_source

    class NanGroundTruth:
        def __init__(self, source):
            self.source = source

        def __len__(self):
            return len(self.source)

        def __getitem__(self, i):
            ex = dict(self.source[i])
            ex["gt"] = np.full_like(ex["gt"], np.inf)
            return ex

    monkeypatch.setattr(train_lib, "make_source", lambda *a, **k: NanGroundTruth(original(*a, **k)))
    config = tiny.get_config()
    config.train.num_steps = 10
    config.train.max_consecutive_skips = 2
    with pytest.raises(TrainingStopped, match="2 consecutive steps"):
        train_and_evaluate(config, tmp_path)


def test_resume_after_hard_kill_is_bitwise_exact(tmp_path):
    base = ["train.py", "--config", "configs/tiny.py", "--config.train.num_steps=4", "--config.train.checkpoint_every=1"]
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    run_python([*base, "--workdir", str(straight)])
    killed = run_python([*base, "--workdir", str(resumed), "--config.train.debug_exit_after=2"], check=False)
    assert killed.returncode == 3, killed.stderr[-2000:]
    assert max(_losses(resumed)) == 2
    run_python([*base, "--workdir", str(resumed)])
    a, b = _losses(straight), _losses(resumed)
    assert sorted(b) == [1, 2, 3, 4]
    for step in (3, 4):
        assert a[step] == b[step], (step, a[step], b[step])


def test_eval_state_is_pure_pytree():
    # The step's state must round-trip through jax.tree operations (no hidden Python state).
    config = tiny.get_config()
    run = build(config)
    state = initial_state(config, run)
    leaves, treedef = jax.tree.flatten(state)
    again = jax.tree.unflatten(treedef, [jnp.asarray(x) for x in leaves])
    assert isinstance(again, ts.TrainState)


def test_best_model_is_kept(tmp_path):
    config = tiny.get_config()
    config.train.num_steps = 2
    config.train.eval_every = 1
    train_and_evaluate(config, tmp_path)
    meta = json.loads((tmp_path / "best" / checkpoint.META_FILE).read_text())
    evals = [json.loads((tmp_path / d / "metrics.json").read_text())["per_image_mean"]["rmse"] for d in ("eval_1", "eval")]
    assert meta["rmse"] == pytest.approx(min(evals)) and meta["step"] in (1, 2)


def test_build_passes_the_remat_settings_to_the_step(monkeypatch):
    """Tracing build()'s train step (no compilation) wraps each chosen segment once in the
    configured recomputation. That remat leaves the step's values unchanged is checked on
    the model (tests/test_remat.py) and on a trained step (one device against four, above)."""
    from flax import nnx

    from ldc_jax.models import ldcnet

    calls: collections.Counter = collections.Counter()
    tied, checkpointed = ldcnet.tied_remat_call, nnx.remat

    def counting_tied(module, *args):
        calls["tied"] += 1
        return tied(module, *args)

    def counting_checkpoint(fn, *a, **k):
        calls["checkpoint"] += 1
        return checkpointed(fn, *a, **k)

    monkeypatch.setattr(ldcnet, "tied_remat_call", counting_tied)
    monkeypatch.setattr(ldcnet.nnx, "remat", counting_checkpoint)
    batch = {k: np.zeros((2, 32, 64, c), np.float32) for k, c in (("rgb", 3), ("gray", 1), ("sparse", 1), ("gt", 1))}
    config = tiny.get_config()
    config.train.compiler_options = ""  # jax.jit takes compiler options only at the top level, not under make_jaxpr
    for remat, impl, segments, want in (
        (False, "tied", "*", {}),
        (True, "checkpoint", "*", {"checkpoint": 22}),
        (True, "tied", "level<=1/1", {"tied": 5}),
    ):
        config.train.remat, config.train.remat_impl, config.train.remat_segments = remat, impl, segments
        run = build(config)
        state = initial_state(config, run)
        calls.clear()
        jax.make_jaxpr(run.step)(state, sharding.global_batch(run.mesh, batch), jax.random.key(0))
        assert dict(calls) == want, (remat, impl, segments)


def test_build_names_a_remat_segment_pattern_that_matches_nothing():
    config = tiny.get_config()
    config.train.remat, config.train.remat_segments = True, "decoder.0"
    with pytest.raises(ValueError, match="'decoder.0' matches none of LDCNet's segments"):
        build(config)
