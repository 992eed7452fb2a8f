"""``ops.pooling``: single-axis sums as products with ones, and the row-column product's VJP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from ldc_jax import ops


def _loop_sums(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sums over W and over H, element by element in float64."""
    n, h, w, c = x.shape
    over_w, over_h = np.zeros((n, h, c)), np.zeros((n, w, c))
    for b in range(n):
        for y in range(h):
            for xx in range(w):
                over_w[b, y] += x[b, y, xx]
                over_h[b, xx] += x[b, y, xx]
    return over_w, over_h


@pytest.mark.parametrize("shape", [(2, 3, 5, 4), (1, 7, 2, 1), (3, 1, 6, 2)])
def test_sums_match_loops(shape):
    x = np.random.default_rng(sum(shape)).normal(size=shape).astype(np.float32)
    want_w, want_h = _loop_sums(x.astype(np.float64))
    got_w, got_h = jax.jit(ops.sum_over_width)(x), jax.jit(ops.sum_over_height)(x)
    assert got_w.shape == want_w.shape and got_h.shape == want_h.shape
    np.testing.assert_allclose(got_w, want_w, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got_h, want_h, rtol=1e-5, atol=1e-5)


def test_sums_keep_bfloat16_and_accumulate_in_float32():
    # 256 values of 1 + 2^-7: a bfloat16 running sum stalls at 256 (its spacing there is 2),
    # a float32 one gets 258, which bfloat16 represents.
    x = jnp.full((1, 2, 256, 3), 1 + 2**-7, jnp.bfloat16)
    s = ops.sum_over_width(x)
    assert s.dtype == jnp.bfloat16
    np.testing.assert_array_equal(np.asarray(s, np.float32), 258.0)
    assert ops.sum_over_height(jnp.swapaxes(x, 1, 2)).dtype == jnp.bfloat16


def test_row_column_product_value_and_gradients_float64():
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        q = jnp.asarray(rng.normal(size=(2, 4, 3)))
        k = jnp.asarray(rng.normal(size=(2, 5, 3)))
        g = jnp.asarray(rng.normal(size=(2, 4, 5, 3)))
        e = ops.row_column_product(q, k)
        for b, y, x, c in [(0, 0, 0, 0), (1, 3, 4, 2), (0, 2, 1, 1)]:
            assert float(e[b, y, x, c]) == pytest.approx(float(q[b, y, c] * k[b, x, c]), rel=1e-14)
        _, pullback = jax.vjp(ops.row_column_product, q, k)
        dq, dk = pullback(g)
        # by hand: dq[b, y, c] = sum_x g[b, y, x, c] k[b, x, c], dk[b, x, c] = sum_y g[b, y, x, c] q[b, y, c]
        want_dq = np.einsum("byxc,bxc->byc", np.asarray(g), np.asarray(k))
        want_dk = np.einsum("byxc,byc->bxc", np.asarray(g), np.asarray(q))
        np.testing.assert_allclose(dq, want_dq, rtol=1e-12)
        np.testing.assert_allclose(dk, want_dk, rtol=1e-12)
        check_grads(ops.row_column_product, (q, k), order=1, modes=("rev",))
        check_grads(lambda x: ops.sum_over_width(x) ** 2, (g,), order=2)
        check_grads(lambda x: ops.sum_over_height(x) ** 2, (g,), order=2)


def test_vmap_over_a_leading_axis():
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.normal(size=(3, 2, 4, 5)), jnp.float32)
    k = jnp.asarray(rng.normal(size=(3, 2, 6, 5)), jnp.float32)
    batched = jax.vmap(lambda q, k: jnp.sum(ops.row_column_product(q, k) ** 2))
    grads = jax.vmap(jax.grad(lambda q, k: jnp.sum(ops.row_column_product(q, k) ** 2), argnums=(0, 1)))
    for i in range(3):
        want = jnp.sum((q[i][:, :, None] * k[i][:, None]) ** 2)
        np.testing.assert_allclose(batched(q, k)[i], want, rtol=1e-5)
        wq, wk = jax.grad(lambda q, k: jnp.sum((q[:, :, None] * k[:, None]) ** 2), argnums=(0, 1))(q[i], k[i])
        np.testing.assert_allclose(grads(q, k)[0][i], wq, rtol=1e-5)
        np.testing.assert_allclose(grads(q, k)[1][i], wk, rtol=1e-5)
    x = jnp.asarray(rng.normal(size=(3, 2, 4, 6, 5)), jnp.float32)
    np.testing.assert_allclose(jax.vmap(ops.sum_over_width)(x), jnp.sum(x, axis=3), rtol=1e-5, atol=1e-5)
