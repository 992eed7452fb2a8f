"""Position attention: pooling after the query/key 1x1 convolutions (released) or before (ldc_jax).

    python benchmarks/attention_pooling.py [--height 320 --width 640] [--bc 16] [--batch 1]
        [--conv-impl xla|fast_wgrad] [--runs 5] [--out benchmarks/results/attention_pooling.json]

The released PAM projects every pixel with the query and key 1x1 convolutions
and then averages the projections over width (query) and height (key).
``ldc_jax.models.fusion.PositionAttention`` averages first and projects the
h + w pooled pixels, which is the same affine map applied in the other order,
computes the sums over one spatial axis (the pooling, and the gradient of the
energy ``q * k``) with ``ldc_jax.ops.pooling``'s products with ones rather
than XLA's reductions, and takes the softmax over both spatial axes of the
(N, h, w, C) energy rather than over a (N, h*w, C) reshape. Three variants, to
separate the changes: the released order; pooling first with ``jnp.mean``, a
broadcasting product and the reshaped softmax; ``PositionAttention`` itself. For each of LDCNet's four fusion levels (1/1 ..
1/8 of the input, 4bc .. 32bc channels, at the given input size) each is timed
forward and forward+backward (gradients in the block's input and all of its
parameters, as in training) and compared with the released order; a markdown
table of medians. Every variant, the released order included, is also compared
with the released order computed in float64, by the error's norm relative to
the float64 result's norm over the whole gradient (``norm_rel_err_*``): the
float32 variants sum in different orders, so an element-wise or per-leaf
maximum is dominated by small entries and moves with the CPU's vector width. ``--conv-impl`` picks the 1x1 convolutions' function as
``LDCNetConfig.conv_impl`` does. Every function is compiled and run once, then
all are called in turn ``--runs`` times (``common.interleaved_medians``).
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
from flax import nnx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import interleaved_medians, max_rel_diff, norm_rel_err, write_results  # noqa: E402
from ldc_jax.models.fusion import PositionAttention  # noqa: E402

LEVELS = (1, 2, 4, 8)


def conv_then_pool(att: PositionAttention, f: jax.Array) -> jax.Array:
    """The released order: 1x1-project all h*w pixels, then pool (``jnp.mean``, broadcasting ``q * k``)."""
    q = jnp.mean(att.query(f), axis=2, keepdims=True)
    k = jnp.mean(att.key(f), axis=1, keepdims=True)
    return _attend(att, f, q * k)


def pool_then_conv_jnp(att: PositionAttention, f: jax.Array) -> jax.Array:
    """ldc_jax's order with the reductions XLA picks for ``jnp.mean`` and the product's gradient."""
    q = att.query(jnp.mean(f, axis=2, keepdims=True))
    k = att.key(jnp.mean(f, axis=1, keepdims=True))
    return _attend(att, f, q * k)


def _attend(att: PositionAttention, f: jax.Array, energy: jax.Array) -> jax.Array:
    n, h, w, c = f.shape
    attention = jax.nn.softmax(energy.reshape(n, h * w, c), axis=1).reshape(n, h, w, c)
    return att.gamma[...] * (att.value(f) * attention) + f


def pool_then_conv(att: PositionAttention, f: jax.Array) -> jax.Array:
    """``PositionAttention`` itself: pooled first, sums through ``ops.pooling``, 4-d softmax."""
    return att(f)


VARIANTS = {
    "released (conv, then pool)": conv_then_pool,
    "pool, then conv (jnp sums)": pool_then_conv_jnp,
    "ldc_jax (pool, then conv, ops.pooling sums, 4-d softmax)": pool_then_conv,
}


def _value_and_grad_fns(forward, att: PositionAttention, f: jax.Array, cot: jax.Array):
    graphdef, state = nnx.split(att)

    def value(state, f):
        return forward(nnx.merge(graphdef, state), f)

    def loss(state, f):
        return jnp.vdot(value(state, f), cot)

    return (jax.jit(value), jax.jit(jax.grad(loss, argnums=(0, 1)))), (state, f)


def _released_float64(att: PositionAttention, f: jax.Array, cot: jax.Array) -> tuple[np.ndarray, Any]:
    """The released order's value and gradients (state, input) in float64, as NumPy arrays."""
    graphdef, state = nnx.split(att)
    with jax.enable_x64(True):
        state64 = jax.tree.map(lambda a: jnp.asarray(np.asarray(a), jnp.float64), state)
        f64, cot64 = jnp.asarray(np.asarray(f), jnp.float64), jnp.asarray(np.asarray(cot), jnp.float64)

        def value(state, f):
            return conv_then_pool(nnx.merge(graphdef, state), f)

        y = value(state64, f64)
        g = jax.grad(lambda s, x: jnp.vdot(value(s, x), cot64), argnums=(0, 1))(state64, f64)
        return np.asarray(y), jax.tree.map(np.asarray, g)


def measure_level(level: int, args: argparse.Namespace) -> dict[str, Any]:
    """Every variant at one fusion level: its agreement with the released order, median times (ms)."""
    h, w, c = args.height // level, args.width // level, 4 * args.bc * level
    att = PositionAttention(c, rngs=nnx.Rngs(args.seed))
    att.set_attributes(conv_impl=args.conv_impl, raise_if_not_found=False)
    att.gamma[...] = jnp.full((1,), 0.5)  # non-zero, so the attention term counts
    r = np.random.default_rng(args.seed + level)
    f = jnp.asarray(r.normal(size=(args.batch, h, w, c)), jnp.float32)
    cot = jnp.asarray(r.normal(size=f.shape), jnp.float32)
    built = {name: _value_and_grad_fns(fn, att, f, cot) for name, fn in VARIANTS.items()}

    row: dict[str, Any] = {"level": level, "shape": [args.batch, h, w, c], "variants": {name: {} for name in built}}
    outputs = {name: (fwd(*call_args), fb(*call_args)) for name, ((fwd, fb), call_args) in built.items()}
    y_ref, g_ref = outputs[next(iter(VARIANTS))]
    for name, (y, g) in list(outputs.items())[1:]:
        row["variants"][name].update({
            "max_rel_diff_value": max_rel_diff(y, y_ref),
            "max_rel_diff_grad": max(max_rel_diff(a, b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g_ref))),
        })
    y64, g64 = _released_float64(att, f, cot)
    for name, (y, g) in outputs.items():
        row["variants"][name].update({
            "norm_rel_err_value": norm_rel_err(y, y64),
            "norm_rel_err_grad": norm_rel_err(jax.tree.leaves(g), jax.tree.leaves(g64)),
        })
    calls = {}
    for name, ((fwd, fb), call_args) in built.items():
        calls[f"{name}/fwd"] = lambda fwd=fwd, a=call_args: jax.block_until_ready(fwd(*a))
        calls[f"{name}/fwd_bwd"] = lambda fb=fb, a=call_args: jax.block_until_ready(fb(*a))
    timed = interleaved_medians(calls, args.runs)
    for name in built:
        row["variants"][name].update(fwd_median_ms=timed[f"{name}/fwd"]["median_ms"],
                                     fwd_bwd_median_ms=timed[f"{name}/fwd_bwd"]["median_ms"])
    return row


def markdown(results: dict[str, Any]) -> str:
    s = results["setting"]
    lines = [
        f"Position attention at LDCNet's fusion levels, input {s['batch']} x {s['height']} x {s['width']}, "
        f"bc={s['bc']}, float32, conv_impl={s['conv_impl']}, {results['env']['device']} ({results['env']['cpu_count']} CPUs); "
        f"median of {s['runs']}",
        "",
        "| level | block (N, h, w, C) | order | forward ms | fwd+bwd ms | max rel. diff (value, grads) "
        "| error vs float64 (value, grads) |",
        "|---|---|---|---:|---:|---|---|",
    ]
    for row in results["rows"]:
        for name, v in row["variants"].items():
            diff = f"{v['max_rel_diff_value']:.1e}, {v['max_rel_diff_grad']:.1e}" if "max_rel_diff_value" in v else "reference"
            err = f"{v['norm_rel_err_value']:.1e}, {v['norm_rel_err_grad']:.1e}"
            lines.append(f"| 1/{row['level']} | {tuple(row['shape'])} | {name} | {v['fwd_median_ms']:.1f} | "
                         f"{v['fwd_bwd_median_ms']:.1f} | {diff} | {err} |")
    total = {name: [sum(r["variants"][name][k] for r in results["rows"]) for k in ("fwd_median_ms", "fwd_bwd_median_ms")]
             for name in results["rows"][0]["variants"]}
    for name, (fwd, fb) in total.items():
        lines.append(f"| all | | {name} | {fwd:.1f} | {fb:.1f} | | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--bc", type=int, default=16)
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--conv-impl", default="xla", choices=["xla", "fast_wgrad"])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.height % 8 or args.width % 8:
        raise SystemExit(f"--height and --width must be multiples of 8 (the deepest level is 1/8), "
                         f"got {args.height} x {args.width}")
    results = {
        "setting": vars(args) | {"out": str(args.out) if args.out else None},
        "env": {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
                "cpu_count": os.cpu_count(), "host": platform.node(), "jax": jax.__version__,
                "loadavg_start": os.getloadavg()},
        "rows": [],
    }
    for level in LEVELS:
        results["rows"].append(measure_level(level, args))
        print(f"  level 1/{level} done", flush=True)
    results["env"]["loadavg_end"] = os.getloadavg()
    print(markdown(results))
    write_results(args.out, results)


if __name__ == "__main__":
    main()
