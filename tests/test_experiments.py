"""The ablation runner: its plan, its statistics, and a whole sweep on a tiny config."""

from __future__ import annotations

import json

import cv2
import ml_collections
import numpy as np
import pytest

from configs import tiny
from configs.experiments import ablation_cpu, iv_vs_baselines_cpu
from ldc_jax import experiments


def test_plan_trains_each_distinct_model_once():
    config = ablation_cpu.get_config()
    rows = experiments.plan(config.experiment.suites, (), config.model.to_dict())
    assert len(rows) == 12
    keys = {r.label: r.key for r in rows}
    assert len(set(keys.values())) == 10  # LDCNet-ii = RICD-ii = step-3
    assert keys["LDCNet-ii (RICD + GuideNet fusion)"] == keys["RICD-ii (5/3)"] == keys["step-3"]
    assert keys["step-1"] != keys["step-3"] and keys["RICD-i (3/1)"] != keys["RICD-ii (5/3)"]
    assert len({keys[f"step-{s}"] for s in (1, 2, 3, 4)}) == 4
    cfg = experiments.run_config(config, rows[0], seed=7)
    assert cfg.seed == 7 and cfg.model.enhancer == "sci" and cfg.model.fusion == "guide"
    assert cfg.model.first_stride == 2 and config.seed == 0  # the base config is not changed
    with pytest.raises(ValueError, match="unknown suite"):
        experiments.plan(("components", "nope"))
    with pytest.raises(ValueError, match="step-9"):
        experiments.plan(("stages",), ("step-9",))


def test_iv_against_baselines_is_the_full_network_on_the_ablation_split():
    config, ablation = iv_vs_baselines_cpu.get_config(), ablation_cpu.get_config()
    rows = experiments.plan(config.experiment.suites, config.experiment.only, config.model.to_dict())
    assert [r.label for r in rows] == ["LDCNet-iv (RICD + IAICD)"]
    cfg = experiments.run_config(config, rows[0], seed=1)
    assert cfg.model.first_stride == 1 and cfg.model.enhancer == "sci_ricd"
    assert cfg.model.fusion == "iaicd_paper" and cfg.train.num_steps == 1200
    # The same scenes and test split as the ablation rows it is read beside.
    assert cfg.data.to_dict() == ablation.data.to_dict() and config.experiment.baselines


def _fake_run(run_dir, final_rmse, curve):
    for step, rmse in curve:
        (run_dir / f"eval_{step}").mkdir(parents=True)
        (run_dir / f"eval_{step}" / "metrics.json").write_text(json.dumps({"per_image_mean": {"rmse": rmse}}))
    (run_dir / "eval").mkdir(parents=True)
    pm = {"rmse": final_rmse, "mae": final_rmse / 2, "irmse": 0.1, "imae": 0.05}
    (run_dir / "eval" / "metrics.json").write_text(json.dumps({"per_image_mean": pm}))


def test_summary_statistics_table_and_plot(tmp_path):
    rows = experiments.plan(("stages",), ("step-1", "step-2"))
    r1, r2 = rows
    _fake_run(tmp_path / r1.key / "seed0", 2.0, [(10, 5.0), (20, 3.0)])
    _fake_run(tmp_path / r1.key / "seed1", 3.0, [(10, 4.0), (20, 3.5)])
    _fake_run(tmp_path / r2.key / "seed0", 1.0, [(10, 2.0)])  # seed 1 missing: one seed only
    summary = experiments.summarise(rows, (0, 1), tmp_path, {r1.key: 123}, total_steps=30)
    s1 = summary["stages"]["step-1"]
    assert s1["mean_std"]["rmse"] == pytest.approx((2.5, np.sqrt(0.5)))  # sample std of {2, 3}
    assert s1["mean_std"]["mae"] == pytest.approx((1.25, np.sqrt(0.125)))
    assert s1["seeds"][0]["curve"] == [(10, 5.0), (20, 3.0), (30, 2.0)]
    s2 = summary["stages"]["step-2"]
    assert list(s2["seeds"]) == [0] and s2["mean_std"]["rmse"] == (1.0, 0.0)
    baselines = {"IP-Basic (fast)": {"per_image_mean": {"rmse": 4.0, "mae": 2.0, "irmse": 0.3, "imae": 0.2}}}
    table = experiments.markdown(summary, baselines)
    assert "| step-1 | 123 | 2 | 2.500 ± 0.707 | 1.250 ± 0.354 |" in table
    assert "| step-2 | - | 1 | 1.000 ± 0.000 |" in table
    assert "| IP-Basic (fast) | 0 | - | 4.000 | 2.000 | 0.300 | 0.200 |" in table
    png = experiments.plot(summary, baselines, tmp_path / "plot.png")
    assert cv2.imread(str(png)) is not None


def test_sweep_on_a_tiny_config_resumes_without_retraining(tmp_path):
    config = tiny.get_config()
    config.train.num_steps = 2
    config.train.eval_every = 1
    config.eval.num_panels = 0
    config.experiment = ml_collections.ConfigDict(dict(
        suites=("components",), seeds=(0, 1), only=("LDCNet-iv (RICD + IAICD)",),
        baselines=True,
    ))
    lines: list[str] = []
    summary = experiments.run_experiments(config, tmp_path, log=lines.append)
    rows = summary["components"]
    assert set(rows) == {"LDCNet-iv (RICD + IAICD)"}
    for r in rows.values():
        assert sorted(r["seeds"]) == [0, 1]
        assert [s for s, _ in r["seeds"][0]["curve"]] == [1, 2]
        assert r["params"] > 0 and np.isfinite(r["mean_std"]["rmse"][0])
    # different seeds, different networks
    iv = rows["LDCNet-iv (RICD + IAICD)"]["seeds"]
    assert iv[0]["metrics"]["rmse"] != iv[1]["metrics"]["rmse"]
    table = (tmp_path / "ablation.md").read_text()
    assert "IP-Basic (fast)" in table and "LDCNet-iv (RICD + IAICD)" in table
    assert cv2.imread(str(tmp_path / "ablation.png")) is not None
    assert json.loads((tmp_path / "ablation.json").read_text())["summary"]["components"]

    again: list[str] = []
    experiments.run_experiments(config, tmp_path, log=again.append)
    assert sum("done already" in line for line in again) == 2
    assert (tmp_path / "ablation.md").read_text() == table
