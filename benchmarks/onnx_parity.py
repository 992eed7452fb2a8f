r"""The depth completion converted to ONNX (jax2onnx), run by onnxruntime, against the JAX program, batch 1.

    PYTHONPATH=<repo> V/bin/python benchmarks/onnx_parity.py [--checkpoint DIR] [--sizes 64x128,320x640]
        [--bc 16] [--gate 0.5] [--runs 5] [--onnx-dir DIR] [--out benchmarks/results/onnx_parity.json]

For each size (HxW), ``ldc_jax.export.depth_function``'s function with the weights baked in,
``fn(rgb, gray, sparse) -> depth``, is converted by ``jax2onnx.to_onnx`` (opset 23, inputs
``rgb`` (1, H, W, 3), ``gray`` (1, H, W, 1), ``sparse`` (1, H, W, 1), output ``depth``
(1, H, W, 1), float32, metres) and run by onnxruntime's CPUExecutionProvider; ``jax.jit`` of
the same function runs on the same random inputs (``export_throughput.inputs``). Reported:
the max abs difference of the two depths (metres) beside the model's max depth for scale,
the ONNX graph's node count, the conversion's wall time (s, loading the checkpoint
included) and both programs' times (``interleaved_medians``, ms per call), written to
``--out`` as JSON with the versions and the CPU.

Without ``--checkpoint`` the model is a freshly initialised LDCNet of the default config
(``--bc``, saved by ``export_throughput.save_random_ldcnet``), whose two zero-initialised
scalars are then set to ``--gate``: ``PositionAttention.gamma`` (at 0 the attention, the
softmax below included, adds nothing to the depth, so a wrong conversion of it would not
show) and ``IAICDFusion.theta`` (at 0 the differencing centre term is off). ``--gate 0``
keeps the initialisation.

Separate venv. jax2onnx cannot be one of ldc_jax's extras: every release that converts this
model (0.13.1 .. 0.17.1) pins ``orbax-checkpoint<0.11.37`` while ldc_jax needs
``orbax-checkpoint>=0.12``, and 0.13.0 (no pin) mis-sizes the decoder's lhs-dilated
convolutions (ConvTranspose) so that onnxruntime refuses the model. Installed around the pin
with ``--no-deps`` (of jax2onnx's other requirements the conversion needs none that ldc_jax's
do not bring: equinox is imported only by example plugins, which jax2onnx then skips;
huggingface-hub, netron and orbax-export not at all), this worked (Python 3.11; pip
resolved jax 0.10.2, flax 0.12.8, orbax-checkpoint 0.12.13):

    python -m venv V
    V/bin/python -c 'import sys, tomllib; print(*tomllib.load(sys.stdin.buffer)["project"]["dependencies"], sep="\n")' \
        < <repo>/pyproject.toml > deps.txt
    V/bin/pip install -r deps.txt
    V/bin/pip install --no-deps jax2onnx==0.17.1 onnx==1.23.2 onnx-ir==1.2.0 onnxruntime==1.32.0 sympy
    V/bin/pip install "pytest>=8,<10"    # for tests/test_onnx_parity.py only

ldc_jax itself is not installed there; ``PYTHONPATH=<repo>`` imports this checkout's.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import platform
import sys
import tempfile
import time
import types
from collections.abc import Iterator
from importlib.metadata import version
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import jax2onnx
import numpy as np
import onnx
import onnxruntime as ort
from flax import nnx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, interleaved_medians, write_results  # noqa: E402
from benchmarks.export_throughput import inputs, parse_sizes, save_random_ldcnet  # noqa: E402
from ldc_jax import export  # noqa: E402
from ldc_jax.models import checkpoint, fusion  # noqa: E402
from ldc_jax.models.ldcnet import LDCNetConfig  # noqa: E402

OPSET = 23
INPUT_NAMES = ("rgb", "gray", "sparse")

# jax2onnx logs each of its example plugins that it skips for want of equinox (not installed,
# see above) as a warning with a traceback, some fifty of them on the first conversion.
logging.getLogger("jax2onnx.plugins.plugin_system").setLevel(logging.ERROR)


def with_gates(src: Path, dst: Path, value: float) -> Path:
    """Save the checkpoint at ``src`` under ``dst`` with every ``PositionAttention.gamma`` and
    ``IAICDFusion.theta`` (zero-initialised scalars, which switch the attention and the
    differencing centre term off) set to ``value``; the rest unchanged."""
    model = checkpoint.load_model(src)
    for _, node in nnx.iter_graph(model):
        if isinstance(node, fusion.PositionAttention):
            node.gamma[...] = jnp.full_like(node.gamma[...], value)
        elif isinstance(node, fusion.IAICDFusion):
            node.theta[...] = jnp.full_like(node.theta[...], value)
    checkpoint.save_model(dst, model, metadata=checkpoint.read_metadata(src))
    return dst


def softmax_one_axis(x: jax.Array, axis: int | tuple[int, ...] = -1, **kwargs: Any) -> jax.Array:
    """``jax.nn.softmax`` over adjacent ``axis`` as one: the input reshaped to merge them, the
    softmax over the merged axis, reshaped back ((N, h, w, C) over (1, 2) -> (N, h*w, C) over 1)."""
    if isinstance(axis, int) or len(axis) == 1:
        return jax.nn.softmax(x, axis=axis, **kwargs)
    axes = sorted(a % x.ndim for a in axis)
    if axes != list(range(axes[0], axes[-1] + 1)):
        raise ValueError(f"softmax axes {axis} are not adjacent")
    shape = x.shape
    merged = x.reshape(shape[:axes[0]] + (-1,) + shape[axes[-1] + 1:])
    # Looked up at call time: jax2onnx replaces jax.nn.softmax with its own while it traces.
    return jax.nn.softmax(merged, axis=axes[0], **kwargs).reshape(shape)


class _NNWithOneAxisSoftmax(types.ModuleType):
    """``jax.nn`` with ``softmax`` = ``softmax_one_axis``."""

    softmax = staticmethod(softmax_one_axis)

    def __getattr__(self, name: str) -> Any:
        return getattr(jax.nn, name)


class _JaxWithOneAxisSoftmax(types.ModuleType):
    """``jax`` with ``nn`` = ``_NNWithOneAxisSoftmax``."""

    nn = _NNWithOneAxisSoftmax("jax.nn")

    def __getattr__(self, name: str) -> Any:
        return getattr(jax, name)


@contextlib.contextmanager
def one_axis_softmax() -> Iterator[None]:
    """Within: ``ldc_jax.models.fusion`` sees a ``jax`` whose ``nn.softmax`` takes several
    adjacent axes as one (``softmax_one_axis``); the module's own ``jax`` is restored after.

    Why: ``PositionAttention`` calls ``jax.nn.softmax(energy, axis=(1, 2))`` on the 4-d
    (N, h, w, C) map, whose gradient XLA:CPU runs several times faster than the (N, h*w, C)
    reshape's, and jax2onnx 0.17.1's softmax plugin takes one axis only. The reshaped softmax
    is the same function up to float32 rounding (XLA sums the h*w terms in another order:
    softmaxes apart by <= 7.3e-7 relative; depths by 0 to 1.5e-5 m (1 ulp at 144 m) with the
    tiny test model, 2e-4 m at 238 m with bc=16 at 320x640: ``onnx_parity``'s
    ``rerouted_max_abs_diff_m``), so the conversion takes that
    route and the model's code is left as it is; restoring keeps everything else in the
    process (the JAX reference included) on the original.
    """
    original = fusion.jax
    # jax2onnx 0.17.1 converts a softmax over one axis only; PositionAttention's is over (1, 2).
    fusion.jax = _JaxWithOneAxisSoftmax("jax")
    try:
        yield
    finally:
        fusion.jax = original


def _specs(height: int, width: int) -> list[jax.ShapeDtypeStruct]:
    return [jax.ShapeDtypeStruct((1, height, width, c), np.float32) for c in (3, 1, 1)]


def to_onnx_model(checkpoint_dir: str | Path, height: int, width: int) -> onnx.ModelProto:
    """The checkpoint's depth completion at batch 1, H x W, weights baked in, as an ONNX model
    (opset 23): inputs ``rgb`` (1, H, W, 3), ``gray`` (1, H, W, 1) in [0, 1], ``sparse``
    (1, H, W, 1) metres (0 = none); output ``depth`` (1, H, W, 1) metres, >= 0; float32."""
    fn, _, _ = export.depth_function(checkpoint_dir, weights_as_args=False)
    with one_axis_softmax():
        return jax2onnx.to_onnx(fn, inputs=_specs(height, width), model_name="ldcnet", opset=OPSET,
                                input_names=list(INPUT_NAMES), output_names=["depth"])


def onnx_runner(model: onnx.ModelProto) -> ort.InferenceSession:
    """An onnxruntime CPU InferenceSession of ``model`` (onnxruntime's default threads and optimisations)."""
    options = ort.SessionOptions()
    options.log_severity_level = 3  # not the "Removing initializer ..." warnings of its graph optimiser
    return ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])


def onnx_parity(checkpoint_dir: str | Path, height: int, width: int, *, runs: int = 0,
                onnx_dir: Path | None = None) -> dict[str, Any]:
    """Convert (``to_onnx_model``), run onnxruntime and ``jax.jit`` of the same function on
    ``export_throughput.inputs(height, width)`` and compare.

    Returns ``height``, ``width``, ``nodes`` (ONNX graph nodes), ``convert_s`` (wall time of
    ``to_onnx_model``), ``max_abs_diff_m`` (onnxruntime's depth against JAX's, metres),
    ``max_depth_m`` (JAX's), ``rerouted_max_abs_diff_m`` (JAX's depth under
    ``one_axis_softmax`` against without it: float32 rounding), ``depth`` (the arrays
    ``{"onnx", "jax", "jax_rerouted"}``, each (1, H, W, 1) metres) and with ``runs`` > 0
    ``timings`` (``{"onnxruntime", "jax"}``: ``interleaved_medians``'s ``first_s`` (JAX's
    compiling included, its InferenceSession already built), ``median_ms``, ``min_ms``).
    With ``onnx_dir`` the model is written there as ``ldcnet_{H}x{W}.onnx``."""
    t0 = time.perf_counter()
    model = to_onnx_model(checkpoint_dir, height, width)
    convert_s = time.perf_counter() - t0
    onnx.checker.check_model(model)
    if onnx_dir is not None:
        onnx_dir.mkdir(parents=True, exist_ok=True)
        onnx.save(model, onnx_dir / f"ldcnet_{height}x{width}.onnx")
    runner = onnx_runner(model)

    fn, _, _ = export.depth_function(checkpoint_dir, weights_as_args=False)
    rgb, gray, sparse = inputs(height, width)
    feed = dict(zip(INPUT_NAMES, (rgb, gray, sparse)))
    args = tuple(jax.device_put(a) for a in (rgb, gray, sparse))
    jitted = jax.jit(fn)
    # A new function object: jax.jit's trace cache is keyed on the function, and the rerouted
    # program must be traced under the reroute (not taken from jitted's cache).
    with one_axis_softmax():
        rerouted = np.asarray(jax.jit(lambda *a: fn(*a))(*args))

    row: dict[str, Any] = {"height": height, "width": width, "batch": 1, "nodes": len(model.graph.node),
                           "convert_s": convert_s}
    if runs > 0:
        row["timings"] = interleaved_medians({
            "onnxruntime": lambda: runner.run(None, feed),
            "jax": lambda: jax.block_until_ready(jitted(*args)),
        }, runs)
    depth = {"onnx": runner.run(None, feed)[0], "jax": np.asarray(jitted(*args)), "jax_rerouted": rerouted}
    row["max_abs_diff_m"] = float(np.max(np.abs(depth["onnx"] - depth["jax"])))
    row["max_depth_m"] = float(np.max(depth["jax"]))
    row["rerouted_max_abs_diff_m"] = float(np.max(np.abs(depth["jax_rerouted"] - depth["jax"])))
    row["depth"] = depth
    return row


def print_table(rows: list[dict]) -> None:
    print(f"{'size':>10} {'nodes':>6} {'convert s':>9} {'max |diff| m':>13} {'max depth m':>11} "
          f"{'reroute diff':>12} {'ort ms':>9} {'jax ms':>9} {'jax/ort':>7}")
    for r in rows:
        t = r.get("timings")
        times = f"{'-':>9} {'-':>9} {'-':>7}"
        if t:
            ort_ms, jax_ms = t["onnxruntime"]["median_ms"], t["jax"]["median_ms"]
            times = f"{ort_ms:9.1f} {jax_ms:9.1f} {jax_ms / ort_ms:7.2f}"
        print(f"{r['height']:>4}x{r['width']:<5} {r['nodes']:6d} {r['convert_s']:9.1f} {r['max_abs_diff_m']:13.1e} "
              f"{r['max_depth_m']:11.2f} {r['rerouted_max_abs_diff_m']:12.1e} {times}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, help="an LDCNet checkpoint (default: a random default-config one)")
    ap.add_argument("--sizes", type=parse_sizes, default=parse_sizes("64x128,320x640"), help="HxW, comma-separated")
    ap.add_argument("--bc", type=int, default=LDCNetConfig().bc, help="base channels of the random model")
    ap.add_argument("--gate", type=float, default=0.5,
                    help="the random model's attention gamma and IAICD theta (0: as initialised)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--onnx-dir", type=Path, help="write each size's model here as ldcnet_HxW.onnx")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.checkpoint:
            ckpt = args.checkpoint
        else:
            ckpt = save_random_ldcnet(Path(tmp) / "init", args.bc)
            if args.gate:
                ckpt = with_gates(ckpt, Path(tmp) / "model", args.gate)
        rows = []
        for h, w in args.sizes:
            row = onnx_parity(ckpt, h, w, runs=args.runs, onnx_dir=args.onnx_dir)
            del row["depth"]
            rows.append(row)
            print_table(rows[-1:])
    print()
    print_table(rows)
    write_results(args.out, {
        "benchmark": "onnx_parity", "jax": jax.__version__, "jax2onnx": version("jax2onnx"),
        "onnx": onnx.__version__, "onnxruntime": ort.__version__, "opset": OPSET, "backend": jax.default_backend(),
        "cpu_count": os.cpu_count(), "platform": platform.platform(), **cpu_description(),
        "checkpoint": str(args.checkpoint) if args.checkpoint else f"random LDCNet, bc={args.bc}, gate={args.gate}",
        "runs": args.runs, "rows": rows,
    })


if __name__ == "__main__":
    main()
