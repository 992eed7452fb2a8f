"""``eval.py --task estimation``: saved monocular predictions scored into metrics.json by
STEPS's protocol, and one-line errors naming the file."""

from __future__ import annotations

import json

import numpy as np

from ldc_jax.estimation.metrics import METRIC_KEYS
from tests.conftest import run_python


def _folders(tmp_path):
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    pred.mkdir()
    gt.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        g = rng.uniform(2.0, 50.0, (6, 8))
        np.save(gt / f"{name}.npy", g)
        np.save(pred / f"{name}.npy", 0.5 * g)  # right up to scale: median scaling makes it exact
    return pred, gt


def test_scores_saved_predictions_into_metrics_json(tmp_path):
    pred, gt = _folders(tmp_path)
    out = tmp_path / "out"
    proc = run_python(["eval.py", "--task", "estimation", "--predictions", str(pred), "--groundtruth",
                       str(gt), "--out", str(out)])
    metrics = json.loads((out / "metrics.json").read_text())["per_image_mean"]
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["abs_rel"] < 1e-12 and metrics["delta1"] == 1.0
    assert "metrics.json" in proc.stdout
    # Without median scaling the half-depth predictions are off by 50 %.
    run_python(["eval.py", "--task", "estimation", "--predictions", str(pred), "--groundtruth", str(gt),
                "--out", str(out), "--no-median-scaling"])
    metrics = json.loads((out / "metrics.json").read_text())["per_image_mean"]
    np.testing.assert_allclose(metrics["abs_rel"], 0.5)


def test_bad_input_is_one_line_naming_the_file(tmp_path):
    pred, gt = _folders(tmp_path)
    np.save(pred / "b.npy", np.zeros((5, 8)))
    proc = run_python(["eval.py", "--task", "estimation", "--predictions", str(pred), "--groundtruth",
                       str(gt), "--out", str(tmp_path / "out")], check=False)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "b.npy" in lines[0], proc.stderr
    assert not (tmp_path / "out" / "metrics.json").exists()
