"""IAICD's centre aggregation: one image's function (``ops.neighbour_centre_one``) vmapped
over the batch, against the same sum written over the batch axis (``ops.neighbour_centre``,
the library's, kept for its faster forward).

    python benchmarks/iaicd_vmap.py [--batch 4] [--height 160] [--width 288] [--channels 64]
        [--runs 10] [--out results.json]

For the per-image affinity (N, 9) (the released gates) and the per-pixel one
(N, H, W, 9) (the paper's M), times the forward and the forward plus backward (the
gradient with respect to both inputs) of each form, jitted, interleaved, and reports
the median milliseconds and the largest difference between the forms' values.
Prints a markdown table; ``--out`` also writes JSON.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, interleaved_medians, write_results  # noqa: E402
from ldc_jax.ops.iaicd import neighbour_centre, neighbour_centre_one  # noqa: E402


def neighbour_centre_vmapped(x: jax.Array, affinity: jax.Array) -> jax.Array:
    """``ops.neighbour_centre_one`` (one image) vmapped over the batch."""
    return jax.vmap(neighbour_centre_one)(x, affinity)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--height", type=int, default=160)
    ap.add_argument("--width", type=int, default=288)
    ap.add_argument("--channels", type=int, default=64)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    n, h, w, c = args.batch, args.height, args.width, args.channels
    kx, ka, kp = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(kx, (n, h, w, c))
    affinities = {"per image (N, 9)": jax.random.normal(ka, (n, 9)),
                  "per pixel (N, H, W, 9)": jax.random.normal(kp, (n, h, w, 9))}
    rows = []
    for kind, a in affinities.items():
        forms = {"vmap": neighbour_centre_vmapped, "batched": neighbour_centre}
        fwd = {name: jax.jit(f) for name, f in forms.items()}
        bwd = {name: jax.jit(jax.grad(lambda x, a, f=f: jnp.sum(jnp.sin(f(x, a))), argnums=(0, 1)))
               for name, f in forms.items()}
        diff = float(jnp.max(jnp.abs(fwd["vmap"](x, a) - fwd["batched"](x, a))))
        calls = {f"{name} {part}": (lambda fn=fn: jax.block_until_ready(fn(x, a)))
                 for part, fns in (("forward", fwd), ("backward", bwd)) for name, fn in fns.items()}
        t = interleaved_medians(calls, args.runs)
        rows.append({"affinity": kind, "max_abs_diff": diff,
                     **{name: r["median_ms"] for name, r in t.items()}})
    cpu = cpu_description()
    print(f"IAICD centre, {n} x {h} x {w} x {c}, {cpu['cpu_model']} ({cpu['cpu_vector_isa']}), "
          f"median of {args.runs}\n")
    print("| affinity | vmap fwd ms | batched fwd ms | vmap fwd+bwd ms | batched fwd+bwd ms | max diff |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['affinity']} | {r['vmap forward']:.1f} | {r['batched forward']:.1f} "
              f"| {r['vmap backward']:.1f} | {r['batched backward']:.1f} | {r['max_abs_diff']:.1e} |")
    write_results(args.out, {"meta": {**cpu, "shape": [n, h, w, c], "runs": args.runs}, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
