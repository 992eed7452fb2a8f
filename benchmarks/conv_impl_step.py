"""The train step under each ``model.conv_impl`` (and each ``train.compiler_options``), compiled in
one process and timed interleaved.

    python benchmarks/conv_impl_step.py [--config configs/demo.py] [--set key=value ...]
        [--impls auto,xla,fast_wgrad] [--compiler-options OPTIONS ...] [--runs 12]
        [--out benchmarks/results/conv_impl_demo.json]

``--compiler-options`` (repeatable) gives ``train.compiler_options`` values to compare; each
``conv_impl`` is compiled under each of them (``default`` stands for the config's own value).

Each setting's step (``train.run.build``, the config's batch and crop size, synthetic
batches) is compiled cold (persistent cache off) and run once; then the steps are called
in turn ``--runs`` times, so that a drifting machine slows them all alike (sequential runs
of ``train_step.py`` drifted by more than the differences measured here). Prints compile
time and the median and fastest step per setting, and the loss after the last step (the
settings compute the same numbers, up to float32 summation order).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, cpu_words, interleaved_medians, write_results  # noqa: E402
from benchmarks.train_step import load_config, set_value, synthetic_batch  # noqa: E402
from ldc_jax.train.run import build, initial_state  # noqa: E402


def compiled_step(config_path: str, overrides: list[str], impl: str,
                  compiler_options: str | None = None) -> tuple[dict, callable]:
    """Compile one setting's step (``compiler_options`` None: the config's); returns its compile
    time and a call that runs one step."""
    config = load_config(config_path)
    for assignment in [*overrides, f"model.conv_impl={impl}"]:
        set_value(config, assignment)
    if compiler_options is not None:
        config.train.compiler_options = compiler_options
    run = build(config)
    state = initial_state(config, run)
    batch = synthetic_batch(run.mesh, config.train.batch_size, config.data.crop_height, config.data.crop_width, 0)
    key = jax.random.key(0)
    start = time.perf_counter()
    step = run.step.trace(state, batch, key).lower().compile()
    info = {"compile_s": time.perf_counter() - start, "loss": None}
    holder = [step(state, batch, key)[0]]  # the step donates its state: keep the newest

    def call() -> None:
        holder[0], metrics = step(holder[0], batch, key)
        info["loss"] = float(jax.block_until_ready(metrics)["loss"])

    call()
    return info, call


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "demo.py"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")
    p.add_argument("--impls", default="auto,xla,fast_wgrad", help="comma-separated model.conv_impl values")
    p.add_argument("--compiler-options", action="append", default=None, metavar="OPTIONS",
                   help="a train.compiler_options value to compare (repeatable; 'default': the config's)")
    p.add_argument("--runs", type=int, default=12)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    jax.config.update("jax_enable_compilation_cache", False)
    impls = [i.strip() for i in a.impls.split(",") if i.strip()]
    options = a.compiler_options or ["default"]
    infos, calls = {}, {}
    for impl in impls:
        for opts in options:
            name = impl if len(options) == 1 else f"{impl}, {opts or '(none)'}"
            infos[name], calls[name] = compiled_step(a.config, a.set, impl, None if opts == "default" else opts)
            print(f"[conv_impl_step] {name}: compiled in {infos[name]['compile_s']:.1f} s", file=sys.stderr,
                  flush=True)
    timed = interleaved_medians(calls, a.runs)
    rows = {name: {**infos[name], **timed[name]} for name in infos}
    record = dict(args={**vars(a), "config": str(a.config), "out": str(a.out)}, **cpu_description(),
                  jax=jax.__version__, rows=rows)
    print(f"train step per conv_impl, {Path(a.config).name} {' '.join(a.set)}, {cpu_words(record)}, "
          f"median of {a.runs} interleaved calls\n")
    print(f"| conv_impl{'' if len(options) == 1 else ', compiler options'} | compile s | median ms | fastest ms "
          "| loss after the last step |")
    print("|---|---:|---:|---:|---:|")
    for impl, r in rows.items():
        print(f"| {impl} | {r['compile_s']:.1f} | {r['median_ms']:.1f} | {r['min_ms']:.1f} | {r['loss']:.4f} |")
    write_results(a.out, record)


if __name__ == "__main__":
    main()
