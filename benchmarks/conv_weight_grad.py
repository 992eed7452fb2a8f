"""XLA's own convolution weight gradient against ``conv2d_fast_wgrad``'s (issue #10).

    python benchmarks/conv_weight_grad.py [--runs 5] [--dtype float32] [--cases 3x3-64,1x1-64]
        [--chunk-bytes N] [--torch] [--transposed] [--out results.json]

For every case (one convolution, NHWC x HWIO) four jitted functions are timed:

- ``xla wgrad``: ``jax.vjp`` of XLA's convolution (``xla_conv2d``: ``ops.conv2d``'s
  padding, always ``lax.conv_general_dilated``) with respect to the kernel only;
- ``fast wgrad``: the same for ``conv2d_fast_wgrad`` (its unused input
  gradient is dead code under ``jit``; 1x1 kernels are a ``dot_general`` there,
  as in ``ops.conv2d``);
- ``xla step`` / ``fast step``: forward plus both gradients (``jax.vjp`` in x
  and w, then the pullback), i.e. what a training step spends on the layer.

Each is compiled first, called once to warm up, then the four are called in
turn ``--runs`` times (interleaved, so that load from other processes falls on
all of them alike); median and min of the wall times, each ended by
``block_until_ready``. FLOPs: 2 per multiply-add; a weight gradient is
``2 N Ho Wo kh kw C_in C_out``, as is the forward and the input gradient, so a
step counts three times that. The two weight gradients are compared (max
relative difference) as a check that the timed code computes the same thing. The
last column is the form ``conv_impl="auto"`` picks for the case on this backend
(``ldc_jax.ops.conv_select``). ``--transposed`` also times ``TRANSPOSED_CASES``:
the pullback of a stride-2 ``conv_transpose2d_fast_wgrad`` with XLA's kernel
gradient and with the blocked one.

``--torch`` (float32 only; needs PyTorch) also times, in the same interleaved
loop, our forward (``fast fwd``) and input gradient (``fast dx``, JAX's own)
and PyTorch's ``F.conv2d``, ``torch.nn.grad.conv2d_input`` /
``conv2d_weight`` (the kernels autograd calls) and a forward plus both
gradients through autograd, on the same values in NCHW with the same padding
(``k // 2``); PyTorch's kernel gradient is compared with ours too. This is
where a training step's convolutions stand against the released code's
framework, part by part.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import (  # noqa: E402
    cpu_description,
    cpu_words,
    interleaved_medians,
    max_rel_diff,
    write_results,
)
from ldc_jax import ops  # noqa: E402
from ldc_jax.ops import conv_vjp  # noqa: E402
from ldc_jax.ops.conv_fast import conv_transpose2d_fast_wgrad  # noqa: E402
from ldc_jax.ops.conv_select import conv_macs, select_conv_impl, select_transpose_wgrad  # noqa: E402
from ldc_jax.ops.conv_vjp import conv2d_fast_wgrad  # noqa: E402

# name: (batch, height, width, C_in, C_out, kernel, stride)
CASES = {
    "3x3-64": (1, 320, 640, 64, 64, 3, 1),
    "3x3-128": (1, 160, 320, 128, 128, 3, 1),
    "3x3-16": (1, 320, 640, 16, 16, 3, 1),
    "3x3-256-small": (1, 40, 80, 256, 256, 3, 1),
    "3x3-64-s2": (1, 320, 640, 64, 128, 3, 2),
    "5x5-64": (1, 160, 320, 64, 64, 5, 1),
    "1x1-64": (1, 320, 640, 64, 64, 1, 1),
    "1x1-64-s2": (1, 320, 640, 64, 128, 1, 2),
    # Full-resolution layers of LDCNet bc=16: the refine block and the last
    # decoder steps (32 channels), conv_img (5x5, 3 -> 32), the enhancer (3 channels).
    "3x3-32": (1, 320, 640, 32, 32, 3, 1),
    "5x5-3-32": (1, 320, 640, 3, 32, 5, 1),
    "3x3-3": (1, 320, 640, 3, 3, 3, 1),
    # The demo's layers (bc=4, 4 x 64 x 128 crops) and one between: where the two forms
    # cross over (ldc_jax.ops.conv_select's thresholds).
    "demo-3x3-16": (4, 64, 128, 16, 16, 3, 1),
    "demo-3x3-32": (4, 32, 64, 32, 32, 3, 1),
    "demo-3x3-64": (4, 16, 32, 64, 64, 3, 1),
    "demo-3x3-64-small": (4, 8, 16, 64, 64, 3, 1),
    "demo-3x3-16-s2": (4, 64, 128, 16, 32, 3, 2),
    "demo-5x5-3-8": (4, 64, 128, 3, 8, 5, 1),
    "mid-3x3-32": (1, 128, 256, 32, 32, 3, 1),
}

# Transposed convolutions (3x3, stride 2, as LDCNet's decoders), (batch, height, width,
# C_in, C_out) of the input: the demo's four and the full-size four.
TRANSPOSED_CASES = {
    "t-demo-64-64-small": (4, 8, 16, 64, 64),
    "t-demo-64-64": (4, 16, 32, 64, 64),
    "t-demo-64-32": (4, 32, 64, 64, 32),
    "t-demo-32-16": (4, 32, 64, 32, 16),
    "t-256-256-small": (1, 20, 40, 256, 256),
    "t-256-256": (1, 40, 80, 256, 256),
    "t-256-128": (1, 80, 160, 256, 128),
    "t-128-64": (1, 160, 320, 128, 64),
}

FUNCTIONS = ("xla_wgrad", "fast_wgrad", "xla_step", "fast_step")


def xla_conv2d(x: jax.Array, w: jax.Array, *, stride: int) -> jax.Array:
    """``ops.conv2d(x, w, stride=stride)`` (SAME, centred) as XLA's convolution for every kernel size."""
    pads = [((k - 1) // 2, (k - 1) // 2) for k in w.shape[:2]]
    return jax.lax.conv_general_dilated(x, w, (stride, stride), pads, dimension_numbers=("NHWC", "HWIO", "NHWC"))


def _functions(stride: int):
    def wgrad(conv):
        def f(x, w, g):
            return jax.vjp(lambda w: conv(x, w, stride=stride), w)[1](g)[0]

        return jax.jit(f)

    def step(conv):
        def f(x, w, g):
            y, pullback = jax.vjp(lambda x, w: conv(x, w, stride=stride), x, w)
            return (y, *pullback(g))

        return jax.jit(f)

    return {
        "xla_wgrad": wgrad(xla_conv2d),
        "fast_wgrad": wgrad(conv2d_fast_wgrad),
        "xla_step": step(xla_conv2d),
        "fast_step": step(conv2d_fast_wgrad),
    }


def _torch_functions(x: np.ndarray, kern: np.ndarray, g: np.ndarray, stride: int) -> dict:
    """PyTorch's forward, input gradient, kernel gradient and autograd step of the same
    convolution (NCHW / OIHW copies of the NHWC / HWIO arrays), each a no-argument call."""
    import torch
    import torch.nn.functional as F

    xt = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
    wt = torch.from_numpy(np.ascontiguousarray(kern.transpose(3, 2, 0, 1)))
    gt = torch.from_numpy(np.ascontiguousarray(g.transpose(0, 3, 1, 2)))
    pad = kern.shape[0] // 2

    def fwd():
        with torch.no_grad():
            return F.conv2d(xt, wt, stride=stride, padding=pad)

    def dx():
        return torch.nn.grad.conv2d_input(xt.shape, wt, gt, stride=stride, padding=pad)

    def wgrad():
        return torch.nn.grad.conv2d_weight(xt, wt.shape, gt, stride=stride, padding=pad)

    def step():
        xr, wr = xt.detach().requires_grad_(), wt.detach().requires_grad_()
        F.conv2d(xr, wr, stride=stride, padding=pad).backward(gt)
        return xr.grad, wr.grad

    return {"torch_fwd": fwd, "torch_dx": dx, "torch_wgrad": wgrad, "torch_step": step}


def run_case(name: str, spec, dtype, runs: int, seed: int = 0, with_torch: bool = False) -> dict:
    n, h, w, cin, cout, k, stride = spec
    r = np.random.default_rng(seed)
    x = jnp.asarray(r.standard_normal((n, h, w, cin)), dtype)
    kern = jnp.asarray(r.standard_normal((k, k, cin, cout)) / np.sqrt(k * k * cin), jnp.float32)
    y_shape = jax.eval_shape(lambda x, k: ops.conv2d(x, k, stride=stride), x, kern).shape
    g = jnp.asarray(r.standard_normal(y_shape), dtype)
    _, ho, wo, _ = y_shape
    flops = 2 * n * ho * wo * k * k * cin * cout

    functions = _functions(stride)
    if with_torch:
        functions["fast_fwd"] = jax.jit(lambda x, w, g: conv2d_fast_wgrad(x, w, stride=stride))
        functions["fast_dx"] = jax.jit(
            lambda x, w, g: jax.vjp(lambda x: conv2d_fast_wgrad(x, w, stride=stride), x)[1](g)[0])
    compiled, compile_s = {}, {}
    for key, fn in functions.items():
        t0 = time.perf_counter()
        compiled[key] = fn.lower(x, kern, g).compile()
        compile_s[key] = time.perf_counter() - t0
    calls = {key: (lambda c=c: jax.block_until_ready(c(x, kern, g))) for key, c in compiled.items()}
    if with_torch:
        calls.update(_torch_functions(np.asarray(x), np.asarray(kern), np.asarray(g), stride))
    outs = {key: call() for key, call in calls.items()}  # warm-up
    wgrad_rel_diff = max_rel_diff(outs["fast_wgrad"], outs["xla_wgrad"])
    timed = interleaved_medians(calls, runs)

    result = {
        "name": name,
        "shape": {"batch": n, "height": h, "width": w, "c_in": cin, "c_out": cout,
                  "kernel": k, "stride": stride, "out_height": ho, "out_width": wo},
        "wgrad_gflop": flops / 1e9,
        "wgrad_max_rel_diff": wgrad_rel_diff,
        "macs": conv_macs(x.shape, kern.shape, stride),
        "auto": select_conv_impl(x.shape, kern.shape, stride),
    }
    if with_torch:
        result["torch_wgrad_max_rel_diff"] = max_rel_diff(
            outs["torch_wgrad"].numpy().transpose(2, 3, 1, 0), outs["xla_wgrad"])
        result["torch_max_rel_diff"] = {
            part: max_rel_diff(outs[f"torch_{part}"].numpy().transpose(0, 2, 3, 1), outs[f"fast_{part}"])
            for part in ("fwd", "dx")
        }
        result["torch_max_rel_diff"]["wgrad"] = result["torch_wgrad_max_rel_diff"]
    for key in calls:
        med_ms = timed[key]["median_ms"]
        key_flops = 3 * flops if key.endswith("step") else flops
        result[key] = {
            "compile_s": compile_s.get(key),
            "median_ms": med_ms,
            "min_ms": timed[key]["min_ms"],
            "gflops": key_flops / med_ms / 1e6,
            "runs": runs,
        }
    result["wgrad_speedup"] = result["xla_wgrad"]["median_ms"] / result["fast_wgrad"]["median_ms"]
    result["step_speedup"] = result["xla_step"]["median_ms"] / result["fast_step"]["median_ms"]
    if with_torch:
        result["torch_over_fast"] = {
            part: result[f"torch_{part}"]["median_ms"] / result[f"fast_{part}"]["median_ms"]
            for part in ("fwd", "dx", "wgrad", "step")
        }
    return result


def run_transposed_case(name: str, spec, dtype, runs: int, seed: int = 0) -> dict:
    """Input and kernel gradients (``jax.vjp``'s pullback) of one ``ConvTranspose``-style
    convolution, its kernel gradient as XLA's (``wgrad="xla"``) and as blocked products."""
    n, h, w, cin, cout = spec
    r = np.random.default_rng(seed)
    x = jnp.asarray(r.standard_normal((n, h, w, cin)), dtype)
    kern = jnp.asarray(r.standard_normal((3, 3, cin, cout)) / np.sqrt(9 * cin), jnp.float32)
    g = jnp.asarray(r.standard_normal((n, 2 * h, 2 * w, cout)), dtype)
    calls, outs = {}, {}
    for form in ("xla", "blocked"):
        f = jax.jit(lambda x, k, g, form=form: jax.vjp(
            lambda x, k: conv_transpose2d_fast_wgrad(x, k, wgrad=form), x, k)[1](g))
        compiled = f.lower(x, kern, g).compile()
        calls[form] = lambda c=compiled: jax.block_until_ready(c(x, kern, g))
        outs[form] = calls[form]()
    timed = interleaved_medians(calls, runs)
    return {
        "name": name,
        "shape": {"batch": n, "height": h, "width": w, "c_in": cin, "c_out": cout},
        "xla_ms": timed["xla"]["median_ms"],
        "blocked_ms": timed["blocked"]["median_ms"],
        "speedup": timed["xla"]["median_ms"] / timed["blocked"]["median_ms"],
        "wgrad_max_rel_diff": max_rel_diff(outs["blocked"][1], outs["xla"][1]),
        "auto": select_transpose_wgrad(x.shape, kern.shape),
    }


def benchmark(args) -> dict:
    if args.chunk_bytes is not None:
        conv_vjp._CHUNK_BYTES = args.chunk_bytes
    names = list(CASES) if args.cases is None else args.cases.split(",")
    unknown = [c for c in names if c not in CASES]
    if unknown:
        raise SystemExit(f"unknown cases {unknown}; choose from {sorted(CASES)}")
    if args.torch and args.dtype != "float32":
        raise SystemExit("--torch compares float32 only")
    results = {
        "dtype": args.dtype,
        "runs": args.runs,
        "chunk_bytes": conv_vjp._CHUNK_BYTES,
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "jax": jax.__version__,
        "host": platform.node(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        **cpu_description(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "loadavg_start": os.getloadavg(),
        "torch": None,
        "cases": [],
    }
    if args.torch:
        import torch

        results["torch"] = {"version": torch.__version__, "threads": torch.get_num_threads()}
    for name in names:
        case = run_case(name, CASES[name], jnp.dtype(args.dtype), args.runs, args.seed, with_torch=args.torch)
        results["cases"].append(case)
        print(f"  done {name}", file=sys.stderr, flush=True)
    if args.transposed:
        results["transposed"] = []
        for name, spec in TRANSPOSED_CASES.items():
            results["transposed"].append(run_transposed_case(name, spec, jnp.dtype(args.dtype), args.runs, args.seed))
            print(f"  done {name}", file=sys.stderr, flush=True)
    results["loadavg_end"] = os.getloadavg()
    return results


def markdown(results: dict) -> str:
    lines = [
        f"conv weight gradient, {results['dtype']}, {results['platform']} ({results['device']}, "
        f"{cpu_words(results)}), jax {results['jax']}, median of {results['runs']} runs, "
        f"load average {results['loadavg_start'][0]:.1f} -> {results['loadavg_end'][0]:.1f}",
        "",
        "| case | N H W | Cin->Cout | k | s | xla wgrad ms (GF/s) | fast wgrad ms (GF/s) | "
        "wgrad speedup | xla step ms | fast step ms | step speedup | max rel diff | auto |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for c in results["cases"]:
        s = c["shape"]
        lines.append(
            f"| {c['name']} | {s['batch']} {s['height']} {s['width']} | "
            f"{s['c_in']}->{s['c_out']} | {s['kernel']} | {s['stride']} | "
            f"{c['xla_wgrad']['median_ms']:.1f} ({c['xla_wgrad']['gflops']:.0f}) | "
            f"{c['fast_wgrad']['median_ms']:.1f} ({c['fast_wgrad']['gflops']:.0f}) | "
            f"{c['wgrad_speedup']:.2f}x | {c['xla_step']['median_ms']:.1f} | "
            f"{c['fast_step']['median_ms']:.1f} | {c['step_speedup']:.2f}x | "
            f"{c['wgrad_max_rel_diff']:.1e} | {c.get('auto', '-')} |"
        )
    if results.get("transposed"):
        lines += [
            "",
            "Transposed convolutions (3x3, stride 2): input and kernel gradients, the kernel "
            "gradient as XLA's or blocked",
            "",
            "| case | N H W | Cin->Cout | xla ms | blocked ms | speedup | max rel diff | auto |",
            "|---|---|---|---:|---:|---:|---:|---|",
        ]
        for c in results["transposed"]:
            s = c["shape"]
            lines.append(
                f"| {c['name']} | {s['batch']} {s['height']} {s['width']} | {s['c_in']}->{s['c_out']} | "
                f"{c['xla_ms']:.2f} | {c['blocked_ms']:.2f} | {c['speedup']:.2f}x | "
                f"{c['wgrad_max_rel_diff']:.1e} | {c['auto']} |"
            )
    if results.get("torch"):
        t = results["torch"]
        lines += [
            "",
            f"Against PyTorch {t['version']} ({t['threads']} threads), same values: median ms "
            "(ratio = PyTorch / ours, > 1: ours faster); ours is conv2d_fast_wgrad",
            "",
            "| case | fwd ours / torch | dx ours / torch | wgrad ours / torch | step ours / torch | "
            "ratios fwd, dx, wgrad, step | torch wgrad max rel diff |",
            "|---|---:|---:|---:|---:|---|---:|",
        ]
        for c in results["cases"]:
            cells = [f"{c[f'fast_{p}']['median_ms']:.1f} / {c[f'torch_{p}']['median_ms']:.1f}"
                     for p in ("fwd", "dx", "wgrad", "step")]
            ratios = ", ".join(f"{c['torch_over_fast'][p]:.2f}" for p in ("fwd", "dx", "wgrad", "step"))
            lines.append(f"| {c['name']} | {' | '.join(cells)} | {ratios} | {c['torch_wgrad_max_rel_diff']:.1e} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
    parser.add_argument(
        "--cases", default=None, help=f"comma-separated subset of {','.join(CASES)}"
    )
    parser.add_argument("--chunk-bytes", type=int, default=None,
                        help="override conv_vjp._CHUNK_BYTES (size of one im2col block)")
    parser.add_argument("--torch", action="store_true",
                        help="also time PyTorch's forward, input and kernel gradients of the same convolutions")
    parser.add_argument("--transposed", action="store_true",
                        help="also time the transposed convolutions' kernel gradients (TRANSPOSED_CASES)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    results = benchmark(args)
    print(markdown(results))
    write_results(args.out, results)


if __name__ == "__main__":
    main()
