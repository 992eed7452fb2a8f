"""``conv_impl="auto"``: which weight gradient each convolution gets, and that the choice
changes no value or gradient."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax.losses import ldcnet_loss
from ldc_jax.models import layers
from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig, preset
from ldc_jax.ops import conv2d, conv_select
from ldc_jax.ops.conv_select import conv2d_auto, conv_function, conv_macs, select_conv_impl, select_transpose_wgrad


def test_multiply_adds_by_hand():
    assert conv_macs((1, 320, 640, 64), (3, 3, 64, 64)) == 320 * 640 * 9 * 64 * 64
    # stride 2 on an odd size: ceil(5 / 2) = 3 rows, ceil(7 / 2) = 4 columns
    assert conv_macs((2, 5, 7, 3), (5, 5, 3, 8), 2) == 2 * 3 * 4 * 25 * 3 * 8
    assert conv_macs((1, 8, 8, 4), (3, 3, 4, 4), (1, 2)) == 8 * 4 * 9 * 16


# Shapes measured by benchmarks/conv_weight_grad.py (the demo-* cases and the full-size
# ones), with the form that was faster there.
@pytest.mark.parametrize(
    "x_shape, kernel, stride, want",
    [
        ((4, 64, 128, 16), (3, 3, 16, 16), 1, "xla"),          # demo level 1: 75 M, 16 channels
        ((4, 32, 64, 32), (3, 3, 32, 32), 1, "fast_wgrad"),    # demo level 2: 75 M, 32 channels
        ((4, 8, 16, 64), (3, 3, 64, 64), 1, "xla"),            # demo level 4: 19 M
        ((4, 64, 128, 16), (3, 3, 16, 32), 2, "fast_wgrad"),   # demo stride 2: 38 M
        ((4, 64, 128, 3), (5, 5, 3, 8), 1, "xla"),             # demo conv_img: 20 M
        ((1, 320, 640, 16), (3, 3, 16, 16), 1, "fast_wgrad"),  # 472 M, over LARGE_MACS
        ((1, 320, 640, 3), (5, 5, 3, 32), 1, "xla"),           # full conv_img: 492 M, 3 channels
        ((1, 320, 640, 8), (3, 3, 8, 8), 1, "xla"),            # 94 M, 8 channels
        ((1, 320, 640, 8), (3, 3, 8, 32), 1, "fast_wgrad"),    # 377 M, 8 channels
        ((1, 320, 640, 3), (3, 3, 3, 3), 1, "xla"),            # enhancer: 17 M
        ((1, 320, 640, 64), (1, 1, 64, 64), 1, "xla"),         # 1x1: one product either way
    ],
)
def test_the_rule_picks_the_measured_faster_form_on_the_cpu(x_shape, kernel, stride, want):
    assert select_conv_impl(x_shape, kernel, stride, backend="cpu") == want


def test_other_backends_keep_their_own_gradients():
    assert select_conv_impl((8, 320, 640, 64), (3, 3, 64, 64), backend="gpu") == "xla"
    assert select_conv_impl((8, 320, 640, 64), (3, 3, 64, 64), backend="tpu") == "xla"
    assert select_transpose_wgrad((1, 160, 320, 128), (3, 3, 128, 64), backend="gpu") == "xla"


@pytest.mark.parametrize("x_shape, kernel, want", [
    ((1, 160, 320, 128), (3, 3, 128, 64), "blocked"),  # full size, 3.8 G: 3.1x measured
    ((4, 32, 64, 32), (3, 3, 32, 16), "blocked"),      # demo, 38 M: 1.9x
    ((4, 8, 16, 64), (3, 3, 64, 64), "xla"),           # demo's smallest, 19 M: level
    ((2, 4, 8, 16), (3, 3, 16, 16), "xla"),            # test-sized
])
def test_transposed_convolutions_by_size(x_shape, kernel, want):
    assert select_transpose_wgrad(x_shape, kernel, backend="cpu") == want


def test_a_symbolic_batch_keeps_xla():
    """``jax.export`` with a dynamic batch traces with a symbolic N: no size to compare."""
    (b,) = jax.export.symbolic_shape("b")
    assert select_conv_impl((b, 320, 640, 64), (3, 3, 64, 64), backend="cpu") == "xla"


def test_conv_function_names_and_errors():
    assert conv_function("xla") is conv2d
    assert conv_function("auto") is conv2d_auto
    with pytest.raises(ValueError, match="conv_impl must be one of auto, xla, fast_wgrad; got 'fast'"):
        conv_function("fast")
    with pytest.raises(ValueError, match="conv_impl must be one of"):
        LDCNetConfig(conv_impl="fast")


def _spy(monkeypatch) -> list[str]:
    """Record, at trace time, which form ``conv2d_auto`` calls."""
    calls: list[str] = []
    fast, plain = conv_select.conv2d_fast_wgrad, conv_select.conv2d

    def spy(name, fn):
        def wrapped(*a, **k):
            calls.append(name)
            return fn(*a, **k)
        return wrapped

    monkeypatch.setattr(conv_select, "conv2d_fast_wgrad", spy("fast_wgrad", fast))
    monkeypatch.setattr(conv_select, "conv2d", spy("xla", plain))
    return calls


@pytest.mark.parametrize("shape, kernel, want", [((2, 40, 48, 32), (3, 3, 32, 32), "fast_wgrad"),
                                                 ((2, 12, 16, 8), (3, 3, 8, 8), "xla")])
def test_conv2d_auto_equals_conv2d_in_value_and_gradients(monkeypatch, shape, kernel, want):
    monkeypatch.setattr(conv_select, "SMALL_MACS", 1e6)  # the first case is 13 M, the second 0.1 M
    monkeypatch.setattr(conv_select, "LARGE_MACS", 1e6)
    calls = _spy(monkeypatch)
    r = np.random.default_rng(0)
    with jax.enable_x64(True):  # exact up to float64 rounding, whatever the summation order
        x = jnp.asarray(r.standard_normal(shape), jnp.float64)
        w = jnp.asarray(r.standard_normal(kernel) / 10, jnp.float64)
        g = jnp.asarray(r.standard_normal(shape[:3] + kernel[3:]), jnp.float64)

        def pullback(conv):
            y, vjp = jax.vjp(lambda x, w: conv(x, w, stride=1, padding="SAME"), x, w)
            return (y, *vjp(g))

        got = jax.jit(lambda: pullback(conv2d_auto))()
        assert calls == [want]
        want_out = jax.jit(lambda: pullback(conv2d))()
        for a, b in zip(got, want_out):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-10)


def test_ldcnet_auto_splits_its_layers_by_size(monkeypatch):
    """With the threshold between this model's layer sizes, one trace mixes both forms: at
    bc=2 and 32 x 64 the encoder and decoder convolutions have 1.2 M multiply-adds each and
    get the blocked gradient; the refine block, conv_img and the enhancer (0.6 M at most)
    get XLA's."""
    monkeypatch.setattr(conv_select, "SMALL_MACS", 1e12)  # only LARGE_MACS decides
    monkeypatch.setattr(conv_select, "LARGE_MACS", 1e6)
    calls = _spy(monkeypatch)
    model = LDCNet(preset("official", bc=2), rngs=nnx.Rngs(0))
    assert {m.conv_impl for _, m in nnx.iter_modules(model) if isinstance(m, layers.Conv)} == {"auto"}
    model.train()
    z = jnp.zeros((1, 32, 64, 3))

    def loss(m):
        out = m(z, z[..., :1], z[..., :1])
        return ldcnet_loss(out, z[..., :1] + 1.0)["total"]

    graphdef, state = nnx.split(model)
    jax.eval_shape(lambda s: jax.grad(lambda s: loss(nnx.merge(graphdef, s)))(s), state)
    assert "fast_wgrad" in calls and "xla" in calls, calls
