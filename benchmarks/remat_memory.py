"""What rematerialisation does to the compiled train step's memory on this backend (issue #10).

    python benchmarks/remat_memory.py [--height 128 --width 256 --bc 8] [--out results.json]

Compiles (does not run) two programs and prints XLA's own accounting of each
(``compiled.memory_analysis()``: temporaries, the working memory of one call)
and how many convolutions the optimised program holds:

- a chain of 10 layers (3x3 conv, 32 -> 32 channels, batch-norm-style
  normalisation, ReLU) on 1 x 512 x 512, gradient of a sum of squares, with no
  checkpoint, each layer under ``jax.checkpoint``, the whole chain under one
  ``jax.checkpoint``, the whole chain with a policy that saves only the
  conv outputs (``checkpoint_name``), each layer under a hand-written
  recomputing ``custom_vjp`` whose backward only passes its inputs and the
  cotangent through ``lax.optimization_barrier``, and each layer under
  ``ldc_jax.models.remat.tied_remat``;
- LDCNet's real train step (``train_step.make_train_step``) with no remat,
  ``remat_impl="checkpoint"`` (the 22 segments under ``nnx.remat``) and
  ``remat_impl="tied"``.

With working rematerialisation the checkpointed variants need fewer
temporaries and hold more convolutions (the recomputed ones). On XLA:CPU
(jax 0.10) only ``tied_remat`` does: for every other form the compiler merges
the recomputation back into the forward pass.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections
import optax
from jax import lax
from jax.ad_checkpoint import checkpoint_name

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import write_results  # noqa: E402
from ldc_jax.models import functional
from ldc_jax.models.ldcnet import LDCNetConfig  # noqa: E402
from ldc_jax.models.remat import tied_remat  # noqa: E402
from ldc_jax.train import step as ts  # noqa: E402
from ldc_jax.train.compiler import parse_compiler_options  # noqa: E402


def _layer(w: jax.Array, x: jax.Array) -> jax.Array:
    y = lax.conv_general_dilated(x, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    y = checkpoint_name(y, "conv")
    mean, var = y.mean((0, 1, 2)), y.var((0, 1, 2))
    return jax.nn.relu((y - mean) * lax.rsqrt(var + 1e-5))


def _barrier_remat(f):
    """Recompute ``f`` in the backward, ordered after the cotangent only by an optimisation barrier."""

    @jax.custom_vjp
    def g(w, x):
        return f(w, x)

    def fwd(w, x):
        return f(w, x), (w, x)

    def bwd(res, ct):
        (w, x), ct = lax.optimization_barrier((res, ct))
        return jax.vjp(f, w, x)[1](ct)

    g.defvjp(fwd, bwd)
    return g


def _chain(layer):
    def net(ws, x):
        for w in ws:
            x = layer(w, x)
        return jnp.sum(x**2)

    return net


def _summary(compiled) -> dict:
    text = compiled.as_text()
    return {
        "temp_mib": compiled.memory_analysis().temp_size_in_bytes / 2**20,
        "convolutions": len(re.findall(r"\bconvolution\(", text)),
    }


def chain_rows() -> dict[str, dict]:
    ws = [jax.ShapeDtypeStruct((3, 3, 32, 32), jnp.float32)] * 10
    x = jax.ShapeDtypeStruct((1, 512, 512, 32), jnp.float32)
    names = jax.checkpoint_policies.save_only_these_names("conv")
    variants = {
        "no checkpoint": _chain(_layer),
        "each layer checkpointed": _chain(jax.checkpoint(_layer)),
        "whole chain checkpointed": jax.checkpoint(_chain(_layer)),
        "whole chain, save conv outputs only": jax.checkpoint(_chain(_layer), policy=names),
        "each layer: custom_vjp recompute behind an optimization_barrier": _chain(_barrier_remat(_layer)),
        "each layer: tied_remat": _chain(tied_remat(_layer)),
    }
    return {k: _summary(jax.jit(jax.grad(f)).lower(ws, x).compile()) for k, f in variants.items()}


def ldcnet_rows(
    height: int, width: int, bc: int, conv_impl: str = "xla", compiler_options: str = "",
    impls: tuple[str, ...] = ("none", "checkpoint", "tied"),
) -> dict[str, dict]:
    cfg = LDCNetConfig(bc=bc, conv_impl=conv_impl)
    graphdef, params, stats = functional.split_model(functional.abstract_model(cfg), train=True)
    tx = optax.adam(1e-3)
    loss_cfg = ml_collections.ConfigDict(dict(reduction="valid", alpha=0.15, beta=0.3, ycbcr_mode="true"))
    state = jax.eval_shape(lambda: ts.create_train_state(params, stats, tx))
    batch = {
        k: jax.ShapeDtypeStruct((1, height, width, c), jnp.float32)
        for k, c in (("rgb", 3), ("gray", 1), ("sparse", 1), ("gt", 1))
    }
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    rows = {}
    options = parse_compiler_options(compiler_options) or None
    for impl in impls:
        remat = impl != "none"
        step = jax.jit(
            ts.make_train_step(graphdef, tx, loss_cfg, remat=remat, remat_impl=impl if remat else "tied"),
            donate_argnums=0, compiler_options=options,
        )
        name = f"LDCNet train step, remat_impl={impl}" if remat else "LDCNet train step, no remat"
        rows[name] = _summary(step.lower(state, batch, key).compile())
        print(f"[remat_memory] {name}: {rows[name]['temp_mib']:.0f} MiB", flush=True)
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--bc", type=int, default=8)
    p.add_argument("--conv-impl", default="xla", help="LDCNet's model.conv_impl")
    p.add_argument("--compiler-options", default="", help='XLA options for the step, "name=value,..."')
    p.add_argument("--impls", default="none,checkpoint,tied", help="LDCNet rows: none, checkpoint, tied")
    p.add_argument("--no-chain", action="store_true", help="only the LDCNet rows")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    a = p.parse_args(argv)
    rows = {} if a.no_chain else chain_rows()
    rows.update(ldcnet_rows(a.height, a.width, a.bc, a.conv_impl, a.compiler_options, tuple(a.impls.split(","))))
    print(f"backend {jax.default_backend()}, jax {jax.__version__}; LDCNet bc={a.bc} at 1 x {a.height} x {a.width}, "
          f"conv_impl={a.conv_impl}, compiler options {a.compiler_options or 'none'}\n")
    print("| program | XLA temporaries (MiB) | convolutions in the compiled program |")
    print("|---|---:|---:|")
    for name, r in rows.items():
        print(f"| {name} | {r['temp_mib']:.0f} | {r['convolutions']} |")
    write_results(a.out, dict(args=vars(a), backend=jax.default_backend(), jax=jax.__version__, rows=rows))


if __name__ == "__main__":
    main()
