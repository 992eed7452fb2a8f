"""Compile time and step time of LDCNet's forward pass (and optionally its train step).

    python benchmarks/model_forward.py [--preset official] [--bc 16] [--height 320] [--width 640]
        [--batch 1] [--dtype float32] [--runs 5] [--train] [--out results.json]

Forward: eval mode, ``jax.jit`` over ``nnx.split`` state, returning the depth.
Train step: train mode, ``jax.value_and_grad`` of ``ldcnet_loss`` with respect
to the parameters, returning loss, gradients and the new batch statistics (no
optimiser update). Compile time is lowering plus XLA compilation of the first
call; step times are the median (and min) of ``--runs`` calls after one warm-up,
each ended by ``block_until_ready``.

The model is built with ``LDCNet(config, rngs=...)``; its initialisers draw on
the host, so building takes well under a second.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np
from flax import nnx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import write_results  # noqa: E402
from ldc_jax.losses import ldcnet_loss  # noqa: E402
from ldc_jax.models.ldcnet import PRESETS, LDCNet, count_params, preset  # noqa: E402


def build_model(config, *, seed: int = 0) -> LDCNet:
    return LDCNet(config, rngs=nnx.Rngs(seed))


def make_batch(n: int, h: int, w: int, seed: int = 0):
    r = np.random.default_rng(seed)
    rgb = r.uniform(0.0, 1.0, (n, h, w, 3)).astype(np.float32)
    gray = (rgb @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    sparse = (r.uniform(1.0, 80.0, (n, h, w, 1)) * (r.uniform(size=(n, h, w, 1)) < 0.05)).astype(np.float32)
    gt = (r.uniform(1.0, 80.0, (n, h, w, 1)) * (r.uniform(size=(n, h, w, 1)) < 0.3)).astype(np.float32)
    return tuple(jax.device_put(a) for a in (rgb, gray, sparse, gt))


def _time_compiled(fn, args, runs: int) -> dict:
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(compiled(*args))  # warm-up
    t3 = time.perf_counter()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return {
        "lower_s": t1 - t0,
        "compile_s": t2 - t0,
        "first_call_s": t3 - t2,
        "median_ms": 1e3 * statistics.median(times),
        "min_ms": 1e3 * min(times),
        "max_ms": 1e3 * max(times),
        "runs": runs,
    }


def benchmark(args) -> dict:
    overrides = dict(bc=args.bc, dtype=args.dtype)
    if args.use_scan:
        overrides["use_scan"] = True
    config = preset(args.preset, **overrides)
    t0 = time.perf_counter()
    model = build_model(config, seed=args.seed)
    build_s = time.perf_counter() - t0
    rgb, gray, sparse, gt = make_batch(args.batch, args.height, args.width, args.seed)
    results = {
        "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
        "preset": args.preset,
        "batch": args.batch,
        "height": args.height,
        "width": args.width,
        "params": count_params(model),
        "build_s": build_s,
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "jax": jax.__version__,
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
    }

    model.eval()
    graphdef, state = nnx.split(model)

    @jax.jit
    def forward(state, rgb, gray, sparse):
        return nnx.merge(graphdef, state)(rgb, gray, sparse)["depth"]

    results["forward"] = _time_compiled(forward, (state, rgb, gray, sparse), args.runs)

    if args.train:
        model.train()
        graphdef, state = nnx.split(model)

        @jax.jit
        def train_step(state, rgb, gray, sparse, gt):
            m = nnx.merge(graphdef, state)

            def loss_fn(m):
                return ldcnet_loss(m(rgb, gray, sparse), gt)["total"]

            loss, grads = nnx.value_and_grad(loss_fn)(m)
            return loss, grads, nnx.state(m, nnx.BatchStat)

        results["train_step"] = _time_compiled(train_step, (state, rgb, gray, sparse, gt), args.runs)
    return results


def markdown(results: dict) -> str:
    n, h, w = results["batch"], results["height"], results["width"]
    cfg = results["config"]
    head = (
        f"LDCNet {results['preset']} bc={cfg['bc']} {n}x{h}x{w} {cfg['dtype']}, "
        f"{results['params']:,} params, {results['platform']} ({results['device']}), jax {results['jax']}"
    )
    lines = [
        head,
        "",
        "| step | compile (s) | median (ms) | min (ms) | images/s |",
        "|---|---:|---:|---:|---:|",
    ]
    for key, label in (("forward", "forward (eval)"), ("train_step", "train step (value_and_grad)")):
        if key in results:
            r = results[key]
            lines.append(
                f"| {label} | {r['compile_s']:.1f} | {r['median_ms']:.1f} | {r['min_ms']:.1f} | "
                f"{1e3 * n / r['median_ms']:.2f} |"
            )
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="official", choices=sorted(PRESETS))
    parser.add_argument("--bc", type=int, default=16)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--train", action="store_true", help="also time the train step")
    parser.add_argument("--use-scan", action="store_true", help="enhancer stages under lax.scan")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    results = benchmark(args)
    print(markdown(results))
    write_results(args.out, results)


if __name__ == "__main__":
    main()
