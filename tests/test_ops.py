"""The operators against slow loop references, the paper's identities, and JAX transforms."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from ldc_jax import ops
from tests import reference_ops as ref

RTOL, ATOL = 2e-5, 2e-5


def _rand(rng, *shape):
    return rng.standard_normal(shape).astype(np.float32)


def _affinity(rng, n, h, w, per_pixel):
    shape = (n, h, w, 9) if per_pixel else (n, 9)
    return np.asarray(ops.normalise_affinity(jnp.asarray(_rand(rng, *shape))))


# ---------------------------------------------------------------- values


@pytest.mark.parametrize(
    "h,w,cin,cout,k,stride,dilation",
    [
        (7, 9, 1, 2, 3, 1, 1),
        (8, 6, 3, 4, 3, 2, 1),
        (9, 11, 2, 3, 5, 2, 1),
        (6, 7, 4, 1, 1, 1, 1),
        (9, 8, 3, 2, 1, 2, 1),
        (7, 8, 2, 2, 3, 1, 2),
        (10, 5, 3, 2, 7, 1, 1),
    ],
)
def test_conv2d_matches_loops(h, w, cin, cout, k, stride, dilation):
    rng = np.random.default_rng(h * 100 + w)
    x, kern = _rand(rng, 2, h, w, cin), _rand(rng, k, k, cin, cout)
    got = ops.conv2d(jnp.asarray(x), jnp.asarray(kern), stride=stride, dilation=dilation)
    np.testing.assert_allclose(got, ref.conv2d_loops(x, kern, stride, dilation), rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("h,w,cin,cout,k", [(7, 9, 2, 3, 3), (6, 5, 1, 1, 5), (9, 8, 3, 2, 1)])
@pytest.mark.parametrize("theta", [0.0, 0.7, 1.0])
def test_cdc_matches_loops(h, w, cin, cout, k, theta):
    rng = np.random.default_rng(k * 10 + cin)
    x, kern = _rand(rng, 2, h, w, cin), _rand(rng, k, k, cin, cout)
    got = ops.cdc(jnp.asarray(x), jnp.asarray(kern), theta)
    np.testing.assert_allclose(got, ref.cdc_loops(x, kern, theta), rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("k1,k2", [(3, 1), (5, 3), (7, 5), (7, 3)])
def test_ricd_step_matches_loops(k1, k2):
    rng = np.random.default_rng(k1 * 10 + k2)
    x = _rand(rng, 2, 9, 7, 2)
    wl, ws = _rand(rng, k1, k1, 2, 3), _rand(rng, k2, k2, 2, 3)
    got = ops.ricd_step(jnp.asarray(x), jnp.asarray(wl), jnp.asarray(ws))
    np.testing.assert_allclose(got, ref.ricd_loops(x, wl, ws), rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("pad", ["reflect", "zero", "edge"])
@pytest.mark.parametrize("kind", ["pixel", "image", "pixel_channel"])
def test_neighbour_centre_matches_loops(pad, kind):
    rng = np.random.default_rng(3)
    x = _rand(rng, 2, 5, 7, 3)
    a = {
        "pixel": lambda: _affinity(rng, 2, 5, 7, True),
        "image": lambda: _affinity(rng, 2, 5, 7, False),
        "pixel_channel": lambda: _rand(rng, 2, 5, 7, 3, 9),
    }[kind]()
    got = ops.neighbour_centre(jnp.asarray(x), jnp.asarray(a), pad=pad)
    np.testing.assert_allclose(got, ref.neighbour_centre_loops(x, a, pad), rtol=RTOL, atol=ATOL)


def test_neighbour_centre_index_convention():
    """One-hot on k picks the neighbour at offset (dy_k, dx_k): k=0 is up-left."""
    x = jnp.arange(5 * 6, dtype=jnp.float32).reshape(1, 5, 6, 1)
    for k, (dy, dx) in enumerate(ops.NEIGHBOUR_OFFSETS):
        a = jnp.zeros((1, 9)).at[0, k].set(1.0)
        c = ops.neighbour_centre(x, a)
        assert float(c[0, 2, 3, 0]) == float(x[0, 2 + dy, 3 + dx, 0])
    assert ops.NEIGHBOUR_OFFSETS[0] == (-1, -1) and ops.NEIGHBOUR_OFFSETS[4] == (0, 0)


@pytest.mark.parametrize("per_pixel", [True, False])
@pytest.mark.parametrize("pad", ["reflect", "zero"])
def test_iaicd_input_matches_loops(per_pixel, pad):
    rng = np.random.default_rng(11)
    x, kern = _rand(rng, 2, 7, 6, 3), _rand(rng, 3, 3, 3, 4)
    a = _affinity(rng, 2, 7, 6, per_pixel)
    got = ops.iaicd(jnp.asarray(x), jnp.asarray(kern), jnp.asarray(a), 0.6, pad=pad)
    np.testing.assert_allclose(
        got, ref.iaicd_input_loops(x, kern, a, 0.6, pad), rtol=RTOL, atol=ATOL
    )


def _released_nine_shift(x, w, gates, theta):
    """The released formulation: n = conv(x); nine reflect-padded shifts of n,
    a 1x1 convolution of each with the summed kernel, weighted by per-image gates."""
    n = ops.conv2d(x, w)
    kd = jnp.sum(w, axis=(0, 1))  # (C, C)
    padded = jnp.pad(n, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
    h, wd = n.shape[1:3]
    diff = jnp.zeros_like(n)
    for k, (dy, dx) in enumerate(itertools.product((-1, 0, 1), (-1, 0, 1))):
        shifted = padded[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + wd, :]
        diff = diff + gates[:, k, None, None, None] * jnp.einsum("nhwi,io->nhwo", shifted, kd)
    return n - theta * diff


@pytest.mark.parametrize("h,w", [(8, 8), (7, 9)])
def test_iaicd_output_equals_released_nine_shift(h, w):
    rng = np.random.default_rng(5)
    x, kern = jnp.asarray(_rand(rng, 2, h, w, 4)), jnp.asarray(_rand(rng, 3, 3, 4, 4))
    gates = jnp.asarray(_affinity(rng, 2, h, w, per_pixel=False))
    got = ops.iaicd(x, kern, gates, 0.45, centre_on="output")
    want = _released_nine_shift(x, kern, gates, 0.45)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------- the paper's identities


def test_cdc_theta_zero_is_conv2d():
    rng = np.random.default_rng(0)
    x, kern = jnp.asarray(_rand(rng, 2, 9, 7, 3)), jnp.asarray(_rand(rng, 3, 3, 3, 5))
    np.testing.assert_array_equal(ops.cdc(x, kern, 0.0), ops.conv2d(x, kern))


@pytest.mark.parametrize("per_pixel", [True, False])
def test_iaicd_one_hot_centre_is_cdc(per_pixel):
    rng = np.random.default_rng(1)
    n, h, w = 2, 6, 9
    x, kern = jnp.asarray(_rand(rng, n, h, w, 3)), jnp.asarray(_rand(rng, 3, 3, 3, 4))
    onehot = jnp.zeros((n, h, w, 9) if per_pixel else (n, 9)).at[..., 4].set(1.0)
    np.testing.assert_allclose(
        ops.iaicd(x, kern, onehot, 0.8), ops.cdc(x, kern, 0.8), rtol=1e-6, atol=1e-6
    )


def test_normalise_affinity_hand_values():
    g = jnp.array([[1.0, -1.0, 2.0, 0, 0, 0, 0, 0, 0]])
    np.testing.assert_allclose(ops.normalise_affinity(g, eps=0.0), g / 4.0)
    assert float(jnp.sum(jnp.abs(ops.normalise_affinity(g)))) == pytest.approx(1.0, abs=1e-7)


# ---------------------------------------------------------------- transforms


def _all_ops(x, w3, wl, ws, a_pixel, a_image):
    return {
        "conv2d": lambda x: ops.conv2d(x, w3),
        "conv2d_s2": lambda x: ops.conv2d(x, w3, stride=2),
        "cdc": lambda x: ops.cdc(x, w3, 0.3),
        "ricd_step": lambda x: ops.ricd_step(x, wl, ws),
        "centre_pixel": lambda x: ops.neighbour_centre(x, a_pixel),
        "centre_image": lambda x: ops.neighbour_centre(x, a_image, pad="edge"),
        "iaicd_input": lambda x: ops.iaicd(x, w3, a_pixel, 0.4),
        "iaicd_output": lambda x: ops.iaicd(x, w3, a_image, 0.4, centre_on="output"),
    }


def test_gradients_match_finite_differences_in_float64():
    with jax.enable_x64(True):
        rng = np.random.default_rng(2)
        n, h, w, c = 2, 5, 6, 2
        x = jnp.asarray(rng.standard_normal((n, h, w, c)))
        w3 = jnp.asarray(rng.standard_normal((3, 3, c, c)))
        wl, ws = jnp.asarray(rng.standard_normal((5, 5, c, c))), jnp.asarray(
            rng.standard_normal((3, 3, c, c))
        )
        a_pixel = jnp.asarray(rng.standard_normal((n, h, w, 9)))
        a_image = jnp.asarray(rng.standard_normal((n, 9)))
        assert x.dtype == jnp.float64
        kw = dict(order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)
        check_grads(lambda x, w: ops.conv2d(x, w, stride=2), (x, w3), **kw)
        check_grads(lambda x, w, t: ops.cdc(x, w, t), (x, w3, jnp.float64(0.3)), **kw)
        check_grads(ops.ricd_step, (x, wl, ws), **kw)
        check_grads(lambda x, a: ops.neighbour_centre(x, a), (x, a_pixel), **kw)
        check_grads(lambda x, a: ops.neighbour_centre(x, a, pad="zero"), (x, a_image), **kw)
        check_grads(ops.normalise_affinity, (a_image,), **kw)
        for centre_on, a in (("input", a_pixel), ("output", a_image)):
            check_grads(
                lambda x, w, a, t: ops.iaicd(x, w, ops.normalise_affinity(a), t, centre_on=centre_on),
                (x, w3, a, jnp.float64(0.5)),
                **kw,
            )


def test_vmap_over_leading_axis_equals_batched_call():
    rng = np.random.default_rng(4)
    b, n, h, w, c = 3, 2, 6, 7, 2
    xs = jnp.asarray(_rand(rng, b, n, h, w, c))
    w3, wl, ws = (jnp.asarray(_rand(rng, k, k, c, c)) for k in (3, 5, 3))
    a_pix = jnp.asarray(_rand(rng, b * n, h, w, 9))
    a_img = jnp.asarray(_rand(rng, b * n, 9))
    batched = _all_ops(xs.reshape(b * n, h, w, c), w3, wl, ws, a_pix, a_img)
    for name, fn in batched.items():
        whole = fn(xs.reshape(b * n, h, w, c))
        per_b = jax.vmap(
            lambda x, ap, ai, name=name: _all_ops(x, w3, wl, ws, ap, ai)[name](x)
        )(xs, a_pix.reshape(b, n, h, w, 9), a_img.reshape(b, n, 9))
        np.testing.assert_allclose(
            per_b.reshape(whole.shape), whole, rtol=1e-5, atol=1e-5, err_msg=name
        )


def test_vmap_over_kernels_and_theta():
    rng = np.random.default_rng(6)
    x = jnp.asarray(_rand(rng, 1, 8, 8, 2))
    kernels = jnp.asarray(_rand(rng, 4, 3, 3, 2, 2))
    thetas = jnp.linspace(0.0, 1.0, 4)
    got = jax.vmap(lambda w, t: ops.cdc(x, w, t))(kernels, thetas)
    for i in range(4):
        np.testing.assert_allclose(got[i], ops.cdc(x, kernels[i], thetas[i]), rtol=1e-6, atol=1e-6)


def test_jit_and_bfloat16_keep_dtype():
    rng = np.random.default_rng(7)
    x = jnp.asarray(_rand(rng, 1, 6, 6, 2))
    w3, w5 = jnp.asarray(_rand(rng, 3, 3, 2, 2)), jnp.asarray(_rand(rng, 5, 5, 2, 2))
    a = jnp.asarray(_rand(rng, 1, 9))
    for fn in _all_ops(x, w3, w5, w3, jnp.asarray(_rand(rng, 1, 6, 6, 9)), a).values():
        for dtype in (jnp.float32, jnp.bfloat16):
            xd = x.astype(dtype)
            out = jax.jit(fn)(xd)
            assert out.dtype == dtype
            np.testing.assert_allclose(
                np.asarray(out, np.float32), np.asarray(fn(x), np.float32), rtol=0.1, atol=0.15
            )


# ---------------------------------------------------------------- errors


def test_clear_errors():
    x = jnp.zeros((1, 6, 6, 2))
    with pytest.raises(ValueError, match="rank 4"):
        ops.conv2d(x[0], jnp.zeros((3, 3, 2, 2)))
    with pytest.raises(ValueError, match="C_in=3"):
        ops.conv2d(x, jnp.zeros((3, 3, 3, 2)))
    with pytest.raises(ValueError, match="odd"):
        ops.cdc(x, jnp.zeros((2, 2, 2, 2)), 0.5)
    with pytest.raises(ValueError, match="odd"):
        ops.conv2d(x, jnp.zeros((4, 4, 2, 2)))
    with pytest.raises(ValueError, match="larger"):
        ops.ricd_step(x, jnp.zeros((3, 3, 2, 2)), jnp.zeros((5, 5, 2, 2)))
    with pytest.raises(ValueError, match="affinity"):
        ops.neighbour_centre(x, jnp.zeros((1, 8)))
    with pytest.raises(ValueError, match="C_in == C_out"):
        ops.iaicd(x, jnp.zeros((3, 3, 2, 4)), jnp.zeros((1, 9)), 0.1, centre_on="output")
    with pytest.raises(ValueError, match="theta"):
        ops.cdc(x, jnp.zeros((3, 3, 2, 2)), jnp.zeros(3))
    with pytest.raises(ValueError, match="pad"):
        ops.neighbour_centre(x, jnp.zeros((1, 9)), pad="wrap")


@pytest.mark.parametrize("h,w,k,stride,padding,output_padding", [(4, 5, 3, 2, 1, 1), (3, 3, 3, 2, 1, 0), (5, 4, 5, 2, 2, 1)])
def test_conv_transpose2d_matches_scatter_loops(h, w, k, stride, padding, output_padding):
    rng = np.random.default_rng(h + 7 * w)
    x, kern = _rand(rng, 2, h, w, 3), _rand(rng, k, k, 3, 2)
    got = ops.conv_transpose2d(
        jnp.asarray(x), jnp.asarray(kern), stride=stride, padding=padding, output_padding=output_padding
    )
    want = ref.conv_transpose_loops(x, kern, stride, padding, output_padding)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)
