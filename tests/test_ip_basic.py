"""IP-Basic classical depth completion: planes, depth edges, top extension, ranges, KITTI, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from ldc_jax.baselines.ip_basic import IPBasic, complete_depth, predict_batch

MODES = ("fast", "multiscale")
BLURS = ("gaussian", "bilateral")
ALL = [(m, b) for m in MODES for b in BLURS]


def _grid(depth: np.ndarray, step: int = 4, row0: int = 0, col0: int = 1) -> np.ndarray:
    """Keep every ``step``-th pixel of ``depth`` on a grid starting at (row0, col0), 0 elsewhere."""
    keep = np.zeros(depth.shape, bool)
    keep[row0::step, col0::step] = True
    return np.where(keep, depth, 0).astype(np.float32)


@pytest.mark.parametrize("mode,blur", ALL)
@pytest.mark.parametrize("extrapolate", [True, False])
def test_constant_plane_is_completed_to_the_constant(mode, blur, extrapolate):
    h, w, top, value = 64, 96, 8, 20.0
    sparse = _grid(np.full((h, w), value, np.float32), step=4, row0=top)
    out = complete_depth(sparse, mode=mode, blur=blur, extrapolate=extrapolate)
    assert out.shape == (h, w) and out.dtype == np.float32
    below = out[top:]
    assert np.all(below > 0), "every pixel at or below the top valid row must be filled"
    rel = np.abs(below - value) / value
    assert abs(float(np.median(below)) - value) / value < 1e-4
    assert float(rel.max()) < 1e-3
    if extrapolate:
        assert np.all(out[:top] > 0)
        assert float(np.abs(out[:top] - value).max()) / value < 1e-3


@pytest.mark.parametrize("mode,blur", ALL)
def test_two_depth_scene_keeps_the_boundary(mode, blur):
    h, w, edge = 64, 128, 64
    near, far = 5.0, 40.0
    truth = np.where(np.arange(w)[None, :] < edge, near, far) * np.ones((h, 1))
    sparse = _grid(truth.astype(np.float32), step=4, row0=0, col0=1)
    out = complete_depth(sparse, mode=mode, blur=blur)
    cols = np.arange(w)
    away = np.abs(cols - edge) >= 12
    rel = np.abs(out[:, away] - truth[:, away]) / truth[:, away]
    assert float(rel.max()) < 0.05, f"max relative error away from the edge {rel.max():.4f}"
    # The edge stays sharp and in place: in every row the depth crosses the midpoint
    # once, within a few pixels of the true edge (the nearer surface wins the dilation,
    # so it may grow a little to the right, never the far surface to the left).
    mid = 0.5 * (near + far)
    for r in range(h):
        crossing = np.flatnonzero(np.diff((out[r] > mid).astype(np.int8)))
        assert crossing.size == 1, f"row {r}: {crossing.size} crossings"
        assert edge - 2 <= crossing[0] + 1 <= edge + 6, f"row {r}: edge at {crossing[0] + 1}, true {edge}"


def _top_scene(h=96, w=80, top=40):
    """A plane whose depth changes across the columns, sampled on a grid from row ``top`` down."""
    depth = (10.0 + 0.1 * np.arange(w))[None, :] * np.ones((h, 1))
    return _grid(depth.astype(np.float32), step=4, row0=top, col0=0), depth, top


@pytest.mark.parametrize("mode", MODES)
def test_extension_to_the_top(mode):
    sparse, depth, top = _top_scene()
    on = complete_depth(sparse, mode=mode, extrapolate=True)
    off = complete_depth(sparse, mode=mode, extrapolate=False)
    # On: every row above the top-most point is filled, each column with one value (its
    # top value, copied upwards) close to the column's true depth (the dilations mix in
    # the neighbouring columns' depths, 0.1 m apart, and keep the nearest).
    assert np.all(on[:top] > 0)
    upper = on[:top - 8]
    np.testing.assert_allclose(upper, np.broadcast_to(upper[:1], upper.shape), rtol=1e-5)
    np.testing.assert_allclose(on[:top], depth[:top], atol=0.5)
    # Off: the hole fills reach at most ~21 rows above the top-most point; the rest stays 0.
    reach = 22
    assert np.all(off[:top - reach] == 0)
    assert np.all(off[top:] > 0)
    # Below the top-most point the option changes nothing but the rows the extension fed.
    np.testing.assert_allclose(on[top + 8:], off[top + 8:], rtol=1e-6)


@pytest.mark.parametrize("mode,blur", ALL)
def test_output_range_shapes_and_zero_input(mode, blur):
    rng = np.random.default_rng(0)
    h, w = 48, 72
    depth = rng.uniform(0.5, 150.0, (h, w)).astype(np.float32)  # some beyond max_depth
    sparse = np.where(rng.random((h, w)) < 0.05, depth, 0).astype(np.float32)[..., None]
    out = complete_depth(sparse, mode=mode, blur=blur, max_depth=100.0)
    assert out.shape == (h, w, 1) and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    assert out.min() >= 0 and out.max() <= 100.0
    assert (out > 0).mean() > 0.9
    for shape in [(h, w), (h, w, 1)]:
        zero = complete_depth(np.zeros(shape, np.float32), mode=mode, blur=blur)
        assert zero.shape == shape and zero.dtype == np.float32 and not zero.any()
    # Integer and float64 inputs are accepted; a single pixel is completed to itself.
    one = np.zeros((5, 7), np.int32)
    one[2, 3] = 7
    out1 = complete_depth(one.astype(np.float64), mode=mode, blur=blur)
    np.testing.assert_allclose(out1, 7.0, rtol=1e-5)
    np.testing.assert_allclose(complete_depth(one, mode=mode, blur=blur), out1)


def test_predict_batch_and_class_match_single_calls():
    rng = np.random.default_rng(1)
    batch = np.where(rng.random((3, 32, 40, 1)) < 0.1, rng.uniform(2, 60, (3, 32, 40, 1)), 0).astype(np.float32)
    model = IPBasic(mode="multiscale", blur="bilateral")
    got = model.predict_batch(batch)
    assert got.shape == batch.shape and got.dtype == np.float32
    for i in range(3):
        np.testing.assert_array_equal(got[i], model(batch[i]))
        np.testing.assert_array_equal(got[i], complete_depth(batch[i], mode="multiscale", blur="bilateral"))
    np.testing.assert_array_equal(predict_batch(batch[..., 0]), predict_batch(batch)[..., 0])


def _kitti_frames():
    from ldc_jax.data.image_io import read_depth
    from tests.conftest import require_fixtures

    folder = require_fixtures("kitti_demo", "depth")
    files = sorted(folder.glob("*.png"))
    if not files:
        pytest.skip(f"no depth PNGs in {folder}")
    return [(f.stem, read_depth(f)[..., 0]) for f in files]


def _scan_lines(gt: np.ndarray, every: int = 20) -> np.ndarray:
    """Simulated scan lines: the valid ground-truth pixels of every ``every``-th row (~5 % of them)."""
    rows = np.zeros(gt.shape, bool)
    rows[::every] = True
    return np.where(rows & (gt > 0), gt, 0).astype(np.float32)


@pytest.mark.parametrize("mode", MODES)
def test_kitti_frames(mode):
    for name, gt in _kitti_frames():
        sparse = _scan_lines(gt)
        valid = gt > 0
        frac = (sparse > 0).sum() / valid.sum()
        assert 0.03 < frac < 0.08, f"{name}: kept {frac:.3f} of the valid pixels"
        out = complete_depth(sparse[..., None], mode=mode)[..., 0]
        assert out.shape == gt.shape and np.all(np.isfinite(out)) and out.min() >= 0
        mae = float(np.abs(out[valid] - gt[valid]).mean())
        trivial = float(np.abs(np.median(sparse[sparse > 0]) - gt[valid]).mean())
        print(f"{name} {mode}: MAE {mae:.3f} m (kept {frac:.3f}), median-fill MAE {trivial:.3f} m")
        assert (out[valid] > 0).mean() > 0.99
        assert mae < 2.5, f"{name} {mode}: MAE {mae:.3f} m"
        assert mae < 0.3 * trivial, f"{name} {mode}: MAE {mae:.3f} m vs median fill {trivial:.3f} m"


@pytest.mark.parametrize("bad,match", [
    (np.zeros((8, 8, 3)), "shape"),
    (np.zeros((8,)), "shape"),
    (np.zeros((1, 8, 8, 1)), "shape"),
    (np.zeros((0, 8)), "empty"),
    (np.full((8, 8), np.nan), "non-finite"),
    (np.where(np.eye(8) > 0, np.inf, 0.0), "non-finite"),
    (-np.eye(8), "negative"),
    (np.ones((8, 8), bool), "dtype"),
    (np.ones((8, 8), complex), "dtype"),
    (np.array([["a"]]), "dtype"),
])
def test_bad_inputs_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        complete_depth(bad)


def test_bad_options_raise():
    ok = np.eye(8, dtype=np.float32) * 10
    with pytest.raises(ValueError, match="unknown mode"):
        complete_depth(ok, mode="slow")
    with pytest.raises(ValueError, match="unknown blur"):
        complete_depth(ok, blur="box")
    for md in (0.0, -5.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="max_depth"):
            complete_depth(ok, max_depth=md)
    with pytest.raises(ValueError, match="bins"):
        complete_depth(ok, mode="multiscale", bins=(30.0, 15.0))
    with pytest.raises(ValueError, match="unknown mode"):
        IPBasic(mode="median")
    with pytest.raises(ValueError, match=r"\(N, H, W, 1\)"):
        predict_batch(np.zeros((2, 8, 8, 3)))
    with pytest.raises(ValueError, match="image 1 of the batch.*negative"):
        predict_batch(np.stack([ok, -ok])[..., None])
