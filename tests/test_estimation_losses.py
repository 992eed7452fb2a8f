"""Estimation losses against float64 loops written from the formulas, and hand-computed values."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldc_jax.estimation import losses
from tests.reference_ops import _border_index

# --------------------------------------------------------------------------- SSIM


def _reflect(i: int, n: int) -> int:
    """Index of a one-pixel reflection pad (the edge pixel not repeated): -1 -> 1, n -> n-2."""
    return _border_index(i, n, "reflect")


def _ssim_loop(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    b, h, w, c = x.shape
    out = np.zeros((b, h, w, c))
    for n in range(b):
        for r in range(h):
            for q in range(w):
                for k in range(c):
                    xs = np.array([x[n, _reflect(r + dr, h), _reflect(q + dq, w), k]
                                   for dr in (-1, 0, 1) for dq in (-1, 0, 1)], np.float64)
                    ys = np.array([y[n, _reflect(r + dr, h), _reflect(q + dq, w), k]
                                   for dr in (-1, 0, 1) for dq in (-1, 0, 1)], np.float64)
                    mx, my = xs.mean(), ys.mean()
                    vx, vy = ((xs - mx) ** 2).mean(), ((ys - my) ** 2).mean()
                    cxy = ((xs - mx) * (ys - my)).mean()
                    c1, c2 = 0.01 ** 2, 0.03 ** 2
                    ssim = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx * mx + my * my + c1) * (vx + vy + c2))
                    out[n, r, q, k] = min(max((1 - ssim) / 2, 0.0), 1.0)
    return out


def _images(seed: int, shape=(2, 5, 6, 3)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=shape)
    y = np.clip(x + rng.normal(scale=0.2, size=shape), 0, 1)
    return x.astype(np.float32), y.astype(np.float32)


def test_ssim_matches_a_plain_loop():
    x, y = _images(0)
    got = np.asarray(losses.ssim_loss(jnp.asarray(x), jnp.asarray(y)))
    assert got.shape == x.shape
    np.testing.assert_allclose(got, _ssim_loop(x, y), atol=2e-5)


def test_ssim_of_an_image_with_itself_is_zero():
    x, _ = _images(1)
    np.testing.assert_allclose(np.asarray(losses.ssim_loss(jnp.asarray(x), jnp.asarray(x))), 0.0, atol=1e-5)


def test_ssim_matches_torch_reflection_pad_and_avg_pool():
    torch = pytest.importorskip("torch")
    x, y = _images(2, (1, 4, 7, 2))
    tx, ty = (torch.from_numpy(a).permute(0, 3, 1, 2).double() for a in (x, y))
    pad, pool = torch.nn.ReflectionPad2d(1), torch.nn.AvgPool2d(3, 1)
    tx, ty = pad(tx), pad(ty)
    mx, my = pool(tx), pool(ty)
    sx, sy, sxy = pool(tx ** 2) - mx ** 2, pool(ty ** 2) - my ** 2, pool(tx * ty) - mx * my
    n = (2 * mx * my + 1e-4) * (2 * sxy + 9e-4)
    d = (mx ** 2 + my ** 2 + 1e-4) * (sx + sy + 9e-4)
    want = torch.clamp((1 - n / d) / 2, 0, 1).permute(0, 2, 3, 1).numpy()
    np.testing.assert_allclose(np.asarray(losses.ssim_loss(jnp.asarray(x), jnp.asarray(y))), want, atol=2e-5)


# --------------------------------------------------------------------------- L1 and the reprojection loss


def test_robust_l1_by_hand():
    p = jnp.array([0.5, 0.2, 0.9])
    t = jnp.array([0.5, 0.5, 0.1])
    want = [1e-3, math.sqrt(0.09 + 1e-6), math.sqrt(0.64 + 1e-6)]
    np.testing.assert_allclose(np.asarray(losses.robust_l1(p, t)), want, rtol=1e-6)
    assert np.isfinite(np.asarray(jax.grad(lambda a: losses.robust_l1(a, t).sum())(t))).all()


def test_reprojection_loss_combines_channel_means():
    x, y = _images(3)
    ssim = _ssim_loop(x, y).mean(-1, keepdims=True)
    diff = x.astype(np.float64) - y
    robust = np.sqrt(diff ** 2 + 1e-6).mean(-1, keepdims=True)
    plain = np.abs(diff).mean(-1, keepdims=True)
    got = np.asarray(losses.reprojection_loss(jnp.asarray(x), jnp.asarray(y)))
    assert got.shape == x.shape[:3] + (1,)
    np.testing.assert_allclose(got, 0.85 * ssim + 0.15 * robust, atol=2e-5)
    got = np.asarray(losses.reprojection_loss(jnp.asarray(x), jnp.asarray(y), alpha=0.5, robust=False))
    np.testing.assert_allclose(got, 0.5 * ssim + 0.5 * plain, atol=2e-5)


# --------------------------------------------------------------------------- auto-masking


def test_automask_picks_the_smaller_loss():
    warped = jnp.array([[[[0.2, 0.3], [0.05, 0.4], [0.5, 0.6], [0.4, 0.6], [0.3, 0.25]]]])
    identity = jnp.array([[[[0.1, 0.5], [0.3, 0.2], [0.5, 0.7], [0.5, 0.1], [0.4, 0.35]]]])
    loss, won = losses.automask_min(warped, identity)
    assert loss.shape == won.shape == (1, 1, 5, 1)
    np.testing.assert_allclose(np.asarray(loss)[0, 0, :, 0], [0.1, 0.05, 0.5, 0.1, 0.25], rtol=1e-6)
    # Pixel 0: the first identity loss wins; 1: the first warped one; 2: a tie goes to
    # identity; 3: the second identity loss; 4: the second warped one.
    assert np.asarray(won)[0, 0, :, 0].tolist() == [False, True, False, False, True]


def test_automask_noise_is_tiny_and_breaks_ties():
    warped = jnp.full((2, 8, 8, 2), 0.5)
    identity = jnp.full((2, 8, 8, 2), 0.5)
    loss, won = losses.automask_min(warped, identity, noise_key=jax.random.key(0))
    loss, won = np.asarray(loss), np.asarray(won)
    assert np.abs(loss - 0.5).max() < 1e-4
    assert (loss < 0.5).any()  # some noisy identity loss fell below the warped one
    assert 0 < won.mean() < 1


# --------------------------------------------------------------------------- smoothness


def _smooth_loop(disp: np.ndarray, image: np.ndarray, normalise: bool) -> float:
    b, h, w, _ = disp.shape
    disp = disp.astype(np.float64)
    if normalise:
        disp = np.stack([disp[n] / (disp[n].sum() / (h * w) + 1e-7) for n in range(b)])
    sx = sy = 0.0
    for n in range(b):
        for r in range(h):
            for q in range(w):
                if q + 1 < w:
                    edge = sum(abs(float(image[n, r, q, k]) - float(image[n, r, q + 1, k]))
                               for k in range(image.shape[-1])) / image.shape[-1]
                    sx += abs(disp[n, r, q, 0] - disp[n, r, q + 1, 0]) * math.exp(-edge)
                if r + 1 < h:
                    edge = sum(abs(float(image[n, r, q, k]) - float(image[n, r + 1, q, k]))
                               for k in range(image.shape[-1])) / image.shape[-1]
                    sy += abs(disp[n, r, q, 0] - disp[n, r + 1, q, 0]) * math.exp(-edge)
    return sx / (b * h * (w - 1)) + sy / (b * (h - 1) * w)


def test_smooth_loss_matches_a_plain_loop():
    rng = np.random.default_rng(4)
    disp = rng.uniform(0.01, 0.3, size=(2, 5, 7, 1)).astype(np.float32)
    image = rng.uniform(size=(2, 5, 7, 3)).astype(np.float32)
    for normalise in (True, False):
        got = float(losses.smooth_loss(jnp.asarray(disp), jnp.asarray(image), normalise=normalise))
        np.testing.assert_allclose(got, _smooth_loop(disp, image, normalise), rtol=1e-5)


def test_normalised_smoothness_ignores_the_disparity_scale():
    rng = np.random.default_rng(5)
    disp = jnp.asarray(rng.uniform(0.01, 0.3, size=(1, 6, 6, 1)), jnp.float32)
    image = jnp.asarray(rng.uniform(size=(1, 6, 6, 3)), jnp.float32)
    np.testing.assert_allclose(float(losses.smooth_loss(7.0 * disp, image)), float(losses.smooth_loss(disp, image)),
                               rtol=1e-5)


# --------------------------------------------------------------------------- uncertain-pixel mask


def _bridge_loop(illu: np.ndarray, p=5.0, q=5.0, illu_min=0.05, illu_max=0.1, lb_floor=0.92) -> np.ndarray:
    """Per image: clamp below at 1e-4; la = min + illu_min (median - min),
    lb = max(lb_floor, max - illu_max (max - median)) with the lower median; weight 1 strictly
    between, 1 / (1 + p^2 (i - la)^2) below la, 1 / (1 + q^2 (i - lb)^2) above lb, 0 at a knot."""
    out = np.zeros(illu.shape)
    for n in range(illu.shape[0]):
        values = [max(float(v), 1e-4) for v in illu[n].ravel()]
        ordered = sorted(values)
        lo, hi, med = ordered[0], ordered[-1], ordered[(len(ordered) - 1) // 2]
        la = lo + illu_min * (med - lo)
        lb = max(lb_floor, hi - illu_max * (hi - med))
        weights = []
        for i in values:
            if i < la:
                weights.append(1 / (1 + p * p * (i - la) ** 2))
            elif i > lb:
                weights.append(1 / (1 + q * q * (i - lb) ** 2))
            elif la < i < lb:
                weights.append(1.0)
            else:
                weights.append(0.0)
        out[n] = np.array(weights).reshape(illu[n].shape)
    return out


def test_bridge_mask_matches_the_formula_loop():
    rng = np.random.default_rng(6)
    illu = rng.uniform(0.0, 1.3, size=(3, 6, 5, 1))
    illu[0, 0, 0, 0] = 0.0  # below the 1e-4 floor
    illu[1] = rng.uniform(0.05, 0.6, size=(6, 5, 1))  # max - 0.1 (max - median) < 0.92: the floor holds
    got = np.asarray(losses.uncertain_pixel_mask(jnp.asarray(illu, jnp.float32)))
    np.testing.assert_allclose(got, _bridge_loop(illu.astype(np.float32)), atol=1e-5)
    got = np.asarray(losses.uncertain_pixel_mask(jnp.asarray(illu, jnp.float32), p=2.0, q=9.0, illu_max=0.3))
    np.testing.assert_allclose(got, _bridge_loop(illu.astype(np.float32), p=2.0, q=9.0, illu_max=0.3), atol=1e-5)


def test_bridge_mask_hand_computed_points():
    # Odd count: min 0.1, median 0.5, max 0.95 -> la = 0.1 + 0.05 * 0.4 = 0.12,
    # lb = max(0.92, 0.95 - 0.1 * 0.45 = 0.905) = 0.92.
    illu = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.95]).reshape(1, 3, 3, 1)
    got = np.asarray(losses.uncertain_pixel_mask(jnp.asarray(illu, jnp.float32))).ravel()
    np.testing.assert_allclose(got[0], 1 / (1 + 25 * 0.02 ** 2), rtol=1e-5)  # 0.990099
    np.testing.assert_allclose(got[1:8], 1.0)
    np.testing.assert_allclose(got[8], 1 / (1 + 25 * 0.03 ** 2), rtol=1e-5)  # 0.977995
    # Even count: torch.median's lower middle value 0.4, not 0.5 -> la = 0.21,
    # lb = 1.5 - 0.1 * 1.1 = 1.39.
    illu = np.array([0.2, 0.4, 0.6, 1.5]).reshape(1, 2, 2, 1)
    got = np.asarray(losses.uncertain_pixel_mask(jnp.asarray(illu, jnp.float32))).ravel()
    np.testing.assert_allclose(got, [1 / 1.0025, 1.0, 1.0, 1 / (1 + 25 * 0.11 ** 2)], rtol=1e-5)
    np.testing.assert_allclose(got[3], 0.767754, rtol=1e-5)  # with the mean median 0.5 it would be 0.8


def test_bridge_mask_knots_and_gradient():
    flat = jnp.full((1, 2, 2, 1), 0.5)  # la = 0.5 = every value
    np.testing.assert_array_equal(np.asarray(losses.uncertain_pixel_mask(flat)), 0.0)
    np.testing.assert_array_equal(np.asarray(losses.uncertain_pixel_mask(flat, zero_at_knots=False)), 1.0)
    illu = jnp.asarray(np.random.default_rng(7).uniform(0, 1, size=(2, 4, 4, 1)), jnp.float32)
    g = jax.grad(lambda i: losses.uncertain_pixel_mask(i).sum())(illu)
    np.testing.assert_array_equal(np.asarray(g), 0.0)


def test_lower_median():
    np.testing.assert_allclose(np.asarray(losses.lower_median(jnp.array([[4.0, 1.0, 3.0, 2.0], [5.0, 9.0, 7.0, 1.0]]))),
                               [2.0, 5.0])
    np.testing.assert_allclose(np.asarray(losses.lower_median(jnp.array([[4.0, 1.0, 3.0]]))), [3.0])


def test_losses_under_jit_match_eager():
    x, y = _images(8)
    x, y = jnp.asarray(x), jnp.asarray(y)
    np.testing.assert_allclose(np.asarray(jax.jit(losses.reprojection_loss)(x, y)),
                               np.asarray(losses.reprojection_loss(x, y)), atol=1e-6)
    illu = jnp.mean(x, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(jax.jit(losses.uncertain_pixel_mask)(illu)),
                               np.asarray(losses.uncertain_pixel_mask(illu)), atol=1e-6)
    key = jax.random.key(1)
    a = jax.jit(losses.automask_min)(x[..., :2], y[..., :2], key)[0]
    np.testing.assert_allclose(np.asarray(a), np.asarray(losses.automask_min(x[..., :2], y[..., :2], key)[0]),
                               atol=1e-6)
