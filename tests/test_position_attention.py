"""PositionAttention (the released PAM) against per-pixel loops and the conv-then-pool order.

The module pools before its query and key 1x1 convolutions (the released code
pools after them); these tests check that the value and every gradient are
those of the released order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax.models.fusion import PositionAttention


def _module(channels: int, seed: int, gamma: float) -> PositionAttention:
    att = PositionAttention(channels, rngs=nnx.Rngs(seed))
    r = np.random.default_rng(seed)
    for conv in (att.query, att.key, att.value):
        conv.bias[...] = jnp.asarray(r.normal(size=conv.bias[...].shape), conv.bias[...].dtype)
    att.gamma[...] = jnp.full((1,), gamma, att.gamma[...].dtype)
    return att


def _loop_reference(f: np.ndarray, att: PositionAttention) -> np.ndarray:
    """The released order, pixel by pixel in float64: 1x1 convs, then means, softmax, output."""
    n, h, w, c = f.shape
    wq, wk, wv = (np.asarray(m.kernel[...], np.float64)[0, 0] for m in (att.query, att.key, att.value))
    bq, bk, bv = (np.asarray(m.bias[...], np.float64) for m in (att.query, att.key, att.value))
    gamma = float(att.gamma[...][0])
    out = np.empty((n, h, w, c))
    for b in range(n):
        proj_q = np.array([[f[b, y, x] @ wq + bq for x in range(w)] for y in range(h)])
        proj_k = np.array([[f[b, y, x] @ wk + bk for x in range(w)] for y in range(h)])
        q = proj_q.mean(axis=1)  # (h, c): each row averaged over its w pixels
        k = proj_k.mean(axis=0)  # (w, c): each column averaged over its h pixels
        for ch in range(c):
            energy = np.array([[q[y, ch] * k[x, ch] for x in range(w)] for y in range(h)])
            e = np.exp(energy - energy.max())
            attention = e / e.sum()
            for y in range(h):
                for x in range(w):
                    v = f[b, y, x] @ wv[:, ch] + bv[ch]
                    out[b, y, x, ch] = gamma * v * attention[y, x] + f[b, y, x, ch]
    return out


def _conv_then_pool(params, f):
    """The released order with jnp: project every pixel, then pool (used for the gradients)."""
    (wq, bq), (wk, bk), (wv, bv), gamma = params
    n, h, w, c = f.shape
    q = jnp.mean(jnp.einsum("nhwi,io->nhwo", f, wq) + bq, axis=2, keepdims=True)
    k = jnp.mean(jnp.einsum("nhwi,io->nhwo", f, wk) + bk, axis=1, keepdims=True)
    attention = jax.nn.softmax((q * k).reshape(n, h * w, c), axis=1).reshape(n, h, w, c)
    return gamma * ((jnp.einsum("nhwi,io->nhwo", f, wv) + bv) * attention) + f


@pytest.mark.parametrize("shape, gamma", [((2, 5, 7, 3), 0.7), ((1, 4, 4, 6), -1.3)])
def test_value_matches_pixel_loops(shape, gamma):
    att = _module(shape[-1], seed=shape[1], gamma=gamma)
    f = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    got = np.asarray(att(jnp.asarray(f)), np.float64)
    want = _loop_reference(f.astype(np.float64), att)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5)
    # gamma != 0 makes the attention term visible in the output at all
    assert np.max(np.abs(want - f)) > 1e-2


def test_gradients_match_conv_then_pool():
    shape = (2, 6, 5, 4)
    att = _module(shape[-1], seed=3, gamma=0.9)
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        f = jnp.asarray(rng.normal(size=shape))
        cot = jnp.asarray(rng.normal(size=shape))
        graphdef, state = nnx.split(att)
        state = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), state)

        def ours(state, f):
            return jnp.sum(nnx.merge(graphdef, state)(f) * cot)

        def released(state, f):
            m = nnx.merge(graphdef, state)
            params = tuple((c.kernel[...][0, 0], c.bias[...]) for c in (m.query, m.key, m.value))
            return jnp.sum(_conv_then_pool((*params, m.gamma[...]), f) * cot)

        (g_state, g_f) = jax.grad(ours, argnums=(0, 1))(state, f)
        (r_state, r_f) = jax.grad(released, argnums=(0, 1))(state, f)
        np.testing.assert_allclose(np.asarray(g_f), np.asarray(r_f), rtol=1e-10, atol=1e-12)
        got = jax.tree.leaves(g_state)
        want = jax.tree.leaves(r_state)
        assert len(got) == len(want) == 7  # three kernels, three biases, gamma
        for a, b in zip(got, want):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12)
        # the query and key parameters do receive a gradient (they would not if pooled away)
        assert float(jnp.max(jnp.abs(g_state["query"]["kernel"][...]))) > 1e-6
