"""The run report: metrics table (ours and the classical baseline), training curve, panels."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ldc_jax.metrics.depth import format_markdown
from ldc_jax.metrics.illumination import illumination_markdown


def json_safe(x: Any) -> Any:
    """``x`` with NumPy scalars as Python numbers and non-finite floats as the strings
    "nan", "inf", "-inf", so that the JSON stays strict."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)) and not math.isfinite(float(x)):
        return str(float(x))
    if isinstance(x, np.generic):
        return x.item()
    return x


_COLUMNS = ("rmse", "mae", "irmse", "imae", "absrel", "delta1")


def loss_curve(metrics_jsonl: Path, out_png: Path, *, width: int = 640, height: int = 240) -> Path | None:
    """Plot ``loss`` (and ``depth_l2``) against ``step`` from ``metrics.jsonl`` with OpenCV, log-scaled."""
    if not metrics_jsonl.exists():
        return None
    rows = [json.loads(line) for line in metrics_jsonl.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if np.isfinite(r.get("loss", np.nan))]
    if len(rows) < 2:
        return None
    steps = np.array([r["step"] for r in rows], np.float64)
    canvas = np.full((height, width, 3), 255, np.uint8)
    pad = 40
    series = [("loss", (200, 60, 30)), ("depth_l2", (40, 140, 40))]
    vals = np.concatenate([np.log10(np.maximum([r[k] for r in rows], 1e-6)) for k, _ in series])
    lo, hi = float(vals.min()), float(vals.max()) + 1e-6
    to_xy = lambda s, v: (int(pad + (s - steps[0]) / max(steps[-1] - steps[0], 1) * (width - 2 * pad)),
                          int(height - pad - (v - lo) / (hi - lo) * (height - 2 * pad)))
    cv2.rectangle(canvas, (pad, pad), (width - pad, height - pad), (0, 0, 0), 1)
    for i, (key, colour) in enumerate(series):
        pts = np.array([to_xy(s, np.log10(max(r[key], 1e-6))) for s, r in zip(steps, rows)], np.int32)
        cv2.polylines(canvas, [pts], False, colour, 2, cv2.LINE_AA)
        cv2.putText(canvas, key, (pad + 10 + 110 * i, pad - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    for v in (lo, hi):
        cv2.putText(canvas, f"{10 ** v:.3g}", (2, to_xy(steps[0], v)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    cv2.putText(canvas, f"step {int(steps[0])}..{int(steps[-1])} (log loss)", (width // 2 - 90, height - 12),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), canvas)
    return out_png


def comparison_table(results: dict[str, dict]) -> str:
    """Markdown: one row per method, per-image means as published (metres)."""
    head = "| method | RMSE (m) | MAE (m) | iRMSE (1/m) | iMAE (1/m) | AbsRel | δ<1.25 |"
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|"]
    for name, res in results.items():
        pm = res["per_image_mean"]
        lines.append(f"| {name} | " + " | ".join(f"{pm[c]:.4f}" for c in _COLUMNS) + " |")
    return "\n".join(lines)


def write_report(out_dir: Path, *, title: str, results: dict[str, dict], main: str, panels_dir: Path | None,
                 metrics_jsonl: Path | None, notes: list[str]) -> Path:
    """``out_dir/report.md`` with the comparison, the full metrics of ``main``, the curve and panels."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = [f"# {title}", "", *notes, "", "## Comparison (per-image mean over the test split)", "",
             comparison_table(results), "", f"## {main}: all metrics", "", format_markdown(results[main])]
    if results[main].get("illumination"):
        parts += ["", illumination_markdown(results[main]["illumination"])]
    if metrics_jsonl is not None and loss_curve(metrics_jsonl, out_dir / "loss_curve.png"):
        parts += ["", "## Training loss", "", "![loss](loss_curve.png)"]
    if panels_dir is not None and panels_dir.exists():
        parts += ["", "## Samples", "",
                  "Top: input, enhanced image, illumination. Bottom: sparse LiDAR, prediction, ground truth, |error|.", ""]
        for png in sorted(panels_dir.glob("*.png")):
            parts.append(f"![{png.stem}]({png.relative_to(out_dir) if png.is_relative_to(out_dir) else png})")
    report = out_dir / "report.md"
    report.write_text("\n".join(parts) + "\n")
    return report
