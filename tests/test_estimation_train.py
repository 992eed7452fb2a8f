"""Depth estimation's objective, optimisers, steps and runs (``ldc_jax.estimation``)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from configs import estimation_default
from ldc_jax.data.synthetic.clip_dataset import SyntheticClipSource
from ldc_jax.data.synthetic.clips import relative_pose
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.estimation import evaluate as est_eval
from ldc_jax.estimation.model import EstimationConfig, EstimationNet
from ldc_jax.estimation.objective import loss_config, night_objective, view_synthesis_losses
from ldc_jax.estimation.train_step import enhancer_labels, make_optimizers
from ldc_jax.step_cache import StepCache
from tests.conftest import run_python

FRAME_IDS = (0, -1, 1)


def _clip(index: int = 0, h: int = 64, w: int = 96):
    src = SyntheticClipSource(2, 3, "train", FRAME_IDS, "day", SyntheticNightConfig(height=h, width=w))
    return src[index]


def _area_pyramid(image: np.ndarray, scales: int) -> list[np.ndarray]:
    """(B, H, W, C) -> area halvings, written here as 2x2 block means."""
    out = [image]
    for _ in range(1, scales):
        x = out[-1]
        b, h, w, c = x.shape
        out.append(x.reshape(b, h // 2, 2, w // 2, 2, c).mean(axis=(2, 4)))
    return out


def _true_disparity(depth: np.ndarray, min_depth=0.1, max_depth=100.0) -> np.ndarray:
    """The sigmoid output whose disp_to_depth is ``depth`` (the inverse map, by hand)."""
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return (1.0 / np.clip(depth, min_depth, max_depth) - lo) / (hi - lo)


def _photometric(item, poses_from: dict[int, int], cfg) -> float:
    frames = item["frames"][None].astype(np.float32) / 255.0
    K = item["K"][None]
    disp = _true_disparity(item["depth"])[None, ..., None].astype(np.float32)
    poses = {f: jnp.asarray(relative_pose(item["pose"], 0, FRAME_IDS.index(poses_from[f]))[None], jnp.float32)
             for f in (-1, 1)}
    pyramid = [jnp.asarray(p) for p in _area_pyramid(frames[:, 0], 1)]
    terms = view_synthesis_losses([jnp.asarray(disp)], jnp.asarray(frames), pyramid, poses, jnp.asarray(K),
                                  jnp.asarray(np.linalg.inv(K)), FRAME_IDS, cfg, jax.random.key(0))
    return float(terms["photometric"])


def test_true_depth_and_poses_explain_the_frames_better_than_swapped_poses():
    """With the renderer's own depth and poses, the warped frames match the target better than
    with the two sources' poses exchanged (which is what a frame-order slip would do) and
    better than the identity (auto-masking switched off)."""
    cfg = loss_config()
    cfg.automask = False
    item = _clip()
    right = _photometric(item, {-1: -1, 1: 1}, cfg)
    swapped = _photometric(item, {-1: 1, 1: -1}, cfg)
    still = _photometric(item, {-1: 0, 1: 0}, cfg)
    assert right < 0.8 * swapped, (right, swapped)
    assert right < 0.8 * still, (right, still)


def _batch(h: int = 64, w: int = 96, b: int = 2):
    items = [_clip(i, h, w) for i in range(b)]
    frames = np.stack([it["frames"] for it in items]).astype(np.float32) / 255.0
    batch = {"night": frames}
    levels = [_area_pyramid(frames[:, k], 5) for k in range(3)]
    for s in range(1, 5):
        batch[f"night_{s}"] = np.stack([levels[k][s] for k in range(3)], axis=1)
    K = np.stack([it["K"] for it in items])
    batch["K"] = np.repeat(K[:, None], 5, axis=1)
    batch["inv_K"] = np.linalg.inv(batch["K"])
    return {k: jnp.asarray(v, jnp.float32) for k, v in batch.items()}


@pytest.fixture(scope="module")
def tiny_model():
    return EstimationNet(EstimationConfig(depth_layers=18, enhancer="sci_ricd", fusion="iaicd"), seed=0)


def test_night_objective_weighs_its_terms_as_steps(tiny_model):
    """total = photometric + smoothness + 0.1 sci (STEPS's S_weight); the smoothness is that of
    each scale's mean-normalised disparity over 2^s, written out here."""
    cfg = loss_config()
    batch = _batch()
    terms, aux = nnx.jit(lambda m, b: night_objective(m, b, cfg, FRAME_IDS, jax.random.key(1)))(tiny_model, batch)
    want = terms["photometric"] + terms["smoothness"] + 0.1 * terms["sci"]
    np.testing.assert_allclose(float(terms["total"]), float(want), rtol=1e-6)
    assert set(aux) == {"disp", "illumination", "mask"}
    assert aux["disp"].shape == (2, 64, 96, 1)
    assert 0.0 < float(terms["sci"]) and 0.0 < float(terms["photometric"]) < 1.0


def test_mask_multiplies_the_warped_losses(tiny_model):
    """A zero uncertain-pixel mask zeroes the warped losses, so their minimum with the
    identity losses is 0 everywhere; a mask of ones changes nothing."""
    cfg = loss_config()
    item = _clip()
    frames = jnp.asarray(item["frames"][None].astype(np.float32) / 255.0)
    K = jnp.asarray(item["K"][None])
    disp = [jnp.full((1, 64, 96, 1), 0.05)]
    poses = {f: jnp.eye(4)[None] for f in (-1, 1)}
    args = (disp, frames, [frames[:, 0]], poses, K, jnp.linalg.inv(K), FRAME_IDS, cfg, jax.random.key(0))
    zero = view_synthesis_losses(*args, mask=jnp.zeros((1, 64, 96, 1)))
    ones = view_synthesis_losses(*args, mask=jnp.ones((1, 64, 96, 1)))
    none = view_synthesis_losses(*args)
    assert float(zero["photometric"]) == 0.0
    assert float(ones["photometric"]) == float(none["photometric"]) > 0.0


def test_the_evaluation_program_loads_from_the_step_cache_with_the_same_outputs(tiny_model, tmp_path,
                                                                                own_jax_cache):
    colour = jnp.asarray(np.random.default_rng(0).random((2, 64, 96, 3)), jnp.float32)
    context = est_eval.predict_context(tiny_model)
    got = []
    for hit in (False, True):  # a new cache object each time: the second reads the first's file
        cache = StepCache(tmp_path / "steps", context)
        got.append(jax.device_get(est_eval.make_predict(tiny_model, cache)(colour)))
        assert cache.last_hit is hit
    plain = jax.device_get(est_eval.make_predict(tiny_model)(colour))  # last: XLA compiles the first
    for outputs in got:
        jax.tree.map(np.testing.assert_array_equal, outputs, plain)
    other = EstimationNet(EstimationConfig(depth_layers=18, enhancer="sci", fusion="none"), seed=0)
    assert est_eval.predict_context(other) != context


def test_enhancer_gets_its_own_decay_and_clip():
    """Only S (the enhancer) carries weight decay: with zero gradients its parameters move and
    G's do not; S's gradient is clipped to norm 5 on its own."""
    model = EstimationNet(EstimationConfig(depth_layers=18, enhancer="sci", fusion="none"), seed=0)
    _, params, _ = nnx.split(model, nnx.Param, nnx.BatchStat)
    labels = enhancer_labels(params)
    flat = jax.tree_util.tree_leaves_with_path(labels)
    assert {v for _, v in flat} == {"S", "G"}
    assert all((v == "S") == (jax.tree_util.keystr(p).startswith("['enhancer']")) for p, v in flat)
    optim = estimation_default.get_config().optim
    tx, _, _ = make_optimizers(optim, 10)
    zeros = jax.tree.map(jnp.zeros_like, params)
    updates, _ = jax.jit(tx.update)(zeros, tx.init(params), params)
    moved = jax.tree.map(lambda u: float(jnp.max(jnp.abs(u))), updates)
    for (path, m), (_, label) in zip(jax.tree_util.tree_leaves_with_path(moved), flat):
        if label == "G":
            assert m == 0.0, jax.tree_util.keystr(path)
    assert max(m for (_, m), (_, lab) in zip(jax.tree_util.tree_leaves_with_path(moved), flat) if lab == "S") > 0
    # The wiring: S's part of the update is clip(5) -> L2 decay -> Adam on S's subtree
    # alone, G's part plain Adam on the rest, each chain built here by hand.
    rng = np.random.default_rng(0)
    grads = jax.tree.map(lambda p: jnp.asarray(rng.normal(0, 50.0, p.shape), p.dtype), params)
    got, _ = jax.jit(tx.update)(grads, tx.init(params), params)
    s_tx = optax.chain(optax.clip_by_global_norm(5.0), optax.add_decayed_weights(3e-4), optax.adam(1e-4))
    g_tx = optax.adam(1e-4)
    s_of = lambda t: t["enhancer"]  # noqa: E731
    want_s, _ = jax.jit(s_tx.update)(s_of(grads), s_tx.init(s_of(params)), s_of(params))
    for x, y in zip(jax.tree.leaves(s_of(got)), jax.tree.leaves(want_s)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-12)
    g_of = lambda t: t["depth"]  # noqa: E731
    want_g, _ = jax.jit(g_tx.update)(g_of(grads), g_tx.init(g_of(params)), g_of(params))
    for x, y in zip(jax.tree.leaves(g_of(got)), jax.tree.leaves(want_g)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-12)


def _losses(workdir) -> dict[int, float]:
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    return {r["step"]: r["loss"] for r in rows}


OPTIMISED = {"JAX_DISABLE_MOST_OPTIMIZATIONS": "0"}


def test_day_stage_resumes_exactly_and_night_stage_trains_with_its_prior(tmp_path, monkeypatch):
    """train.py on the tiny estimation config: the day stage killed after its step-2
    checkpoint and rerun ends with the same losses as a straight run; the night stage then
    trains against the exported day model (discriminator, pool) and ``eval.py --task
    estimation --checkpoint`` reproduces its evaluation."""
    for k, v in OPTIMISED.items():
        monkeypatch.setenv(k, v)
    import tests.conftest as conftest

    monkeypatch.setattr(conftest, "SUBPROCESS_ENV", {**conftest.SUBPROCESS_ENV, **OPTIMISED})
    base = ["train.py", "--config", "configs/estimation_tiny.py", "--config.train.stage=day",
            "--config.train.num_steps=3", "--config.train.checkpoint_every=1"]
    straight, resumed = tmp_path / "day", tmp_path / "day_resumed"
    run_python([*base, "--workdir", str(straight)])
    killed = run_python([*base, "--workdir", str(resumed), "--config.train.debug_exit_after=2"], check=False)
    assert killed.returncode == 3, killed.stderr[-2000:]
    run_python([*base, "--workdir", str(resumed)])
    a, b = _losses(straight), _losses(resumed)
    assert sorted(b) == [1, 2, 3]
    assert a[3] == b[3], (a, b)
    meta = json.loads((straight / "model" / "ldc_jax.json").read_text())
    assert meta["model"] == "estimation" and meta["model_config"]["enhancer"] == "none"

    night = tmp_path / "night"
    run_python(["train.py", "--config", "configs/estimation_tiny.py", "--workdir", str(night),
                "--config.train.num_steps=2", "--config.train.prior=True",
                f"--config.train.day_model={straight / 'model'}"])
    rows = [json.loads(line) for line in (night / "metrics.jsonl").read_text().splitlines()]
    assert {"photometric", "smoothness", "sci", "g_adv", "d_loss"} <= set(rows[-1])
    trained = json.loads((night / "eval" / "metrics.json").read_text())
    assert set(trained["per_image_mean"]) >= {"abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3"}
    assert (night / "eval" / "panels" / "000.png").exists()
    luma = trained["breakdown"]["luma"]  # dark / normal / over-exposed partition the valid pixels
    assert sum(v["count"] for v in luma.values()) == sum(m["n_pixels"] for m in trained["per_image"].values())
    out = tmp_path / "again"
    run_python(["eval.py", "--task", "estimation", "--config", "configs/estimation_tiny.py",
                "--checkpoint", str(night / "model"), "--out", str(out)])
    again = json.loads((out / "metrics.json").read_text())
    for key, value in trained["per_image_mean"].items():
        assert again["per_image_mean"][key] == pytest.approx(value, rel=1e-6), key


def test_prior_without_a_day_model_is_one_clear_error(tmp_path):
    proc = run_python(["train.py", "--config", "configs/estimation_tiny.py", "--workdir", str(tmp_path / "x"),
                       "--config.train.prior=True"], check=False)
    assert proc.returncode != 0
    assert "train.day_model" in proc.stderr.strip().splitlines()[-1]


def test_estimation_config_refuses_iaicd_without_an_enhancer():
    with pytest.raises(ValueError, match="needs an enhancer"):
        EstimationConfig(enhancer="none", fusion="iaicd")
    with pytest.raises(ValueError, match="unknown estimation model fields"):
        EstimationConfig.from_mapping({"bogus": 1})
