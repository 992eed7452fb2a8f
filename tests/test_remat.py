"""``train.remat``: LDCNet's segments under ``nnx.remat`` keep fewer activations for the backward pass."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax import losses
from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig


def _residual_bytes_and_grads(remat: bool):
    """Bytes of what ``jax.vjp`` of the loss keeps for its backward pass, and the gradients."""
    model = LDCNet(LDCNetConfig(bc=2), rngs=nnx.Rngs(0))
    model.train()
    graphdef, params, stats = nnx.split(model, nnx.Param, nnx.BatchStat)
    rng = np.random.default_rng(0)
    batch = {k: jnp.asarray(rng.random((1, 32, 64, c), np.float32)) for k, c in (("rgb", 3), ("gray", 1), ("sparse", 1))}
    gt = jnp.asarray(rng.random((1, 32, 64, 1), np.float32) * 10)

    def loss(p):
        m = nnx.merge(graphdef, p, jax.tree.map(jnp.asarray, stats))
        m.remat = remat
        return losses.ldcnet_loss(m(batch["rgb"], batch["gray"], batch["sparse"]), gt)["total"]

    residuals = jax.eval_shape(lambda p: jax.tree.leaves(jax.vjp(loss, p)[1]), params)
    param_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(params))
    kept = sum(r.size * r.dtype.itemsize for r in residuals) - param_bytes  # the parameters are kept either way
    return kept, jax.jit(jax.grad(loss))(params)


def test_remat_keeps_fewer_activations_and_gives_the_same_gradients():
    kept_plain, grads_plain = _residual_bytes_and_grads(False)
    kept_remat, grads_remat = _residual_bytes_and_grads(True)
    # Inside the 22 segments (ResLayers, decoder steps, fusions) nothing is kept
    # but their inputs: well under half of what plain autodiff keeps.
    assert kept_remat < 0.5 * kept_plain, (kept_remat, kept_plain)
    for a, b in zip(jax.tree.leaves(grads_plain), jax.tree.leaves(grads_remat)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
