"""``train.remat``: recomputation in the backward pass, as ``nnx.remat`` and as ``tied_remat``."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest
from flax import nnx
from jax import lax

from ldc_jax import losses
from ldc_jax.models import functional
from ldc_jax.models.ldcnet import REMAT_SEGMENTS, LDCNet, LDCNetConfig, select_remat_segments
from ldc_jax.models.remat import tied_remat, tied_remat_call
from tests.reference_ops import assert_trees_close


def _layer(params: dict, x: jax.Array) -> jax.Array:
    """conv 3x3 -> batch-norm-style normalisation -> tanh; x (N, H, W, C)."""
    y = lax.conv_general_dilated(x, params["w"], (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    y = (y - y.mean((0, 1, 2))) * lax.rsqrt(y.var((0, 1, 2)) + 1e-5)
    return jnp.tanh(y * params["scale"])


def _layer_params(key: jax.Array, c: int, dtype=jnp.float64) -> dict:
    return {"w": jax.random.normal(key, (3, 3, c, c), dtype) * 0.3, "scale": jnp.linspace(0.5, 1.5, c, dtype=dtype)}


def test_tied_remat_matches_plain_autodiff_in_float64():
    with jax.enable_x64(True):
        k = jax.random.split(jax.random.key(0), 4)
        params = [_layer_params(k[i], 4) for i in range(3)]
        x = jax.random.normal(k[3], (2, 6, 5, 4), jnp.float64)

        def chain(layer):
            def f(params, x):
                for p in params:
                    x = layer(p, x)
                return jnp.sum(jnp.sin(x) * x)

            return f

        plain, tied = chain(_layer), chain(tied_remat(_layer))
        np.testing.assert_allclose(tied(params, x), plain(params, x), rtol=1e-14)
        g_plain = jax.grad(plain, argnums=(0, 1))(params, x)
        g_tied = jax.jit(jax.grad(tied, argnums=(0, 1)))(params, x)
        for a, b in zip(jax.tree.leaves(g_plain), jax.tree.leaves(g_tied)):
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)


def test_tied_remat_takes_pytrees_with_integer_leaves_and_several_outputs():
    def f(tree, n):
        return {"a": tree["x"] ** 2 * n, "b": jnp.cos(tree["y"])}, n + 1

    tree = {"x": jnp.arange(3.0), "y": jnp.ones((2, 2))}
    n = jnp.asarray(3, jnp.int32)
    out_plain, vjp_plain = jax.vjp(f, tree, n)
    out_tied, vjp_tied = jax.vjp(tied_remat(f), tree, n)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), out_plain, out_tied))
    ct = ({"a": jnp.array([1.0, -2.0, 0.5]), "b": jnp.full((2, 2), 3.0)}, np.zeros((), jax.dtypes.float0))
    for a, b in zip(jax.tree.leaves(vjp_plain(ct)), jax.tree.leaves(vjp_tied(ct))):
        assert a.dtype == b.dtype
        if a.dtype != jax.dtypes.float0:
            np.testing.assert_array_equal(np.asarray(b), np.asarray(a))


def test_tied_remat_keeps_only_the_inputs_for_the_backward():
    params = _layer_params(jax.random.key(1), 8, jnp.float32)
    x = jax.ShapeDtypeStruct((1, 16, 16, 8), jnp.float32)

    def kept_bytes(f):
        residuals = jax.eval_shape(lambda x: jax.tree.leaves(jax.vjp(lambda x: f(params, x), x)[1]), x)
        return sum(r.size * r.dtype.itemsize for r in residuals)

    input_bytes = 16 * 16 * 8 * 4 + sum(v.size * 4 for v in params.values())
    assert kept_bytes(tied_remat(_layer)) == input_bytes
    assert kept_bytes(_layer) > 2 * input_bytes  # autodiff keeps conv output, normalised values, tanh


def test_tied_remat_is_not_merged_back_by_the_compiler():
    # The point of the tie: the compiled gradient holds the recomputed convolutions and
    # needs fewer temporaries, where jax.checkpoint's recomputation is merged away.
    k = jax.random.split(jax.random.key(2), 6)
    params = [_layer_params(k[i], 8, jnp.float32) for i in range(6)]
    x = jax.ShapeDtypeStruct((1, 64, 64, 8), jnp.float32)

    def compiled(layer):
        def f(params, x):
            for p in params:
                x = layer(p, x)
            return jnp.sum(x**2)

        c = jax.jit(jax.grad(f, argnums=1)).lower(params, x).compile()
        return len(re.findall(r"\bconvolution\(", c.as_text())), c.memory_analysis().temp_size_in_bytes

    convs_plain, temp_plain = compiled(_layer)
    convs_tied, temp_tied = compiled(tied_remat(_layer))
    assert convs_tied > convs_plain  # the recomputed forward convolutions survive
    assert temp_tied < temp_plain


def test_tied_remat_stays_finite_when_the_first_cotangent_is_not():
    # The tie is 0 * (the first cotangent element made finite): never NaN.
    f = lambda x: x**2
    x = jnp.array([1.0, 2.0, 3.0])
    ct = jnp.array([jnp.inf, 1.0, 1.0])
    g_plain = jax.vjp(f, x)[1](ct)[0]
    g_tied = jax.jit(lambda x, ct: jax.vjp(tied_remat(f), x)[1](ct)[0])(x, ct)
    np.testing.assert_array_equal(np.asarray(g_tied), np.asarray(g_plain))  # [inf, 4, 6]


def _residual_bytes_grads_and_stats(remat, segments=None, *, with_grads=True):
    """Bytes of what ``jax.vjp`` of the loss keeps for its backward pass, the gradients and
    the updated BN statistics (None, None without ``with_grads``: no compilation)."""
    model = LDCNet(LDCNetConfig(bc=2), rngs=nnx.Rngs(0))
    model.train()
    graphdef, params, stats = nnx.split(model, nnx.Param, nnx.BatchStat)
    rng = np.random.default_rng(0)
    batch = {k: jnp.asarray(rng.random((1, 32, 64, c), np.float32)) for k, c in (("rgb", 3), ("gray", 1), ("sparse", 1))}
    gt = jnp.asarray(rng.random((1, 32, 64, 1), np.float32) * 10)

    def loss(p):
        m = nnx.merge(graphdef, p, jax.tree.map(jnp.asarray, stats))
        m.remat, m.remat_segments = remat, segments
        total = losses.ldcnet_loss(m(batch["rgb"], batch["gray"], batch["sparse"]), gt)["total"]
        return total, nnx.state(m, nnx.BatchStat)

    residuals = jax.eval_shape(lambda p: jax.tree.leaves(jax.vjp(loss, p, has_aux=True)[1]), params)
    param_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(params))
    kept = sum(r.size * r.dtype.itemsize for r in residuals) - param_bytes  # the parameters are kept either way
    if not with_grads:
        return kept, None, None
    grads, new_stats = jax.jit(jax.grad(loss, has_aux=True))(params)
    return kept, grads, new_stats


@pytest.fixture(scope="module")
def plain_ldcnet():
    return _residual_bytes_grads_and_stats(False)


@pytest.mark.parametrize("remat", ["checkpoint", "tied"])  # True is "checkpoint" (LDCNet._segment)
def test_ldcnet_remat_keeps_fewer_activations_same_gradients_and_stats(plain_ldcnet, remat):
    kept_plain, grads_plain, stats_plain = plain_ldcnet
    kept, grads, stats = _residual_bytes_grads_and_stats(remat)
    # Inside the 22 segments (ResLayers, decoder steps, fusions) nothing is kept
    # but their inputs: well under half of what plain autodiff keeps.
    assert kept < 0.5 * kept_plain, (kept, kept_plain)
    # float32 gradients summed in another order: compared by norms (reference_ops.tree_norm_errors)
    assert_trees_close(grads, grads_plain, whole=1e-5, leaf=1e-4)
    for a, b in zip(jax.tree.leaves(stats_plain), jax.tree.leaves(stats)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-7)


def test_ldcnet_rejects_an_unknown_remat():
    model = LDCNet(LDCNetConfig(bc=2), rngs=nnx.Rngs(0))
    model.remat = "sometimes"
    x = jnp.zeros((1, 32, 64, 3))
    with pytest.raises(ValueError, match="remat"):
        model(x, x[..., :1], x[..., :1])


def test_train_step_rejects_an_unknown_remat_impl():
    import optax

    from ldc_jax.train import step as ts

    graphdef, _, _ = functional.split_model(functional.abstract_model(LDCNetConfig(bc=2)), train=True)
    with pytest.raises(ValueError, match="remat_impl"):
        ts.make_train_step(graphdef, optax.sgd(0.1), None, remat=True, remat_impl="offload")


def test_remat_segment_names_follow_the_forward_and_patterns_pick_them():
    names = list(REMAT_SEGMENTS)
    assert len(names) == 22 and names[0] == "img_encoder.0" and names[-1] == "depth_decoder.3"
    assert select_remat_segments("*") == tuple(names)
    full_res = ("img_encoder.0", "img_decoder.3", "depth_encoder.0", "fusion.0", "depth_decoder.3")
    assert select_remat_segments("*encoder.0, fusion.0 ,*decoder.3") == full_res
    assert select_remat_segments("level<=1/1") == full_res
    half = select_remat_segments("level<=1/2")
    assert len(half) == 10 and set(full_res) < set(half) and "fusion.1" in half and "fusion.2" not in half
    assert select_remat_segments("fusion.*,level<=1/1") == (
        "img_encoder.0", "img_decoder.3", "depth_encoder.0", "fusion.0", "fusion.1", "fusion.2", "fusion.3",
        "depth_decoder.3",
    )


@pytest.mark.parametrize("spec", ["", "encoder.0", "level<=half", "fusion.9"])
def test_remat_segment_specs_that_pick_nothing_are_rejected(spec):
    with pytest.raises(ValueError, match="remat segment|remat_segments"):
        select_remat_segments(spec)


def test_ldcnet_recomputes_only_the_chosen_segments(plain_ldcnet):
    kept_plain, grads_plain, _ = plain_ldcnet
    kept_all, _, _ = _residual_bytes_grads_and_stats("tied", with_grads=False)
    kept_full_res, grads, _ = _residual_bytes_grads_and_stats("tied", select_remat_segments("level<=1/1"))
    deep = tuple(n for n, level in REMAT_SEGMENTS.items() if level >= 4)
    assert len(deep) == 12
    kept_deep, _, _ = _residual_bytes_grads_and_stats("tied", deep, with_grads=False)
    # Recomputing only the five 1/1 segments keeps less than no remat and more than all 22.
    assert kept_all < kept_full_res < kept_plain, (kept_all, kept_full_res, kept_plain)
    # The five full-resolution segments hold more activations than the twelve at 1/4 and coarser.
    assert kept_full_res < kept_deep, (kept_full_res, kept_deep)
    assert_trees_close(grads, grads_plain, whole=1e-5, leaf=1e-4)


def test_train_step_rejects_a_remat_segment_pattern_that_matches_nothing():
    import optax

    from ldc_jax.train import step as ts

    graphdef, _, _ = functional.split_model(functional.abstract_model(LDCNetConfig(bc=2)), train=True)
    with pytest.raises(ValueError, match="fusions.0"):
        ts.make_train_step(graphdef, optax.sgd(0.1), None, remat=True, remat_segments="fusions.0")


@pytest.mark.parametrize("spec,count", [("*", 22), ("level<=1/1", 5), ("fusion.*", 4)])
def test_train_step_recomputes_the_segments_it_is_given(spec, count, monkeypatch):
    """Tracing the train step (no compilation) calls the tied recomputation once per chosen segment."""
    import optax

    from ldc_jax.models import ldcnet
    from ldc_jax.train import step as ts

    calls = []

    def counting(module, *args):
        calls.append(type(module).__name__)
        return tied_remat_call(module, *args)

    monkeypatch.setattr(ldcnet, "tied_remat_call", counting)
    cfg = LDCNetConfig(bc=2)
    graphdef, _, _ = functional.split_model(functional.abstract_model(cfg), train=True)
    tx = optax.sgd(0.1)
    state = ts.create_train_state(*functional.init_variables(cfg, 0), tx)
    batch = {k: jnp.zeros((1, 32, 64, c), jnp.float32) for k, c in (("rgb", 3), ("gray", 1), ("sparse", 1), ("gt", 1))}
    loss_cfg = ml_collections.ConfigDict(dict(reduction="valid", alpha=0.15, beta=0.3, ycbcr_mode="true"))
    step = ts.make_train_step(graphdef, tx, loss_cfg, remat=True, remat_impl="tied", remat_segments=spec)
    jax.make_jaxpr(step)(state, batch, jax.random.key(0))
    assert len(calls) == count, calls
    if spec == "fusion.*":
        assert set(calls) == {"IAICDFusion"}
