"""Training learns: one fixed batch is overfitted, and a short demo run beats a constant predictor.

A step that applied no update, or applied it with the wrong sign, passes the smoke tests
in ``test_train.py`` (finite loss, files written); it fails these.
"""

from __future__ import annotations

import jax
import numpy as np

from configs import demo, tiny
from ldc_jax import sharding
from ldc_jax.data.pipeline import TrainAugment, train_dataset
from ldc_jax.data.sources import make_source
from ldc_jax.train.run import build, initial_state, train_and_evaluate

OVERFIT_STEPS = 30  # at lr 3e-3 the tiny config's loss is at about 0.15x its first value by then


def test_the_tiny_config_overfits_one_fixed_batch():
    config = tiny.get_config()
    config.optim.lr = 3e-3
    run = build(config)
    state = initial_state(config, run)
    data = train_dataset(run.train_source, batch_size=config.train.batch_size,
                         augment=TrainAugment(config.data.crop_height, config.data.crop_width), seed=0)
    batch = sharding.global_batch(run.mesh, data[0])
    losses = []
    for i in range(OVERFIT_STEPS):
        state, metrics = run.step(state, batch, jax.random.key(i))
        losses.append(float(metrics["loss"]))
    assert int(state.skipped_total) == 0
    assert losses[-1] < 0.3 * losses[0], [round(v / losses[0], 3) for v in losses]
    assert losses[-1] < min(losses[: OVERFIT_STEPS // 2]), losses  # still falling, not a lucky dip


def _constant_rmse(config, value: float) -> float:
    """Per-image RMSE (metres, mean over the test images) of predicting ``value`` everywhere."""
    source = make_source(config.data, "test", seed=config.seed)
    errors = []
    for i in range(len(source)):
        gt = np.asarray(source[i]["gt"], np.float64)[..., 0]
        valid = gt > 0
        errors.append(np.sqrt(np.mean((gt[valid] - value) ** 2)))
    return float(np.mean(errors))


def test_fifty_demo_steps_beat_the_mean_depth_predictor(tmp_path):
    config = demo.get_config()
    config.train.num_steps = 50
    config.train.checkpoint_every = 50
    config.data.test_size = 8
    config.eval.num_panels = 0
    train = make_source(config.data, "train", seed=config.seed)
    depths = np.concatenate([np.asarray(train[i]["gt"])[np.asarray(train[i]["gt"]) > 0] for i in range(32)])
    baseline = _constant_rmse(config, float(depths.mean()))
    result = train_and_evaluate(config, tmp_path)
    rmse = float(result["per_image_mean"]["rmse"])
    # measured: 3.9 m against 12.1 m (Intel Xeon, Ice Lake); with the update's sign flipped, 18.2 m
    assert rmse < 0.5 * baseline, (rmse, baseline)
