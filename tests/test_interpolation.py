"""Nearest / linear interpolation baseline: hand-checked values, planes, hull fill, edge cases, bad inputs, batches."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from ldc_jax.baselines.interpolation import Interpolation, complete_depth, predict_batch

ALL = [("nearest", "nearest"), ("nearest", "zero"), ("linear", "nearest"), ("linear", "zero")]


def _plane(h: int, w: int, a: float = 3.0, b: float = 0.25, c: float = -0.05) -> np.ndarray:
    r, col = np.mgrid[0:h, 0:w]
    return (a + b * r + c * col).astype(np.float64)


def test_nearest_3x3_two_points_by_hand():
    sparse = np.zeros((3, 3), np.float32)
    sparse[0, 0] = 2.0
    sparse[2, 1] = 7.0
    # squared distances to (0,0) / (2,1): no ties anywhere on this grid
    expected = np.array([[2, 2, 2],
                         [2, 7, 7],
                         [7, 7, 7]], np.float32)
    out = complete_depth(sparse, method="nearest")
    assert out.shape == (3, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out, expected)


def test_linear_triangle_by_hand_with_both_fills():
    # z = 1 + 2*row + col sampled at the corners of the triangle row + col <= 3
    sparse = np.zeros((4, 4), np.float32)
    sparse[0, 0], sparse[0, 3], sparse[3, 0] = 1.0, 4.0, 7.0
    r, c = np.mgrid[0:4, 0:4]
    inside = r + c <= 3
    plane = (1 + 2 * r + c).astype(np.float32)

    out = complete_depth(sparse, method="linear", fill="zero")
    np.testing.assert_allclose(out[inside], plane[inside], atol=1e-5)
    assert np.all(out[~inside] == 0)

    out = complete_depth(sparse, method="linear", fill="nearest")
    np.testing.assert_allclose(out[inside], plane[inside], atol=1e-5)
    # outside the hull: the nearest sample, where it is unique
    assert out[1, 3] == 4.0 and out[2, 3] == 4.0
    assert out[3, 1] == 7.0 and out[3, 2] == 7.0
    assert out[2, 2] in (4.0, 7.0) and out[3, 3] in (4.0, 7.0)  # ties between (0,3) and (3,0)


def test_linear_reproduces_a_plane_inside_the_hull():
    h, w = 40, 60
    rng = np.random.default_rng(0)
    plane = _plane(h, w)
    keep = rng.random((h, w)) < 0.05
    keep[0, 0] = keep[-1, -1] = True
    sparse = np.where(keep, plane, 0).astype(np.float32)

    out = complete_depth(sparse, method="linear", fill="zero")
    rows, cols = np.nonzero(keep)
    tri = Delaunay(np.stack([rows, cols], 1).astype(np.float64))
    r, c = np.mgrid[0:h, 0:w]
    inside = (tri.find_simplex(np.stack([r.ravel(), c.ravel()], 1).astype(np.float64)) >= 0).reshape(h, w)
    assert inside.sum() > 0.5 * h * w
    np.testing.assert_allclose(out[inside], plane[inside].astype(np.float32), atol=1e-5)
    assert np.all(out[~inside] == 0)


@pytest.mark.parametrize("fill", ["nearest", "zero"])
def test_linear_fill_outside_the_hull(fill):
    h, w = 20, 20
    plane = _plane(h, w, a=10.0, b=0.1, c=0.2)
    sparse = np.zeros((h, w), np.float32)
    # a hull in the middle of the frame
    for rr, cc in [(5, 5), (5, 14), (14, 5), (14, 14), (9, 9)]:
        sparse[rr, cc] = plane[rr, cc]
    out = complete_depth(sparse, method="linear", fill=fill)
    np.testing.assert_allclose(out[5:15, 5:15], plane[5:15, 5:15].astype(np.float32), atol=1e-5)
    outside = np.ones((h, w), bool)
    outside[5:15, 5:15] = False
    if fill == "zero":
        assert np.all(out[outside] == 0)
    else:
        assert np.all(out[outside] > 0)
        nearest = complete_depth(sparse, method="nearest")
        np.testing.assert_array_equal(out[outside], nearest[outside])
        assert out[0, 0] == sparse[5, 5] and out[19, 19] == sparse[14, 14]


def test_nearest_mode_ignores_fill():
    rng = np.random.default_rng(1)
    sparse = np.where(rng.random((16, 24)) < 0.1, rng.uniform(1, 50, (16, 24)), 0).astype(np.float32)
    np.testing.assert_array_equal(complete_depth(sparse, method="nearest", fill="zero"),
                                  complete_depth(sparse, method="nearest", fill="nearest"))


@pytest.mark.parametrize("method,fill", ALL)
@pytest.mark.parametrize("shape", [(7, 9), (7, 9, 1)])
def test_empty_input_gives_zeros(method, fill, shape):
    out = complete_depth(np.zeros(shape, np.float32), method=method, fill=fill)
    assert out.shape == shape and out.dtype == np.float32
    assert np.all(out == 0)


@pytest.mark.parametrize("method,fill", [("nearest", "nearest"), ("nearest", "zero"), ("linear", "nearest")])
def test_single_point_gives_a_constant(method, fill):
    sparse = np.zeros((6, 8, 1), np.float32)
    sparse[2, 5, 0] = 12.5
    out = complete_depth(sparse, method=method, fill=fill)
    assert out.shape == (6, 8, 1) and out.dtype == np.float32
    assert np.all(out == 12.5)


def test_single_point_linear_zero_keeps_only_the_point():
    sparse = np.zeros((6, 8), np.float32)
    sparse[2, 5] = 12.5
    out = complete_depth(sparse, method="linear", fill="zero")
    np.testing.assert_array_equal(out, sparse)


@pytest.mark.parametrize("fill", ["nearest", "zero"])
def test_collinear_points_in_linear_mode(fill):
    sparse = np.zeros((5, 7), np.float32)
    sparse[2, 1], sparse[2, 3], sparse[2, 6] = 1.0, 2.0, 3.0
    out = complete_depth(sparse, method="linear", fill=fill)
    if fill == "zero":
        np.testing.assert_array_equal(out, sparse)
    else:
        np.testing.assert_array_equal(out, complete_depth(sparse, method="nearest"))


@pytest.mark.parametrize("method,fill", ALL)
def test_valid_pixels_kept_and_range_respected(method, fill):
    rng = np.random.default_rng(2)
    dense = rng.uniform(2, 80, (24, 32)).astype(np.float32)
    keep = rng.random((24, 32)) < 0.08
    sparse = np.where(keep, dense, 0).astype(np.float32)
    out = complete_depth(sparse, method=method, fill=fill)
    assert out.dtype == np.float32 and out.shape == sparse.shape
    np.testing.assert_array_equal(out[keep], sparse[keep])
    assert out.min() >= 0 and out.max() <= sparse.max()
    if method == "nearest" or fill == "nearest":
        assert np.all(out >= sparse[keep].min())


def test_integer_and_float64_inputs_accepted():
    sparse = np.zeros((3, 3), np.int32)
    sparse[0, 0], sparse[2, 1] = 2, 7
    out = complete_depth(sparse)
    assert out.dtype == np.float32 and out[1, 1] == 7
    np.testing.assert_array_equal(complete_depth(sparse.astype(np.float64)), out)


@pytest.mark.parametrize("bad", [
    np.zeros((4,), np.float32),
    np.zeros((4, 4, 2), np.float32),
    np.zeros((1, 4, 4, 1), np.float32),
    np.zeros((0, 4), np.float32),
    np.zeros((4, 4), bool),
    np.array([[1.0, np.nan], [0.0, 2.0]], np.float32),
    np.array([[1.0, np.inf], [0.0, 2.0]], np.float32),
    np.array([[1.0, -0.5], [0.0, 2.0]], np.float32),
])
@pytest.mark.parametrize("method", ["nearest", "linear"])
def test_bad_inputs_raise(bad, method):
    with pytest.raises(ValueError):
        complete_depth(bad, method=method)


def test_bad_options_raise():
    sparse = np.ones((3, 3), np.float32)
    with pytest.raises(ValueError, match="method"):
        complete_depth(sparse, method="cubic")
    with pytest.raises(ValueError, match="fill"):
        complete_depth(sparse, method="linear", fill="nan")
    with pytest.raises(ValueError, match="method"):
        Interpolation(method="spline")
    with pytest.raises(ValueError, match="method"):
        predict_batch(np.ones((2, 3, 3, 1), np.float32), method="cubic")


@pytest.mark.parametrize("method,fill", ALL)
@pytest.mark.parametrize("trailing_channel", [True, False])
def test_batch_equals_per_image_calls(method, fill, trailing_channel):
    rng = np.random.default_rng(3)
    n, h, w = 3, 12, 18
    batch = np.where(rng.random((n, h, w)) < 0.1, rng.uniform(1, 60, (n, h, w)), 0).astype(np.float32)
    batch[1] = 0  # one empty image
    if trailing_channel:
        batch = batch[..., None]
    out = predict_batch(batch, method=method, fill=fill)
    assert out.shape == batch.shape and out.dtype == np.float32
    for i in range(n):
        np.testing.assert_array_equal(out[i], complete_depth(batch[i], method=method, fill=fill))
    assert np.all(out[1] == 0)
    np.testing.assert_array_equal(Interpolation(method=method, fill=fill).predict_batch(batch), out)
    np.testing.assert_array_equal(Interpolation(method=method, fill=fill)(batch[0]), out[0])


def test_batch_errors():
    with pytest.raises(ValueError, match="sparse_nhw1"):
        predict_batch(np.zeros((2, 4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="sparse_nhw1"):
        predict_batch(np.zeros((4, 4), np.float32))
    batch = np.ones((3, 4, 4, 1), np.float32)
    batch[2, 1, 1, 0] = -1.0
    with pytest.raises(ValueError, match="image 2"):
        predict_batch(batch, method="linear")
