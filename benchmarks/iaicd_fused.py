"""IAICD (released form): the fused operator against the released nine-shift formulation.

    python benchmarks/iaicd_fused.py [--channels 64] [--height 320] [--width 640] [--out iaicd.json]

Both compute n = conv3x3(x, W); n - theta * sum_k s_k conv1x1(shift_k(n), sum(W)).
The released code runs nine 1x1 convolutions of shifted copies; ldc_jax.ops.iaicd
weights the shifts first and runs one. Prints a markdown table (median of
``--repeats`` runs, forward and forward+backward) and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp

from ldc_jax import ops


def nine_shift(x, w, gates, theta):
    n = ops.conv2d(x, w)
    kd = ops.window_sum(w)
    padded = jnp.pad(n, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
    h, wd = n.shape[1:3]
    diff = jnp.zeros_like(n)
    for k, (dy, dx) in enumerate(ops.NEIGHBOUR_OFFSETS):
        shifted = padded[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + wd]
        diff = diff + gates[:, k, None, None, None] * ops.conv2d(shifted, kd)
    return n - theta * diff


def fused(x, w, gates, theta):
    return ops.iaicd(x, w, gates, theta, centre_on="output")


def _time(fn, *args, repeats: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, statistics.median(runs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--channels", type=int, default=64)
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="iaicd_fused.json")
    a = p.parse_args()
    k = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(k[0], (a.batch, a.height, a.width, a.channels))
    w = jax.random.normal(k[1], (3, 3, a.channels, a.channels)) * 0.05
    gates = ops.normalise_affinity(jax.random.normal(k[2], (a.batch, 9)))
    theta = jnp.float32(0.5)

    rows = []
    for name, fn in (("nine 1x1 convs (released)", nine_shift), ("fused (ldc_jax.ops.iaicd)", fused)):
        fwd = jax.jit(fn)
        bwd = jax.jit(jax.grad(lambda x, w, g, t, fn=fn: jnp.sum(fn(x, w, g, t) ** 2), argnums=(0, 1, 2, 3)))
        c_f, t_f = _time(fwd, x, w, gates, theta, repeats=a.repeats)
        c_b, t_b = _time(bwd, x, w, gates, theta, repeats=a.repeats)
        rows.append(dict(form=name, forward_ms=1e3 * t_f, fwd_bwd_ms=1e3 * t_b, compile_s=c_f + c_b))
    err = float(jnp.max(jnp.abs(nine_shift(x, w, gates, theta) - fused(x, w, gates, theta))))

    device = f"{jax.devices()[0].device_kind} ({platform.processor() or platform.machine()}, {jax.device_count()} device)"
    print(f"IAICD, {a.batch} x {a.height} x {a.width} x {a.channels}, float32, {device}; max |diff| {err:.2e}\n")
    print("| form | forward ms | forward+backward ms | compile s |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['form']} | {r['forward_ms']:.1f} | {r['fwd_bwd_ms']:.1f} | {r['compile_s']:.1f} |")
    with open(a.out, "w") as f:
        json.dump(dict(args=vars(a), device=device, max_abs_diff=err, rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
