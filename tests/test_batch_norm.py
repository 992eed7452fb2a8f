"""``ops.batch_norm_train`` (hand-written VJP) against autodiff of a batch norm
written differently (two-pass ``jnp.var``), in float64 and float32, and with
statistics synchronised over a named axis."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from ldc_jax.ops.batch_norm import batch_count, batch_norm_train
from tests.conftest import ROOT
from tests.reference_ops import max_rel

EPS = 1e-5


def _reference(x, scale, bias, eps=EPS):
    """Two-pass statistics in the input dtype; autodiff gives the reference VJP."""
    mean = jnp.mean(x, axis=(0, 1, 2))
    var = jnp.var(x, axis=(0, 1, 2))
    y = scale * (x - mean) / jnp.sqrt(var + eps) + bias
    return y, mean, var


def _problem(rng, dtype, shape=(2, 5, 7, 3)):
    c = shape[-1]
    x = jnp.asarray(rng.standard_normal(shape) * 1.7 + 0.6, dtype)
    scale = jnp.asarray(rng.uniform(0.5, 1.5, c), dtype)
    bias = jnp.asarray(rng.standard_normal(c), dtype)
    cot = (
        jnp.asarray(rng.standard_normal(shape), dtype),
        jnp.asarray(rng.standard_normal(c), dtype),
        jnp.asarray(rng.standard_normal(c), dtype),
    )
    return (x, scale, bias), cot


def _vjp(fn, args, cot):
    out, vjp = jax.vjp(fn, *args)
    return out, vjp(cot)


@pytest.mark.parametrize("shape", [(2, 5, 7, 3), (1, 4, 4, 1), (3, 1, 6, 4)])
def test_value_and_vjp_match_autodiff_float64(shape):
    with jax.enable_x64(True):
        args, cot = _problem(np.random.default_rng(0), jnp.float64, shape)
        out, grads = _vjp(lambda *a: batch_norm_train(*a, EPS), args, cot)
        ref_out, ref_grads = _vjp(_reference, args, cot)
        for got, want in zip((*out, *grads), (*ref_out, *ref_grads)):
            assert max_rel(got, want) < 1e-10


def test_cotangents_of_the_statistics_reach_x():
    """Only the mean's (or only the variance's) cotangent non-zero: dx is still exact."""
    with jax.enable_x64(True):
        args, (dy, dmean, dvar) = _problem(np.random.default_rng(1), jnp.float64)
        zeros_y, zeros_c = jnp.zeros_like(dy), jnp.zeros_like(dmean)
        for cot in [(zeros_y, dmean, zeros_c), (zeros_y, zeros_c, dvar)]:
            _, (dx, _, _) = _vjp(lambda *a: batch_norm_train(*a, EPS), args, cot)
            _, (ref_dx, _, _) = _vjp(_reference, args, cot)
            assert float(jnp.max(jnp.abs(dx))) > 1e-3
            assert max_rel(dx, ref_dx) < 1e-10


def test_check_grads_float64():
    with jax.enable_x64(True):
        args, _ = _problem(np.random.default_rng(2), jnp.float64)
        check_grads(lambda *a: batch_norm_train(*a, EPS), args, order=1, modes=["rev"], atol=1e-6, rtol=1e-6)


def test_float32_under_jit_matches_float64_reference():
    args, cot = _problem(np.random.default_rng(3), jnp.float32, (2, 16, 16, 8))
    out, grads = jax.jit(lambda a, c: _vjp(lambda *x: batch_norm_train(*x, EPS), a, c))(args, cot)
    with jax.enable_x64(True):
        wide = jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), (args, cot))
        ref_out, ref_grads = _vjp(_reference, *wide)
    for got, want in zip((*out, *grads), (*ref_out, *ref_grads)):
        assert got.dtype == jnp.float32
        assert max_rel(got, want) < 1e-5


def test_bfloat16_input_keeps_its_dtype_and_float32_statistics():
    (x, scale, bias), (dy, dmean, dvar) = _problem(np.random.default_rng(4), jnp.float32, (2, 8, 8, 4))
    x16, dy16 = x.astype(jnp.bfloat16), dy.astype(jnp.bfloat16)
    (y, mean, var), vjp = jax.vjp(lambda x, s, b: batch_norm_train(x, s, b, EPS), x16, scale, bias)
    dx, dscale, dbias = vjp((dy16, dmean, dvar))
    assert (y.dtype, dx.dtype) == (jnp.bfloat16, jnp.bfloat16)
    assert (mean.dtype, var.dtype, dscale.dtype, dbias.dtype) == (jnp.float32,) * 4
    ref_out, ref_grads = _vjp(_reference, (x16.astype(jnp.float32), scale, bias), (dy16.astype(jnp.float32), dmean, dvar))
    for got, want in zip((y, mean, var, dx, dscale, dbias), (*ref_out, *ref_grads)):
        assert max_rel(got, want) < 2e-2


def test_vmap_named_axis_equals_the_whole_batch():
    """Four shards under ``vmap(axis_name=...)`` (the autodiff path): statistics,
    outputs and every gradient are those of batch norm over the whole batch."""
    with jax.enable_x64(True):
        (x, scale, bias), (dy, dmean, dvar) = _problem(np.random.default_rng(5), jnp.float64, (8, 3, 5, 2))

        def sharded_loss(x, scale, bias):
            def per_shard(xs, dys):
                y, mean, var = batch_norm_train(xs, scale, bias, EPS, "shards")
                # mean/var are replicated over shards: weight them once in total.
                return jnp.sum(y * dys) + (jnp.sum(mean * dmean) + jnp.sum(var * dvar)) / 4
            per = jax.vmap(per_shard, axis_name="shards")(x.reshape(4, 2, 3, 5, 2), dy.reshape(4, 2, 3, 5, 2))
            return jnp.sum(per)

        def whole_loss(x, scale, bias):
            y, mean, var = _reference(x, scale, bias)
            return jnp.sum(y * dy) + jnp.sum(mean * dmean) + jnp.sum(var * dvar)

        got = jax.grad(sharded_loss, argnums=(0, 1, 2))(x, scale, bias)
        want = jax.grad(whole_loss, argnums=(0, 1, 2))(x, scale, bias)
        assert max_rel(sharded_loss(x, scale, bias), whole_loss(x, scale, bias)) < 1e-12
        for g, w in zip(got, want):
            assert max_rel(g, w) < 1e-10

        counts = jax.vmap(lambda xs: batch_count(xs, "shards") * jnp.ones(()), axis_name="shards")(x.reshape(4, 2, 3, 5, 2))
        np.testing.assert_array_equal(counts, 8 * 3 * 5)


def test_bad_shapes_raise_naming_the_argument():
    x, c = jnp.zeros((2, 4, 4, 3)), jnp.ones((3,))
    with pytest.raises(ValueError, match="rank 4"):
        batch_norm_train(x[0], c, c)
    with pytest.raises(ValueError, match=r"scale must have shape \(3,\)"):
        batch_norm_train(x, jnp.ones((4,)), c)
    with pytest.raises(ValueError, match="bias"):
        batch_norm_train(x, c, jnp.ones((1, 3)))


def test_vmap_over_groups_equals_a_loop():
    args, cot = _problem(np.random.default_rng(6), jnp.float32, (3, 2, 4, 4, 2))
    x, scale, bias = args
    fn = lambda x, dy: jax.grad(lambda x: jnp.sum(batch_norm_train(x, scale, bias, EPS)[0] * dy))(x)
    batched = jax.vmap(fn)(x, cot[0])
    for g in range(3):
        np.testing.assert_allclose(batched[g], fn(x[g], cot[0][g]), rtol=1e-5, atol=1e-6)


def shard_map_check() -> None:
    """Run with 4 host devices: the hand-written VJP under ``shard_map`` (grad
    outside and inside the map) equals autodiff of the whole-batch reference;
    under ``pmap`` batch_norm_train equals autodiff of a pmean batch norm."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    jax.config.update("jax_enable_x64", True)
    (x, scale, bias), (dy, dmean, dvar) = _problem(np.random.default_rng(7), jnp.float64, (8, 3, 5, 2))
    mesh = jax.make_mesh((4,), ("d",), axis_types=(jax.sharding.AxisType.Auto,))
    seen = []

    def local(x, dy, scale, bias):
        y, mean, var = batch_norm_train(x, scale, bias, EPS, "d")
        seen.append("custom_vjp" in str(jax.make_jaxpr(lambda x: batch_norm_train(x, scale, bias, EPS, "d"))(x)))
        return jax.lax.psum(jnp.sum(y * dy), "d") + jnp.sum(mean * dmean) + jnp.sum(var * dvar)

    def whole(x, scale, bias):
        y, mean, var = _reference(x, scale, bias)
        return jnp.sum(y * dy) + jnp.sum(mean * dmean) + jnp.sum(var * dvar)

    want = jax.grad(whole, argnums=(0, 1, 2))(x, scale, bias)
    xs, dys = (jax.device_put(v, NamedSharding(mesh, P("d"))) for v in (x, dy))
    specs = (P("d"), P("d"), P(), P())
    outer = jax.jit(jax.grad(
        lambda x, s, b: jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=P())(x, dys, s, b), argnums=(0, 1, 2)
    ))(xs, scale, bias)
    inner = jax.jit(jax.shard_map(
        lambda *a: jax.grad(local, argnums=(0, 2, 3))(*a), mesh=mesh, in_specs=specs, out_specs=(P("d"), P(), P())
    ))(xs, dys, scale, bias)
    assert seen and all(seen), "shard_map did not take the hand-written VJP"
    for got in (outer, inner):
        for g, w in zip(got, want):
            assert max_rel(g, w) < 1e-10, max_rel(g, w)

    # pmap: per-device gradients of the replicated scale/bias are partials there,
    # so batch_norm_train must give what autodiff of a pmean batch norm gives.
    def pmean_bn_loss(x, dy, scale, bias):
        mean = jax.lax.pmean(jnp.mean(x, axis=(0, 1, 2)), "d")
        var = jax.lax.pmean(jnp.mean(jnp.square(x - mean), axis=(0, 1, 2)), "d")
        y = (x - mean) / jnp.sqrt(var + EPS) * scale + bias
        return jax.lax.psum(jnp.sum(y * dy), "d") + jnp.sum(mean * dmean) + jnp.sum(var * dvar)

    shards = (np.asarray(x).reshape(4, 2, 3, 5, 2), np.asarray(dy).reshape(4, 2, 3, 5, 2))
    per_device = [
        jax.pmap(lambda *a: jax.grad(loss, argnums=(0, 2, 3))(*a), axis_name="d", in_axes=(0, 0, None, None))(
            *shards, scale, bias
        )
        for loss in (local, pmean_bn_loss)
    ]
    for g, w in zip(*per_device):
        assert max_rel(g, w) < 1e-10, max_rel(g, w)


def test_shard_map_and_pmap_over_four_devices():
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip(), "PYTHONPATH": str(ROOT)}
    code = "from tests.test_batch_norm import shard_map_check; shard_map_check(); print('ok')"
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-3000:]
