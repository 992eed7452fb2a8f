"""The depth-estimation comparison's arithmetic (``ldc_jax.estimation.report``)."""

from __future__ import annotations

import json

import pytest

from ldc_jax.estimation.metrics import METRIC_KEYS
from ldc_jax.estimation.report import photometric_trend, summarise, verdict


def _run(abs_rel: float, delta1: float) -> dict:
    values = {k: 0.5 for k in METRIC_KEYS}
    values.update(abs_rel=abs_rel, delta1=delta1)
    return {"per_image_mean": values}


def test_summary_is_mean_and_population_std_and_the_verdict_weighs_the_spread():
    results = {"Monodepth2": [_run(0.70, 0.20), _run(0.80, 0.20)],
               "LDCNet": [_run(0.50, 0.30), _run(0.52, 0.34)]}
    s = summarise(results)
    assert s["Monodepth2"]["abs_rel"] == pytest.approx((0.75, 0.05))
    assert s["LDCNet"]["delta1"] == pytest.approx((0.32, 0.02))
    text = verdict(s)
    # abs_rel: 0.75 - 0.51 = 0.24 against spreads 0.05 + 0.01; delta1: 0.12 against 0.02.
    assert text.startswith("On abs_rel LDCNet beats")
    assert "difference +0.240" in text and "on delta1 LDCNet beats" in text
    s["LDCNet"]["abs_rel"] = (0.72, 0.01)  # 0.03 better, inside the summed spread of 0.06
    assert "on abs_rel LDCNet does not beat" in verdict(s).replace("On", "on", 1)


def test_photometric_trend_averages_the_first_and_last_window(tmp_path):
    rows = [{"step": s, "photometric": float(s)} for s in range(10, 101, 10)]
    (tmp_path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    assert photometric_trend(tmp_path, window=30) == pytest.approx((20.0, 90.0))
    assert photometric_trend(tmp_path / "absent") is None
