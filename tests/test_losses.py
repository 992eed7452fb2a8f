"""Losses against hand-computed values and slow loop references written from the released SCI_loss.py."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldc_jax import losses
from ldc_jax.losses import depth_l2, ldcnet_loss, sci_fidelity, sci_loss, sci_smoothness, ycbcr

# SCI's RGB -> YCbCr, written out per component (the released matrix, G weight 0.564 included).
_Y = (0.257, 0.564, 0.098, 16.0 / 255.0)
_CB = (-0.148, -0.291, 0.439, 128.0 / 255.0)
_CR = (0.439, -0.368, -0.071, 128.0 / 255.0)


# --------------------------------------------------------------------------- depth L2


def _tiny_depth():
    pred = np.array([1.0, 2.0, 3.0, 4.0], np.float32).reshape(1, 2, 2, 1)
    gt = np.array([0.0, 2.5, 1.0, 0.0005], np.float32).reshape(1, 2, 2, 1)  # 0.0005 < 1e-3: invalid
    return jnp.asarray(pred), jnp.asarray(gt)


def test_depth_l2_valid_by_hand():
    pred, gt = _tiny_depth()
    # Valid: (2.5 - 2)^2 = 0.25 and (1 - 3)^2 = 4 over 2 pixels.
    np.testing.assert_allclose(float(depth_l2(pred, gt, reduction="valid")), (0.25 + 4.0) / 2, rtol=1e-6)
    np.testing.assert_allclose(float(depth_l2(pred, gt)), 2.125, rtol=1e-6)


def test_depth_l2_all_by_hand():
    pred, gt = _tiny_depth()
    np.testing.assert_allclose(float(depth_l2(pred, gt, reduction="all")), (0.25 + 4.0) / 4, rtol=1e-6)


def test_depth_l2_all_invalid():
    pred, _ = _tiny_depth()
    gt = jnp.zeros_like(pred)
    assert float(depth_l2(pred, gt, reduction="valid")) == 0.0
    assert float(depth_l2(pred, gt, reduction="all")) == 0.0
    grad = jax.grad(lambda p: depth_l2(p, gt, reduction="valid"))(pred)
    assert np.all(np.asarray(grad) == 0)


def test_depth_l2_bad_reduction():
    pred, gt = _tiny_depth()
    with pytest.raises(ValueError, match="reduction"):
        depth_l2(pred, gt, reduction="sum")


# --------------------------------------------------------------------------- YCbCr references


def _ycbcr_true_ref(x: np.ndarray) -> np.ndarray:
    n, h, w, c = x.shape
    out = np.zeros((n, h, w, 1 if c == 1 else 3), np.float64)
    for i in range(n):
        for y in range(h):
            for xx in range(w):
                if c == 1:
                    r = g = b = float(x[i, y, xx, 0])
                    comps = (_Y,)
                else:
                    r, g, b = (float(v) for v in x[i, y, xx])
                    comps = (_Y, _CB, _CR)
                for j, (kr, kg, kb, off) in enumerate(comps):
                    out[i, y, xx, j] = kr * r + kg * g + kb * b + off
    return out


def _ycbcr_released_ref(x: np.ndarray) -> np.ndarray:
    """``view(-1, 3).mm(mat) + bias`` on the NCHW memory, then viewed as (N, C, H, W)."""
    n, h, w, c = x.shape
    mem = [float(x[i, y, xx, ch]) for i in range(n) for ch in range(c) for y in range(h) for xx in range(w)]
    assert len(mem) % 3 == 0
    cols = (_Y, _CB, _CR)  # column j of the matrix: the weights of the three row values
    res = []
    for start in range(0, len(mem), 3):
        row = mem[start : start + 3]
        for kr, kg, kb, off in cols:
            res.append(kr * row[0] + kg * row[1] + kb * row[2] + off)
    out = np.zeros((n, h, w, c), np.float64)
    for i in range(n):
        for ch in range(c):
            for y in range(h):
                for xx in range(w):
                    out[i, y, xx, ch] = res[((i * c + ch) * h + y) * w + xx]
    return out


def _random(shape, seed, low=0.0, high=1.0):
    return np.random.default_rng(seed).uniform(low, high, shape).astype(np.float32)


@pytest.mark.parametrize("shape", [(2, 4, 5, 1), (1, 3, 4, 3)])
def test_ycbcr_true(shape):
    x = _random(shape, 0)
    np.testing.assert_allclose(np.asarray(ycbcr(jnp.asarray(x), mode="true")), _ycbcr_true_ref(x), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("shape", [(2, 3, 5, 1), (1, 6, 4, 1), (1, 3, 4, 3), (2, 2, 5, 3)])
def test_ycbcr_released(shape):
    x = _random(shape, 1)
    got = np.asarray(ycbcr(jnp.asarray(x), mode="released"))
    assert got.shape == shape
    np.testing.assert_allclose(got, _ycbcr_released_ref(x), rtol=1e-5, atol=1e-6)


def test_ycbcr_released_mixes_neighbouring_grey_pixels():
    x = _random((1, 3, 3, 1), 2)
    assert not np.allclose(np.asarray(ycbcr(jnp.asarray(x), mode="released")), _ycbcr_true_ref(x), atol=1e-3)


@pytest.mark.parametrize("shape", [(1, 5, 5, 1), (2, 1, 7, 1), (1, 4, 4, 1)])
def test_ycbcr_released_needs_multiple_of_3(shape):
    x = jnp.asarray(_random(shape, 3))
    with pytest.raises(ValueError, match="divisible by 3"):
        ycbcr(x, mode="released")
    with pytest.raises(ValueError, match="divisible by 3"):
        sci_smoothness(x, x, ycbcr_mode="released")
    ycbcr(x, mode="true")  # any size is fine for the true transform


def test_ycbcr_bad_inputs():
    with pytest.raises(ValueError, match="1 or 3 channels"):
        ycbcr(jnp.zeros((1, 3, 3, 2)))
    with pytest.raises(ValueError, match="mode"):
        ycbcr(jnp.zeros((1, 3, 3, 3)), mode="bt709")


# --------------------------------------------------------------------------- smoothness reference


def _neighbour_offsets():
    """The 24 (dy, dx) of the 5x5 window, listed as the released code pairs its slices."""
    out = []
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            if dy or dx:
                out.append((dy, dx))
    return out


def _smoothness_ref(m: np.ndarray, guide: np.ndarray, sigma: float) -> float:
    """sum over the 24 offsets of mean_p( w(p, p+o) * sum_c |m(p+o) - m(p)| ), one pixel at a time."""
    n, h, w, c = m.shape
    total = 0.0
    for dy, dx in _neighbour_offsets():
        terms = []
        for i in range(n):
            for y in range(h):
                for x in range(w):
                    yy, xx = y + dy, x + dx
                    if not (0 <= yy < h and 0 <= xx < w):
                        continue
                    dist2 = sum((guide[i, yy, xx, k] - guide[i, y, x, k]) ** 2 for k in range(guide.shape[-1]))
                    weight = math.exp(-dist2 / (2.0 * sigma * sigma))
                    terms.append(weight * sum(abs(m[i, yy, xx, k] - m[i, y, x, k]) for k in range(c)))
        total += sum(terms) / len(terms)
    return total


def test_smoothness_offsets_are_the_24_neighbours():
    assert len(losses.SMOOTH_OFFSETS) == 24
    assert sorted(losses.SMOOTH_OFFSETS) == sorted(_neighbour_offsets())


@pytest.mark.parametrize("mode", ["true", "released"])
@pytest.mark.parametrize("shape", [(2, 4, 6, 1), (1, 5, 6, 3), (1, 3, 3, 1)])
@pytest.mark.parametrize("sigma", [10.0, 0.1])
def test_sci_smoothness_against_loops(mode, shape, sigma):
    m = _random(shape, 10, 0.05, 1.0)
    u = _random(shape, 11)
    guide = _ycbcr_true_ref(u) if mode == "true" else _ycbcr_released_ref(u)
    want = _smoothness_ref(m.astype(np.float64), guide, sigma)
    got = float(sci_smoothness(jnp.asarray(m), jnp.asarray(u), sigma=sigma, ycbcr_mode=mode))
    np.testing.assert_allclose(got, want, rtol=2e-5)


def test_sci_smoothness_constant_illumination_is_zero():
    u = jnp.asarray(_random((1, 6, 6, 1), 12))
    assert float(sci_smoothness(jnp.full((1, 6, 6, 1), 0.7), u)) == 0.0


def test_sci_smoothness_modes_differ_for_grey_with_small_sigma():
    m = jnp.asarray(_random((1, 6, 6, 1), 13))
    u = jnp.asarray(_random((1, 6, 6, 1), 14))
    a = float(sci_smoothness(m, u, sigma=0.1, ycbcr_mode="true"))
    b = float(sci_smoothness(m, u, sigma=0.1, ycbcr_mode="released"))
    assert abs(a - b) > 1e-3 * abs(a)


# --------------------------------------------------------------------------- fidelity and totals


def test_sci_fidelity_by_hand():
    m = jnp.array([0.5, 0.25, 1.0, 0.0]).reshape(1, 2, 2, 1)
    u = jnp.array([1.0, 0.0, 1.0, 0.5]).reshape(1, 2, 2, 1)
    # (0.25 + 0.0625 + 0 + 0.25) / 4
    np.testing.assert_allclose(float(sci_fidelity(m, u)), 0.5625 / 4, rtol=1e-6)


def _fake_outputs(n=2, h=6, w=6, stages=3, seed=20):
    r = np.random.default_rng(seed)
    depth = r.uniform(0.0, 10.0, (n, h, w, 1)).astype(np.float32)
    gt = (r.uniform(1.0, 10.0, (n, h, w, 1)) * (r.uniform(size=(n, h, w, 1)) < 0.5)).astype(np.float32)
    illus = [r.uniform(0.05, 1.0, (n, h, w, 1)).astype(np.float32) for _ in range(stages)]
    inputs = [r.uniform(0.0, 1.0, (n, h, w, 1)).astype(np.float32) for _ in range(stages)]
    outputs = {
        "depth": jnp.asarray(depth),
        "stage_illuminations": [jnp.asarray(a) for a in illus],
        "stage_inputs": [jnp.asarray(a) for a in inputs],
    }
    return outputs, jnp.asarray(gt)


@pytest.mark.parametrize("reduction", ["valid", "all"])
@pytest.mark.parametrize("mode", ["true", "released"])
def test_ldcnet_loss_total(reduction, mode):
    outputs, gt = _fake_outputs()
    got = ldcnet_loss(outputs, gt, reduction=reduction, ycbcr_mode=mode)
    l2 = float(depth_l2(outputs["depth"], gt, reduction=reduction))
    pairs = list(zip(outputs["stage_illuminations"], outputs["stage_inputs"]))
    fid = sum(float(sci_fidelity(m, u)) for m, u in pairs)
    smooth = sum(float(sci_smoothness(m, u, ycbcr_mode=mode)) for m, u in pairs)
    np.testing.assert_allclose(float(got["depth_l2"]), l2, rtol=1e-6)
    np.testing.assert_allclose(float(got["sci_fidelity"]), fid, rtol=1e-6)
    np.testing.assert_allclose(float(got["sci_smoothness"]), smooth, rtol=1e-6)
    np.testing.assert_allclose(float(got["total"]), l2 + 0.15 * fid + 0.3 * smooth, rtol=1e-6)
    # The released form: L2 + 0.3 * sum_s (0.5 L_f + L_s).
    np.testing.assert_allclose(float(got["sci_sum"]), 0.5 * fid + smooth, rtol=1e-6)
    np.testing.assert_allclose(float(got["total"]), l2 + 0.3 * float(got["sci_sum"]), rtol=1e-6)


def test_ldcnet_loss_against_loop_references():
    outputs, gt = _fake_outputs(n=1, h=3, w=5, seed=21)
    got = float(ldcnet_loss(outputs, gt)["total"])
    d, g = np.asarray(outputs["depth"], np.float64), np.asarray(gt, np.float64)
    valid = g > 1e-3
    want = float(np.sum((d - g)[valid] ** 2) / valid.sum())
    for m, u in zip(outputs["stage_illuminations"], outputs["stage_inputs"]):
        m, u = np.asarray(m, np.float64), np.asarray(u, np.float64)
        want += 0.15 * float(np.mean((m - u) ** 2)) + 0.3 * _smoothness_ref(m, _ycbcr_true_ref(u), 10.0)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_ldcnet_loss_without_enhancer_is_l2():
    outputs, gt = _fake_outputs()
    outputs = dict(outputs, stage_illuminations=[], stage_inputs=[])
    got = ldcnet_loss(outputs, gt)
    assert float(got["total"]) == float(got["depth_l2"]) == float(depth_l2(outputs["depth"], gt))
    assert float(got["sci_fidelity"]) == float(got["sci_smoothness"]) == 0.0


def test_ldcnet_loss_custom_weights():
    outputs, gt = _fake_outputs()
    got = ldcnet_loss(outputs, gt, alpha=1.0, beta=2.0)
    want = float(got["depth_l2"]) + 1.0 * float(got["sci_fidelity"]) + 2.0 * float(got["sci_smoothness"])
    np.testing.assert_allclose(float(got["total"]), want, rtol=1e-6)


def test_sci_loss_stage_mismatch_raises():
    a = jnp.zeros((1, 3, 3, 1))
    with pytest.raises(ValueError, match="stage"):
        sci_loss([a, a], [a], fidelity_weight=0.5)


def test_sci_loss_as_sci():
    """SCI's own weights: per stage 1.5 L_f + L_s, on RGB."""
    r = np.random.default_rng(22)
    illus = [jnp.asarray(r.uniform(0.05, 1.0, (1, 4, 4, 3)), jnp.float32) for _ in range(3)]
    inputs = [jnp.asarray(r.uniform(0.0, 1.0, (1, 4, 4, 3)), jnp.float32) for _ in range(3)]
    got = sci_loss(illus, inputs, fidelity_weight=1.5)
    want = sum(1.5 * float(sci_fidelity(m, u)) + float(sci_smoothness(m, u)) for m, u in zip(illus, inputs))
    np.testing.assert_allclose(float(got["total"]), want, rtol=1e-6)


# --------------------------------------------------------------------------- jit and grad


def test_jit_and_grad_of_total_loss_at_tiny_model_size():
    """Shapes of the bc=4, 64x64 model's outputs (3 stages); the model-parameter
    gradient is in test_model.py. The depth gradient is checked analytically."""
    outputs, gt = _fake_outputs(n=2, h=64, w=64, seed=23)

    @jax.jit
    def value_and_grad(outs):
        return jax.value_and_grad(lambda o: ldcnet_loss(o, gt)["total"])(outs)

    value, grads = value_and_grad(outputs)
    assert np.isfinite(float(value))
    for leaf in jax.tree.leaves(grads):
        assert np.all(np.isfinite(np.asarray(leaf)))
    eager = float(ldcnet_loss(outputs, gt)["total"])
    np.testing.assert_allclose(float(value), eager, rtol=1e-5)
    mask = np.asarray(gt) > 1e-3
    want = -2.0 * (np.asarray(gt) - np.asarray(outputs["depth"])) * mask / mask.sum()
    np.testing.assert_allclose(np.asarray(grads["depth"]), want, rtol=1e-4, atol=1e-9)
    assert all(np.any(np.asarray(g)) for g in grads["stage_illuminations"] + grads["stage_inputs"])


# --------------------------------------------------------------------------- the collapse balance
def test_sci_collapse_balance_on_a_vertical_edge_by_hand():
    # 8 x 8 grey RGB, columns 0-3 at 0.2 and 4-7 at 0.6. Only pairs across the edge differ:
    # |dx| of a row's W - |dx| pairs, each 3 channels x 0.4 apart, for the 5 dy x 4 dx offsets
    # with dx != 0. The guide differs there in Y only (Cb, Cr columns of SCI's matrix sum to 0).
    x = np.full((1, 8, 8, 3), 0.2, np.float32)
    x[:, :, 4:] = 0.6
    w = np.exp(-(0.4 * (0.257 + 0.564 + 0.098)) ** 2 / 200.0)
    follow = 5 * 2 * (1 / 7 + 2 / 6) * 1.2 * w
    collapse = 1.5 * (0.8**2 + 0.4**2) / 2
    got = {k: float(v) for k, v in losses.sci_collapse_balance(jnp.asarray(x), fidelity_weight=1.5).items()}
    np.testing.assert_allclose(got["follow"], follow, rtol=1e-5)
    np.testing.assert_allclose(got["collapse"], collapse, rtol=1e-6)
    np.testing.assert_allclose(got["balance"], follow / collapse, rtol=1e-5)
    # LDCNet's fidelity weight (alpha / beta = 0.5) makes the flat map three times cheaper.
    ldc = losses.sci_collapse_balance(jnp.asarray(x), fidelity_weight=0.5)
    np.testing.assert_allclose(float(ldc["balance"]), 3 * follow / collapse, rtol=1e-5)
