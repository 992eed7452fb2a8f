"""``conv2d_fast_wgrad`` against ``jax.vjp`` of ``ops.conv2d``: value, gradients, transforms."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from ldc_jax import ops
from ldc_jax.ops import conv as conv_mod
from ldc_jax.ops import conv_vjp
from ldc_jax.ops.conv_vjp import conv2d_fast_wgrad
from tests.reference_ops import assert_close, max_rel

F64_TOL = 1e-10
F32_RTOL = 1e-4


def _xla_conv2d(x, k, *, stride=1, padding="SAME", dilation=1):
    """``ops.conv2d``'s semantics always through ``lax.conv_general_dilated`` (also for 1x1
    kernels, which ``ops.conv2d`` itself runs as a ``dot_general``)."""
    strides, dilations = conv_mod._pair(stride, "stride"), conv_mod._pair(dilation, "dilation")
    pads = conv_mod._explicit_padding(padding, tuple(k.shape[:2]), dilations)
    return jax.lax.conv_general_dilated(
        x, k, strides, pads, rhs_dilation=dilations, dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def _problem(rng, dtype, *, n, h, w, cin, cout, kernel, **conv_kw):
    """x, w, the output cotangent g, and the reference (y, dx, dw) from jax.vjp of XLA's convolution."""
    x = jnp.asarray(rng.standard_normal((n, h, w, cin)), dtype)
    k = jnp.asarray(rng.standard_normal((*kernel, cin, cout)), dtype)
    y_shape = jax.eval_shape(lambda x, k: _xla_conv2d(x, k, **conv_kw), x, k).shape
    g = jnp.asarray(rng.standard_normal(y_shape), dtype)

    @jax.jit
    def reference(x, k, g):
        y, vjp = jax.vjp(lambda x, k: _xla_conv2d(x, k, **conv_kw), x, k)
        return (y, *vjp(g))

    return x, k, g, reference(x, k, g)


def _fast_vjp(x, k, g, **conv_kw):
    @jax.jit
    def run(x, k, g):
        y, vjp = jax.vjp(lambda x, k: conv2d_fast_wgrad(x, k, **conv_kw), x, k)
        return (y, *vjp(g))

    return run(x, k, g)


# Odd and even sizes alternate over the grid; all large enough for VALID 7x7 at dilation 2.
_SIZES = [(13, 15), (14, 16), (15, 14), (16, 13)]
# (1x1 kernels ignore dilation, so their dilation-2 cases are left out.)
_GRID = [
    (k, s, d, p)
    for k, s, d, p in itertools.product((1, 3, 5, 7), (1, 2), (1, 2), ("SAME", "VALID", 2))
    if not (k == 1 and d == 2)
]


@pytest.fixture
def many_blocks(monkeypatch):
    """One output row per scan step, so the blocked (scan) path runs even on tiny shapes."""
    monkeypatch.setattr(conv_vjp, "_CHUNK_BYTES", 1)


@pytest.mark.parametrize("k,stride,dilation,padding", _GRID)
def test_matches_conv2d_float64(k, stride, dilation, padding, many_blocks):
    h, w = _SIZES[_GRID.index((k, stride, dilation, padding)) % len(_SIZES)]
    kw = dict(stride=stride, padding=padding, dilation=dilation)
    with jax.enable_x64(True):
        rng = np.random.default_rng(k * 100 + stride * 10 + dilation)
        x, kern, g, want = _problem(
            rng, jnp.float64, n=2, h=h, w=w, cin=3, cout=2, kernel=(k, k), **kw
        )
        got = _fast_vjp(x, kern, g, **kw)
        for name, a, b in zip(("y", "dx", "dw"), got, want):
            assert_close(a, b, F64_TOL, name)


@pytest.mark.parametrize(
    "kernel,stride,dilation,padding,h,w",
    [
        ((3, 3), 1, 1, "SAME", 20, 33),
        ((3, 3), 2, 1, "SAME", 21, 32),
        ((5, 5), 2, 2, "SAME", 24, 19),
        ((1, 1), 2, 1, "SAME", 9, 12),
        ((1, 1), (2, 3), 1, ((1, -1), (-2, 2)), 9, 13),
        ((1, 1), 1, 1, 2, 7, 8),
        ((7, 7), 1, 1, 3, 17, 22),
        ((3, 5), (1, 2), (2, 1), "SAME", 15, 18),
        ((2, 4), 2, 1, "VALID", 11, 10),
        ((3, 3), 2, 1, ((2, 0), (1, -1)), 12, 13),
        ((3, 3), 1, 1, ((0, 2), (0, 2)), 10, 9),
    ],
)
@pytest.mark.parametrize("blocks", ["one", "many"])
def test_matches_conv2d_float32(kernel, stride, dilation, padding, h, w, blocks, monkeypatch):
    if blocks == "many":
        monkeypatch.setattr(conv_vjp, "_CHUNK_BYTES", 1)
    kw = dict(stride=stride, padding=padding, dilation=dilation)
    rng = np.random.default_rng(h * w)
    x, kern, g, want = _problem(
        rng, jnp.float32, n=2, h=h, w=w, cin=4, cout=5, kernel=kernel, **kw
    )
    got = _fast_vjp(x, kern, g, **kw)
    for name, a, b in zip(("y", "dx", "dw"), got, want):
        assert_close(a, b, F32_RTOL, name)


@pytest.mark.parametrize("n,h", [(3, 7), (5, 4)])
@pytest.mark.parametrize("chunk_rows", [1, 3, 9, 15])
def test_block_sizes_and_ragged_ends(n, h, chunk_rows):
    """Blocks of 1 and 3 rows, whole images, 2-3 images; ragged last blocks."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(chunk_rows)
        kw = dict(stride=1, padding="SAME", dilation=1)
        x, kern, g, (_, _, want) = _problem(
            rng, jnp.float64, n=n, h=h, w=6, cin=2, cout=3, kernel=(3, 3), **kw
        )
        row_bytes = g.shape[2] * 9 * 2 * 8  # Wo * taps * C_in * itemsize
        got = jax.jit(
            lambda x, g: conv_vjp._weight_grad(
                x, g, (3, 3), (1, 1), ((1, 1), (1, 1)), (1, 1), kern.dtype,
                chunk_bytes=chunk_rows * row_bytes,
            )
        )(x, g)
        assert_close(got, want, F64_TOL, "dw")


def test_check_grads_float64(many_blocks):
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        x = jnp.asarray(rng.standard_normal((2, 9, 8, 3)))
        k = jnp.asarray(rng.standard_normal((3, 3, 3, 2)))
        for kw in (dict(), dict(stride=2, dilation=2), dict(padding="VALID", stride=(2, 1))):
            check_grads(
                lambda x, k: conv2d_fast_wgrad(x, k, **kw), (x, k), order=1, modes=("rev",)
            )


def test_custom_weight_gradient_is_used():
    """The backward pass has one convolution (dx) and the tap products, not XLA's dW conv."""
    x = jnp.ones((1, 8, 8, 3))
    k = jnp.ones((3, 3, 3, 4))

    def loss(conv):
        return lambda x, k: jnp.sum(conv(x, k) ** 2)

    def n_convs(f):
        text = str(jax.make_jaxpr(jax.grad(f, argnums=(0, 1)))(x, k))
        return text.count("conv_general_dilated["), text.count("dot_general[")

    assert n_convs(loss(ops.conv2d)) == (3, 0)
    convs, dots = n_convs(loss(conv2d_fast_wgrad))
    assert convs == 2 and dots >= 1


@pytest.mark.parametrize("conv", [ops.conv2d, conv2d_fast_wgrad], ids=["conv2d", "fast_wgrad"])
def test_pointwise_kernels_are_a_dot_general(conv):
    """1x1 kernels run as a channel contraction: no convolution forward or backward."""
    x, k = jnp.ones((1, 8, 8, 3)), jnp.ones((1, 1, 3, 4))
    text = str(jax.make_jaxpr(jax.grad(lambda x, k: jnp.sum(conv(x, k, stride=2) ** 2), (0, 1)))(x, k))
    assert "conv_general_dilated[" not in text and "dot_general[" in text


def test_eager():
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.standard_normal((2, 10, 9, 3)), jnp.float32)
    k = jnp.asarray(rng.standard_normal((3, 3, 3, 4)), jnp.float32)
    ref = lambda x, k: jnp.sum(jnp.sin(ops.conv2d(x, k, stride=2)))  # noqa: E731
    fast = lambda x, k: jnp.sum(jnp.sin(conv2d_fast_wgrad(x, k, stride=2)))  # noqa: E731
    for a, b in zip(jax.grad(fast, (0, 1))(x, k), jax.jit(jax.grad(ref, (0, 1)))(x, k)):
        assert_close(a, b, F32_RTOL, "eager grad")


@pytest.mark.parametrize("case", ["shared kernel", "batched kernel", "grad of vmap"])
def test_vmap(case, many_blocks):
    rng = np.random.default_rng(4)
    x = jnp.asarray(rng.standard_normal((3, 2, 10, 9, 3)), jnp.float32)  # vmapped axis first
    k = jnp.asarray(rng.standard_normal((3, 3, 3, 4)), jnp.float32)
    ks = jnp.asarray(rng.standard_normal((3, 3, 3, 3, 4)), jnp.float32)  # per-example kernels

    def loss(conv):
        return lambda x, k: jnp.sum(jnp.sin(conv(x, k, stride=2, dilation=(1, 2))))

    def transform(conv):
        f = loss(conv)
        if case == "shared kernel":  # kernel gradient per example
            return jax.jit(jax.vmap(jax.grad(f, (0, 1)), (0, None))), (x, k)
        if case == "batched kernel":
            return jax.jit(jax.vmap(jax.grad(f, (0, 1)))), (x, ks)
        # the custom_vjp batched inside a differentiated function
        return jax.jit(jax.grad(lambda x, k: jnp.sum(jax.vmap(f, (0, None))(x, k)), (0, 1))), (x, k)

    ref, args = transform(ops.conv2d)
    fast, _ = transform(conv2d_fast_wgrad)
    for a, b in zip(fast(*args), ref(*args)):
        assert_close(a, b, F32_RTOL, case)


@pytest.mark.parametrize("w_dtype", [jnp.float32, jnp.bfloat16])
def test_bfloat16_smoke(w_dtype):
    rng = np.random.default_rng(3)
    x32 = jnp.asarray(rng.standard_normal((2, 12, 11, 8)), jnp.float32)
    k32 = jnp.asarray(rng.standard_normal((3, 3, 8, 6)), jnp.float32) / 8
    x, k = x32.astype(jnp.bfloat16), k32.astype(w_dtype)
    y, vjp = jax.vjp(lambda x, k: conv2d_fast_wgrad(x, k, stride=2), x, k)
    g = jnp.asarray(rng.standard_normal(y.shape), jnp.bfloat16)
    dx, dk = jax.jit(vjp)(g)
    assert y.dtype == jnp.bfloat16 and dx.dtype == jnp.bfloat16 and dk.dtype == w_dtype
    # against the float32 computation on the same (bf16-rounded) numbers
    y_ref, vjp_ref = jax.vjp(
        lambda x, k: ops.conv2d(x, k, stride=2),
        x.astype(jnp.float32),
        k.astype(jnp.bfloat16).astype(jnp.float32),
    )
    dx_ref, dk_ref = vjp_ref(g.astype(jnp.float32))
    assert max_rel(y, y_ref) < 2e-2
    assert max_rel(dx, dx_ref) < 2e-2
    # accumulated in float32: a float32 kernel's gradient is close to float32's
    assert max_rel(dk, dk_ref) < (1e-5 if w_dtype == jnp.float32 else 1e-2)


def test_rejects_what_conv2d_rejects():
    x = jnp.ones((1, 6, 6, 3))
    with pytest.raises(ValueError, match="odd"):
        conv2d_fast_wgrad(x, jnp.ones((2, 2, 3, 1)))
    with pytest.raises(ValueError, match="C_in"):
        conv2d_fast_wgrad(x, jnp.ones((3, 3, 2, 1)))
    with pytest.raises(ValueError, match="stride"):
        conv2d_fast_wgrad(x, jnp.ones((3, 3, 3, 1)), stride=0)
    with pytest.raises(ValueError, match="padding"):
        conv2d_fast_wgrad(x, jnp.ones((3, 3, 3, 1)), padding="FULL")
