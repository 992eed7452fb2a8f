"""IAICD's centre: the library's batched sum equals the one-image function vmapped over the
batch (the reference; benchmarks/iaicd_vmap.py times both), values and gradients, for
per-image and per-pixel affinities."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.iaicd_vmap import neighbour_centre_vmapped
from ldc_jax.ops import neighbour_centre, neighbour_centre_one


@pytest.mark.parametrize("per_pixel", [False, True])
def test_vmapped_centre_equals_batched(per_pixel):
    k = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(k[0], (3, 7, 9, 4))
    a = jax.random.normal(k[1], (3, 7, 9, 9) if per_pixel else (3, 9))
    np.testing.assert_allclose(neighbour_centre(x, a), neighbour_centre_vmapped(x, a), rtol=1e-6, atol=1e-6)

    def loss(f):
        return lambda x, a: jnp.sum(jnp.sin(f(x, a)) * jnp.arange(4.0))

    g1 = jax.grad(loss(neighbour_centre), argnums=(0, 1))(x, a)
    g2 = jax.grad(loss(neighbour_centre_vmapped), argnums=(0, 1))(x, a)
    for u, v in zip(g1, g2):
        np.testing.assert_allclose(u, v, rtol=1e-5, atol=1e-6)


def test_one_image_is_its_own_function():
    x = jax.random.normal(jax.random.key(1), (2, 5, 6, 3))
    a = jax.random.normal(jax.random.key(2), (2, 9))
    np.testing.assert_allclose(neighbour_centre_one(x[1], a[1]), neighbour_centre(x, a)[1], rtol=1e-6)
    with pytest.raises(ValueError, match="affinity"):
        neighbour_centre(x, a[:1])
    with pytest.raises(ValueError, match=r"\(H, W, C\)"):
        neighbour_centre_one(x, a[0])
