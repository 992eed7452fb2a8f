"""ldc_jax.data.video.intrinsics: a 3-D point projected with K lands on the same image content
after every transform (pixel i spans [i, i + 1)), and hand-computed K values."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from ldc_jax.data.image_io import DataError
from ldc_jax.data.video.intrinsics import (
    as_4x4,
    center_crop,
    crop,
    hflip,
    inverse,
    load_intrinsics,
    resize,
    scale_intrinsics,
)

FX, FY, CX, CY = 983.0, 951.0, 643.0, 484.0
Z = 7.0


def _k() -> np.ndarray:
    return np.array([[FX, 0, CX, 0], [0, FY, CY, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)


def _point(u: float, v: float) -> np.ndarray:
    """The camera-frame point at depth Z that K projects to (u, v)."""
    return np.array([(u - CX) * Z / FX, (v - CY) * Z / FY, Z])


def _project(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    p = np.asarray(K, np.float64)[:3, :3] @ X
    return p[:2] / p[2]


def _image(h: int, w: int, u: int, v: int, half: int = 2, seed: int = 0) -> np.ndarray:
    """Random dark noise with a bright 2*half square centred on the pixel corner (u, v)."""
    img = np.random.default_rng(seed).integers(0, 60, (h, w, 3), dtype=np.uint8)
    img[v - half: v + half, u - half: u + half] = 255
    return img


def _centroid(img: np.ndarray, threshold: int = 200) -> np.ndarray:
    """(u, v) of the bright pixels' centre, pixel i's centre at i + 0.5."""
    rows, cols = np.nonzero(img[..., 0] > threshold)
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5])


def _weighted_centroid(img: np.ndarray, background: int = 60) -> np.ndarray:
    """(u, v) of the brightness above the noise, pixel i's centre at i + 0.5."""
    w = np.clip(img[..., 0].astype(np.float64) - background, 0, None)
    rows, cols = np.indices(w.shape)
    return np.array([(w * cols).sum() / w.sum() + 0.5, (w * rows).sum() / w.sum() + 0.5])


def test_center_crop_even_margins_is_exact():
    X = _point(700, 500)
    img = _image(960, 1280, 700, 500)
    (out,), K = center_crop([img], _k(), 1152, 640)
    assert out.shape == (640, 1152, 3)
    # 1280x960 -> 1152x640: margins 128 and 320, the principal point moves by 64 and 160
    np.testing.assert_allclose(K[:3, :3], [[FX, 0, CX - 64], [0, FY, CY - 160], [0, 0, 1]])
    np.testing.assert_array_equal(out, img[160:800, 64:1216])
    np.testing.assert_allclose(_centroid(out), _project(K, X), atol=1e-9)


def test_center_crop_odd_margin_is_half_a_pixel_off_as_steps():
    X = _point(700, 500)
    img = _image(961, 1281, 700, 500)
    (out,), K = center_crop([img], _k(), 1152, 640)
    # the slice starts at 129 // 2 = 64 and 321 // 2 = 160, K moves by 64.5 and 160.5
    np.testing.assert_array_equal(out, img[160:800, 64:1216])
    assert K[0, 2] == pytest.approx(CX - 64.5) and K[1, 2] == pytest.approx(CY - 160.5)
    np.testing.assert_allclose(_centroid(out), _project(K, X) + 0.5, atol=1e-9)


def test_crop_is_exact():
    X = _point(700, 500)
    (out,), K = crop([_image(960, 1280, 700, 500)], _k(), 100, 50, 800, 600)
    assert out.shape == (600, 800, 3)
    assert (K[0, 2], K[1, 2]) == (CX - 100, CY - 50)
    np.testing.assert_allclose(_centroid(out), _project(K, X), atol=1e-9)
    with pytest.raises(ValueError, match="does not fit"):
        crop([out], K, 1, 0, 800, 600)


@pytest.mark.parametrize("interpolation", [cv2.INTER_AREA, cv2.INTER_LINEAR])
def test_resize_by_exactly_two(interpolation):
    X = _point(700, 500)
    (out,), K = resize([_image(960, 1280, 700, 500)], _k(), 640, 480, interpolation)
    assert out.shape == (480, 640, 3)
    np.testing.assert_allclose(K[:3, :3], [[FX / 2, 0, CX / 2], [0, FY / 2, CY / 2], [0, 0, 1]])
    # the 4x4 square on even pixels becomes a 2x2 one of 255
    np.testing.assert_allclose(_centroid(out, 254), _project(K, X), atol=1e-9)


@pytest.mark.parametrize("size", [(576, 320), (577, 333), (700, 900), (1000, 500)])
def test_resize_any_scale(size):
    X = _point(300, 700)
    img = _image(960, 1280, 300, 700, half=12)
    (out,), K = resize([img], _k(), *size, cv2.INTER_AREA)
    assert K[0, 0] == pytest.approx(FX * size[0] / 1280)
    assert K[1, 2] == pytest.approx(CY * size[1] / 960)
    assert np.abs(_weighted_centroid(out) - _project(K, X)).max() < 0.1
    # bilinear downsampling skips source pixels, so its centroid is only within half a pixel
    (out,), K = resize([img], _k(), *size)
    assert np.abs(_weighted_centroid(out) - _project(K, X)).max() < 0.5


def test_hflip_steps_convention():
    X = _point(700, 500)
    img = _image(960, 1280, 700, 500)
    (out,), K = hflip([img], _k())
    np.testing.assert_array_equal(out, img[:, ::-1])
    assert K[0, 2] == 1280 - CX and K[1, 2] == CY
    mirrored = X * [-1, 1, 1]
    # pixel i spans [i, i + 1): w - cx is exact
    np.testing.assert_allclose(_centroid(out), _project(K, mirrored), atol=1e-9)
    # the same camera with pixel centres at integers (cx - 0.5): the exact flip is w - 1 - cx,
    # and STEPS's w - cx puts the point one pixel right of its content
    k_int = _k()
    k_int[:2, 2] -= 0.5
    content = _centroid(out) - 0.5
    exact = k_int.copy()
    exact[0, 2] = 1280 - 1 - k_int[0, 2]
    np.testing.assert_allclose(content, _project(exact, mirrored), atol=1e-9)
    _, k_steps = hflip([img], k_int)
    np.testing.assert_allclose(_project(k_steps, mirrored) - content, [1.0, 0.0], atol=1e-9)


def test_steps_chain_crop_resize_flip():
    """RobotCar's order: 1280x960 -> centre 1152x640 -> 576x320 -> flip."""
    X = _point(700, 500)
    images, K = center_crop([_image(960, 1280, 700, 500)], _k(), 1152, 640)
    images, K = resize(images, K, 576, 320)
    images, K = hflip(images, K)
    assert images[0].shape == (320, 576, 3)
    np.testing.assert_allclose(K[:2, 2], [576 - (CX - 64) / 2, (CY - 160) / 2], rtol=1e-6)
    np.testing.assert_allclose(_centroid(images[0], 254), _project(K, X * [-1, 1, 1]), atol=1e-4)


def test_depth_maps_and_channels_keep_their_shape():
    depth = np.random.default_rng(1).random((24, 40)).astype(np.float32)
    one = depth[..., None]
    (d, o), K = center_crop([depth, one], _k(), 32, 16)
    assert d.shape == (16, 32) and o.shape == (16, 32, 1)
    np.testing.assert_array_equal(d, depth[4:20, 4:36])
    (d, o), _ = resize([d, o], K, 16, 8)
    assert d.shape == (8, 16) and o.shape == (8, 16, 1) and d.dtype == np.float32
    (d,), _ = hflip([d], K)
    assert d.shape == (8, 16)
    with pytest.raises(ValueError, match="smaller"):
        center_crop([depth], _k(), 48, 16)
    with pytest.raises(ValueError, match="differ in size"):
        center_crop([depth, depth[:, :30]], _k(), 16, 16)


def test_inputs_are_not_modified():
    K = _k()
    img = _image(960, 1280, 700, 500)
    before = img.copy()
    for f in (lambda: center_crop([img], K, 100, 100), lambda: hflip([img], K),
              lambda: resize([img], K, 64, 48), lambda: crop([img], K, 1, 2, 3, 4)):
        f()
    np.testing.assert_array_equal(K, _k())
    np.testing.assert_array_equal(img, before)


def test_scale_intrinsics_as_steps_pack_data():
    K = _k()
    np.testing.assert_allclose(scale_intrinsics(K, 320, 576, 0), K)
    np.testing.assert_allclose(scale_intrinsics(K, 320, 576, 1)[:2], K[:2] / 2)
    np.testing.assert_allclose(scale_intrinsics(K, 320, 576, 3)[:2], K[:2] / 8)
    # not divisible: 375 // 2 = 187, 1241 // 2 = 620
    k1 = scale_intrinsics(K, 375, 1241, 1)
    assert k1[0, 0] == pytest.approx(FX * 620 / 1241) and k1[1, 1] == pytest.approx(FY * 187 / 375)
    assert k1[0, 2] == pytest.approx(CX * 620 / 1241)
    assert k1[1, 2] == pytest.approx(CY * 187 / 375) and k1[2, 2] == 1.0


def test_as_4x4_and_inverse():
    k3 = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    k4 = as_4x4(k3, "k.npy")
    assert k4.dtype == np.float32 and k4.shape == (4, 4)
    np.testing.assert_array_equal(k4, _k())
    np.testing.assert_array_equal(as_4x4(_k().astype(np.float64), "k.npy"), _k())
    np.testing.assert_allclose(inverse(k4) @ k4, np.eye(4), atol=1e-6)
    assert inverse(k4).dtype == np.float32
    for bad, why in ((np.zeros((2, 3)), "must be 3x3 or 4x4, got shape (2, 3)"),
                     (np.full((3, 3), np.nan), "non-finite"),
                     (np.diag([0.0, 1.0, 1.0]), "fx, fy > 0")):
        with pytest.raises(DataError, match=re.escape(why)) as e:
            as_4x4(bad, "cam/intrinsic.npy")
        assert str(e.value).startswith("cam/intrinsic.npy: ") and "\n" not in str(e.value)


def test_load_intrinsics(tmp_path):
    np.savetxt(tmp_path / "k.txt", _k()[:3, :3])
    np.save(tmp_path / "k.npy", _k())
    np.testing.assert_array_equal(load_intrinsics(tmp_path / "k.txt"), _k())
    np.testing.assert_array_equal(load_intrinsics(tmp_path / "k.npy"), _k())
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY garbage")
    (tmp_path / "bad.txt").write_text("1 2 3\n4 five 6\n")
    for name in ("bad.npy", "bad.txt", "none.npy"):
        with pytest.raises(DataError, match=re.escape(name)) as e:
            load_intrinsics(tmp_path / name)
        assert "\n" not in str(e.value)
