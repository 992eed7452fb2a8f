"""STEPS's depth-estimation metrics on hand-computed cases, and the prediction-folder scorer."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ldc_jax.data.image_io import DataError, write_depth
from ldc_jax.estimation import metrics as em
from ldc_jax.estimation import predictions as ep

# --------------------------------------------------------------------------- one image


def test_hand_computed_without_scaling():
    # Valid: gt 2, 4, 8 against 1, 6, 8; gt 0 and 70 (>= 60 m) are not valid.
    gt = np.array([[2.0, 4.0, 0.0], [8.0, 70.0, 0.0]])
    pred = np.array([[1.0, 6.0, 100.0], [8.0, 3.0, 6.0]])
    m = em.estimation_image_metrics(pred, gt, median_scaling=False)
    assert m["n_pixels"] == 3 and m["ratio"] == 1.0
    assert m["abs_rel"] == pytest.approx((1 / 2 + 2 / 4 + 0) / 3)  # 1/3
    assert m["sq_rel"] == pytest.approx((1 / 2 + 4 / 4 + 0) / 3)  # 0.5: Eigen's / g
    assert m["sq_rel"] != pytest.approx((1 / 4 + 4 / 16) / 3)  # the devkit's / g^2 would be 1/6
    assert m["rmse"] == pytest.approx(math.sqrt(5 / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(4 / 6) ** 2) / 3))
    # max(g/p, p/g) = 2, 1.5, 1.
    assert m["delta1"] == pytest.approx(1 / 3)
    assert m["delta2"] == pytest.approx(2 / 3)  # 1.5 < 1.5625
    assert m["delta3"] == pytest.approx(2 / 3)  # 2 > 1.953125
    assert set(em.METRIC_KEYS) <= set(m)


def test_median_scaling_with_numpy_median():
    gt = np.array([[1.0, 2.0], [3.0, 4.0]])
    pred = np.array([[2.0, 4.0], [6.0, 8.0]])  # medians 2.5 and 5 (means of the middle pair)
    m = em.estimation_image_metrics(pred, gt)
    assert m["ratio"] == pytest.approx(0.5)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert m["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert m["delta1"] == 1.0
    # Not scaled, the same prediction is off by a factor two everywhere.
    m = em.estimation_image_metrics(pred, gt, median_scaling=False)
    assert m["abs_rel"] == pytest.approx(1.0) and m["delta3"] == 0.0


def test_deltas_are_strict():
    gt = np.array([1.25, 1.0, 1.5625, 1.953125]).reshape(2, 2)
    pred = np.ones((2, 2))
    m = em.estimation_image_metrics(pred, gt, median_scaling=False)
    assert m["delta1"] == 0.25  # only the ratio 1; exactly 1.25 does not count
    assert m["delta2"] == 0.5  # exactly 1.25^2 does not count
    assert m["delta3"] == 0.75


def test_prediction_is_clipped_after_scaling():
    gt = np.array([[10.0, 50.0]])
    pred = np.array([[10.0, 500.0]])
    m = em.estimation_image_metrics(pred, gt, median_scaling=False)
    assert m["abs_rel"] == pytest.approx((0 + 10 / 50) / 2)  # 500 -> 60
    m = em.estimation_image_metrics(np.array([[0.0, 20.0]]), np.array([[1.0, 20.0]]), median_scaling=False)
    assert m["rmse_log"] == pytest.approx(math.sqrt(math.log(1 / 1e-5) ** 2 / 2))  # 0 -> 1e-5


@pytest.mark.parametrize("pred, gt, match", [
    (np.ones((2, 2)), np.zeros((2, 2)), "no valid ground-truth pixel"),
    (np.zeros((2, 2)), np.ones((2, 2)), "median predicted depth is not positive"),
    (np.array([[1.0, np.nan], [1.0, 1.0]]), np.ones((2, 2)), "non-finite"),
    (np.ones((2, 3)), np.ones((2, 2)), "3x2 but the ground truth is 2x2"),
])
def test_bad_inputs_raise_one_line(pred, gt, match):
    with pytest.raises(DataError, match=match) as info:
        em.estimation_image_metrics(pred, gt)
    assert "\n" not in str(info.value)


def test_mean_metrics_is_per_image():
    a = {k: 1.0 for k in em.METRIC_KEYS}
    b = {k: 3.0 for k in em.METRIC_KEYS}
    assert em.mean_metrics([a, b]) == {k: 2.0 for k in em.METRIC_KEYS}
    with pytest.raises(DataError):
        em.mean_metrics([])


# --------------------------------------------------------------------------- RobotCar crop and resize


def test_centre_crop_like_steps():
    gt = np.arange(6 * 9).reshape(6, 9)
    np.testing.assert_array_equal(em.centre_crop_gt(gt, 4, 2), gt[2:4, 2:6])  # (9 - 4) // 2 = 2
    np.testing.assert_array_equal(em.centre_crop_gt(gt, 20, 3), gt[1:4, :])  # narrower than the crop: whole
    assert em.centre_crop_gt(np.zeros((960, 1280)), *em.ROBOTCAR_CROP).shape == (640, 1152)


def test_resize_prediction_is_opencv_nearest():
    pred = np.arange(6, dtype=np.float64).reshape(2, 3)
    got = em.resize_prediction(pred, (3, 5))
    rows = np.floor(np.arange(3) * 2 / 3).astype(int)  # OpenCV: floor(dst * src / dst_size)
    cols = np.floor(np.arange(5) * 3 / 5).astype(int)
    np.testing.assert_array_equal(got, pred[rows][:, cols])
    np.testing.assert_array_equal(em.resize_prediction(pred[..., None], (2, 3)), pred)


def test_robotcar_image_metrics_crops_then_resizes():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 50.0, size=(8, 12))
    pred = rng.uniform(1.0, 50.0, size=(2, 3))
    got = em.robotcar_image_metrics(pred, gt, crop=(6, 4))
    want = em.estimation_image_metrics(np.kron(pred, np.ones((2, 2))), gt[2:6, 3:9])
    assert got == pytest.approx(want)


# --------------------------------------------------------------------------- prediction folders


def _folders(tmp_path, n=3, size=(6, 8)):
    rng = np.random.default_rng(1)
    pred_dir, gt_dir = tmp_path / "pred", tmp_path / "gt"
    pred_dir.mkdir()
    gt_dir.mkdir()
    pairs = {}
    for i in range(n):
        gt = rng.uniform(2.0, 40.0, size=size)
        gt[0, 0] = 0.0
        pred = np.where(gt > 0, gt, 10.0) * rng.uniform(0.8, 1.25, size=size) * (i + 1)
        np.save(gt_dir / f"{i:03d}.npy", gt)
        np.save(pred_dir / f"{i:03d}.npy", pred)
        pairs[f"{i:03d}"] = (pred, gt)
    return pred_dir, gt_dir, pairs


def test_folders_score_as_the_direct_function(tmp_path):
    pred_dir, gt_dir, pairs = _folders(tmp_path)
    result = ep.score_prediction_folders(pred_dir, gt_dir)
    per_image = [em.estimation_image_metrics(p, g) for p, g in pairs.values()]
    assert result["n_images"] == 3 and result["median_scaling"] is True and result["max_depth"] == 60.0
    assert result["per_image_mean"] == pytest.approx(em.mean_metrics(per_image))
    assert set(result["per_image"]) == set(pairs)
    assert result["per_image"]["001"] == pytest.approx(per_image[1])


def test_folders_png_and_disparity(tmp_path):
    pred_dir, gt_dir, pairs = _folders(tmp_path, n=1)
    pred, gt = pairs["000"]
    (pred_dir / "000.npy").unlink()
    write_depth(pred_dir / "000.png", pred)
    got = ep.score_prediction_folders(pred_dir, gt_dir)["per_image"]["000"]
    want = em.estimation_image_metrics(np.round(pred * 256) / 256, gt)
    assert got == pytest.approx(want)

    (pred_dir / "000.png").unlink()
    np.save(pred_dir / "000.npy", 3.0 / pred)  # a disparity, up to scale
    got = ep.score_prediction_folders(pred_dir, gt_dir, pred_kind="disparity")["per_image"]["000"]
    want = em.estimation_image_metrics(pred, gt)
    assert got["ratio"] == pytest.approx(3.0 * want.pop("ratio"))  # depth pred / 3 needs a 3x larger scale
    assert {k: got[k] for k in want} == pytest.approx(want)


def test_folders_crop(tmp_path):
    pred_dir, gt_dir, pairs = _folders(tmp_path, n=1, size=(6, 8))
    pred, gt = pairs["000"]
    np.save(pred_dir / "000.npy", pred[1:5, 2:6])
    result = ep.score_prediction_folders(pred_dir, gt_dir, crop=(4, 4))
    assert result["per_image"]["000"] == pytest.approx(em.estimation_image_metrics(pred[1:5, 2:6], gt[1:5, 2:6]))


def _one_line_error(pred_dir, gt_dir, match, **kwargs):
    with pytest.raises(DataError, match=match) as info:
        ep.score_prediction_folders(pred_dir, gt_dir, **kwargs)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_folder_errors_name_the_file(tmp_path):
    pred_dir, gt_dir, pairs = _folders(tmp_path)
    np.save(pred_dir / "001.npy", np.ones((5, 8)))
    message = _one_line_error(pred_dir, gt_dir, "8x5 but")
    assert str(pred_dir / "001.npy") in message and str(gt_dir / "001.npy") in message

    np.save(pred_dir / "001.npy", np.where(np.eye(6, 8) > 0, np.nan, 1.0))
    assert str(pred_dir / "001.npy") in _one_line_error(pred_dir, gt_dir, "NaN or infinite")

    np.save(pred_dir / "001.npy", np.zeros((6, 8)))
    assert str(pred_dir / "001.npy") in _one_line_error(pred_dir, gt_dir, "median predicted depth is not positive")

    np.save(pred_dir / "001.npy", pairs["001"][0])
    np.save(gt_dir / "002.npy", np.zeros((6, 8)))
    assert str(gt_dir / "002.npy") in _one_line_error(pred_dir, gt_dir, "no valid ground-truth pixel")


def test_folder_errors_for_missing_pairs(tmp_path):
    pred_dir, gt_dir, _ = _folders(tmp_path, n=6)
    for i in range(5):
        (pred_dir / f"{i:03d}.npy").unlink()
    message = _one_line_error(pred_dir, gt_dir, "5 ground-truth file")
    assert str(gt_dir / "000.npy") in message and "and 2 more" in message
    np.save(pred_dir / "000.npy", np.ones((6, 8)))
    for i in range(1, 5):
        np.save(pred_dir / f"{i:03d}.npy", np.ones((6, 8)))
    np.save(pred_dir / "extra.npy", np.ones((6, 8)))
    assert str(pred_dir / "extra.npy") in _one_line_error(pred_dir, gt_dir, "1 prediction")
    _one_line_error(tmp_path / "nowhere", gt_dir, "does not exist")


def test_metrics_json(tmp_path):
    pred_dir, gt_dir, _ = _folders(tmp_path)
    result = ep.score_prediction_folders(pred_dir, gt_dir)
    result["per_image"]["000"]["abs_rel"] = float("nan")  # strict JSON even so
    path = ep.write_metrics_json(result, tmp_path / "out")
    data = json.loads(path.read_text())
    assert path.name == "metrics.json"
    assert {"per_image_mean", "n_images", "median_scaling", "max_depth", "per_image"} <= set(data)
    assert set(data["per_image_mean"]) == set(em.METRIC_KEYS)
    assert data["per_image"]["000"]["abs_rel"] == "nan"
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["metrics.json"]  # no temporary file left


def test_command_line(tmp_path, capsys):
    pred_dir, gt_dir, _ = _folders(tmp_path)
    out = tmp_path / "out"
    assert ep.main(["--predictions", str(pred_dir), "--groundtruth", str(gt_dir), "--out", str(out),
                    "--no-median-scaling", "--max-depth", "50"]) == 0
    text = capsys.readouterr().out
    assert "| Abs Rel |" in text and "no median scaling" in text
    data = json.loads((out / "metrics.json").read_text())
    assert data["median_scaling"] is False and data["max_depth"] == 50.0

    np.save(pred_dir / "001.npy", np.ones((2, 2)))
    assert ep.main(["--predictions", str(pred_dir), "--groundtruth", str(gt_dir)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{ep.PROG}: error: ") and err.count("\n") == 1 and "001.npy" in err
    assert ep.main(["--predictions", str(pred_dir), "--groundtruth", str(gt_dir), "--crop", "12"]) == 2
    assert "--crop" in capsys.readouterr().err
