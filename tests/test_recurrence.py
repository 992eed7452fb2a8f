"""ops.ricd_recurrence against a Python loop of the same stage, under jit, grad and vmap;
the enhancer goes through it; RICD's paper form is Eq. 7 written as two convolutions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax import ops
from ldc_jax.models.enhancer import RICD, ldcnet_enhancer
from ldc_jax.ops.recurrence import ricd_recurrence


def _stage(params, u):
    """A toy stage with state: an illumination from a 3x3 conv, the next input from it, and
    a counter in the params that every step moves (as batch-norm statistics do)."""
    m = jax.nn.sigmoid(ops.conv2d(u, params["w"], padding=1) + params["b"])
    nxt = u + 0.5 * jnp.tanh(u / m)
    return m, nxt, {**params, "count": params["count"] + jnp.mean(m)}


def _loop(params, x, steps):
    ms, us, u = [], [], x
    for _ in range(steps):
        m, u_next, params = _stage(params, u)
        ms.append(m)
        us.append(u)
        u = u_next
    return jnp.stack(ms), jnp.stack(us), params


@pytest.fixture
def inputs():
    k = jax.random.split(jax.random.key(0), 3)
    params = {"w": 0.3 * jax.random.normal(k[0], (3, 3, 2, 2)), "b": jnp.array([0.1, -0.2]),
              "count": jnp.zeros(())}
    return params, jax.random.uniform(k[1], (2, 8, 9, 2))


@pytest.mark.parametrize("unroll", [False, True])
def test_matches_a_python_loop(inputs, unroll):
    params, x = inputs
    want = _loop(params, x, 3)
    got = jax.jit(lambda p, x: ricd_recurrence(_stage, p, x, 3, unroll=unroll))(params, x)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-7)
    assert got[0].shape == (3, 2, 8, 9, 2)
    np.testing.assert_array_equal(got[1][0], x)  # inputs[0] is u_0 = x


def test_gradient_matches_the_loop(inputs):
    params, x = inputs

    def loss(fn):
        return lambda p: jnp.sum(fn(p)[0][-1] ** 2) + jnp.sum(fn(p)[1][-1])

    g_scan = jax.grad(loss(lambda p: ricd_recurrence(_stage, p, x, 3)))(params)
    g_loop = jax.grad(loss(lambda p: _loop(p, x, 3)))(params)
    for name in ("w", "b"):
        np.testing.assert_allclose(g_scan[name], g_loop[name], rtol=1e-5, atol=1e-7)
    assert float(jnp.abs(g_scan["w"]).sum()) > 0


def test_vmap_over_images_and_over_params(inputs):
    params, x = inputs
    per_image = jax.vmap(lambda xi: ricd_recurrence(_stage, params, xi[None], 2)[0][:, 0])(x)
    np.testing.assert_allclose(per_image, jnp.moveaxis(_loop(params, x, 2)[0], 0, 1), rtol=1e-6)
    scales = jnp.array([0.5, 1.0, 2.0])
    stacked = {**params, "w": scales[:, None, None, None, None] * params["w"]}
    stacked["b"] = jnp.broadcast_to(params["b"], (3, 2))
    stacked["count"] = jnp.zeros(3)
    got = jax.vmap(lambda p: ricd_recurrence(_stage, p, x, 2)[0])(stacked)
    for i, s in enumerate(scales):
        np.testing.assert_allclose(got[i], _loop({**params, "w": s * params["w"]}, x, 2)[0],
                                   rtol=1e-6)


def test_steps_must_be_positive(inputs):
    with pytest.raises(ValueError, match="steps"):
        ricd_recurrence(_stage, inputs[0], inputs[1], 0)


@pytest.mark.parametrize("use_scan", [False, True])
def test_enhancer_runs_the_recurrence(use_scan, monkeypatch):
    calls = []
    real = ricd_recurrence

    def spy(stage, params, x, steps, *, unroll=False):
        calls.append((steps, unroll))
        return real(stage, params, x, steps, unroll=unroll)

    monkeypatch.setattr("ldc_jax.models.enhancer.ricd_recurrence", spy)
    model = ldcnet_enhancer("sci_ricd", stages=3, use_scan=use_scan, rngs=nnx.Rngs(1))
    x = jax.random.uniform(jax.random.key(2), (1, 8, 8, 1))
    inputs, illus = model(x)
    assert calls == [(3, not use_scan)] and len(inputs) == len(illus) == 3
    # Stage 0 by hand: m_0 = Enhance(x), u_1 = x + Calibrate(sigmoid(x / m_0)).
    model_b = ldcnet_enhancer("sci_ricd", stages=3, use_scan=use_scan, rngs=nnx.Rngs(1))
    m0 = model_b.enhance(x)
    u1 = x + model_b.calibrate(jax.nn.sigmoid(x / m0))
    np.testing.assert_allclose(illus[0], m0, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(inputs[1], u1, rtol=1e-6, atol=1e-6)


def test_paper_ricd_is_equation_7():
    ricd = RICD(2, (5, 3), form="paper", rngs=nnx.Rngs(3))
    ricd.conv_large.bias[...] = jnp.array([0.2, -0.1])
    ricd.conv_small.bias[...] = jnp.array([0.05, 0.3])
    u = jax.random.uniform(jax.random.key(4), (1, 9, 7, 2))
    # Two convolutions on the same centre, differenced, then the sigmoid.
    want = jax.nn.sigmoid(ricd.conv_large(u) - ricd.conv_small(u))
    np.testing.assert_allclose(ricd(u), want, rtol=1e-5, atol=1e-6)
    assert not hasattr(ricd, "act_large")
    official = RICD(2, (5, 3), rngs=nnx.Rngs(3))
    assert official.form == "official" and hasattr(official, "act_large")
