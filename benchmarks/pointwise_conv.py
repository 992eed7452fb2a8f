"""1x1 convolutions: XLA's convolution against the channel contraction ``ops.conv2d`` now uses.

    python benchmarks/pointwise_conv.py [--scale 1] [--runs 7] [--out benchmarks/results/pointwise_conv.json]

The 1x1 convolutions of the full-size LDCNet (bc=16, 320 x 640 input): the
IAICD differencing term and the position attention's value projection at
each fusion level, and the ResLayer shortcuts (stride 1 at 32 -> 64, stride 2
further down). Each is timed as ``lax.conv_general_dilated`` and as
``ldc_jax.ops.conv.pointwise_conv`` (a ``dot_general`` after a strided slice),
forward and forward+backward (``jax.vjp`` in the input and the kernel), after
checking that the two agree. ``--scale 2`` halves every spatial size. Every
function is compiled and run once, then all are called in turn ``--runs``
times (``common.interleaved_medians``); the table gives medians.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import interleaved_medians, max_rel_diff, write_results  # noqa: E402
from ldc_jax.ops.conv import pointwise_conv  # noqa: E402

# (what, input H, W, C_in, C_out, stride) in the full-size model.
CASES = (
    ("IAICD / attention value, level 1/1", 320, 640, 64, 64, 1),
    ("IAICD / attention value, level 1/2", 160, 320, 128, 128, 1),
    ("IAICD / attention value, level 1/4", 80, 160, 256, 256, 1),
    ("IAICD / attention value, level 1/8", 40, 80, 512, 512, 1),
    ("ResLayer 1 shortcut, 32 -> 64", 320, 640, 32, 64, 1),
    ("ResLayer 2 shortcut, stride 2, 64 -> 128", 320, 640, 64, 128, 2),
    ("ResLayer 3 shortcut, stride 2, 128 -> 256", 160, 320, 128, 256, 2),
)


def xla_conv(x: jax.Array, w: jax.Array, stride: int) -> jax.Array:
    return jax.lax.conv_general_dilated(x, w, (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))


def dot_conv(x: jax.Array, w: jax.Array, stride: int) -> jax.Array:
    return pointwise_conv(x, w, (stride, stride), "VALID")


def measure_case(case: tuple, scale: int, runs: int, seed: int) -> dict[str, Any]:
    what, h, w, cin, cout, stride = case
    h, w = h // scale, w // scale
    r = np.random.default_rng(seed)
    x = jnp.asarray(r.normal(size=(1, h, w, cin)), jnp.float32)
    k = jnp.asarray(r.normal(size=(1, 1, cin, cout)) / np.sqrt(cin), jnp.float32)
    g = jnp.asarray(r.normal(size=xla_conv(x, k, stride).shape), jnp.float32)
    forms = {"XLA convolution": xla_conv, "dot_general (ops.conv2d)": dot_conv}
    fns = {}
    for name, conv in forms.items():
        fns[name] = (
            jax.jit(lambda x, k, conv=conv: conv(x, k, stride)),
            jax.jit(lambda x, k, g, conv=conv: jax.vjp(lambda x, k: conv(x, k, stride), x, k)[1](g)),
        )
    (fa, ba), (fb, bb) = fns.values()
    agree = max(max_rel_diff(fb(x, k), fa(x, k)),
                *(max_rel_diff(b, a) for a, b in zip(ba(x, k, g), bb(x, k, g))))
    calls = {}
    for name, (fwd, bwd) in fns.items():
        calls[f"{name}/fwd"] = lambda fwd=fwd: jax.block_until_ready(fwd(x, k))
        calls[f"{name}/fwd_bwd"] = lambda fwd=fwd, bwd=bwd: jax.block_until_ready((fwd(x, k), bwd(x, k, g)))
    timed = interleaved_medians(calls, runs)
    return {
        "what": what, "input": [1, h, w, cin], "c_out": cout, "stride": stride, "max_rel_diff": agree,
        "forms": {name: {"fwd_ms": timed[f"{name}/fwd"]["median_ms"],
                         "fwd_bwd_ms": timed[f"{name}/fwd_bwd"]["median_ms"]} for name in forms},
    }


def markdown(results: dict[str, Any]) -> str:
    env = results["env"]
    lines = [
        f"1x1 convolutions of LDCNet (bc=16), float32, {env['device']} ({env['cpu_count']} CPUs), "
        f"median of {results['setting']['runs']}",
        "",
        "| convolution | input (N, H, W, C) -> C_out | XLA fwd ms | dot fwd ms | XLA fwd+bwd ms | dot fwd+bwd ms "
        "| speed-up fwd / fwd+bwd | max rel. diff |",
        "|---|---|---:|---:|---:|---:|---|---:|",
    ]
    for row in results["rows"]:
        xla, dot = row["forms"].values()
        lines.append(
            f"| {row['what']} | {tuple(row['input'])} -> {row['c_out']} | {xla['fwd_ms']:.1f} | {dot['fwd_ms']:.1f} | "
            f"{xla['fwd_bwd_ms']:.1f} | {dot['fwd_bwd_ms']:.1f} | {xla['fwd_ms'] / dot['fwd_ms']:.1f}x / "
            f"{xla['fwd_bwd_ms'] / dot['fwd_bwd_ms']:.1f}x | {row['max_rel_diff']:.1e} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=int, default=1, help="divide every spatial size by this")
    p.add_argument("--runs", type=int, default=7)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.scale < 1 or 320 % args.scale or 40 % args.scale:
        raise SystemExit(f"--scale must divide 40 (the smallest size), got {args.scale}")
    results: dict[str, Any] = {
        "setting": {"scale": args.scale, "runs": args.runs, "seed": args.seed},
        "env": {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
                "cpu_count": os.cpu_count(), "host": platform.node(), "jax": jax.__version__,
                "loadavg_start": os.getloadavg()},
        "rows": [measure_case(case, args.scale, args.runs, args.seed + i) for i, case in enumerate(CASES)],
    }
    results["env"]["loadavg_end"] = os.getloadavg()
    print(markdown(results))
    write_results(args.out, results)


if __name__ == "__main__":
    main()
