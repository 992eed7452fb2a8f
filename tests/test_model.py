"""LDCNet as a whole: parameter counts, shapes, size handling, scan, gradients, dtypes, config.

Speed: building a model eagerly spends ~0.4 s compiling ``truncated_normal``
for every distinct kernel shape (~30 s per model on 2 CPU cores), so real
models here are built by ``build``, which swaps the two kernel initialisers
for NumPy draws of the same distributions (deterministic in the rng key).
Shapes come from ``nnx.eval_shape`` (no initialisation, no compilation), and
the jitted forward and gradient functions are shared at module level.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax.losses import ldcnet_loss
from ldc_jax.models import layers
from ldc_jax.models.functional import abstract_model
from ldc_jax.models.fusion import IAICDFusion, IlluminationGates, PositionAttention
from ldc_jax.models.ldcnet import PRESETS, LDCNet, LDCNetConfig, count_params, preset
from ldc_jax.models.summary import TOTAL, format_table, param_table
from ldc_jax.ops import conv_select
from tests.reference_ops import assert_trees_close

OFFICIAL_PARAMS_BC16 = 22_917_190
# RICD: conv5x5 1->1 (26) + conv3x3 1->1 (10) + two PReLU slopes + final conv3x3 2->1 (19).
RICD_5_3_PARAMS = 57
PRELU_SLOPES = 2  # the paper's Eq. 7 form has none


# --------------------------------------------------------------------------- helpers


def build(config: LDCNetConfig, seed: int = 0) -> LDCNet:
    """A real model (the initialisers draw on the host, so this takes well under a second)."""
    return LDCNet(config, rngs=nnx.Rngs(seed))


def make_inputs(n: int, h: int, w: int, seed: int = 0):
    """rgb, gray (its luma), sparse (~10 % of pixels, 1-5 m) and gt (~40 %, 1-5 m)."""
    r = np.random.default_rng(seed)
    rgb = r.uniform(0.0, 1.0, (n, h, w, 3)).astype(np.float32)
    gray = (rgb @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    sparse = (r.uniform(1.0, 5.0, (n, h, w, 1)) * (r.uniform(size=(n, h, w, 1)) < 0.1)).astype(np.float32)
    gt = (r.uniform(1.0, 5.0, (n, h, w, 1)) * (r.uniform(size=(n, h, w, 1)) < 0.4)).astype(np.float32)
    return tuple(jnp.asarray(a) for a in (rgb, gray, sparse, gt))


def abstract_outputs(config: LDCNetConfig, n: int, h: int, w: int, *, train: bool = False):
    """Output shapes and dtypes of a forward pass, without initialising or compiling."""

    def run():
        model = LDCNet(config, rngs=nnx.Rngs(0))
        model.train() if train else model.eval()
        return model(jnp.zeros((n, h, w, 3)), jnp.zeros((n, h, w, 1)), jnp.zeros((n, h, w, 1)))

    return nnx.eval_shape(run)


def check_output_shapes(out, config: LDCNetConfig, n: int, h: int, w: int) -> None:
    assert set(out) == {"depth", "illumination", "enhanced", "stage_inputs", "stage_illuminations"}
    assert out["depth"].shape == (n, h, w, 1) and out["depth"].dtype == jnp.float32
    assert out["illumination"].shape == (n, h, w, 1)
    assert out["enhanced"].shape == (n, h, w, 3)
    stages = 0 if config.enhancer == "none" else config.stages
    for key in ("stage_inputs", "stage_illuminations"):
        assert isinstance(out[key], list) and len(out[key]) == stages, key
        for a in out[key]:
            assert a.shape == (n, h, w, 1), key


@nnx.jit
def forward(model, rgb, gray, sparse):
    return model(rgb, gray, sparse)


@nnx.jit
def loss_and_grads(model, rgb, gray, sparse, gt):
    def loss_fn(model):
        return ldcnet_loss(model(rgb, gray, sparse), gt)["total"]

    return nnx.value_and_grad(loss_fn)(model)


def flat(tree) -> dict[tuple[str, ...], np.ndarray]:
    """A state or pure dict as {path of str: array}."""
    if isinstance(tree, nnx.State):
        tree = nnx.to_pure_dict(tree)
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {tuple(str(getattr(k, "key", getattr(k, "idx", k))) for k in path): np.asarray(v) for path, v in leaves}


def _p(path) -> tuple[str, ...]:
    return tuple(str(k) for k in path)


# --------------------------------------------------------------------------- parameter counts


def test_official_param_count_bc16():
    assert count_params(abstract_model(preset("official"))) == OFFICIAL_PARAMS_BC16
    assert count_params(abstract_model(LDCNetConfig())) == OFFICIAL_PARAMS_BC16


def test_preset_param_counts_bc16_relations():
    counts = {name: count_params(abstract_model(preset(name))) for name in PRESETS}
    # The paper's IAICD differs from the released one only in how gates are used; its RICD
    # (Eq. 7, one convolution difference) has no PReLUs.
    assert counts["paper"] == counts["ldcnet_iv"] == OFFICIAL_PARAMS_BC16 - PRELU_SLOPES
    assert counts["ldcnet_iii"] == OFFICIAL_PARAMS_BC16 - RICD_5_3_PARAMS
    assert counts["ricd_5_3"] == counts["ldcnet_ii"] == counts["ldcnet_i"] + RICD_5_3_PARAMS - PRELU_SLOPES
    # Only the RICD convs change with the kernel sizes: k1^2 + k2^2 (one channel) + the two biases.
    for name, (k1, k2) in (("ricd_3_1", (3, 1)), ("ricd_7_5", (7, 5)), ("ricd_7_3", (7, 3))):
        assert counts[name] - counts["ricd_5_3"] == (k1 * k1 + k2 * k2) - (25 + 9), name


def test_param_table_total_matches_count_params():
    model = abstract_model(preset("official"))
    rows = param_table(model)
    names = [name for name, _ in rows]
    assert rows[-1] == (TOTAL, count_params(model)) == (TOTAL, OFFICIAL_PARAMS_BC16)
    assert len(set(names)) == len(names)
    top = {name: n for name, n in rows[:-1] if "." not in name}
    assert set(top) == {
        "conv_img", "conv_lidar", "dec1", "depth_decoder", "depth_encoder", "enhancer",
        "fusions", "img_decoder", "img_encoder", "out_conv", "refine",
    }
    assert sum(top.values()) == OFFICIAL_PARAMS_BC16
    # One level down: the four fusions, five encoder stages, the two enhancer networks.
    assert {n for n in names if n.startswith("fusions.")} == {f"fusions.{i}" for i in range(4)}
    assert sum(n for name, n in rows if name.startswith("fusions.")) == top["fusions"]
    assert sum(n for name, n in rows if name.startswith("img_encoder.")) == top["img_encoder"]
    assert {n for n in names if n.startswith("enhancer.")} == {"enhancer.enhance", "enhancer.calibrate"}
    text = format_table(rows)
    assert "22,917,190" in text and "100.00%" in text


def test_param_table_without_enhancer():
    model = abstract_model(preset("official", bc=2, enhancer="none", fusion="add"))
    rows = dict(param_table(model))
    assert "enhancer" not in rows and not any(k.startswith("fusions") and rows[k] for k in rows)
    assert rows[TOTAL] == count_params(model)


# --------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_output_shapes(name):
    config = preset(name, bc=2)
    check_output_shapes(abstract_outputs(config, 2, 32, 48), config, 2, 32, 48)


# Tracing in training mode costs ~3 s more than in eval mode whatever the size:
# every batch-stat update makes flax probe ``tracer.sharding``, whose error text
# JAX builds by walking the whole jaxpr. Real train-mode passes run below.
@pytest.mark.parametrize(
    "overrides,size,train",
    [
        (dict(), (64, 32), False),
        (dict(), (16, 16), False),
        (dict(variant="paper"), (64, 32), False),
        (dict(fusion="guide"), (64, 32), False),
        (dict(enhancer="none", fusion="add"), (32, 48), False),
        (dict(enhancer="sci", attention=False), (32, 48), False),
        (dict(stages=1, use_scan=True), (32, 48), True),
    ],
)
def test_output_shapes_other_sizes_and_configs(overrides, size, train):
    config = preset("official", bc=2, **overrides)
    check_output_shapes(abstract_outputs(config, 1, *size, train=train), config, 1, *size)


@pytest.fixture(scope="module")
def inputs_32x48():
    return make_inputs(2, 32, 48, seed=1)


# GuideNet's fusion is cubic in the features (per-pixel kernels and a channel mix
# both computed from them); with fresh running statistics (BN = identity in eval
# mode) it overflows float32 by level 4 at init, as the PyTorch model would, so
# it is checked in training mode.
@pytest.mark.parametrize("name,mode", [("official", "eval"), ("ldcnet_i", "train")])
def test_real_forward_is_finite(name, mode, inputs_32x48):
    config = preset(name, bc=2)
    model = build(config)
    model.train() if mode == "train" else model.eval()
    rgb, gray, sparse, _ = inputs_32x48
    out = forward(model, rgb, gray, sparse)
    check_output_shapes(out, config, 2, 32, 48)
    for leaf in jax.tree.leaves(out):
        assert np.all(np.isfinite(np.asarray(leaf)))
    illu = np.asarray(out["illumination"])
    assert np.all(illu > 0) and np.all(illu <= 1)
    enhanced = np.asarray(out["enhanced"])
    assert enhanced.min() >= 0 and enhanced.max() <= 1
    np.testing.assert_allclose(illu, np.asarray(out["stage_illuminations"][0]))
    np.testing.assert_allclose(np.asarray(out["stage_inputs"][0]), np.asarray(gray))


# --------------------------------------------------------------------------- size handling


def test_size_not_divisible_raises():
    model = abstract_model(preset("official", bc=2))
    x = jnp.zeros((1, 40, 40, 3))
    g = jnp.zeros((1, 40, 40, 1))
    with pytest.raises(ValueError, match=r"divisible by 16.*40x40"):
        model(x, g, g)


def test_size_pad_returns_input_size():
    config = preset("official", bc=2, size_policy="pad")
    check_output_shapes(abstract_outputs(config, 2, 40, 40), config, 2, 40, 40)
    check_output_shapes(abstract_outputs(config, 1, 40, 72), config, 1, 40, 72)


def test_size_pad_equals_padding_by_hand():
    """'pad': edge-pad the images, zero-pad the sparse depth to 48x48, run, crop."""
    padded = build(preset("official", bc=2, size_policy="pad"))
    exact = build(preset("official", bc=2))
    nnx.update(exact, nnx.state(padded))
    padded.eval()
    exact.eval()
    rgb, gray, sparse, _ = make_inputs(1, 40, 40, seed=2)
    out = forward(padded, rgb, gray, sparse)
    assert out["depth"].shape == (1, 40, 40, 1)
    edge = lambda a: jnp.pad(a, ((0, 0), (0, 8), (0, 8), (0, 0)), mode="edge")
    zero = lambda a: jnp.pad(a, ((0, 0), (0, 8), (0, 8), (0, 0)))
    ref = forward(exact, edge(rgb), edge(gray), zero(sparse))
    for key in ("depth", "illumination", "enhanced"):
        np.testing.assert_allclose(np.asarray(out[key]), np.asarray(ref[key])[:, :40, :40], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["official", "ldcnet_i", "ldcnet_iv"])
def test_first_stride_2_output_is_full_size(name):
    config = preset(name, bc=2, first_stride=2)
    assert config.multiple == 32
    check_output_shapes(abstract_outputs(config, 2, 64, 96, train=name == "ldcnet_iv"), config, 2, 64, 96)
    model = abstract_model(config)
    x = jnp.zeros((1, 48, 48, 3))
    g = jnp.zeros((1, 48, 48, 1))
    with pytest.raises(ValueError, match="divisible by 32"):
        model(x, g, g)


def test_bad_input_shapes_raise():
    model = abstract_model(preset("official", bc=2))
    x = jnp.zeros((1, 32, 32, 3))
    g = jnp.zeros((1, 32, 32, 1))
    with pytest.raises(ValueError, match="gray must be"):
        model(x, x, g)
    with pytest.raises(ValueError, match="share N, H, W"):
        model(x, g, jnp.zeros((1, 32, 16, 1)))


# --------------------------------------------------------------------------- scan vs unrolled


def test_scan_and_unrolled_stages_agree_in_train_mode():
    """The enhancer's outputs and BN statistics agree to 1e-6 (they come out bit-equal).

    Downstream of the enhancer the two programs differ only in how XLA fuses
    ``rgb / m`` (one float32 ulp in ``enhanced``), which ~40 train-mode layers
    carry to ~1e-6 relative in the depth; in float64 the two agree exactly.
    """
    unrolled = build(preset("official", bc=2, use_scan=False), seed=3)
    scanned = build(preset("official", bc=2, use_scan=True), seed=3)
    p_unrolled, p_scanned = flat(nnx.state(unrolled, nnx.Param)), flat(nnx.state(scanned, nnx.Param))
    assert p_unrolled.keys() == p_scanned.keys()
    for k in p_unrolled:
        np.testing.assert_array_equal(p_unrolled[k], p_scanned[k], err_msg=str(k))
    unrolled.train()
    scanned.train()
    rgb, gray, sparse, _ = make_inputs(2, 32, 32, seed=4)
    out_u = forward(unrolled, rgb, gray, sparse)
    out_s = forward(scanned, rgb, gray, sparse)
    assert len(out_s["stage_inputs"]) == len(out_u["stage_inputs"]) == 3
    for key in ("illumination", "enhanced", "stage_inputs", "stage_illuminations"):
        for a, b in zip(jax.tree.leaves(out_u[key]), jax.tree.leaves(out_s[key])):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6, err_msg=key)
    depth_u, depth_s = np.asarray(out_u["depth"]), np.asarray(out_s["depth"])
    np.testing.assert_allclose(depth_s, depth_u, rtol=1e-5, atol=1e-6 * np.abs(depth_u).max())
    s_unrolled, s_scanned = flat(nnx.state(unrolled, nnx.BatchStat)), flat(nnx.state(scanned, nnx.BatchStat))
    assert s_unrolled.keys() == s_scanned.keys()
    for k in s_unrolled:
        tol = 1e-6 if k[0] == "enhancer" else 1e-5
        np.testing.assert_allclose(s_scanned[k], s_unrolled[k], rtol=tol, atol=1e-6, err_msg=str(k))
    # The statistics did move: the enhancer's BN updates once per stage (3 times).
    enhancer_stats = {k: v for k, v in s_unrolled.items() if k[0] == "enhancer"}
    assert len(enhancer_stats) == 8  # 4 batch norms (1 enhance, 3 calibrate) x (mean, var)
    for k, v in enhancer_stats.items():
        assert np.all(v != (0.0 if k[-1] == "mean" else 1.0)), k


@pytest.mark.parametrize("impl", ["fast_wgrad", "auto"])
def test_fast_weight_gradient_convs_give_the_same_loss_and_gradients(impl, monkeypatch):
    """``conv_impl="fast_wgrad"`` / ``"auto"`` change how weight gradients are computed, not
    what they are. For ``"auto"`` the size thresholds are lowered so that this small model
    mixes both forms (``tests/test_conv_select.py`` checks which layers get which)."""
    monkeypatch.setattr(conv_select, "LARGE_MACS", 2e6)
    monkeypatch.setattr(conv_select, "SMALL_MACS", 2e6)
    plain = build(preset("official", bc=2, conv_impl="xla"), seed=5)
    fast = build(preset("official", bc=2, conv_impl=impl), seed=5)
    assert {m.conv_impl for _, m in nnx.iter_modules(fast) if isinstance(m, layers.Conv)} == {impl}
    plain.train()
    fast.train()
    rgb, gray, sparse, gt = make_inputs(2, 32, 48, seed=6)
    loss_p, grads_p = loss_and_grads(plain, rgb, gray, sparse, gt)
    loss_f, grads_f = loss_and_grads(fast, rgb, gray, sparse, gt)
    np.testing.assert_allclose(float(loss_f), float(loss_p), rtol=1e-6)
    gp, gf = flat(grads_p), flat(grads_f)
    assert gp.keys() == gf.keys()
    # float32 sums in another order: compared by norms, not element by element
    assert_trees_close([gf[k] for k in gp], [gp[k] for k in gp], whole=1e-5, leaf=1e-4)


# --------------------------------------------------------------------------- gradients


def _grad_structure(model: LDCNet):
    """Leaves that start with a zero gradient by design, and conv biases cancelled by a train-mode BN.

    At init theta (IAICD) and gamma (position attention) are 0, so the gate
    network (its convs and BN) only feeds ``theta * ...`` and the PAM query,
    key and value convs only ``gamma * ...``: their gradients are exactly 0.
    A conv bias right before a batch norm in training mode is removed by the
    batch mean; its gradient is 0 up to rounding, at any theta or gamma.
    """
    zero_at_init, bn_cancelled = set(), {}
    for path, module in nnx.iter_modules(model):
        path = _p(path)
        if isinstance(module, IAICDFusion):
            assert float(module.theta[...][0]) == 0.0
            zero_at_init.add(path + ("gates",))
            if module.att is not None:
                assert float(module.att.gamma[...][0]) == 0.0
                zero_at_init.update(path + ("att", name) for name in ("query", "key", "value"))
        if isinstance(module, layers.ConvBN) and module.conv.bias is not None:
            bn_cancelled[path + ("conv", "bias")] = path + ("conv", "kernel")
        if isinstance(module, IlluminationGates):
            last = str(len(module.convs) - 1)
            bn_cancelled[path + ("convs", last, "bias")] = path + ("convs", last, "kernel")
    return zero_at_init, bn_cancelled


def _under(path: tuple[str, ...], prefixes) -> bool:
    return any(path[: len(p)] == p for p in prefixes)


def _set_theta_gamma(model: LDCNet, value: float) -> None:
    for _, module in nnx.iter_modules(model):
        if isinstance(module, IAICDFusion):
            module.theta[...] = jnp.full_like(module.theta[...], value)
        if isinstance(module, PositionAttention):
            module.gamma[...] = jnp.full_like(module.gamma[...], value)


@pytest.fixture(scope="module", params=["official", "paper"])
def grad_results(request):
    model = build(preset(request.param, bc=4), seed=5)
    model.train()
    zero_at_init, bn_cancelled = _grad_structure(model)
    rgb, gray, sparse, gt = make_inputs(2, 64, 64, seed=6)
    loss0, g0 = loss_and_grads(model, rgb, gray, sparse, gt)
    _set_theta_gamma(model, 0.5)
    loss1, g1 = loss_and_grads(model, rgb, gray, sparse, gt)
    return dict(
        variant=request.param,
        init=(float(loss0), flat(g0)),
        half=(float(loss1), flat(g1)),
        params=flat(nnx.state(model, nnx.Param)),
        zero_at_init=zero_at_init,
        bn_cancelled=bn_cancelled,
    )


def test_gradients_are_finite(grad_results):
    for key in ("init", "half"):
        loss, grads = grad_results[key]
        assert np.isfinite(loss) and loss > 0
        assert grads.keys() == grad_results["params"].keys()
        for path, g in grads.items():
            assert g.shape == grad_results["params"][path].shape
            assert np.all(np.isfinite(g)), (key, path)


def _check_bn_cancelled(grads, bn_cancelled):
    for bias, kernel in bn_cancelled.items():
        assert np.max(np.abs(grads[bias])) <= 1e-4 * np.max(np.abs(grads[kernel])) + 1e-9, bias


def test_zero_gradients_at_init_are_exactly_the_gated_ones(grad_results):
    _, grads = grad_results["init"]
    zero = {p for p, g in grads.items() if not np.any(g)}
    expected = {p for p in grads if _under(p, grad_results["zero_at_init"])}
    # 4 levels x (gates' convs + BN, PAM query/key/value kernels and biases).
    assert len(expected) == 4 * 6 + sum(2 * len(c) + 2 for c in ([0], [0], [0, 1], [0, 1, 2]))
    assert zero == expected
    # theta and gamma themselves do get a gradient.
    for prefix in grad_results["zero_at_init"]:
        key = prefix[:-1] + (("theta",) if prefix[-1] == "gates" else ("gamma",))
        assert np.any(grads[key]), key
    _check_bn_cancelled(grads, {b: k for b, k in grad_results["bn_cancelled"].items() if b not in expected})


def test_all_gradients_nonzero_with_theta_gamma_half(grad_results):
    _, grads = grad_results["half"]
    cancelled = grad_results["bn_cancelled"]
    zero = sorted(p for p, g in grads.items() if not np.any(g) and p not in cancelled)
    assert zero == []
    _check_bn_cancelled(grads, cancelled)
    # Opening theta and gamma opens the gate network and the attention projections.
    for prefix in grad_results["zero_at_init"]:
        leaves = [p for p in grads if _under(p, [prefix]) and p not in cancelled]
        assert leaves and all(np.any(grads[p]) for p in leaves), prefix


# --------------------------------------------------------------------------- dtypes


def test_bfloat16_forward_returns_float32_depth():
    model16 = build(preset("official", bc=2, dtype="bfloat16"), seed=7)
    model32 = build(preset("official", bc=2), seed=7)
    model16.eval()
    model32.eval()
    rgb, gray, sparse, _ = make_inputs(1, 32, 32, seed=8)
    out16 = forward(model16, rgb, gray, sparse)
    out32 = forward(model32, rgb, gray, sparse)
    depth16, depth32 = np.asarray(out16["depth"]), np.asarray(out32["depth"])
    assert out16["depth"].dtype == jnp.float32 and depth16.shape == (1, 32, 32, 1)
    assert np.all(np.isfinite(depth16))
    # Params stay float32; the result follows the float32 network to bf16 precision.
    assert all(v.dtype == jnp.float32 for v in jax.tree.leaves(nnx.state(model16, nnx.Param)))
    rel = np.linalg.norm(depth16 - depth32) / np.linalg.norm(depth32)
    assert rel < 0.05, rel


# --------------------------------------------------------------------------- the enhancer's output bound

_SIGMOID_0, _SIGMOID_2 = 0.5, 1.0 / (1.0 + np.exp(-2.0))  # 0.880797...


def _first_illumination(model: LDCNet, gray: np.ndarray) -> np.ndarray:
    gray = jnp.asarray(gray, jnp.float32)
    out = model(jnp.repeat(gray, 3, axis=-1), gray, jnp.zeros_like(gray))
    return np.asarray(out["illumination"])


def _set_final_features(model: LDCNet, bias: float) -> None:
    """Force the enhancer's last features f = sigmoid(bias) everywhere: zero kernel, constant bias."""
    conv = model.enhancer.enhance.final_out_conv
    conv.kernel[...] = jnp.zeros_like(conv.kernel[...])
    conv.bias[...] = jnp.full_like(conv.bias[...], bias)


def test_released_enhancer_output_is_sigmoid_of_features_plus_image():
    """With f forced to 0 or 1 the released map is sigmoid(x) or sigmoid(1 + x) of the grey
    image x (hand values at x = 0 and 1: 0.5 and sigmoid(2), the two ends of its range);
    SCI's "clamp" output is then the image itself, clamped at 1e-4."""
    gray = np.linspace(0.0, 1.0, 16 * 32, dtype=np.float32).reshape(1, 16, 32, 1)
    released = LDCNet(LDCNetConfig(bc=2), rngs=nnx.Rngs(0))
    released.eval()
    _set_final_features(released, -60.0)
    np.testing.assert_allclose(_first_illumination(released, gray), 1.0 / (1.0 + np.exp(-gray)), atol=1e-6)
    assert _first_illumination(released, gray)[0, 0, 0, 0] == pytest.approx(_SIGMOID_0, abs=1e-6)
    _set_final_features(released, 60.0)
    assert _first_illumination(released, gray)[0, -1, -1, 0] == pytest.approx(_SIGMOID_2, abs=1e-6)

    clamp = LDCNet(LDCNetConfig(bc=2, illu_out="clamp"), rngs=nnx.Rngs(0))
    clamp.eval()
    _set_final_features(clamp, -60.0)
    np.testing.assert_allclose(_first_illumination(clamp, gray), np.clip(gray, 1e-4, 1.0), atol=1e-6)


@pytest.mark.parametrize("scale", [1.0, 30.0])
def test_released_enhancer_illumination_stays_in_half_to_sigmoid_2(scale):
    """Whatever the weights (here random, then 30x larger), the released first-stage map
    lies in [sigmoid(0), sigmoid(2)]: at most 2x brightening, a 5-95 % spread under 1.77x."""
    model = LDCNet(LDCNetConfig(bc=2), rngs=nnx.Rngs(3))
    model.eval()
    enhance = nnx.state(model.enhancer.enhance, nnx.Param)
    rng = np.random.default_rng(1)
    nnx.update(model.enhancer.enhance, jax.tree.map(
        lambda p: jnp.asarray(scale * rng.standard_normal(p.shape), p.dtype), enhance))
    gray = rng.uniform(size=(2, 32, 48, 1)).astype(np.float32) ** 3
    m = _first_illumination(model, gray)
    assert m.min() >= _SIGMOID_0 - 1e-6 and m.max() <= _SIGMOID_2 + 1e-6
    assert np.percentile(m, 95) / np.percentile(m, 5) <= _SIGMOID_2 / _SIGMOID_0


# --------------------------------------------------------------------------- config errors


def test_from_mapping_rejects_unknown_fields():
    with pytest.raises(ValueError, match=r"unknown LDCNet config fields \['bogus'\]"):
        LDCNetConfig.from_mapping({"bc": 4, "bogus": 1})
    config = LDCNetConfig.from_mapping({"bc": 4, "variant": "paper", "ricd_kernels": [7, 3]})
    assert config == LDCNetConfig(bc=4, variant="paper", ricd_kernels=(7, 3))
    assert config.resolved_fusion == "iaicd_paper"
    with pytest.raises(ValueError, match="unknown LDCNet config fields"):
        abstract_model({"bc": 2, "widht": 3})


def test_abstract_models_are_independent_copies_with_their_own_size_policy():
    cfg = preset("official", bc=2)
    padded = abstract_model(dataclasses.replace(cfg, size_policy="pad"))
    built = nnx.eval_shape(lambda: LDCNet(dataclasses.replace(cfg, size_policy="pad"), rngs=nnx.Rngs(0)))
    assert nnx.graphdef(padded) == nnx.graphdef(built)
    assert padded.config.size_policy == "pad"
    first = abstract_model(cfg)
    first.eval()
    assert first.config.size_policy == "error"
    assert nnx.graphdef(abstract_model(cfg)) != nnx.graphdef(first)  # eval() on one copy left the next in train mode


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_the_abstract_model_is_what_tracing_the_constructor_gives(name):
    """``abstract_model`` builds eagerly and keeps the shapes; ``nnx.eval_shape`` traces instead."""
    cfg = preset(name, bc=2)
    traced = nnx.eval_shape(lambda: LDCNet(dataclasses.replace(cfg, size_policy="error"), rngs=nnx.Rngs(0)))
    (ours_def, ours), (traced_def, theirs) = nnx.split(abstract_model(cfg)), nnx.split(traced)
    assert ours_def == traced_def
    assert jax.tree.structure(ours) == jax.tree.structure(theirs)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(theirs), strict=True):
        assert isinstance(a, jax.ShapeDtypeStruct) and (a.shape, a.dtype) == (b.shape, b.dtype)


@pytest.mark.parametrize(
    "overrides,match",
    [
        (dict(variant="released"), "variant"),
        (dict(enhancer="retinex"), "enhancer"),
        (dict(fusion="concat"), "fusion"),
        (dict(first_stride=4), "first_stride"),
        (dict(size_policy="crop"), "size_policy"),
        (dict(dtype="int8"), "dtype"),
        (dict(illu_out="exp"), "illu_out"),
    ],
)
def test_bad_config_values_raise(overrides, match):
    with pytest.raises(ValueError, match=match):
        LDCNetConfig(**overrides)


def test_unknown_preset_raises():
    with pytest.raises(ValueError, match="unknown preset"):
        preset("ldcnet_v")


@pytest.mark.parametrize("kernels", [(3, 5), (3, 3), (4, 2), (5, 0)])
def test_bad_ricd_kernels_raise(kernels):
    with pytest.raises(ValueError, match=r"(?i)ricd.kernels"):
        abstract_model(preset("official", bc=2, ricd_kernels=kernels))
