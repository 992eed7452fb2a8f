"""The procedural night-scene generator: determinism, splits, formats, densities, geometry, CLI."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest

from configs import demo_hard
from ldc_jax.data import synthetic as S
from ldc_jax.data.image_io import DataError, check_example, gray_of, read_depth, read_rgb
from ldc_jax.data.sources import make_source

SMALL = S.SyntheticNightConfig.for_size(64, 96)
FULL = S.SyntheticNightConfig()


@pytest.fixture(scope="module")
def full_samples():
    """Three samples at the default 320x576 (with the generator's extras)."""
    return [S.render(i, 7, "train", FULL) for i in range(3)]


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a)


def test_same_index_is_bitwise_identical_and_indices_differ():
    a = S.generate(5, 3, "train", SMALL)
    b = S.generate(5, 3, "train", SMALL)
    assert _equal(a, b)
    c = S.generate(6, 3, "train", SMALL)
    assert not np.array_equal(a["rgb"], c["rgb"])
    assert not np.array_equal(a["gt"], c["gt"])
    assert not np.array_equal(a["rgb"], S.generate(5, 4, "train", SMALL)["rgb"])  # seeds differ too


def test_splits_do_not_overlap():
    assert len(set(S.SPLIT_IDS.values())) == len(S.SPLIT_IDS)
    train = [S.generate(i, 0, "train", SMALL)["rgb"] for i in range(4)]
    test = [S.generate(i, 0, "test", SMALL)["rgb"] for i in range(4)]
    assert not any(np.array_equal(a, b) for a in train for b in test)
    with pytest.raises(DataError, match="unknown split"):
        S.generate(0, 0, "validation", SMALL)


def test_shapes_dtypes_and_common_format():
    ex = S.generate(2, 1, "test", SMALL)
    assert set(ex) == {"rgb", "day_rgb", "gray", "sparse", "gt", "name"}
    for key in ("rgb", "day_rgb"):
        assert ex[key].shape == (64, 96, 3) and ex[key].dtype == np.uint8
    for key in ("gray", "sparse", "gt"):
        assert ex[key].shape == (64, 96, 1) and ex[key].dtype == np.float32
    np.testing.assert_array_equal(ex["gray"], gray_of(ex["rgb"]))
    assert ex["name"] == "synth_s1_000002"
    check_example(ex, "synthetic")


def test_source_is_a_picklable_random_access_source():
    src = S.SyntheticNightSource(4, seed=2, split="test", config=SMALL)
    assert len(src) == 4
    again = pickle.loads(pickle.dumps(src))
    assert _equal(again[3], S.generate(3, 2, "test", SMALL))
    assert _equal(src[-1], src[3])
    with pytest.raises(IndexError):
        src[4]


def test_densities_at_the_default_size(full_samples):
    for smp in full_samples:
        sparse = (smp.sparse > 0).mean()
        gt = (smp.gt > 0).mean()
        assert 0.04 <= sparse <= 0.07, sparse
        assert 0.12 <= gt <= 0.20, gt


def test_sparse_agrees_with_ground_truth(full_samples):
    for smp in full_samples:
        both = (smp.sparse[..., 0] > 0) & (smp.gt[..., 0] > 0)
        assert both.sum() > 500
        diff = np.abs(smp.sparse[..., 0][both] - smp.gt[..., 0][both])
        assert np.median(diff) < 0.1
        # And with the exact depth of the pixel, away from silhouettes.
        d = smp.depth[smp.sparse[..., 0] > 0]
        assert np.median(np.abs(smp.sparse[smp.sparse > 0] - d)) < 0.1


def test_no_depth_on_sky_or_beyond_max_range(full_samples):
    for smp in full_samples:
        sky = ~np.isfinite(smp.depth)
        assert sky.any()
        assert not smp.gt[sky].any()
        # LiDAR points on sky pixels come only from the parallax at silhouettes: a handful.
        assert (smp.sparse[sky] > 0).sum() <= 0.005 * (smp.sparse > 0).sum()
        assert smp.gt.max() <= FULL.max_range and smp.sparse.max() <= FULL.max_range
        # Nothing above the highest beam's row (its image curves up towards the sides), less the
        # sub-pattern shift of the ground truth, and the parallax of the LiDAR (0.1 m above the
        # camera) for the sparse points of near objects.
        cx, cy = FULL.principal_point
        edge = np.cos(np.arctan(cx / FULL.focal))
        top = int(cy - FULL.focal * np.tan(np.radians(FULL.elevation_max_deg)) / edge) - 5
        assert top > 120 and not smp.gt[:top].any() and not smp.sparse[:top - 20].any()
    near = S.SyntheticNightConfig.for_size(64, 96, max_range=25.0)
    ex = S.generate(0, 0, "train", near)
    assert 0 < ex["sparse"].max() <= 25.0 and 0 < ex["gt"].max() <= 25.0


def test_night_is_dark_with_saturated_lamps(full_samples):
    for smp in full_samples:
        night, day = gray_of(smp.rgb).mean(), gray_of(smp.day_rgb).mean()
        assert night < 0.3 and night < 0.75 * day, (night, day)
        assert len(smp.lights_uv) > 0
        sat = smp.rgb.max(-1) == 255
        near_lamp = [sat[max(int(v) - 3, 0):int(v) + 4, max(int(u) - 3, 0):int(u) + 4].any()
                     for u, v in smp.lights_uv]
        assert any(near_lamp)
        # Saturation stays local: most of the frame is not clipped.
        assert sat.mean() < 0.15


def test_empty_road_depth_is_analytic():
    cfg = S.SyntheticNightConfig.for_size(64, 96, empty=True)
    smp = S.render(0, 0, "train", cfg)
    cx, cy = cfg.principal_point
    v = np.arange(int(cy) + 2, cfg.height)
    expect = cfg.camera_height * cfg.focal / (v - cy)
    for u in (0, cfg.width // 3, cfg.width - 1):
        np.testing.assert_allclose(smp.depth[v, u], expect, rtol=0.01)
    assert set(np.unique(smp.material)) <= {S.SKY, S.ROAD}
    # The LiDAR sees the same plane: its points (rounded to pixels) match the analytic depth.
    rows, cols = np.nonzero(smp.sparse[..., 0] > 0)
    keep = rows > cy + 8
    road = cfg.camera_height * cfg.focal / (rows[keep] - cy)
    rel = smp.sparse[rows[keep], cols[keep], 0] / road - 1
    assert keep.sum() > 20 and np.median(np.abs(rel)) < 0.02


def test_cli_writes_the_kitti_layout(tmp_path, capsys):
    rc = S.main(["--out", str(tmp_path), "--num", "2", "--split", "test", "--seed", "3",
                 "--height", "64", "--width", "96"])
    assert rc == 0
    assert "2/2" in capsys.readouterr().out
    root = tmp_path / "test"
    for i in range(2):
        ex = S.generate(i, 3, "test", SMALL)
        name = ex["name"]
        assert name == f"synth_s3_{i:06d}"
        np.testing.assert_array_equal(read_rgb(root / "image" / f"{name}.png"), ex["rgb"])
        np.testing.assert_array_equal(read_rgb(root / "day" / f"{name}.png"), ex["day_rgb"])
        for sub, key in (("velodyne_raw", "sparse"), ("groundtruth", "gt")):
            back = read_depth(root / sub / f"{name}.png")
            assert back.shape == ex[key].shape
            assert np.abs(back - ex[key]).max() <= 1 / 256
            np.testing.assert_array_equal(back > 0, ex[key] > 0)
    preview = read_rgb(root / "preview.png")
    assert preview.shape[1] == 4 * 384 and preview.shape[0] > 2 * 256


@pytest.mark.parametrize("size", [(8, 8), (16, 16), (12, 40)])
def test_the_smallest_sizes_the_config_accepts_render(size):
    """Down to the 8x8 minimum: a lamp in view must not shrink its glare window to nothing."""
    cfg = S.SyntheticNightConfig.for_size(*size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by zero, no NaN arithmetic
        for i in range(6):
            ex = S.render(i, 0, "train", cfg)
            assert ex.rgb.shape == (*size, 3) and np.isfinite(ex.gt).all()


def _shadow_by_hand(gray: np.ndarray, luma: float) -> np.ndarray:
    """Pixels whose 5 x 5 mean luma, the border mirrored (edge pixel repeated), is below ``luma``."""
    padded = np.pad(gray.astype(np.float64), 2, mode="symmetric")
    h, w = gray.shape
    mean = sum(padded[dv:dv + h, du:du + w] for dv in range(5) for du in range(5)) / 25.0
    return mean < luma


def test_shadow_dropout_removes_exactly_the_returns_in_shadow():
    """The hard split: at shadow_dropout 1 every return in shadow goes and every other stays;
    the image, the ground truth and the kept returns are those of the plain night; at 0.5 about
    half of the shadowed returns go."""
    plain_cfg = S.SyntheticNightConfig.night(64, 96, darkness=3.0, noise_scale=0.02)
    hard_cfg = S.SyntheticNightConfig.night(64, 96, darkness=3.0, noise_scale=0.02, shadow_dropout=1.0)
    half_cfg = S.SyntheticNightConfig.night(64, 96, darkness=3.0, noise_scale=0.02, shadow_dropout=0.5,
                                            shadow_luma=0.2)
    in_shadow = dropped_half = 0
    for i in range(4):
        plain, hard = S.generate(i, 1, "test", plain_cfg), S.generate(i, 1, "test", hard_cfg)
        for key in ("rgb", "day_rgb", "gt"):
            np.testing.assert_array_equal(hard[key], plain[key])
        shadow = _shadow_by_hand(plain["gray"][..., 0], 0.1)
        returns = plain["sparse"][..., 0] > 0
        assert 0 < (returns & shadow).sum() < returns.sum()
        np.testing.assert_array_equal(hard["sparse"][..., 0], np.where(shadow, 0, plain["sparse"][..., 0]))
        half = S.generate(i, 1, "test", half_cfg)["sparse"][..., 0]
        wide = _shadow_by_hand(plain["gray"][..., 0], 0.2)
        np.testing.assert_array_equal(half[~wide], plain["sparse"][..., 0][~wide])
        in_shadow += (returns & wide).sum()
        dropped_half += (returns & wide & (half == 0)).sum()
    share = dropped_half / in_shadow
    assert abs(share - 0.5) < 4 * np.sqrt(0.25 / in_shadow), (share, in_shadow)
    with pytest.raises(ValueError, match="shadow_dropout"):
        S.SyntheticNightConfig(shadow_dropout=1.5)
    with pytest.raises(ValueError, match="shadow_luma"):
        S.SyntheticNightConfig(shadow_luma=0.0)


def test_cli_and_config_name_the_hard_split(tmp_path):
    data = demo_hard.get_config().data
    source = make_source(data, "test", seed=0)
    assert source.config == S.SyntheticNightConfig.night(data.height, data.width, darkness=3.0,
                                                         noise_scale=0.02, shadow_dropout=1.0)
    rc = S.main(["--out", str(tmp_path), "--num", "1", "--split", "test", "--seed", "2", "--height", "64",
                 "--width", "96", "--darkness", "3", "--noise_scale", "0.02", "--shadow_dropout", "1",
                 "--preview", "0"])
    assert rc == 0
    hard = S.generate(0, 2, "test", S.SyntheticNightConfig.night(64, 96, darkness=3.0, noise_scale=0.02,
                                                                 shadow_dropout=1.0))
    back = read_depth(tmp_path / "test" / "velodyne_raw" / f"{hard['name']}.png")
    np.testing.assert_array_equal(back > 0, hard["sparse"] > 0)
