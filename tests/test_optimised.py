"""The fully optimised programs that ``train.py`` and ``eval.py`` run, against the suite's own.

The suite compiles with most XLA optimisations off (``tests/conftest.py``); users get
them on. One train step and one inference of the tiny config, compiled both ways from
the same state and batch, must agree within float32 tolerance.
"""

from __future__ import annotations

import jax
import numpy as np

from configs import tiny
from ldc_jax import sharding
from ldc_jax.data.pipeline import TrainAugment, train_dataset
from ldc_jax.train.run import build, initial_state
from tests.reference_ops import assert_trees_close, tree_norm_errors


def _one_step_and_inference(config):
    run = build(config)  # fresh jitted functions: compiled under the current setting
    state = initial_state(config, run)
    data = train_dataset(run.train_source, batch_size=config.train.batch_size,
                         augment=TrainAugment(config.data.crop_height, config.data.crop_width), seed=0)
    batch = sharding.global_batch(run.mesh, data[0])
    depth = np.asarray(jax.jit(run.predict)(state.params, state.batch_stats, batch)["depth"])
    state, metrics = run.step(state, batch, jax.random.key(0))
    return jax.device_get(metrics), jax.device_get(state.batch_stats), depth


def test_the_optimised_train_step_and_inference_match_the_tested_ones():
    config = tiny.get_config()
    before = jax.config.read("jax_disable_most_optimizations")
    assert before, "the suite is expected to run with most optimisations off (tests/conftest.py)"
    low = _one_step_and_inference(config)
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        high = _one_step_and_inference(config)
    finally:
        jax.config.update("jax_disable_most_optimizations", before)
    # The parameters after the step are not compared: Adam's first update is lr * sign(g),
    # so an entry whose gradient is zero up to rounding moves by +-lr either way.
    for key in ("loss", "depth_l2", "sci_fidelity", "sci_smoothness"):
        np.testing.assert_allclose(high[0][key], low[0][key], rtol=1e-5, err_msg=key)
    np.testing.assert_allclose(high[0]["grad_norm"], low[0]["grad_norm"], rtol=1e-4)
    assert_trees_close(high[1], low[1], whole=1e-5, leaf=1e-4, what="batch statistics after the step")
    err, _ = tree_norm_errors([high[2]], [low[2]])
    assert err < 1e-5, err
