"""Where the start-up of a training run goes: tracing, lowering and compiling the train step.

    python benchmarks/trace_time.py [--config configs/tiny.py] [--set key=value ...] [--runs 3]
        [--xla-opt full|minimal|both] [--out trace_time.json]

The train step of ``train_lib.build`` (optimiser included) on ``train_step.synthetic_batch``es of the
config's crop size, with the persistent compilation cache off, so that every
stage is measured cold in this process: ``build`` (mesh, sources, optimiser)
plus ``initial_state``, ``trace`` (``jit(...).trace``: Python through the model,
its gradient and remat), ``lower`` (jaxpr to StableHLO), ``compile`` (XLA) and
the first two calls. ``--runs`` repeats the tracing, which has no cache here
(each repeat builds a new step), and reports every run. For a test suite these
stages are paid once per distinct program and process: tracing and lowering
even when the persistent cache then hits.

``--xla-opt minimal`` compiles with ``jax_disable_most_optimizations`` (XLA's
backend optimisation level 0, no expensive LLVM passes: what the test suite
uses, ``tests/conftest.py``); ``both`` alternates the two settings run by run, so
that a machine whose speed drifts affects both alike.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, cpu_words, write_results  # noqa: E402
from benchmarks.train_step import load_config, set_value, synthetic_batch  # noqa: E402
from ldc_jax.train.run import build, initial_state  # noqa: E402


def measure(config, seed: int) -> dict[str, float]:
    t0 = time.perf_counter()
    run = build(config)
    state = initial_state(config, run)
    batch = synthetic_batch(run.mesh, config.train.batch_size, config.data.crop_height,
                            config.data.crop_width, seed)
    key = jax.random.key(0)
    t1 = time.perf_counter()
    traced = run.step.trace(state, batch, key)
    t2 = time.perf_counter()
    lowered = traced.lower()
    t3 = time.perf_counter()
    compiled = lowered.compile()
    t4 = time.perf_counter()
    state, metrics = compiled(state, batch, key)
    jax.block_until_ready(metrics)
    t5 = time.perf_counter()
    state, metrics = compiled(state, batch, key)
    jax.block_until_ready(metrics)
    t6 = time.perf_counter()
    return dict(build_s=t1 - t0, trace_s=t2 - t1, lower_s=t3 - t2, compile_s=t4 - t3,
                first_call_s=t5 - t4, second_call_s=t6 - t5, loss=float(metrics["loss"]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "tiny.py"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--xla-opt", choices=("full", "minimal", "both"), default="full",
                   help="XLA's optimisations: full, minimal (jax_disable_most_optimizations) or both, alternating")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    jax.config.update("jax_enable_compilation_cache", False)
    config = load_config(a.config)
    for assignment in a.set:
        set_value(config, assignment)
    settings = ["full", "minimal"] if a.xla_opt == "both" else [a.xla_opt]
    rows = []
    for seed in range(a.runs):
        for xla_opt in settings:
            jax.config.update("jax_disable_most_optimizations", xla_opt == "minimal")
            rows.append(dict(xla_opt=xla_opt, **measure(config, seed)))
    record = dict(args={**vars(a), "out": str(a.out)}, machine=platform.machine(), **cpu_description(),
                  jax=jax.__version__, rows=rows)
    print(f"train step start-up, {Path(a.config).name} {' '.join(a.set)}, {cpu_words(record)}\n")
    cols = ("build_s", "trace_s", "lower_s", "compile_s", "first_call_s", "second_call_s")
    print("| run | XLA optimisations | " + " | ".join(c.removesuffix("_s") + " (s)" for c in cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    for i, r in enumerate(rows):
        print(f"| {i + 1} | {r['xla_opt']} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " |")
    write_results(a.out, record)


if __name__ == "__main__":
    main()
