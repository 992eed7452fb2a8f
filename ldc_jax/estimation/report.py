"""The paper's depth-estimation comparison on one config: Monodepth2, STEPS and LDCNet, each
trained from nothing over several seeds with the same data and budget, then one report.

    python -m ldc_jax.estimation.report --config configs/estimation_demo.py --workdir runs/estimation \\
        [--seeds 0,1] [--config.train.num_steps=300]

Per seed: RNW's day model (``train.stage=day``), then the rows

- **Monodepth2**: ``train.stage=mono`` on the night clips (no enhancer, no prior);
- **STEPS**: the night step with SCI, the uncertain-pixel mask and the day prior;
- **LDCNet**: the same with SCI+RICD and IAICD on DispNet's skips.

Every run is an ordinary ``train.py`` workdir under ``WORKDIR/seed<k>/<row>`` (rerunning
resumes or skips what is finished). ``WORKDIR/report.md`` holds the table (mean ± std
over seeds of STEPS's metrics) beside the paper's published numbers, labelled as
published, and the first seed's panels; ``WORKDIR/summary.json`` the figures.
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from absl import app, flags, logging

from ldc_jax.cli import define_config_file, input_errors_in_one_line, parse_flags
from ldc_jax.estimation.metrics import METRIC_KEYS

ROWS: dict[str, dict[str, Any]] = {
    "Monodepth2": {"train.stage": "mono"},
    "STEPS": {"train.stage": "night", "model.enhancer": "sci", "model.fusion": "none"},
    "LDCNet": {"train.stage": "night", "model.enhancer": "sci_ricd", "model.fusion": "iaicd"},
}

# The paper's RobotCar table (published figures, not produced here).
PUBLISHED_ROBOTCAR = {
    "Monodepth2": (0.580, 21.446, 12.771, 0.521, 0.552, 0.840, 0.920),
    "RNW": (0.185, 1.894, 7.319, 0.246, 0.735, 0.910, 0.965),
    "STEPS": (0.170, 1.686, 6.797, 0.234, 0.758, 0.923, 0.968),
    "LDCNet": (0.161, 1.555, 6.725, 0.228, 0.781, 0.925, 0.970),
}
HEADERS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")


def _set(config: Any, dotted: str, value: Any) -> None:
    group, field = dotted.split(".")
    with config.unlocked():
        setattr(getattr(config, group), field, value)


def run_config(base: Any, seed: int, row: dict[str, Any], day_model: Path | None) -> Any:
    config = base.copy_and_resolve_references()
    with config.unlocked():
        config.seed = seed
    for key, value in row.items():
        _set(config, key, value)
    if day_model is not None:
        _set(config, "train.day_model", str(day_model))
    return config


def _finished(workdir: Path) -> dict | None:
    path = workdir / "eval" / "metrics.json"
    return json.loads(path.read_text()) if path.exists() else None


def train_row(config: Any, workdir: Path) -> dict:
    from ldc_jax.estimation.run import train_and_evaluate  # noqa: PLC0415 (JAX after flag parsing)

    done = _finished(workdir)
    if done is not None:
        return done
    result = train_and_evaluate(config, workdir)
    if "stopped_at" in result:
        raise SystemExit(f"{workdir}: stopped at step {result['stopped_at']}; rerun to resume")
    return result


def summarise(results: dict[str, list[dict]]) -> dict[str, dict[str, tuple[float, float]]]:
    """``{row: {metric: (mean, std over seeds)}}``; std is the population std (ddof 0)."""
    out = {}
    for row, runs in results.items():
        values = {k: np.array([r["per_image_mean"][k] for r in runs], np.float64) for k in METRIC_KEYS}
        out[row] = {k: (float(v.mean()), float(v.std())) for k, v in values.items()}
    return out


def table(summary: dict[str, dict[str, tuple[float, float]]], seeds: Sequence[int]) -> str:
    lines = ["| method (ours, mean ± std over seeds " + ", ".join(map(str, seeds)) + ") | "
             + " | ".join(HEADERS) + " |", "|---|" + "---:|" * len(HEADERS)]
    for row, stats in summary.items():
        lines.append(f"| {row} | " + " | ".join(f"{stats[k][0]:.3f} ± {stats[k][1]:.3f}" for k in METRIC_KEYS)
                     + " |")
    return "\n".join(lines)


def published_table() -> str:
    lines = ["| method (published, RobotCar-Night) | " + " | ".join(HEADERS) + " |",
             "|---|" + "---:|" * len(HEADERS)]
    for row, values in PUBLISHED_ROBOTCAR.items():
        lines.append(f"| {row} | " + " | ".join(f"{v:.3f}" for v in values) + " |")
    return "\n".join(lines)


def verdict(summary: dict[str, dict[str, tuple[float, float]]]) -> str:
    """Whether LDCNet beats Monodepth2 on Abs Rel and δ1 by more than their seed spreads."""
    ours, md2 = summary["LDCNet"], summary["Monodepth2"]
    parts = []
    for key, better in (("abs_rel", -1), ("delta1", 1)):
        gain = better * (ours[key][0] - md2[key][0])
        spread = ours[key][1] + md2[key][1]
        word = "beats" if gain > spread else "does not beat"
        parts.append(f"on {key} LDCNet {word} Monodepth2 beyond the seed spread "
                     f"(difference {gain:+.3f} in its favour, spreads summed {spread:.3f})")
    text = "; ".join(parts) + "."
    return text[0].upper() + text[1:]


def photometric_trend(run_dir: Path, window: int = 30) -> tuple[float, float] | None:
    """The mean view-synthesis loss of a run's first and last ``window`` logged steps
    (``metrics.jsonl``): whether the run learned geometry at all."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return None
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    values = [(r["step"], r["photometric"]) for r in rows if "photometric" in r]
    if not values:
        return None
    last = values[-1][0]
    first = [v for step, v in values if step <= window]
    final = [v for step, v in values if step > last - window]
    return float(np.mean(first)), float(np.mean(final))


def trend_table(workdir: Path, seeds: Sequence[int], rows: Sequence[str]) -> str:
    lines = ["| run | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---|" + "---:|" * len(seeds)]
    for row in ("day", *rows):
        cells = []
        for seed in seeds:
            trend = photometric_trend(workdir / f"seed{seed}" / row)
            cells.append("-" if trend is None else f"{trend[0]:.3f} -> {trend[1]:.3f}")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(workdir: Path, config: Any, seeds: Sequence[int], results: dict[str, list[dict]]) -> Path:
    summary = summarise(results)
    panels = workdir / "panels"
    panels.mkdir(parents=True, exist_ok=True)
    picture_lines = []
    for row in results:
        src = workdir / f"seed{seeds[0]}" / row / "eval" / "panels" / "000.png"
        if src.exists():
            shutil.copyfile(src, panels / f"{row}.png")
            picture_lines += [f"**{row}** (seed {seeds[0]}, first test clip)", "", f"![{row}](panels/{row}.png)", ""]
    d = config.data
    parts = [
        "# Night self-supervised depth estimation: Monodepth2, STEPS, LDCNet",
        "",
        f"Data: `{d.name}` at {d.width} x {d.height}, {d.train_size} training clips, "
        f"{d.test_size} test frames; DispNet ResNet-{config.model.depth_layers}, PoseNet "
        f"ResNet-{config.model.pose_layers}, encoders "
        + ("from ImageNet weights" if config.init.depth_encoder else "trained from scratch (no ImageNet weights given)")
        + f"; batch {config.train.batch_size}, {config.train.num_steps} steps per run, the day model "
        "as long. Evaluation: STEPS's protocol (per-image median scaling, "
        f"{config.eval.min_depth:g} < gt < {config.eval.max_depth:g} m, per-image means).",
        "",
        "## Ours",
        "",
        table(summary, seeds),
        "",
        verdict(summary),
        "",
        "The photometric (view-synthesis) loss of each run, mean of its first and of its last 30 logged "
        "steps: how far the networks learned geometry in this budget.",
        "",
        trend_table(workdir, seeds, list(results)),
        "",
        "## Published (the paper's table, RobotCar-Night; not reproduced here)",
        "",
        published_table(),
        "",
        "## Samples",
        "",
        "Night input, enhanced image, illumination, uncertain-pixel mask, disparity, ground-truth "
        "depth, absolute relative error.",
        "",
        *picture_lines,
    ]
    (workdir / "summary.json").write_text(json.dumps(
        {"seeds": list(seeds), "summary": summary, "verdict": verdict(summary),
         "runs": {row: [r["per_image_mean"] for r in runs] for row, runs in results.items()}}, indent=2))
    path = workdir / "report.md"
    path.write_text("\n".join(parts) + "\n")
    return path


_CONFIG = define_config_file("config", "configs/estimation_demo.py", "depth-estimation config file",
                             lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/estimation", "where the runs and the report go")
_SEEDS = flags.DEFINE_list("seeds", ["0", "1"], "training seeds (each also seeds its synthetic clips)")


def main(argv: list[str]) -> None:
    del argv
    logging.set_verbosity(logging.WARNING)
    from ldc_jax.compile_cache import enable_compilation_cache  # noqa: PLC0415

    enable_compilation_cache(True)
    base = _CONFIG.value
    if base.get("task") != "estimation":
        raise app.UsageError("--config must be a depth-estimation config (task = 'estimation')")
    workdir = Path(_WORKDIR.value)
    seeds = [int(s) for s in _SEEDS.value]
    results: dict[str, list[dict]] = {row: [] for row in ROWS}
    with input_errors_in_one_line("ldc_jax.estimation.report"):
        for seed in seeds:
            root = workdir / f"seed{seed}"
            day_dir = root / "day"
            print(f"seed {seed}: day model -> {day_dir}", flush=True)
            train_row(run_config(base, seed, {"train.stage": "day"}, None), day_dir)
            for row, overrides in ROWS.items():
                print(f"seed {seed}: {row} -> {root / row}", flush=True)
                prior = overrides["train.stage"] == "night" and base.train.prior
                config = run_config(base, seed, overrides, day_dir / "model" if prior else None)
                results[row].append(train_row(config, root / row))
        path = write_report(workdir, base, seeds, results)
    print(table(summarise(results), seeds))
    print(f"report: {path}")


if __name__ == "__main__":
    sys.exit(app.run(main, flags_parser=parse_flags))
