"""Sums over one spatial axis, and the row-column product of the position attention.

XLA:CPU hands reductions to YNNPACK, which is fast when every axis but the
channels is reduced (``sum over H, W`` of an (N, H, W, C) map) but several
times slower when one spatial axis stays (``sum over W`` keeping (N, H, C)).
The same sums written as batched matrix-vector products with a vector of
ones run several times faster, so ``sum_over_width`` / ``sum_over_height``
are those products (their effect on the position attention:
``benchmarks/attention_pooling.py``). Their gradients
are broadcasts. ``row_column_product`` is the attention's energy ``q * k`` as
a ``custom_vjp`` whose backward sums go the same way (autodiff of the
broadcasting product would give the slow reductions).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def _accumulator(dtype) -> jnp.dtype:
    return jnp.promote_types(dtype, jnp.float32)


def sum_over_width(x: jax.Array) -> jax.Array:
    """``jnp.sum(x, axis=2)``: (N, H, W, C) -> (N, H, C), as N*H products ones(W) @ (W, C).

    Accumulated in at least float32, returned in ``x``'s dtype.
    """
    n, h, w, c = x.shape
    ones = jnp.ones((n * h, 1, w), x.dtype)
    s = lax.dot_general(ones, x.reshape(n * h, w, c), (((2,), (1,)), ((0,), (0,))),
                        preferred_element_type=_accumulator(x.dtype))
    return s.reshape(n, h, c).astype(x.dtype)


def sum_over_height(x: jax.Array) -> jax.Array:
    """``jnp.sum(x, axis=1)``: (N, H, W, C) -> (N, W, C), as N products ones(H) @ (H, W*C).

    Accumulated in at least float32, returned in ``x``'s dtype.
    """
    n, h, w, c = x.shape
    ones = jnp.ones((n, 1, h), x.dtype)
    s = lax.dot_general(ones, x.reshape(n, h, w * c), (((2,), (1,)), ((0,), (0,))),
                        preferred_element_type=_accumulator(x.dtype))
    return s.reshape(n, w, c).astype(x.dtype)


@jax.custom_vjp
def row_column_product(q: jax.Array, k: jax.Array) -> jax.Array:
    """``e[n, y, x, c] = q[n, y, c] * k[n, x, c]``: (N, H, C) and (N, W, C) -> (N, H, W, C).

    The gradients are ``dq = sum_x g * k`` and ``dk = sum_y g * q``, through
    ``sum_over_width`` / ``sum_over_height``.
    """
    return q[:, :, None, :] * k[:, None, :, :]


def _row_column_fwd(q, k):
    return row_column_product(q, k), (q, k)


def _row_column_bwd(res, g):
    q, k = res
    dq = sum_over_width(g * k[:, None, :, :])
    dk = sum_over_height(g * q[:, :, None, :])
    return dq.astype(q.dtype), dk.astype(k.dtype)


row_column_product.defvjp(_row_column_fwd, _row_column_bwd)


__all__ = ["row_column_product", "sum_over_height", "sum_over_width"]
