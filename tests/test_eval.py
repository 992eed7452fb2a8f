"""eval.py pieces: flip TTA, evaluation of converted released weights, the predict entry point."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from configs import tiny
from ldc_jax.data import image_io
from ldc_jax.evaluate import loop as eval_loop
from ldc_jax.evaluate.run import evaluate_checkpoint
from ldc_jax.models import checkpoint, functional
from ldc_jax.train.run import build, initial_state, train_and_evaluate
from tests.conftest import ROOT, require_fixtures


def test_flip_tta_is_mean_of_prediction_and_flipped_prediction():
    config = tiny.get_config()
    run = build(config)
    state = initial_state(config, run)
    graphdef, _, _ = functional.split_model(functional.abstract_model(run.model_config), train=False)
    forward = jax.jit(functional.make_eval_forward(graphdef))
    rng = np.random.default_rng(0)
    batch = {"rgb": jnp.asarray(rng.random((2, 32, 64, 3), np.float32)),
             "gray": jnp.asarray(rng.random((2, 32, 64, 1), np.float32)),
             "sparse": jnp.asarray(rng.random((2, 32, 64, 1), np.float32) * 10)}
    tta = eval_loop.make_predict(forward, flip_tta=True)(state.params, state.batch_stats, batch)["depth"]
    plain = forward(state.params, state.batch_stats, batch)["depth"]
    flipped = forward(state.params, state.batch_stats, {k: v[:, :, ::-1] for k, v in batch.items()})["depth"]
    np.testing.assert_allclose(tta, 0.5 * (plain + flipped[:, :, ::-1]), rtol=1e-5, atol=1e-5)
    assert not np.allclose(plain, flipped[:, :, ::-1])  # the check means something


def test_converted_released_weights_evaluate_and_initialise_training(tmp_path):
    fixture = require_fixtures("ldcnet_official", "state_dict.npz")
    out = tmp_path / "converted"
    subprocess.run([sys.executable, "-m", "ldc_jax.convert", "--input", str(fixture), "--output", str(out)],
                   check=True, cwd=ROOT, capture_output=True, timeout=300)
    config = tiny.get_config()
    results = evaluate_checkpoint(config, out, tmp_path / "eval")
    assert set(results) >= {"LDCNet (official, bc=4)", "IP-Basic (fast)"}
    assert (tmp_path / "eval" / "report.md").exists()
    # Training starts from exactly the converted weights and running statistics (what
    # train_and_evaluate does first; no train step is compiled for this).
    config.model.bc = 4
    config.train.init_from = str(out)
    state = initial_state(config, build(config))
    _, params, batch_stats = nnx.split(checkpoint.load_model(out), nnx.Param, nnx.BatchStat)
    for ours, converted in ((state.params, params), (state.batch_stats, batch_stats)):
        assert jax.tree.structure(ours) == jax.tree.structure(converted)
        for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(converted), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(state.step) == 0
    config.model.bc = 2
    with pytest.raises(ValueError, match="init_from"):
        train_and_evaluate(config, tmp_path / "mismatch")


def test_predict_cli_on_any_image_size(tmp_path):
    fixture = require_fixtures("ldcnet_official", "state_dict.npz")
    ckpt = tmp_path / "ckpt"
    subprocess.run([sys.executable, "-m", "ldc_jax.convert", "--input", str(fixture), "--output", str(ckpt)],
                   check=True, cwd=ROOT, capture_output=True, timeout=300)
    rng = np.random.default_rng(0)
    image_io.write_rgb(tmp_path / "rgb.png", rng.integers(0, 60, (37, 53, 3), dtype=np.uint8))
    sparse = np.where(rng.random((37, 53)) < 0.05, rng.uniform(2, 40, (37, 53)), 0.0)
    image_io.write_depth(tmp_path / "sparse.png", sparse)
    proc = subprocess.run([sys.executable, "-m", "ldc_jax.predict", "--checkpoint", str(ckpt), "--image", str(tmp_path / "rgb.png"),
                           "--sparse", str(tmp_path / "sparse.png"), "--output", str(tmp_path / "dense.png")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert image_io.read_depth(tmp_path / "dense.png").shape == (37, 53, 1)
    bad = subprocess.run([sys.executable, "-m", "ldc_jax.predict", "--checkpoint", str(ckpt), "--image", str(tmp_path / "nope.png"),
                          "--sparse", str(tmp_path / "sparse.png"), "--output", str(tmp_path / "x.png")],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "nope.png" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_evaluation_is_deterministic(tmp_path):
    from ldc_jax.data.sources import make_source

    config = tiny.get_config()
    run = build(config)
    state = initial_state(config, run)
    source = make_source(config.data, "test", seed=config.seed)
    kw = dict(batch_size=3, mesh=run.mesh, num_panels=0)  # 4 samples: the last batch is padded
    progress: list[str] = []
    first = eval_loop.evaluate(run.predict, state.params, state.batch_stats, source, out_dir=tmp_path / "a",
                              log=progress.append, **kw)
    assert len(progress) == 2, progress
    assert re.fullmatch(r"eval: 1/2 batches in \d+ s \(compiling included\)", progress[0]), progress
    assert re.fullmatch(r"eval: 2/2 batches, \d+ s", progress[1]), progress  # nothing left to estimate
    second = eval_loop.evaluate(run.predict, state.params, state.batch_stats, source, out_dir=tmp_path / "b", **kw)
    assert first["per_image"] == second["per_image"] and len(first["per_image"]) == 4
    assert (tmp_path / "a" / "metrics.json").read_text() == (tmp_path / "b" / "metrics.json").read_text()


def test_evaluation_through_the_step_cache_loads_its_program_and_scores_the_same(tmp_path, own_jax_cache):
    from ldc_jax.data.sources import make_source
    from ldc_jax.step_cache import StepCache

    config = tiny.get_config()
    run = build(config)
    state = initial_state(config, run)
    source = make_source(config.data, "test", seed=config.seed)
    kw = dict(batch_size=3, mesh=run.mesh, num_panels=0, log=lambda _: None)
    context = eval_loop.predict_context("ldcnet", dataclasses.asdict(run.model_config), flip_tta=False)
    plain = eval_loop.evaluate(run.predict, state.params, state.batch_stats, source, **kw)
    for hit in (False, True):  # a new cache object each time: the second run reads the first's file
        cache = StepCache(tmp_path / "steps", context)
        got = eval_loop.evaluate(run.predict, state.params, state.batch_stats, source, step_cache=cache, **kw)
        assert cache.last_hit is hit and cache.last_path.name.startswith("predict-")
        assert got["per_image"] == plain["per_image"]
    other = eval_loop.predict_context("ldcnet", dataclasses.asdict(run.model_config), flip_tta=True)
    assert StepCache(tmp_path / "steps", other).key("predict", ()) != cache.key("predict", ())


def test_evaluation_scores_the_illumination_of_every_real_sample(tmp_path):
    from ldc_jax.data.sources import make_source

    config = tiny.get_config()
    source = make_source(config.data, "test", seed=config.seed)  # 4 samples, batches of 3: one is padding
    mesh = jax.sharding.Mesh(np.array(jax.devices()[:1]), ("data",))

    def predict(params, batch_stats, batch):  # a flat map at 0.5: brightens 2x, below the clip
        illumination = jnp.full(batch["gray"].shape, 0.5, jnp.float32)
        return {"depth": batch["sparse"], "illumination": illumination,
                "enhanced": jnp.clip(batch["rgb"] / illumination, 0.0, 1.0)}

    result = eval_loop.evaluate(predict, {}, {}, source, batch_size=3, mesh=mesh, out_dir=tmp_path,
                                num_panels=0, save_predictions=False, log=lambda s: None)
    ill = result["illumination"]
    weights = np.array([0.299, 0.587, 0.114])
    gains = []
    for i in range(len(source)):
        rgb = source[i]["rgb"].astype(np.float64) / 255.0
        gains.append(np.mean(np.clip(2 * rgb, 0, 1) @ weights) / np.mean(rgb @ weights))
    assert ill["images"] == 4 and ill["rho_undefined"] == 4 and np.isnan(ill["rho"])
    assert ill["gain"] == pytest.approx(np.mean(gains), rel=1e-5)
    assert ill["spread"] == 1.0 and ill["map_mean"] == ill["map_p5"] == ill["map_p95"] == 0.5
    assert "| brightening gain |" in (tmp_path / "metrics.md").read_text()
    skipped = eval_loop.evaluate(predict, {}, {}, source, batch_size=3, mesh=mesh, num_panels=0,
                                 illumination=False, log=lambda s: None)
    assert "illumination" not in skipped and skipped["per_image"] == result["per_image"]
