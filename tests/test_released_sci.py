"""benchmarks/released_sci.py end to end on tiny sizes: SCI's released training code against ours.

Needs the released code (vis-opt-group/SCI): set ``LDC_SCI_REPO`` to a checkout or a bare
git directory of it, and PyTorch; skipped otherwise.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from tests.conftest import FIXTURES, run_python

SCI_REPO = os.environ.get("LDC_SCI_REPO")


@pytest.mark.skipif(not SCI_REPO, reason="LDC_SCI_REPO is not set: it names a checkout or bare git directory "
                    "of https://github.com/vis-opt-group/SCI (the released training code)")
def test_released_sci_harness_runs_both_sides(tmp_path: Path):
    pytest.importorskip("torch", reason="the released SCI code runs on PyTorch")
    out, figure = tmp_path / "released_sci.json", tmp_path / "figure.png"
    run_python([
        "benchmarks/released_sci.py", "--repo", SCI_REPO, "--steps", "4", "--batch", "2", "--crop", "32",
        "--train-size", "8", "--height", "48", "--width", "64", "--eval-images", "2", "--log-every", "2",
        "--eval-max-side", "96", "--fixtures", str(FIXTURES), "--workdir", str(tmp_path / "ours"),
        "--out", str(out), "--figure", str(figure),
    ])
    results = json.loads(out.read_text())
    assert figure.stat().st_size > 10_000
    assert len(results["eval_sets"]["synthetic_test"]) == 2
    for side in ("released", "ours"):
        rows = {r["step"]: r for r in results[side]["log"]}
        assert sorted(rows) == [0, 2, 4]
        for step in (2, 4):
            for term in ("loss", "fidelity", "smoothness"):
                assert math.isfinite(rows[step][term]) and rows[step][term] > 0, (side, step, term)
        for row in rows.values():
            for set_name, m in row["metrics"].items():
                assert 0.5 < m["gain"] < 20, (side, set_name, m)
                assert m["rho"] is None or -1.0 <= m["rho"] <= 1.0, (side, set_name, m)
                assert m["spread"] >= 1.0, (side, set_name, m)
        final = rows[4]["metrics"]["synthetic_test"]["per_image"]
        assert len(final) == 2
    assert results["released"]["commit"] is None or len(results["released"]["commit"]) == 40
    assert results["ours"]["export_vs_last_checkpoint_max_abs_diff"] < 1e-4
    # the same batches and the same loss: the two totals at the first logged step agree roughly
    rel, ours = results["released"]["log"][1]["loss"], results["ours"]["log"][1]["loss"]
    assert abs(rel - ours) / rel < 0.25
