"""``ldc_jax.metrics.night`` on images whose statistics are known by construction, and the
synthetic renderer's two night knobs (``darkness``, ``noise_scale``)."""

from __future__ import annotations

import ml_collections
import numpy as np
import pytest

from ldc_jax.data.sources import make_source
from ldc_jax.data.synthetic import SyntheticNightConfig, render
from ldc_jax.metrics.night import dark_flat_mask, immerkaer_sigma, mean_statistics, night_statistics


def _grey(y: np.ndarray) -> np.ndarray:
    """An RGB image whose BT.601 luma is ``y`` (R = G = B)."""
    return np.repeat(np.clip(y, 0.0, 1.0)[..., None], 3, axis=2)


def test_immerkaer_recovers_gaussian_noise_on_a_plane():
    rng = np.random.default_rng(0)
    rows, cols = np.mgrid[0:400, 0:400]
    plane = 0.2 + 1e-4 * rows + 2e-4 * cols  # the kernel cancels planes exactly
    assert immerkaer_sigma(plane) < 1e-12
    noisy = plane + rng.normal(0.0, 0.02, plane.shape)
    assert immerkaer_sigma(noisy) == pytest.approx(0.02, rel=0.03)


def test_dark_noise_counts_dark_flat_pixels_only():
    """Left: dark, flat, noise 3 grey levels. Right: bright stripes, a hundred times rougher.
    The dark flat mask keeps the left half, so the estimate is the left's noise."""
    rng = np.random.default_rng(1)
    y = np.full((300, 400), 0.05)
    y[:, :200] += rng.normal(0.0, 3.0 / 255.0, (300, 200))
    y[:, 200:] = 0.5 + 0.4 * ((np.arange(200) // 2) % 2)[None, :]
    mask = dark_flat_mask(y)
    assert not mask[:, 210:].any() and mask[:, :190].mean() > 0.2
    stats = night_statistics(_grey(y))
    assert stats["dark_noise"] == pytest.approx(3.0, rel=0.08)


def test_shares_and_quantiles_by_hand():
    y = np.repeat(np.linspace(0.0, 1.0, 1001)[None, :], 10, axis=0)  # luma 0, 0.001, ..., 1
    stats = night_statistics(_grey(y))
    assert stats["dark_share"] == pytest.approx(100 / 1001)   # 0 .. 0.099
    assert stats["bright_share"] == pytest.approx(100 / 1001)  # 0.901 .. 1
    assert stats["mean"] == pytest.approx(0.5)
    for q in (5, 25, 50, 75, 95):
        assert stats[f"q{q}"] == pytest.approx(q / 100, abs=1e-9)
    assert night_statistics(np.full((8, 8, 3), 255, np.uint8))["bright_share"] == 1.0  # uint8 input


def test_lamps_and_their_glare_by_hand():
    """Two saturated 3x3 lamps and a one-pixel speck on 1000 x 1000; a ring of luma 0.5 around
    the first lamp, inside the glare radius (2 % of the diagonal: 28 px)."""
    y = np.full((1000, 1000), 0.02)
    y[100:103, 100:103] = 1.0
    y[800:803, 500:503] = 1.0
    y[500, 900] = 1.0
    ring = np.zeros_like(y, bool)
    ring[90:113, 90:113] = True
    ring[100:103, 100:103] = False
    y[ring] = 0.5
    stats = night_statistics(_grey(y))
    assert stats["lamps_per_mpix"] == pytest.approx(2.0)
    assert stats["glare_share"] == pytest.approx(ring.sum() / y.size)


def test_mean_statistics_skips_undefined_entries():
    rows = [{"a": 1.0, "b": float("nan")}, {"a": 3.0, "b": 2.0}]
    assert mean_statistics(rows) == {"a": 2.0, "b": 2.0}
    with pytest.raises(ValueError, match="no images"):
        mean_statistics([])


def test_wrong_shapes_are_one_line_errors():
    with pytest.raises(ValueError, match=r"\(H, W, 3\) RGB image, got shape \(4, 4\)"):
        night_statistics(np.zeros((4, 4)))


# ------------------------------------------------------------------ the renderer's knobs


def test_darkness_zero_is_the_default_night_and_darker_nights_are_darker_and_noisier():
    size = dict(height=96, width=160)
    base = render(3, 0, "test", SyntheticNightConfig(**size))
    same = render(3, 0, "test", SyntheticNightConfig.night(96, 160, darkness=0.0))
    np.testing.assert_array_equal(same.rgb, base.rgb)
    dark = render(3, 0, "test", SyntheticNightConfig.night(96, 160, darkness=2.0))
    np.testing.assert_array_equal(dark.gt, base.gt)  # same layout, same depth
    np.testing.assert_array_equal(dark.sparse, base.sparse)
    s0, s2 = night_statistics(base.rgb), night_statistics(dark.rgb)
    assert s2["mean"] < 0.95 * s0["mean"]
    assert s2["dark_share"] > s0["dark_share"]

    def band_noise(darkness: float) -> float:
        """The sensor noise (noisy minus noise-free render, grey levels) over the pixels whose
        noise-free luma is 0.02-0.1, i.e. at the same output brightness."""
        clean, noisy = (render(1, 0, "test", SyntheticNightConfig.night(96, 160, darkness=darkness,
                                                                        noise_scale=k)).rgb.astype(float)
                        for k in (0.0, 1.0))
        band = (clean.mean(axis=2) >= 0.02 * 255) & (clean.mean(axis=2) < 0.1 * 255)
        return float((noisy - clean)[band].std())

    # Once the exposure needed exceeds what exposure time gives (k > 1), the rest is gain: noise.
    assert band_noise(3.0) > 1.3 * band_noise(0.0)


def test_noise_scale_sets_the_dark_noise():
    quiet = render(3, 0, "test", SyntheticNightConfig.night(96, 160, noise_scale=0.0))
    loud = render(3, 0, "test", SyntheticNightConfig.night(96, 160, noise_scale=1.0))
    assert night_statistics(quiet.rgb)["dark_noise"] < 0.2 < 2.0 < night_statistics(loud.rgb)["dark_noise"]
    with pytest.raises(ValueError, match="noise_scale must be >= 0"):
        SyntheticNightConfig.night(96, 160, noise_scale=-1.0)
    with pytest.raises(ValueError, match="darkness must be within"):
        SyntheticNightConfig(darkness=9.0)


def test_the_data_config_reaches_the_renderer():
    data = ml_collections.ConfigDict(dict(name="synthetic", height=64, width=96, seed=0, train_size=2,
                                          test_size=2, darkness=1.5, noise_scale=0.5))
    cfg = make_source(data, "train").config
    assert cfg.darkness == 1.5
    assert cfg.shot_noise == pytest.approx(0.5 * SyntheticNightConfig.shot_noise)
    assert cfg.read_noise == pytest.approx(0.5 * SyntheticNightConfig.read_noise)
