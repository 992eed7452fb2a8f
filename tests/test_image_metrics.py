"""Tests for ldc_jax.metrics.image: NIQE, discrete entropy, PSNR and SSIM."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ldc_jax.metrics import image as im

BABOON = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "niqe" / "baboon.png"


# ------------------------------------------------------------------------ NIQE


def test_niqe_uses_packaged_params():
    mu, cov, window = im._niqe_params()
    assert mu.shape == (36,) and cov.shape == (36, 36) and window.shape == (7, 7)
    assert window.sum() == pytest.approx(1.0)
    pkg = Path(im.__file__).resolve().parent / "niqe_data"
    assert (pkg / "niqe_pris_params.npz").is_file()
    assert (pkg / "LICENSE").is_file() and (pkg / "NOTICE.md").is_file()


@pytest.mark.skipif(not BABOON.is_file(), reason="NIQE fixture baboon.png absent")
def test_niqe_baboon_matches_matlab():
    import cv2

    rgb = cv2.cvtColor(cv2.imread(str(BABOON), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    # MATLAB R2021a: niqe(rgb2ycbcr(baboon)(:,:,1)) = 5.72957338
    assert im.niqe(rgb) == pytest.approx(5.7296, abs=1e-3)
    # the grey path on the (uint8-rounded) Y channel gives the same value
    assert im.niqe(im._rgb_to_y(rgb)) == pytest.approx(im.niqe(rgb), abs=1e-12)


def test_niqe_rejects_images_smaller_than_a_block():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="at least"):
        im.niqe(rng.uniform(0, 255, (95, 200)))
    with pytest.raises(ValueError, match="at least"):
        im.niqe(rng.uniform(0, 255, (64, 64)), block_size=96)
    with pytest.raises(ValueError):
        im.niqe(rng.uniform(0, 1, (128, 128, 3)))  # RGB must be uint8


def test_niqe_finite_on_noise_and_cropping():
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 255, (200, 300))
    q = im.niqe(img)
    assert math.isfinite(q) and q > 0
    # only the top-left multiple of the block size is used
    assert im.niqe(img[:192, :288]) == pytest.approx(q, abs=1e-12)


def test_niqe_of_a_single_block_is_finite():
    # MATLAB's nancov of one observation is the zero matrix (not NaN), so one block
    # gives the Mahalanobis distance under cov_p / 2, a finite number.
    rng = np.random.default_rng(2)
    img = rng.uniform(0, 255, (96, 96))
    q = im.niqe(img)
    assert math.isfinite(q) and q > 0
    wider = np.concatenate([img, rng.uniform(0, 255, (96, 60))], axis=1)  # still one block
    assert im.niqe(wider) == pytest.approx(q, abs=1e-12)


def test_imresize_half_matches_matlab_on_constant_and_ramp():
    # antialiased bicubic keeps constants and (away from the borders) linear ramps
    const = np.full((16, 12), 7.0)
    np.testing.assert_allclose(im._imresize_bicubic(const, 0.5), 7.0, atol=1e-12)
    ramp = np.tile(np.arange(32, dtype=np.float64), (8, 1))
    out = im._imresize_bicubic(ramp, 0.5)
    assert out.shape == (4, 16)
    # output pixel j (0-based) sits at input coordinate 2j + 0.5
    np.testing.assert_allclose(out[:, 3:-3], np.tile(2 * np.arange(3, 13) + 0.5, (4, 1)), atol=1e-9)


# ---------------------------------------------------------- discrete entropy


def test_entropy_hand_computed():
    two = np.zeros((10, 10), np.uint8)
    two[:, 5:] = 200
    assert im.entropy(two) == pytest.approx(1.0)
    four = np.repeat(np.array([0, 50, 100, 250], np.uint8), 25).reshape(10, 10)
    assert im.entropy(four) == pytest.approx(2.0)
    assert im.entropy(np.full((7, 9), 42, np.uint8)) == 0.0
    # 3:1 mixture: -(0.75 log2 0.75 + 0.25 log2 0.25)
    mix = np.array([[10, 10, 10, 20]], np.uint8)
    assert im.entropy(mix) == pytest.approx(-(0.75 * math.log2(0.75) + 0.25 * math.log2(0.25)))
    # all 256 levels equally often -> 8 bits
    assert im.entropy(np.arange(256, dtype=np.uint8).reshape(16, 16)) == pytest.approx(8.0)


def test_entropy_float_and_rgb_inputs():
    two = np.zeros((4, 4))
    two[:2] = 1.0  # float in [0, 1] -> 0 and 255
    assert im.entropy(two) == pytest.approx(1.0)
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[:, :2] = (255, 0, 0)
    rgb[:, 2:] = (0, 0, 255)  # two distinct grey levels after RGB2GRAY
    assert im.entropy(rgb) == pytest.approx(1.0)
    grey_rgb = np.repeat(np.full((5, 5, 1), 9, np.uint8), 3, axis=2)
    assert im.entropy(grey_rgb) == 0.0


# ------------------------------------------------------------- PSNR and SSIM


def _clean(shape=(64, 64, 3), seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    base = 127 + 60 * np.sin(xx / 7.0) * np.cos(yy / 5.0)
    base = np.repeat(base[..., None], shape[2], axis=2) + rng.normal(0, 5, shape)
    return np.clip(base, 0, 255)


def test_identical_images():
    a = _clean().astype(np.uint8)
    assert im.psnr(a, a) == float("inf")
    assert im.ssim(a, a) == pytest.approx(1.0, abs=1e-6)
    assert im.ssim(a[..., 0], a[..., 0]) == pytest.approx(1.0, abs=1e-6)


def test_psnr_known_noise_and_ssim_decreases():
    a = _clean()
    rng = np.random.default_rng(3)
    prev_ssim = 1.0
    for sigma in (2.0, 8.0, 25.0):
        b = a + rng.normal(0, sigma, a.shape)
        mse = np.sum((a - b) ** 2) / a.size
        assert im.psnr(a, b) == pytest.approx(10 * math.log10(255.0**2 / mse), rel=1e-12)
        s = im.ssim(a, b)
        assert s < prev_ssim
        prev_ssim = s
    # data_range scales consistently for images in [0, 1]
    b = a + 3.0
    expected = 10 * math.log10(255.0**2 / 9.0)
    assert im.psnr(a / 255, b / 255, data_range=1.0) == pytest.approx(expected)
    assert im.ssim(a / 255, b / 255, data_range=1.0) == pytest.approx(im.ssim(a, b), abs=1e-4)


def test_ssim_rgb_is_mean_over_channels():
    a = _clean(seed=4)
    rng = np.random.default_rng(5)
    b = a + rng.normal(0, 10, a.shape) * np.array([0.5, 1.0, 2.0])
    per_channel = [im.ssim(a[..., c], b[..., c]) for c in range(3)]
    assert im.ssim(a, b) == pytest.approx(np.mean(per_channel), abs=1e-5)
    with pytest.raises(ValueError):
        im.ssim(a, b[:-1])
