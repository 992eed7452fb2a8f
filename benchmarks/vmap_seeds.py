"""k seeds trained as one vmapped program against k runs one after the other.

    python benchmarks/vmap_seeds.py [--config configs/experiments/ablation_cpu.py] [--seeds 2,4] [--steps 5]
        [--out results.json]

For each k in ``--seeds``, times the steady-state train step of the config's model on its
synthetic batches: the vmapped step over k stacked states (``ldc_jax.train.seeds``), and
the plain step run k times. Reports the median milliseconds per step of both (after one
compiled warm-up step, ``--steps`` timed), their ratio, and the compile times. On a CPU
the k steps already use every core, so stacking them gains little; on an accelerator a
small model leaves the chip idle and the vmapped step costs about one step. Prints a
markdown table; ``--out`` also writes JSON.
"""

from __future__ import annotations

import argparse
import runpy
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, write_results  # noqa: E402
from ldc_jax import sharding  # noqa: E402
from ldc_jax.data.pipeline import TrainAugment, train_dataset  # noqa: E402
from ldc_jax.train.run import build, initial_state  # noqa: E402
from ldc_jax.train.seeds import make_vmapped_step, seed_config, stack_trees  # noqa: E402


def _time(fn, steps: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, 1e3 * statistics.median(times)


def measure(config, k: int, steps: int) -> dict:
    mesh = sharding.make_mesh(1)
    seeds = list(range(k))
    configs = [seed_config(config, s) for s in seeds]
    runs = [build(c, mesh=mesh) for c in configs]
    aug = TrainAugment(config.data.crop_height, config.data.crop_width, config.data.flip, config.data.jitter)
    batches = [train_dataset(r.train_source, batch_size=config.train.batch_size, augment=aug, seed=c.seed,
                             shard_index=0, shard_count=1)[0] for r, c in zip(runs, configs)]
    rng = jax.random.key(0)

    vstep = make_vmapped_step(runs[0], config, seeds)
    box = {"state": stack_trees([initial_state(c, r) for c, r in zip(configs, runs)])}
    stacked = {key: np.stack([b[key] for b in batches]) for key in batches[0]}

    def vmapped():
        box["state"], m = vstep(box["state"], stacked, rng)
        jax.block_until_ready(m["loss"])

    states = [initial_state(c, r) for c, r in zip(configs, runs)]
    global_batches = [sharding.global_batch(mesh, b) for b in batches]

    def sequential():
        for i in range(k):
            states[i], m = runs[0].step(states[i], global_batches[i], rng)
        jax.block_until_ready(m["loss"])

    first_v, v_ms = _time(vmapped, steps)
    first_s, s_ms = _time(sequential, steps)
    return {"seeds": k, "vmapped_ms": v_ms, "sequential_ms": s_ms, "ratio": s_ms / v_ms,
            "vmapped_first_s": first_v, "sequential_first_s": first_s}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/experiments/ablation_cpu.py")
    ap.add_argument("--seeds", default="2,4")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    config = runpy.run_path(str(ROOT / args.config) if not Path(args.config).is_absolute()
                            else args.config)["get_config"]()
    rows = [measure(config, int(k), args.steps) for k in args.seeds.split(",")]
    cpu = cpu_description()
    print(f"{args.config}: batch {config.train.batch_size}, {config.data.crop_height} x "
          f"{config.data.crop_width}, bc={config.model.bc}; {cpu['cpu_model']} ({cpu['cpu_vector_isa']}), "
          f"{jax.device_count()} device(s)\n")
    print("| seeds | vmapped ms/step | sequential ms/step | sequential / vmapped | compile+first s (vmapped, sequential) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['seeds']} | {r['vmapped_ms']:.0f} | {r['sequential_ms']:.0f} | {r['ratio']:.2f} "
              f"| {r['vmapped_first_s']:.1f}, {r['sequential_first_s']:.1f} |")
    write_results(args.out, {"meta": {**cpu, "config": args.config, "steps": args.steps}, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
