"""Start-up time of the commands, cold and warm: process start to the first train step, and
``python -m ldc_jax.predict`` on the model that training exported (or on ``--checkpoint``).

    python benchmarks/startup.py [--config configs/demo.py] [--checkpoint DIR] [--out benchmarks/results/startup.json]

Each run is a fresh process with ``XDG_CACHE_HOME`` pointed at a new directory
(``JAX_COMPILATION_CACHE_DIR`` removed), so the commands' per-user compilation cache
(``ldc_jax.compile_cache``) starts empty ("cold"); the second run of each command, in a
new workdir, finds the first run's entries ("warm"). ``--nocompile_cache`` runs cold
twice, for comparison. "first step" is process start to the first line of
``metrics.jsonl`` (written after step 1, with ``train.log_every=1``); "whole" is the
process's wall time (training 1 step, then the evaluation of ``eval.max_samples``
images, which compiles too).

``--phases`` also splits a train step's start in fresh processes (cold, then warm,
sharing one cache directory) into imports, ``build``, ``initial_state``, the first
batch, tracing and lowering, compiling (a cache hit when warm) and the first run; a third
process loads the compiled step from the step cache (``ldc_jax.step_cache``, what
``train.py`` does), which skips tracing and lowering; as in ``train.py``, the load starts
in a background thread before the trainer's imports, so its "compile" is the rest of the
load that those imports, ``build`` and ``initial_state`` did not cover.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, cpu_words, write_results  # noqa: E402
from ldc_jax.data import image_io  # noqa: E402


def _env(cache_home: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(cache_home)
    env["PYTHONPATH"] = str(ROOT)
    return env


def _timed(args: list[str], env: dict[str, str], *, first_line: Path | None = None) -> dict[str, float]:
    """Run ``python ARGS`` from the repository root; wall time, and the time until ``first_line``
    (a file) first holds a line."""
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    first = None
    while proc.poll() is None:
        if first is None and first_line is not None and first_line.exists() and first_line.read_text().strip():
            first = time.perf_counter() - start
        time.sleep(0.05)
    whole = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} exited {proc.returncode}: {proc.stderr.read()[-2000:]}")
    if first is None and first_line is not None and first_line.exists():
        first = whole
    return {"whole_s": whole, **({"first_step_s": first} if first_line is not None else {})}


def _median_of(runs: list[dict[str, float]]) -> dict[str, Any]:
    """The per-field median of ``runs``, and the runs themselves under ``all`` when there are several."""
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    return {**median, "all": runs} if len(runs) > 1 else median


def measure(config: str, cache: bool, tmp: Path, checkpoint: Path | None = None, repeat: int = 1) -> dict[str, Any]:
    """Cold, then warm ``repeat`` times (the median), for ``train.py`` and then ``predict``."""
    cache_home = tmp / "cache"
    env = _env(cache_home)
    flag = [] if cache else ["--nocompile_cache"]
    labels = ["cold", *(f"warm_{i}" for i in range(repeat))]

    def train_run(label: str) -> dict[str, float]:
        work = tmp / f"run_{label}"
        return _timed(["train.py", "--config", config, "--workdir", str(work), "--config.train.num_steps=1",
                       "--config.train.log_every=1", "--config.eval.max_samples=4",
                       "--config.eval.num_panels=0", *flag], env, first_line=work / "metrics.jsonl")

    rng = np.random.default_rng(0)
    image_io.write_rgb(tmp / "rgb.png", rng.integers(0, 80, (128, 224, 3), dtype=np.uint8))
    image_io.write_depth(tmp / "sparse.png", np.where(rng.random((128, 224)) < 0.05, 20.0, 0.0))

    def predict_run(label: str) -> dict[str, float]:
        return _timed(["-m", "ldc_jax.predict", "--checkpoint", str(checkpoint or tmp / "run_cold" / "model"),
                       "--image", str(tmp / "rgb.png"), "--sparse", str(tmp / "sparse.png"),
                       "--output", str(tmp / f"dense_{label}.png"), *([] if cache else ["--nocompile-cache"])], env)

    out = {}
    for cmd, run in (("train", train_run), ("predict", predict_run)):
        runs = {label: run(label) for label in labels}
        out[cmd] = {"cold": runs["cold"], "warm": _median_of([runs[label] for label in labels[1:]])}
    return out


_PHASES = """
import json, sys, time
t0 = time.perf_counter()
import jax
from configs import {module} as cfg_module
from ldc_jax.step_cache import StepCache
steps = StepCache(sys.argv[1], "phases")
if {from_step_cache}:
    steps.preload()  # as train.py does: the load overlaps the trainer's imports, build and initial_state
from ldc_jax import sharding
from ldc_jax.data.pipeline import TrainAugment, train_dataset
from ldc_jax.train.run import build, initial_state
marks = {{"imports": time.perf_counter()}}
config = cfg_module.get_config()
run = build(config); marks["build"] = time.perf_counter()
state = initial_state(config, run); jax.block_until_ready(state); marks["initial_state"] = time.perf_counter()
data = train_dataset(run.train_source, batch_size=config.train.batch_size,
                     augment=TrainAugment(config.data.crop_height, config.data.crop_width), seed=0)
batch = sharding.global_batch(run.mesh, data[0]); marks["first_batch"] = time.perf_counter()
args = (state, batch, jax.random.key(0))
if {from_step_cache}:
    marks["trace_and_lower"] = time.perf_counter()  # skipped: the step comes from the step cache
    compiled = steps.compile(run.step, *args); marks["compile"] = time.perf_counter()
    assert steps.last_hit, "the step cache held no entry"
else:
    lowered = run.step.lower(*args); marks["trace_and_lower"] = time.perf_counter()
    compiled = lowered.compile(); marks["compile"] = time.perf_counter()
jax.block_until_ready(compiled(*args)); marks["first_run"] = time.perf_counter()
prev, out = t0, {{}}
for name, t in marks.items():
    out[name] = t - prev
    prev = t
if {fill_step_cache}:  # for the last process, not timed: a step from JAX's cache would not be stored
    jax.config.update("jax_enable_compilation_cache", False)
    steps.compile(run.step, *args)
print(json.dumps(out))
"""


def measure_phases(config: str, tmp: Path, repeat: int = 1) -> dict[str, dict[str, Any]]:
    """Seconds per start-up phase of one train step, cold and then warm (one cache directory);
    each warm process ``repeat`` times, alternating, and the median of each phase."""
    module = Path(config).stem
    if Path(config).parent.name != "configs":
        raise SystemExit(f"--phases takes a config under configs/, got {config}")
    env = {**_env(tmp / "cache"), "JAX_COMPILATION_CACHE_DIR": str(tmp / "cache" / "jax"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5"}
    runs: dict[str, list[dict[str, float]]] = {}
    for label in ("cold", *("warm", "warm, step cache") * repeat):
        script = _PHASES.format(module=module, from_step_cache=label == "warm, step cache",
                                fill_step_cache=label == "cold")
        proc = subprocess.run([sys.executable, "-c", script, str(tmp / "steps")], cwd=ROOT, env=env,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"the phase run exited {proc.returncode}: {proc.stderr[-2000:]}")
        runs.setdefault(label, []).append(json.loads(proc.stdout.strip().splitlines()[-1]))
    return {label: _median_of(rows) for label, rows in runs.items()}


def markdown(results: dict[str, Any]) -> str:
    lines = [f"Start-up, `{results['setting']['config']}`, {cpu_words(results['env'])}", "",
             "| cache | command | cold: first step s | cold: whole s | warm: first step s | warm: whole s |",
             "|---|---|---:|---:|---:|---:|"]
    for mode, r in results["rows"].items():
        for cmd in ("train", "predict"):
            c, w = r[cmd]["cold"], r[cmd]["warm"]
            first = lambda d: f"{d['first_step_s']:.1f}" if "first_step_s" in d else "-"  # noqa: E731
            lines.append(f"| {mode} | {cmd} | {first(c)} | {c['whole_s']:.1f} | {first(w)} | {w['whole_s']:.1f} |")
    if "phases" in results:
        names = list(results["phases"]["cold"])
        lines += ["", f"| train step | {' | '.join(names)} | sum |", "|---|" + "---:|" * (len(names) + 1)]
        for label, row in results["phases"].items():
            total = sum(row[n] for n in names)
            lines.append(f"| {label} | {' | '.join(f'{row[n]:.1f}' for n in names)} | {total:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/demo.py")
    p.add_argument("--without-cache", action="store_true", help="also measure with --nocompile_cache")
    p.add_argument("--phases", action="store_true", help="also split a train step's start-up into phases")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="the model predict runs (default: the one the cold train run exported), e.g. a converted one")
    p.add_argument("--repeat", type=int, default=1,
                   help="warm runs of each command (and of each warm phase row); the tables show their median")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    results: dict[str, Any] = {
        "setting": {"config": args.config, "checkpoint": str(args.checkpoint) if args.checkpoint else None,
                    "repeat": args.repeat},
        "env": {**cpu_description(), "cpu_count": os.cpu_count(), "host": platform.node()},
        "rows": {},
    }
    for cache in (True, False) if args.without_cache else (True,):
        with tempfile.TemporaryDirectory() as tmp:
            results["rows"]["on" if cache else "off"] = measure(args.config, cache, Path(tmp), args.checkpoint,
                                                                args.repeat)
        print(f"  cache {'on' if cache else 'off'} done", flush=True)
    if args.phases:
        with tempfile.TemporaryDirectory() as tmp:
            results["phases"] = measure_phases(args.config, Path(tmp), args.repeat)
    print(markdown(results))
    write_results(args.out, results)


if __name__ == "__main__":
    main()
