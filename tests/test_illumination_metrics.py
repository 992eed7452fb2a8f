"""The illumination diagnostics (``ldc_jax.metrics.illumination``): hand-computed values and SciPy."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import stats

from ldc_jax.metrics import illumination as il


def test_brightening_gain_hand_values():
    assert il.brightening_gain(np.full((2, 3, 3), 0.2), np.full((2, 3, 3), 0.5)) == pytest.approx(2.5)
    x = np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])  # luma 0.299 and 0.587
    y = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])  # luma 0.114 twice
    assert il.brightening_gain(x, y) == pytest.approx(0.114 / 0.443)
    assert il.brightening_gain(x, x) == 1.0
    with pytest.raises(ValueError):
        il.brightening_gain(x, y[:, :1])


def test_rank_average_ties():
    np.testing.assert_array_equal(il.rank_average([10, 20, 20, 5]), [2.0, 3.5, 3.5, 1.0])
    np.testing.assert_array_equal(il.rank_average([7, 7, 7]), [2.0, 2.0, 2.0])


def test_spearman_hand_values():
    # no ties: 1 - 6 * sum(d^2) / (n (n^2 - 1)) = 1 - 6 * 2 / 60
    assert il.spearman([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    # ties: ranks (1, 2.5, 2.5, 4) against (1, 2, 3, 4): 4.5 / sqrt(4.5 * 5)
    assert il.spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(3 / math.sqrt(10))
    assert il.spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert math.isnan(il.spearman([1, 1, 1], [1, 2, 3]))


def test_spearman_matches_scipy_with_ties():
    rng = np.random.default_rng(0)
    for n in (5, 37, 1000):
        a = rng.integers(0, 6, n)  # many ties
        b = a + rng.integers(-3, 4, n)
        assert il.spearman(a, b) == pytest.approx(stats.spearmanr(a, b).statistic, abs=1e-12)
        c = rng.random(n)
        assert il.spearman(c, b) == pytest.approx(stats.spearmanr(c, b).statistic, abs=1e-12)


def _noise_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).random((h, w, 3))


def test_light_following_is_one_for_a_monotone_map_of_the_blurred_luma():
    rgb = _noise_image(20, 30)
    y = rgb @ np.array([0.299, 0.587, 0.114])
    sigma = 0.02 * 30 * 5  # sigma_frac = 0.1 -> 3 px
    blurred = cv2.GaussianBlur(y, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101)
    m = 0.1 + 0.8 * blurred**2  # strictly increasing in the blurred luma
    assert il.light_following(m, rgb, sigma_frac=0.1) == pytest.approx(1.0, abs=1e-12)
    assert il.light_following(1.0 - m, rgb, sigma_frac=0.1) == pytest.approx(-1.0, abs=1e-12)
    colour = np.stack([m, 2 * m, 3 * m], axis=-1)  # (H, W, C): its channel mean is 2 m
    assert il.light_following(colour, rgb, sigma_frac=0.1) == pytest.approx(1.0, abs=1e-12)
    # the same map against another blur is not a perfect match: sigma matters
    assert il.light_following(m, rgb, sigma_frac=0.02) < 0.99
    assert stats.spearmanr(m.ravel(), blurred.ravel()).statistic == pytest.approx(1.0)


def test_light_following_collapsed_and_unrelated_maps():
    rgb = _noise_image(16, 16, seed=1)
    assert math.isnan(il.light_following(np.ones((16, 16)), rgb))
    unrelated = np.random.default_rng(9).random((16, 16))
    assert abs(il.light_following(unrelated, rgb)) < 0.3
    with pytest.raises(ValueError):
        il.light_following(np.ones((16, 15)), rgb)


def test_illumination_spread_hand_values():
    ramp = np.arange(1.0, 101.0).reshape(10, 10)  # percentiles 1 + 0.05 * 99 and 1 + 0.95 * 99
    assert il.illumination_spread(ramp) == pytest.approx(95.05 / 5.95)
    assert il.illumination_spread(np.full((4, 4, 3), 0.7)) == 1.0
    two = np.concatenate([np.full(50, 0.2), np.full(50, 0.8)]).reshape(10, 10)
    assert il.illumination_spread(two) == pytest.approx(4.0)


def test_illumination_metrics_of_the_identity_and_of_a_retinex_division():
    rgb = 0.05 + 0.2 * _noise_image(24, 24, seed=2)
    ident = il.illumination_metrics(rgb, np.ones_like(rgb), rgb)
    assert ident["gain"] == 1.0 and ident["spread"] == 1.0 and math.isnan(ident["rho"])
    y = rgb @ np.array([0.299, 0.587, 0.114])
    m = np.repeat(cv2.GaussianBlur(y, (0, 0), 0.02 * 24)[..., None], 3, axis=-1) + 0.1
    out = il.illumination_metrics(rgb, m, np.clip(rgb / m, 0, 1))
    assert out["gain"] > 1.5 and out["rho"] > 0.99 and out["spread"] > 1.0


def test_mean_illumination_metrics_leaves_undefined_rho_out():
    rows = [{"gain": 2.0, "rho": 0.5, "spread": 3.0}, {"gain": 1.0, "rho": math.nan, "spread": 1.0},
            {"gain": 1.5, "rho": 0.9, "spread": 2.0}]
    got = il.mean_illumination_metrics(rows)
    assert got == {"gain": 1.5, "rho": pytest.approx(0.7), "spread": 2.0, "rho_undefined": 1, "images": 3}
    assert il.mean_illumination_metrics([]) == {}
    table = il.illumination_markdown(il.mean_illumination_metrics([{"gain": 1.0, "rho": math.nan, "spread": 1.0}]))
    assert table.splitlines()[-1] == "| 1.000 | - | 1.000 |"
    assert "ρ undefined for 1 constant maps" in table


def test_map_percentiles_by_hand():
    m = np.arange(101, dtype=np.float64).reshape(101, 1) / 100.0  # 0.00 .. 1.00
    assert il.map_percentiles(m) == {"map_mean": pytest.approx(0.5), "map_p5": pytest.approx(0.05),
                                     "map_p95": pytest.approx(0.95)}
