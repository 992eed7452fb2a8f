"""The operator demo (``python -m ldc_jax.ops.pictures``) writes its report and pictures."""

from __future__ import annotations

import cv2

from ldc_jax.ops import pictures as demo


def test_demo_writes_report_and_pictures(tmp_path, monkeypatch):
    # Force the procedural image so the test does not depend on ../shared.
    monkeypatch.setattr(demo, "DEFAULT_IMAGE", tmp_path / "absent.png")
    report = demo.run(tmp_path / "out")
    text = report.read_text()
    assert "procedural night scene" in text
    for pair in ("3/1", "5/3", "7/5", "7/3"):
        assert f"| {pair} |" in text
    ricd = cv2.imread(str(tmp_path / "out" / "ricd.png"))
    centre = cv2.imread(str(tmp_path / "out" / "centre.png"))
    assert ricd.shape == (180, 5 * 240, 3) and centre.shape == (180, 4 * 240, 3)
