"""Training-mode batch norm + ReLU, forward and backward: the hand-written VJP
(``ldc_jax.ops.batch_norm_train``) against JAX's autodiff of the same forward.

    python benchmarks/batch_norm.py [--bc 16] [--height 320] [--width 640] [--batch 1]
        [--repeats 7] [--out results.json]

The shapes are those of every BatchNorm in LDCNet's training forward at that
size (found by tracing the model with ``jax.eval_shape``). Each distinct
shape is timed once per formulation (median of ``--repeats`` jitted calls of
``grad`` of ``sum(relu(bn(x)) * w)`` with respect to x, scale and bias); the
table weights it by how many layers have it, so the last row estimates the
step time spent in batch norm.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import write_results  # noqa: E402
from ldc_jax.models import layers  # noqa: E402
from ldc_jax.models.ldcnet import LDCNet, preset  # noqa: E402
from ldc_jax.ops import batch_norm as bn  # noqa: E402

FORMULATIONS = {
    "autodiff": lambda x, s, b: bn._batch_norm_autodiff(x, s, b, 1e-5, None)[0],
    "custom_vjp": lambda x, s, b: bn.batch_norm_train(x, s, b, 1e-5)[0],
}


def model_bn_shapes(bc: int, batch: int, height: int, width: int) -> collections.Counter:
    """How many of LDCNet's BatchNorm layers see each (N, H, W, C) input in training."""
    shapes: collections.Counter = collections.Counter()
    original = layers.batch_norm_train

    def recording(x, *args, **kwargs):
        shapes[tuple(x.shape)] += 1
        return original(x, *args, **kwargs)

    model = LDCNet(preset("official", bc=bc), rngs=nnx.Rngs(0))
    model.train()
    graphdef, state = nnx.split(model)
    inputs = [jax.ShapeDtypeStruct((batch, height, width, c), jnp.float32) for c in (3, 1, 1)]
    layers.batch_norm_train = recording
    try:
        jax.eval_shape(lambda st, *a: nnx.merge(graphdef, st)(*a)["depth"], state, *inputs)
    finally:
        layers.batch_norm_train = original
    return shapes


def time_formulation(fn, shape: tuple[int, ...], repeats: int) -> float:
    """Median seconds of one jitted forward+backward of relu(bn(x)) at ``shape``."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.standard_normal(shape) * 2 + 0.5, jnp.float32)
    w = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    c = shape[-1]
    scale, bias = jnp.linspace(0.5, 1.5, c), jnp.linspace(-0.5, 0.5, c)
    grad = jax.jit(jax.grad(lambda x, s, b: jnp.sum(jax.nn.relu(fn(x, s, b)) * w), argnums=(0, 1, 2)))
    jax.block_until_ready(grad(x, scale, bias))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(grad(x, scale, bias))
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bc", type=int, default=16)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)

    shapes = model_bn_shapes(args.bc, args.batch, args.height, args.width)
    rows = []
    for shape, count in sorted(shapes.items(), key=lambda kv: -np.prod(kv[0])):
        row = {"shape": list(shape), "layers": count}
        for name, fn in FORMULATIONS.items():
            row[f"{name}_ms"] = 1e3 * time_formulation(fn, shape, args.repeats)
        rows.append(row)

    print(
        f"BatchNorm+ReLU forward+backward, LDCNet bc={args.bc} {args.batch}x{args.height}x{args.width} float32, "
        f"{jax.default_backend()} ({os.cpu_count()} CPUs), jax {jax.__version__}"
    )
    print()
    print("| input (N,H,W,C) | layers | autodiff (ms) | custom VJP (ms) | speed-up |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {tuple(r['shape'])} | {r['layers']} | {r['autodiff_ms']:.2f} | {r['custom_vjp_ms']:.2f} | "
            f"{r['autodiff_ms'] / r['custom_vjp_ms']:.2f}x |"
        )
    totals = {name: sum(r[f"{name}_ms"] * r["layers"] for r in rows) for name in FORMULATIONS}
    print(
        f"| all {sum(shapes.values())} layers | | {totals['autodiff']:.0f} | {totals['custom_vjp']:.0f} | "
        f"{totals['autodiff'] / totals['custom_vjp']:.2f}x |"
    )
    write_results(
        args.out,
        {
            "bc": args.bc, "batch": args.batch, "height": args.height, "width": args.width,
            "rows": rows, "total_ms": totals, "jax": jax.__version__, "host": platform.node(),
            "cpu_count": os.cpu_count(),
        },
    )


if __name__ == "__main__":
    main()
