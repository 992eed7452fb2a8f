"""The paper's ablations as one command: every row x seed trained, evaluated, tabulated, plotted.

    python -m ldc_jax.experiments --config configs/experiments/ablation_cpu.py --workdir runs/ablation
    python -m ldc_jax.experiments --config configs/experiments/ablation_cpu.py --workdir runs/abl \\
        --config.experiment.suites='("stages",)' --config.experiment.seeds='(0, 1, 2)'

Suites (``SUITES``) are lists of rows, a row being a label and the model
fields it sets over the base config's ``model``: the component ablation
(LDCNet-i..iv), the RICD kernel ablation (on LDCNet-i with RICD, as the paper)
and the recurrent-step ablation (on RICD-ii). Rows with the same model in
different suites (LDCNet-ii = RICD-ii = step-3) are trained once.

Each run is ``train_run.train_and_evaluate`` in ``WORKDIR/runs/<model>/seed<k>``,
so an interrupted sweep resumes where it stopped (a finished run, one with
``eval/metrics.json``, is not retrained). Afterwards the runner writes

- ``ablation.md``: per suite, mean +- std over seeds of the test metrics (metres),
  the parameter count, and the classical baselines on the same test split;
- ``ablation.json``: the same numbers and every run's validation curve;
- ``ablation.png``: validation RMSE over steps, one panel per suite (mean over
  seeds, with the min-max band).

With ``--config.experiment.vmap_seeds=True`` the seeds of a row train as one program
(``ldc_jax.train.seeds``: states stacked, the step vmapped), under
``WORKDIR/runs/<model>/vmap_seeds``, and each seed is exported and evaluated into its
``seed<k>`` folder as before.

Point it at real data or an accelerator with the usual overrides
(``--config.data.name=robotcar --config.data.root=...``) or with
``configs/experiments/ablation_gpu.py``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ldc_jax.cli import define_config_file, parse_flags
from ldc_jax.data.sources import make_source
from ldc_jax.evaluate import run as eval_run
from ldc_jax.evaluate.report import json_safe
from ldc_jax.models.functional import abstract_model
from ldc_jax.models.ldcnet import PRESETS, count_params
from ldc_jax.train import run as train_run
from ldc_jax.train.run import model_config
from ldc_jax.train.seeds import train_seeds_vmapped

# label -> model fields over the base config; RICD rows are LDCNet-i with RICD (= the ricd_* presets).
SUITES: dict[str, list[tuple[str, dict[str, Any]]]] = {
    "components": [
        ("LDCNet-i (SCI + GuideNet fusion)", PRESETS["ldcnet_i"]),
        ("LDCNet-ii (RICD + GuideNet fusion)", PRESETS["ldcnet_ii"]),
        ("LDCNet-iii (SCI + IAICD)", PRESETS["ldcnet_iii"]),
        ("LDCNet-iv (RICD + IAICD)", PRESETS["ldcnet_iv"]),
    ],
    "ricd_kernels": [
        ("RICD-i (3/1)", PRESETS["ricd_3_1"]),
        ("RICD-ii (5/3)", PRESETS["ricd_5_3"]),
        ("RICD-iii (7/5)", PRESETS["ricd_7_5"]),
        ("RICD-iv (7/3)", PRESETS["ricd_7_3"]),
    ],
    "stages": [(f"step-{s}", {**PRESETS["ricd_5_3"], "stages": s}) for s in (1, 2, 3, 4)],
}

METRICS: tuple[str, ...] = ("rmse", "mae", "irmse", "imae")
BASELINES: tuple[str, ...] = ("IP-Basic (fast)", "IP-Basic (multiscale)", "linear interpolation")


@dataclasses.dataclass(frozen=True)
class Row:
    suite: str
    label: str
    model: tuple[tuple[str, Any], ...]  # sorted (field, value) pairs over the base model config

    @property
    def key(self) -> str:
        """A directory name for the model this row trains (equal models, equal keys)."""
        parts = []
        for k, v in self.model:
            v = "_".join(str(e) for e in v) if isinstance(v, (tuple, list)) else str(v)
            parts.append(f"{k}-{v}")
        return "__".join(parts) or "base"


def plan(suites: Sequence[str], only: Sequence[str] = (), base_model: Any = None) -> list[Row]:
    """The rows of ``suites`` (in order), restricted to the labels in ``only`` when given.

    Fields equal to ``base_model``'s (a mapping, e.g. the config's ``model``) are dropped,
    so rows that train the same network get the same ``key``.
    """
    unknown = [s for s in suites if s not in SUITES]
    if unknown:
        raise ValueError(f"unknown suite(s) {unknown}; known: {sorted(SUITES)}")
    def norm(v):
        return tuple(v) if isinstance(v, (list, tuple)) else v

    base = {k: norm(v) for k, v in (base_model or {}).items()}
    rows = [
        Row(suite, label, tuple(sorted(
            (k, norm(v)) for k, v in fields.items() if k not in base or base[k] != norm(v)
        )))
        for suite in suites for label, fields in SUITES[suite]
    ]
    if only:
        missing = sorted(set(only) - {r.label for r in rows})
        if missing:
            raise ValueError(f"experiment.only names rows that are not in the suites {list(suites)}: {missing}")
        rows = [r for r in rows if r.label in only]
    return rows


def run_config(base: Any, row: Row, seed: int) -> Any:
    """The base config with the row's model fields and the seed set."""
    import ml_collections

    config = ml_collections.ConfigDict(copy.deepcopy(base.to_dict()))
    for field, value in row.model:
        if field not in config.model:
            raise ValueError(f"row {row.label!r} sets model.{field}, which the base config lacks")
        config.model[field] = value
    config.seed = seed
    return config


def _final_metrics(run_dir: Path) -> dict | None:
    path = run_dir / "eval" / "metrics.json"
    return json.loads(path.read_text()) if path.exists() else None


def validation_curve(run_dir: Path, final_step: int | None = None) -> list[tuple[int, float]]:
    """``[(step, per-image mean RMSE)]`` from a run's ``eval_<step>/`` and final ``eval/`` folders."""
    curve = []
    for d in run_dir.glob("eval_*"):
        step = d.name.split("_", 1)[1]
        if step.isdigit() and (d / "metrics.json").exists():
            curve.append((int(step), json.loads((d / "metrics.json").read_text())["per_image_mean"]["rmse"]))
    final = _final_metrics(run_dir)
    if final is not None and final_step is not None:
        curve.append((final_step, final["per_image_mean"]["rmse"]))
    return sorted(set(curve))


def _exported_step(run_dir: Path) -> int | None:
    """The step of the run's exported model (epoch-based runs have no fixed step count)."""
    meta = run_dir / "model" / "ldc_jax.json"
    return json.loads(meta.read_text()).get("step") if meta.exists() else None


def _count_params(config: Any) -> int:
    return count_params(abstract_model(model_config(config)))


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof=1; 0 for a single value)."""
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def summarise(rows: Sequence[Row], seeds: Sequence[int], runs_dir: Path, params: dict[str, int],
              total_steps: int) -> dict[str, Any]:
    """Per row: each seed's final metrics and curve, and mean/std of ``METRICS`` over seeds."""
    out: dict[str, Any] = {}
    for row in rows:
        per_seed = {}
        for seed in seeds:
            run_dir = runs_dir / row.key / f"seed{seed}"
            final = _final_metrics(run_dir)
            if final is None:
                continue
            per_seed[seed] = {
                "metrics": {m: final["per_image_mean"][m] for m in METRICS},
                "curve": validation_curve(run_dir, total_steps or _exported_step(run_dir)),
            }
        stats = {m: mean_std([s["metrics"][m] for s in per_seed.values()]) for m in METRICS} if per_seed else {}
        out.setdefault(row.suite, {})[row.label] = {
            "model": dict(row.model), "key": row.key, "params": params.get(row.key),
            "seeds": per_seed, "mean_std": stats,
        }
    return out


def _fmt(ms: tuple[float, float] | None) -> str:
    return "-" if ms is None else f"{ms[0]:.3f} ± {ms[1]:.3f}"


def markdown(summary: dict[str, Any], baselines: dict[str, dict], *, header: str = "") -> str:
    """The tables: one per suite, rows with mean ± std over seeds (metres, per-image means)."""
    lines = [header] if header else []
    cols = ["RMSE (m)", "MAE (m)", "iRMSE (1/m)", "iMAE (1/m)"]
    for suite, rows in summary.items():
        lines += ["", f"### {suite}", "", "| row | params | seeds | " + " | ".join(cols) + " |",
                  "|---|---:|---:|" + "---:|" * len(cols)]
        for label, r in rows.items():
            cells = [_fmt(r["mean_std"].get(m)) for m in METRICS]
            params = f"{r['params']:,}" if r["params"] else "-"
            lines.append(f"| {label} | {params} | {len(r['seeds'])} | " + " | ".join(cells) + " |")
        for name in BASELINES:
            if name in baselines:
                pm = baselines[name]["per_image_mean"]
                lines.append(f"| {name} | 0 | - | " + " | ".join(f"{pm[m]:.3f}" for m in METRICS) + " |")
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, Any], baselines: dict[str, dict], out_png: Path) -> Path:
    """Validation RMSE over steps, one panel per suite; mean over seeds with a min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(summary), figsize=(5.2 * len(summary), 3.8), squeeze=False)
    for ax, (suite, rows) in zip(axes[0], summary.items()):
        for label, r in rows.items():
            curves = [dict(s["curve"]) for s in r["seeds"].values() if s["curve"]]
            if not curves:
                continue
            steps = sorted(set.intersection(*(set(c) for c in curves)))
            values = np.array([[c[s] for s in steps] for c in curves])
            (line,) = ax.plot(steps, values.mean(0), marker="o", ms=3, label=label)
            if len(curves) > 1:
                ax.fill_between(steps, values.min(0), values.max(0), color=line.get_color(), alpha=0.15)
        if "IP-Basic (fast)" in baselines:
            ax.axhline(baselines["IP-Basic (fast)"]["per_image_mean"]["rmse"], color="k", ls="--", lw=1,
                       label="IP-Basic (fast)")
        ax.set_title(suite)
        ax.set_xlabel("training step")
        ax.set_ylabel("validation RMSE (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def run_experiments(config: Any, workdir: str | Path, *, log=print) -> dict[str, Any]:
    """Train every (row, seed) not yet finished, then write ablation.md/.json/.png. Returns the summary."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    exp = config.experiment
    rows = plan(tuple(exp.suites), tuple(exp.only), config.model.to_dict())
    seeds = tuple(int(s) for s in exp.seeds)
    if not seeds:
        raise ValueError("experiment.seeds is empty")
    runs_dir = workdir / "runs"
    unique: dict[str, Row] = {}
    for row in rows:
        unique.setdefault(row.key, row)
    jobs = [(row, seed) for row in unique.values() for seed in seeds]
    (workdir / "config.json").write_text(config.to_json(indent=2))
    log(f"{len(rows)} rows, {len(unique)} distinct models x {len(seeds)} seeds = {len(jobs)} runs under {runs_dir}")

    params = {}
    total_steps = None
    t0, trained, failures = time.perf_counter(), 0, []
    if exp.get("vmap_seeds", False):
        for n, row in enumerate(unique.values(), 1):
            cfg = run_config(config, row, seeds[0])
            params[row.key] = _count_params(cfg)
            total_steps = total_steps or cfg.train.num_steps or None
            todo = [s for s in seeds if _final_metrics(runs_dir / row.key / f"seed{s}") is None]
            if not todo:
                log(f"[{n}/{len(unique)}] {row.label}: done already")
                continue
            log(f"[{n}/{len(unique)}] {row.label}: seeds {todo} as one vmapped program")
            try:
                train_seeds_vmapped(cfg, todo, runs_dir / row.key / "vmap_seeds",
                                    [runs_dir / row.key / f"seed{s}" for s in todo])
            except (train_run.TrainingStopped, ValueError, FloatingPointError) as e:
                failures.append(f"{row.label} seeds {todo}: {e}")
                log(f"    FAILED: {e}")
            trained += 1
            elapsed = time.perf_counter() - t0
            log(f"    {elapsed / 60:.1f} min for {trained} rows; about "
                f"{elapsed / trained * (len(unique) - n) / 60:.0f} min to go")
        jobs = []
    for n, (row, seed) in enumerate(jobs, 1):
        cfg = run_config(config, row, seed)
        params[row.key] = _count_params(cfg)
        run_dir = runs_dir / row.key / f"seed{seed}"
        if _final_metrics(run_dir) is not None:
            log(f"[{n}/{len(jobs)}] {row.label} seed {seed}: done already ({run_dir})")
        else:
            log(f"[{n}/{len(jobs)}] {row.label} seed {seed} -> {run_dir}")
            try:
                train_run.train_and_evaluate(cfg, run_dir)
            except (train_run.TrainingStopped, ValueError, FloatingPointError) as e:
                # One diverged row must not cost the sweep: note it, leave it out of the table.
                failures.append(f"{row.label} seed {seed}: {e}")
                log(f"    FAILED: {e}")
                (run_dir / "FAILED").write_text(f"{e}\n")
            trained += 1
            elapsed = time.perf_counter() - t0
            todo = len(jobs) - n
            log(f"    {elapsed / 60:.1f} min for {trained} runs; about {elapsed / trained * todo / 60:.0f} min to go")
        if total_steps is None:
            total_steps = cfg.train.num_steps or None

    baselines = {}
    if exp.baselines:
        bl_path = workdir / "baselines.json"
        if bl_path.exists():
            baselines = json.loads(bl_path.read_text())
        else:
            source = make_source(config.data, "test", seed=config.seed)
            baselines = json_safe(eval_run.evaluate_baselines(config, source))
            bl_path.write_text(json.dumps(baselines, indent=2))

    summary = summarise(rows, seeds, runs_dir, params, total_steps)
    header = (f"Ablations on `{config.data.name}` ({config.data.height} x {config.data.width}, "
              f"first_stride={config.model.first_stride}, bc={config.model.bc}), "
              f"{config.train.num_steps or config.train.epochs} {'steps' if config.train.num_steps else 'epochs'} "
              f"of batch {config.train.batch_size}, seeds {list(seeds)}; test metrics, per-image means, "
              f"mean ± sample std over seeds.")
    text = markdown(summary, baselines, header=header)
    if failures:
        text += "\nRuns that failed (left out of the means):\n\n" + "".join(f"- {f}\n" for f in failures)
    (workdir / "ablation.md").write_text(text)
    (workdir / "ablation.json").write_text(json.dumps(
        {"summary": summary, "baselines": {k: v["per_image_mean"] for k, v in baselines.items()}}, indent=2))
    plot(summary, baselines, workdir / "ablation.png")
    log(f"wrote {workdir / 'ablation.md'}, ablation.json, ablation.png")
    return summary


def main(argv: Sequence[str]) -> None:
    del argv
    from absl import logging

    logging.set_verbosity(logging.WARNING)
    run_experiments(_CONFIG.value, _WORKDIR.value)
    print((Path(_WORKDIR.value) / "ablation.md").read_text())


if __name__ == "__main__":
    from absl import app, flags

    _CONFIG = define_config_file(
        "config", "configs/experiments/ablation_cpu.py", "experiment config file", lock_config=True)
    _WORKDIR = flags.DEFINE_string("workdir", None, "where the runs and the tables go", required=True)
    app.run(main, flags_parser=parse_flags)
