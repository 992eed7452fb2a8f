"""Depth metrics (ldc_jax.metrics.depth) and the predictions-folder evaluator."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from ldc_jax.data.image_io import DataError, read_depth, write_depth
from ldc_jax.evaluate.predictions import evaluate_prediction_dirs, main
from ldc_jax.metrics.depth import (
    METRIC_KEYS,
    DepthMetrics,
    format_markdown,
    image_metrics,
    kitti_fill_holes,
    to_kitti_units,
)
from tests.conftest import ROOT, require_fixtures

LN2 = math.log(2.0)


# --------------------------------------------------------------------------- hand values


def test_hand_computed_2x2_with_hole():
    gt = np.array([[2.0, 0.0], [4.0, 0.5]])  # (0, 1) is a hole: its prediction 7 is ignored
    pred = np.array([[1.0, 7.0], [5.0, 2.0]])
    m = image_metrics(pred, gt)
    # Valid pixels (g, p): (2, 1), (4, 5), (0.5, 2); g - p = 1, -1, -1.5.
    assert m["count"] == 3 and m["zero_pred"] == 0
    # |e| = 1, 1, 1.5 -> 3.5 / 3;  e^2 = 1, 1, 2.25 -> sqrt(4.25 / 3).
    assert m["mae"] == pytest.approx(3.5 / 3, rel=1e-12)
    assert m["rmse"] == pytest.approx(math.sqrt(4.25 / 3), rel=1e-12)
    # Released inverse: 1/max(g,1) = 0.5, 0.25, 1;  1/max(p,1) = 1, 0.2, 0.5
    # diffs -0.5, 0.05, 0.5 -> iMAE 1.05/3, iRMSE sqrt((0.25 + 0.0025 + 0.25)/3).
    assert m["imae"] == pytest.approx(1.05 / 3, rel=1e-12)
    assert m["irmse"] == pytest.approx(math.sqrt(0.5025 / 3), rel=1e-12)
    # Devkit inverse: 1/g = 0.5, 0.25, 2;  1/p = 1, 0.2, 0.5 -> diffs -0.5, 0.05, 1.5.
    assert m["imae_kitti"] == pytest.approx(2.05 / 3, rel=1e-12)
    assert m["irmse_kitti"] == pytest.approx(math.sqrt(2.5025 / 3), rel=1e-12)
    # AbsRel: (1/2 + 1/4 + 1.5/0.5)/3 = 3.75/3;  SqRel (/g): (1/2 + 1/4 + 2.25/0.5)/3 = 5.25/3
    # SqRel devkit (/g^2): (1/4 + 1/16 + 2.25/0.25)/3 = 9.3125/3.
    assert m["absrel"] == pytest.approx(1.25, rel=1e-12)
    assert m["sqrel"] == pytest.approx(1.75, rel=1e-12)
    assert m["sqrel_kitti"] == pytest.approx(9.3125 / 3, rel=1e-12)
    # ln g - ln p = ln 2, ln 0.8, ln 0.25 = -2 ln 2.
    d = [LN2, math.log(0.8), -2 * LN2]
    ref_log = math.sqrt((5 * LN2**2 + math.log(0.8) ** 2) / 3)
    assert m["rmse_log"] == pytest.approx(ref_log, rel=1e-12)
    assert m["log_mae"] == pytest.approx((3 * LN2 - math.log(0.8)) / 3, rel=1e-12)
    mean_d = sum(d) / 3
    assert m["silog"] == pytest.approx(math.sqrt(sum(x * x for x in d) / 3 - mean_d**2), rel=1e-12)
    l10 = [math.log10(2.0), math.log10(0.8), math.log10(0.25)]
    assert m["rmse_log10"] == pytest.approx(math.sqrt(sum(x * x for x in l10) / 3), rel=1e-12)
    # max(g/p, p/g) = 2, 1.25, 4: 1.25 is not < 1.25; it is < 1.5625; 2 is not < 1.953125.
    assert m["delta1"] == 0.0
    assert m["delta2"] == pytest.approx(1 / 3)
    assert m["delta3"] == pytest.approx(1 / 3)
    assert set(METRIC_KEYS) <= set(m)


def test_mask_and_channel_axis():
    gt = np.array([[2.0, 0.0], [4.0, 0.5]])
    pred = np.array([[1.0, 7.0], [5.0, 2.0]])
    mask = np.array([[True, True], [True, False]])
    m = image_metrics(pred[..., None], gt[..., None], mask=mask[..., None])
    # Only (2, 1) and (4, 5): e = 1, -1.
    assert m["count"] == 2
    assert m["mae"] == pytest.approx(1.0) and m["rmse"] == pytest.approx(1.0)
    assert m["absrel"] == pytest.approx((0.5 + 0.25) / 2)


def test_zero_and_negative_predictions_follow_the_released_code():
    gt = np.array([[2.0, 3.0]])
    pred = np.array([[-1.0, 3.0]])  # -1 is clipped to 0 as released
    m = image_metrics(pred, gt)
    assert m["zero_pred"] == 1
    assert m["mae"] == pytest.approx(1.0)  # |2 - 0| and 0, over 2
    assert m["rmse"] == pytest.approx(math.sqrt(2.0))
    # 1/max(0, 1) = 1 vs 1/2 -> 0.5; other pixel 0.
    assert m["imae"] == pytest.approx(0.25)
    assert m["irmse"] == pytest.approx(math.sqrt(0.125))
    assert math.isinf(m["irmse_kitti"]) and math.isinf(m["imae_kitti"])
    assert math.isinf(m["rmse_log"]) and math.isinf(m["rmse_log10"]) and math.isinf(m["log_mae"])
    assert math.isnan(m["silog"])
    assert m["delta1"] == pytest.approx(0.5)  # the zero pixel fails, the exact one passes
    assert m["absrel"] == pytest.approx(0.5)


def test_image_without_valid_pixel_is_nan_and_left_out_of_the_mean():
    empty = image_metrics(np.ones((2, 2)), np.zeros((2, 2)))
    assert empty["count"] == 0 and all(math.isnan(empty[k]) for k in METRIC_KEYS)
    acc = DepthMetrics()
    acc.add(np.ones((2, 2)), np.zeros((2, 2)), name="empty")
    acc.add(np.full((2, 2), 2.0), np.full((2, 2), 3.0), name="full")
    r = acc.result()
    assert r["n_images"] == 2 and r["n_images_empty"] == 1
    assert r["per_image_mean"]["mae"] == pytest.approx(1.0)


# --------------------------------------------------------------------------- independent loops


def _loop_sums(pairs):
    """Sums of every per-pixel term, written as a plain Python loop over (g, p) pairs."""
    s = dict.fromkeys(
        "n sq ab isq iab ksq kab rel rsq rsqk lsq lab ld l10 d1 d2 d3".split(), 0.0
    )
    for g, p in pairs:
        p = max(p, 0.0)
        e = g - p
        s["n"] += 1
        s["sq"] += e * e
        s["ab"] += abs(e)
        ie = 1.0 / max(g, 1.0) - 1.0 / max(p, 1.0)
        s["isq"] += ie * ie
        s["iab"] += abs(ie)
        ke = 1.0 / g - 1.0 / p
        s["ksq"] += ke * ke
        s["kab"] += abs(ke)
        s["rel"] += abs(e) / g
        s["rsq"] += e * e / g
        s["rsqk"] += e * e / (g * g)
        ld = math.log(g) - math.log(p)
        s["lsq"] += ld * ld
        s["lab"] += abs(ld)
        s["ld"] += ld
        s["l10"] += (math.log10(g) - math.log10(p)) ** 2
        r = max(g / p, p / g)
        s["d1"] += r < 1.25
        s["d2"] += r < 1.5625
        s["d3"] += r < 1.953125
    return s


def _loop_metrics(s):
    n = s["n"]
    return {
        "rmse": math.sqrt(s["sq"] / n),
        "mae": s["ab"] / n,
        "irmse": math.sqrt(s["isq"] / n),
        "imae": s["iab"] / n,
        "irmse_kitti": math.sqrt(s["ksq"] / n),
        "imae_kitti": s["kab"] / n,
        "absrel": s["rel"] / n,
        "sqrel": s["rsq"] / n,
        "sqrel_kitti": s["rsqk"] / n,
        "rmse_log": math.sqrt(s["lsq"] / n),
        "rmse_log10": math.sqrt(s["l10"] / n),
        "log_mae": s["lab"] / n,
        "silog": math.sqrt(s["lsq"] / n - (s["ld"] / n) ** 2),
        "delta1": s["d1"] / n,
        "delta2": s["d2"] / n,
        "delta3": s["d3"] / n,
        "count": int(n),
    }


def _pairs(pred, gt):
    out = []
    for i in range(gt.shape[0]):
        for j in range(gt.shape[1]):
            if gt[i, j] > 0:
                out.append((float(gt[i, j]), float(pred[i, j])))
    return out


def _random_map(rng, shape, hole_frac):
    gt = rng.uniform(0.3, 90.0, shape)
    gt[rng.random(shape) < hole_frac] = 0.0
    pred = gt * rng.uniform(0.6, 1.5, shape) + rng.normal(0, 0.5, shape)
    pred = np.clip(pred, 0.05, None)
    pred[rng.random(shape) < 0.1] = rng.uniform(0.05, 100.0)  # some wild values, some < 1 m
    return pred, gt


def _close(a, b):
    for k, v in b.items():
        assert a[k] == pytest.approx(v, rel=1e-10, abs=1e-13), k


def test_random_maps_match_python_loops_per_image_and_pooled():
    rng = np.random.default_rng(0)
    shapes = [(7, 9), (5, 11), (8, 8)]
    acc = DepthMetrics()
    all_pairs, loop_images = [], []
    for k, shape in enumerate(shapes):
        pred, gt = _random_map(rng, shape, 0.3 + 0.2 * k)
        acc.add(pred, gt, name=f"im{k}")
        pairs = _pairs(pred, gt)
        all_pairs += pairs
        loop_images.append(_loop_metrics(_loop_sums(pairs)))
        _close(image_metrics(pred, gt), loop_images[-1])
    r = acc.result()
    for entry, ref in zip(r["per_image"], loop_images):
        _close(entry, ref)
    assert [e["name"] for e in r["per_image"]] == ["im0", "im1", "im2"]
    _close(r["pooled"], _loop_metrics(_loop_sums(all_pairs)))
    for key in METRIC_KEYS:
        assert r["per_image_mean"][key] == pytest.approx(
            sum(m[key] for m in loop_images) / 3, rel=1e-10
        ), key
    assert r["per_image_mean"]["count"] == len(all_pairs)


def test_batch_add_equals_single_adds():
    rng = np.random.default_rng(1)
    maps = [_random_map(rng, (6, 7), 0.4) for _ in range(3)]
    one = DepthMetrics()
    for i, (p, g) in enumerate(maps):
        one.add(p[..., None], g[..., None], name=f"b[{i}]")
    batch = DepthMetrics()
    preds = np.stack([p for p, _ in maps])[..., None]
    gts = np.stack([g for _, g in maps])[..., None]
    batch.add(preds, gts, name="b")
    assert one.result() == batch.result()
    with pytest.raises(ValueError):
        batch.add(np.ones((2, 3, 4)), np.ones((2, 3, 4)))


def test_per_image_mean_and_pooled_differ_with_counts():
    acc = DepthMetrics()
    # Image A: one valid pixel, error 10 m.  Image B: three valid pixels, error 1 m each.
    acc.add(np.array([[30.0, 0.0]]), np.array([[20.0, 0.0]]), name="A")
    acc.add(np.array([[6.0, 6.0, 6.0]]), np.array([[5.0, 5.0, 5.0]]), name="B")
    r = acc.result()
    assert r["per_image_mean"]["mae"] == pytest.approx((10 + 1) / 2)
    assert r["pooled"]["mae"] == pytest.approx(13 / 4)
    assert r["per_image_mean"]["rmse"] == pytest.approx((10 + 1) / 2)
    assert r["pooled"]["rmse"] == pytest.approx(math.sqrt(103 / 4))
    assert r["pooled"]["count"] == 4 and r["per_image_mean"]["count"] == 4


def test_kitti_units():
    m = image_metrics(np.array([[2.0, 5.0]]), np.array([[2.5, 4.0]]))
    k = to_kitti_units(m)
    for key in ("rmse", "mae", "irmse", "imae", "irmse_kitti", "imae_kitti"):
        assert k[key] == pytest.approx(1000.0 * m[key])
    for key in ("absrel", "sqrel", "rmse_log", "rmse_log10", "delta1", "count"):
        assert k[key] == m[key]
    acc = DepthMetrics()
    acc.add(np.array([[2.0, 5.0]]), np.array([[2.5, 4.0]]))
    r = acc.result()
    rk = to_kitti_units(r)
    assert rk["units"] == "kitti" and r["units"] == "m"
    assert rk["pooled"]["rmse"] == pytest.approx(1000 * r["pooled"]["rmse"])
    assert rk["breakdown"]["depth"]["0-10 m"]["mae"] == pytest.approx(1000 * r["pooled"]["mae"])
    md = format_markdown(r, units="kitti")
    assert "RMSE (mm)" in md and "iRMSE (1/km)" in md
    assert f"{1000 * r['pooled']['rmse']:.2f}" in md


# --------------------------------------------------------------------------- breakdown


def test_breakdown_partitions_pixels_and_matches_masked_subsets():
    rng = np.random.default_rng(2)
    acc = DepthMetrics(dark_threshold=0.2, bright_threshold=0.8, depth_edges=(10.0, 30.0, 80.0))
    preds, gts, lumas = [], [], []
    for shape in [(9, 10), (6, 13)]:
        pred, gt = _random_map(rng, shape, 0.35)
        gt.flat[:4] = [10.0, 30.0, 80.0, 9.999]  # edges go to the upper bin
        luma = rng.random(shape)
        luma.flat[4:7] = [0.2, 0.8, 0.0]  # on the thresholds: normal, normal, dark
        acc.add(pred, gt, luma=luma)
        preds.append(pred.ravel()), gts.append(gt.ravel()), lumas.append(luma.ravel())
    p, g, lu = np.concatenate(preds), np.concatenate(gts), np.concatenate(lumas)
    r = acc.result()
    bd = r["breakdown"]
    assert bd["thresholds"]["dark_below"] == 0.2 and bd["thresholds"]["overexposed_above"] == 0.8
    assert bd["thresholds"]["depth_edges_m"] == [0.0, 10.0, 30.0, 80.0, math.inf]
    total = r["pooled"]["count"]
    assert sum(m["count"] for m in bd["luma"].values()) == total
    assert sum(m["count"] for m in bd["depth"].values()) == total
    assert list(bd["depth"]) == ["0-10 m", "10-30 m", "30-80 m", ">=80 m"]
    subsets = {
        "dark": lu < 0.2,
        "normal": (lu >= 0.2) & (lu <= 0.8),
        "overexposed": lu > 0.8,
    }
    for lab, sel in subsets.items():
        _close(bd["luma"][lab], image_metrics(p, g, mask=sel))
    depth_sel = {
        "0-10 m": g < 10,
        "10-30 m": (g >= 10) & (g < 30),
        "30-80 m": (g >= 30) & (g < 80),
        ">=80 m": g >= 80,
    }
    for lab, sel in depth_sel.items():
        ref = image_metrics(p, g, mask=sel)
        assert ref["count"] > 0
        _close(bd["depth"][lab], ref)
    assert bd["luma_missing_count"] == 0
    md = format_markdown(r)
    assert "luma dark (< 0.2)" in md and "gt depth >=80 m" in md and "pooled over pixels" in md


def test_breakdown_without_luma_counts_missing_pixels():
    acc = DepthMetrics()
    acc.add(np.full((2, 2), 3.0), np.array([[1.0, 0.0], [2.0, 3.0]]))
    bd = acc.result()["breakdown"]
    assert bd["luma_missing_count"] == 3
    assert all(m["count"] == 0 for m in bd["luma"].values())


def test_result_is_deterministic():
    rng = np.random.default_rng(3)
    maps = [_random_map(rng, (12, 12), 0.3) for _ in range(4)]
    lumas = [rng.random((12, 12)) for _ in range(4)]

    def run():
        acc = DepthMetrics()
        for (p, g), lu in zip(maps, lumas):
            acc.add(p, g, luma=lu)
        return json.dumps(acc.result(), sort_keys=True)

    assert run() == run()


# --------------------------------------------------------------------------- devkit hole filling


def test_kitti_fill_holes():
    d = np.array(
        [
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # above the first non-empty row: copies it
            [0.0, 3.0, 0.0, 0.0, 5.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # between non-empty rows: stays a hole
            [0.0, 5.0, 0.0, 0.0, 3.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # below the last: copies it
        ]
    )
    f = kitti_fill_holes(d[..., None])[..., 0]
    row1 = [3.0, 3.0, 3.0, 3.0, 5.0, 5.0]  # interior run takes min(3, 5); ends copy
    row3 = [5.0, 5.0, 3.0, 3.0, 3.0, 3.0]
    np.testing.assert_array_equal(f, [row1, row1, [0.0] * 6, row3, row3])
    np.testing.assert_array_equal(kitti_fill_holes(np.zeros((2, 3))), np.zeros((2, 3)))


# --------------------------------------------------------------------------- predictions mode


@pytest.fixture(scope="module")
def kitti_dirs(tmp_path_factory):
    root = require_fixtures("kitti_demo")
    base = tmp_path_factory.mktemp("kitti_eval")
    gt_dir, pred_dir = base / "gt", base / "pred"
    gt_dir.mkdir(), pred_dir.mkdir()
    expected = {}
    for src in sorted((root / "depth").glob("*.png")):
        shutil.copy(src, gt_dir / src.name)
        raw = cv2.imread(str(src), cv2.IMREAD_UNCHANGED).astype(np.float64)
        gt = raw / 256.0
        valid = raw > 0
        degraded = np.where(valid, gt * 1.05 + 0.5, 0.0)
        write_depth(pred_dir / src.name, degraded)
        stored = np.round(degraded * 256.0) / 256.0  # what the 16-bit PNG holds
        err = (gt - stored)[valid]
        expected[src.name] = (math.sqrt(float(np.mean(err**2))), float(np.mean(np.abs(err))), err)
    return root, gt_dir, pred_dir, expected


def test_predictions_mode_on_kitti_frames(kitti_dirs):
    root, gt_dir, pred_dir, expected = kitti_dirs
    r = evaluate_prediction_dirs(pred_dir, gt_dir, luma_dir=root / "rgb")
    assert [e["name"] for e in r["per_image"]] == sorted(expected)
    for e in r["per_image"]:
        rmse, mae, _ = expected[e["name"]]
        assert e["rmse"] == pytest.approx(rmse, rel=1e-9)
        assert e["mae"] == pytest.approx(mae, rel=1e-9)
    mean_rmse = float(np.mean([v[0] for v in expected.values()]))
    assert r["per_image_mean"]["rmse"] == pytest.approx(mean_rmse, rel=1e-9)
    all_err = np.concatenate([v[2] for v in expected.values()])
    assert r["pooled"]["rmse"] == pytest.approx(math.sqrt(float(np.mean(all_err**2))), rel=1e-9)
    assert r["pooled"]["count"] == all_err.size
    bd = r["breakdown"]
    assert sum(m["count"] for m in bd["luma"].values()) == all_err.size
    assert bd["luma_missing_count"] == 0
    assert r["sources"]["fill_holes"] is True
    # Filling holes changes nothing here: predictions are 0 only where gt is 0.
    r2 = evaluate_prediction_dirs(pred_dir, gt_dir, fill_holes=False)
    assert r2["pooled"] == r["pooled"]


def test_cli_writes_json_and_markdown(kitti_dirs, tmp_path, capsys):
    _, gt_dir, pred_dir, expected = kitti_dirs
    out = tmp_path / "out"
    argv = ["--predictions", str(pred_dir), "--groundtruth", str(gt_dir)]
    rc = main(argv + ["--out", str(out), "--units", "kitti"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "RMSE (mm)" in printed
    assert (out / "metrics.md").read_text() == printed
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["units"] == "kitti"
    mean_rmse_mm = 1000 * np.mean([v[0] for v in expected.values()])
    assert saved["per_image_mean"]["rmse"] == pytest.approx(mean_rmse_mm, rel=1e-9)


def _small_depth(path: Path, shape=(4, 5), value=10.0):
    write_depth(path, np.full(shape, value))


def _run_cli(pred_dir, gt_dir):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ldc_jax.evaluate.predictions",
            "--predictions",
            str(pred_dir),
            "--groundtruth",
            str(gt_dir),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    return proc.returncode, proc.stdout, proc.stderr


def _bad_case(kind: str, gt_dir: Path, pred_dir: Path) -> str:
    """Build one broken pair of folders; return the file name the error must name."""
    _small_depth(gt_dir / "a.png")
    _small_depth(gt_dir / "b.png")
    _small_depth(pred_dir / "a.png", value=11.0)
    bad = pred_dir / "b.png"
    if kind == "unreadable":
        bad.write_bytes(b"this is not a png at all" * 8)
    elif kind == "truncated":
        big = require_fixtures("kitti_demo", "depth", "0000000005.png").read_bytes()
        shutil.copy(require_fixtures("kitti_demo", "depth", "0000000005.png"), gt_dir / "b.png")
        bad.write_bytes(big[: len(big) // 2])
    elif kind == "8bit":
        cv2.imwrite(str(bad), np.full((4, 5), 7, np.uint8))
    elif kind == "size":
        _small_depth(bad, shape=(5, 4))
    elif kind == "missing":
        return "b.png"  # the prediction b.png is never written
    elif kind == "extra":
        _small_depth(bad)
        _small_depth(pred_dir / "zzz_extra.png")
        return "zzz_extra.png"
    else:
        raise AssertionError(kind)
    return "b.png"


@pytest.mark.parametrize("kind", ["unreadable", "truncated", "8bit", "size", "missing", "extra"])
def test_cli_bad_inputs_exit_nonzero_with_one_line(kind, tmp_path):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    gt_dir.mkdir(), pred_dir.mkdir()
    bad_name = _bad_case(kind, gt_dir, pred_dir)
    rc, out, err = _run_cli(pred_dir, gt_dir)
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("python -m ldc_jax.evaluate.predictions: error: ") and bad_name in lines[0], lines[0]
    # The library raises DataError naming the same file.
    with pytest.raises(DataError, match=bad_name.replace(".", r"\.")):
        evaluate_prediction_dirs(pred_dir, gt_dir)


def test_library_errors_for_images_and_empty_gt(tmp_path):
    gt_dir, pred_dir, img_dir = tmp_path / "gt", tmp_path / "pred", tmp_path / "img"
    for d in (gt_dir, pred_dir, img_dir):
        d.mkdir()
    with pytest.raises(DataError, match="no \\*.png"):
        evaluate_prediction_dirs(pred_dir, gt_dir)
    _small_depth(gt_dir / "a.png")
    _small_depth(pred_dir / "a.png")
    cv2.imwrite(str(img_dir / "a.png"), np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(DataError, match="a.png: image is 3x3"):
        evaluate_prediction_dirs(pred_dir, gt_dir, luma_dir=img_dir)
    write_depth(gt_dir / "a.png", np.zeros((4, 5)))
    with pytest.raises(DataError, match="no valid pixel"):
        evaluate_prediction_dirs(pred_dir, gt_dir)
    assert read_depth(pred_dir / "a.png").shape == (4, 5, 1)
