"""``ops.conv_fast`` transposed convolutions against ``jax.vjp`` of ``ops.conv_transpose2d``."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from ldc_jax import ops
from ldc_jax.ops import conv_vjp
from ldc_jax.ops.conv_fast import conv_transpose2d_fast_wgrad, conv_transpose2d_subpixel
from tests.reference_ops import assert_close

F64_TOL = 1e-10
F32_RTOL = 1e-4

IMPLS = {
    "subpixel": conv_transpose2d_subpixel,
    "fast_wgrad": conv_transpose2d_fast_wgrad,
    "fast_wgrad_xla": functools.partial(conv_transpose2d_fast_wgrad, wgrad="xla"),
}

# (k, stride, padding, output_padding, h, w): the decoder's (3, 2, 1, 1) first.
GRID = [
    (3, 2, 1, 1, 5, 7),
    (3, 2, 1, 0, 6, 5),
    (4, 2, 1, 0, 4, 6),
    (5, 3, 2, 1, 4, 3),
    (3, 1, 1, 0, 5, 6),
    (3, 2, 0, 1, 3, 4),
    (2, 2, 0, 0, 3, 5),
    (5, 2, 2, 1, 6, 4),
    (1, 2, 0, 1, 3, 3),
    (3, 2, 2, 1, 7, 5),
]


def _vjp(fn, x, k, g, **kw):
    @jax.jit
    def run(x, k, g):
        y, pullback = jax.vjp(lambda x, k: fn(x, k, **kw), x, k)
        return (y, *pullback(g))

    return run(x, k, g)


def _problem(rng, dtype, *, n, h, w, cin, cout, k, **kw):
    x = jnp.asarray(rng.standard_normal((n, h, w, cin)), dtype)
    kern = jnp.asarray(rng.standard_normal((k, k, cin, cout)), dtype)
    shape = jax.eval_shape(lambda x, k: ops.conv_transpose2d(x, k, **kw), x, kern).shape
    g = jnp.asarray(rng.standard_normal(shape), dtype)
    return x, kern, g


# The blocked kernel gradient in one block, and in one output row per scan step.
CASES = [
    ("subpixel", "one"), ("fast_wgrad", "one"), ("fast_wgrad", "many"), ("fast_wgrad_xla", "one"),
]


@pytest.mark.parametrize("impl,blocks", CASES)
@pytest.mark.parametrize("k,stride,padding,output_padding,h,w", GRID)
def test_matches_conv_transpose2d_float64(
    impl, blocks, k, stride, padding, output_padding, h, w, monkeypatch
):
    if blocks == "many":
        monkeypatch.setattr(conv_vjp, "_CHUNK_BYTES", 1)
    kw = dict(stride=stride, padding=padding, output_padding=output_padding)
    with jax.enable_x64(True):
        rng = np.random.default_rng(1000 * k + 100 * stride + 10 * padding + output_padding)
        x, kern, g = _problem(rng, jnp.float64, n=2, h=h, w=w, cin=3, cout=4, k=k, **kw)
        want = _vjp(ops.conv_transpose2d, x, kern, g, **kw)
        got = _vjp(IMPLS[impl], x, kern, g, **kw)
        for name, a, b in zip(("y", "dx", "dw"), got, want):
            assert_close(a, b, F64_TOL, name)


@pytest.mark.parametrize("impl", sorted(IMPLS))
def test_decoder_shape_float32(impl):
    """LDCNet's DeconvBN: k=3, stride 2, padding 1, output_padding 1, wider channels."""
    rng = np.random.default_rng(7)
    x, kern, g = _problem(rng, jnp.float32, n=2, h=12, w=20, cin=16, cout=8, k=3)
    want = _vjp(ops.conv_transpose2d, x, kern, g)
    got = _vjp(IMPLS[impl], x, kern, g)
    assert got[0].shape == (2, 24, 40, 8)
    for name, a, b in zip(("y", "dx", "dw"), got, want):
        assert_close(a, b, F32_RTOL, name)


@pytest.mark.parametrize("impl", sorted(IMPLS))
def test_no_reversed_convolution_in_backward(impl):
    """The kernel gradient avoids the reversed, dilated convolution that XLA:CPU runs in a
    generic loop."""
    x = jnp.ones((1, 12, 16, 8), jnp.float32)
    k = jnp.ones((3, 3, 8, 4), jnp.float32)
    f = IMPLS[impl]
    grad = jax.jit(jax.grad(lambda x, k: jnp.sum(jnp.sin(f(x, k))), argnums=(0, 1)))
    text = grad.lower(x, k).compile().as_text()
    assert "rhs_reversal" not in text


def test_check_grads_float64():
    with jax.enable_x64(True):
        rng = np.random.default_rng(5)
        x = jnp.asarray(rng.standard_normal((1, 4, 5, 2)))
        k = jnp.asarray(rng.standard_normal((3, 3, 2, 3)))
        for fn in IMPLS.values():
            check_grads(lambda x, k: fn(x, k), (x, k), order=1, modes=("rev",))
        # The subpixel form is plain autodiff: forward mode works too.
        check_grads(
            lambda x, k: conv_transpose2d_subpixel(x, k), (x, k), order=2, modes=("fwd", "rev")
        )


@pytest.mark.parametrize("impl", sorted(IMPLS))
def test_vmap_and_eager(impl):
    rng = np.random.default_rng(11)
    x = jnp.asarray(rng.standard_normal((3, 2, 5, 6, 3)), jnp.float32)  # vmapped axis first
    k = jnp.asarray(rng.standard_normal((3, 3, 3, 4)), jnp.float32)

    def loss(fn):
        return lambda x, k: jnp.sum(jnp.sin(fn(x, k)))

    ref = jax.jit(jax.vmap(jax.grad(loss(ops.conv_transpose2d), (0, 1)), (0, None)))(x, k)
    got = jax.jit(jax.vmap(jax.grad(loss(IMPLS[impl]), (0, 1)), (0, None)))(x, k)
    for a, b in zip(got, ref):
        assert_close(a, b, F32_RTOL, "vmap of grad")
    eager = jax.grad(loss(IMPLS[impl]), (0, 1))(x[0], k)
    for a, b in zip(eager, jax.jit(jax.grad(loss(ops.conv_transpose2d), (0, 1)))(x[0], k)):
        assert_close(a, b, F32_RTOL, "eager grad")


@pytest.mark.parametrize("impl", sorted(IMPLS))
@pytest.mark.parametrize("w_dtype", [jnp.float32, jnp.bfloat16])
def test_bfloat16_dtypes(impl, w_dtype):
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.standard_normal((1, 6, 7, 4)), jnp.bfloat16)
    k = jnp.asarray(rng.standard_normal((3, 3, 4, 5)) * 0.2, w_dtype)
    g = jnp.asarray(rng.standard_normal((1, 12, 14, 5)), jnp.bfloat16)
    want = _vjp(ops.conv_transpose2d, x, k, g)
    got = _vjp(IMPLS[impl], x, k, g)
    for name, a, b in zip(("y", "dx", "dw"), got, want):
        assert_close(a, b, 5e-2, name)


@pytest.mark.parametrize("impl", sorted(IMPLS))
def test_bad_arguments(impl):
    x = jnp.ones((1, 4, 4, 2))
    with pytest.raises(ValueError, match="output_padding"):
        IMPLS[impl](x, jnp.ones((3, 3, 2, 3)), stride=2, padding=1, output_padding=2)
    with pytest.raises(ValueError, match="C_in"):
        IMPLS[impl](x, jnp.ones((3, 3, 5, 3)))
    with pytest.raises(ValueError, match="padding"):
        IMPLS[impl](x, jnp.ones((3, 3, 2, 3)), padding=3)


def test_unknown_wgrad_method():
    with pytest.raises(ValueError, match="wgrad"):
        conv_transpose2d_fast_wgrad(jnp.ones((1, 4, 4, 2)), jnp.ones((3, 3, 2, 3)), wgrad="nope")
