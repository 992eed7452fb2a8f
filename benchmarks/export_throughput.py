"""Throughput of the exported depth completion against the in-process jitted model, batch 1.

    python benchmarks/export_throughput.py [--checkpoint DIR] [--sizes 352x1216,320x640]
        [--bc 16] [--runs 3] [--out benchmarks/results/export_throughput.json]

For each size, three programs of one model run on the same inputs, timed in turn
(``interleaved_medians``, so that load from other processes falls on each alike):

- ``jit``: what ``python -m ldc_jax.predict`` compiles, ``jax.jit`` of the evaluation
  forward with the weights as arguments;
- ``export``: ``python -m ldc_jax.export``'s file (weights baked in as constants), read
  back with ``jax.export.deserialize`` and called through ``jax.jit(exported.call)``;
- ``export_args``: the same with ``--weights-as-args``.

"first call" is the first call's wall time: tracing and compiling included for ``jit``,
deserialising excluded and compiling included for the exports. The depth of each export
is compared with ``jit``'s (max abs difference, metres). Without ``--checkpoint`` the model
is a freshly initialised LDCNet of the default config (``--bc``), saved as training saves one.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
from flax import nnx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, interleaved_medians, peak_rss_gib, write_results  # noqa: E402
from ldc_jax import export  # noqa: E402
from ldc_jax.evaluate import loop as eval_loop  # noqa: E402
from ldc_jax.models import checkpoint, functional  # noqa: E402
from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig  # noqa: E402


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """``"352x1216,320x640"`` -> [(352, 1216), (320, 640)] (height x width)."""
    sizes = []
    for item in text.split(","):
        h, sep, w = item.strip().partition("x")
        if not sep or not h.isdigit() or not w.isdigit():
            raise argparse.ArgumentTypeError(f"sizes are HxW, comma-separated; got {item!r}")
        sizes.append((int(h), int(w)))
    return sizes


def save_random_ldcnet(directory: Path, bc: int) -> Path:
    cfg = LDCNetConfig(bc=bc)
    model = LDCNet(cfg, rngs=nnx.Rngs(0))
    checkpoint.save_model(directory, model, metadata={"model": "ldcnet", "model_config": dataclasses.asdict(cfg)})
    return directory


def inputs(height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rgb (1, H, W, 3) and gray (1, H, W, 1) in [0, 1], sparse (1, H, W, 1) metres at 5 % of pixels."""
    r = np.random.default_rng(seed)
    rgb = r.uniform(0.0, 1.0, (1, height, width, 3)).astype(np.float32)
    gray = (rgb @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    sparse = (r.uniform(1.0, 80.0, (1, height, width, 1)) * (r.random((1, height, width, 1)) < 0.05))
    return rgb, gray, sparse.astype(np.float32)


def measure_size(ckpt: Path, height: int, width: int, runs: int, workdir: Path) -> dict:
    model = checkpoint.load_model(ckpt, size_policy="pad")
    graphdef, params, batch_stats = functional.split_model(model, train=False)
    predict = jax.jit(eval_loop.make_predict(functional.make_eval_forward(graphdef), flip_tta=False))
    rgb, gray, sparse = (jax.device_put(a) for a in inputs(height, width))
    batch = {"rgb": rgb, "gray": gray, "sparse": sparse}

    files, calls, outputs = {}, {}, {}
    for name, as_args in (("export", False), ("export_args", True)):
        t0 = time.perf_counter()
        exported, info, weights = export.export_depth(ckpt, height=height, width=width, batch=1,
                                                      weights_as_args=as_args)
        out = workdir / f"{name}_{height}x{width}.jaxexport"
        export.write_export(out, exported, info, weights)
        export_s = time.perf_counter() - t0
        loaded = jax.export.deserialize(bytearray(out.read_bytes()))
        call = jax.jit(loaded.call)
        if as_args:
            w = np.load(export.weights_path(out))
            p = [jax.device_put(w[f"params_{i:04d}"]) for i in range(info["weights"]["params"]["count"])]
            s = [jax.device_put(w[f"batch_stats_{i:04d}"]) for i in range(info["weights"]["batch_stats"]["count"])]
            calls[name] = (lambda c=call, p=p, s=s: c(p, s, rgb, gray, sparse))
        else:
            calls[name] = (lambda c=call: c(rgb, gray, sparse))
        files[name] = {"export_s": export_s, "program_mb": out.stat().st_size / 1e6,
                       "weights_mb": export.weights_path(out).stat().st_size / 1e6 if as_args else 0.0}
    calls = {"jit": lambda: predict(params, batch_stats, batch)["depth"], **calls}
    blocking = {k: (lambda f=f: jax.block_until_ready(f())) for k, f in calls.items()}
    timings = interleaved_medians(blocking, runs)
    for k, f in calls.items():
        outputs[k] = np.asarray(f())
    ref = np.maximum(outputs["jit"], 0.0)
    row = {"height": height, "width": width, "batch": 1, "max_depth_m": float(ref.max())}
    for k, t in timings.items():
        row[k] = {**t, "images_per_s": 1e3 / t["median_ms"], **files.get(k, {})}
        if k != "jit":
            row[k]["max_abs_diff_m"] = float(np.max(np.abs(outputs[k] - ref)))
    row["export_over_jit"] = timings["jit"]["median_ms"] / timings["export"]["median_ms"]
    row["export_args_over_jit"] = timings["jit"]["median_ms"] / timings["export_args"]["median_ms"]
    return row


def print_table(rows: list[dict]) -> None:
    print(f"{'size':>10} {'program':>12} {'median s':>9} {'img/s':>7} {'first s':>8} {'vs jit':>7} "
          f"{'max |diff| m':>13} {'file MB':>8}")
    for r in rows:
        for k in ("jit", "export", "export_args"):
            t = r[k]
            ratio = t["median_ms"] and r["jit"]["median_ms"] / t["median_ms"]
            diff = f"{t['max_abs_diff_m']:.1e}" if "max_abs_diff_m" in t else "-"
            mb = f"{t['program_mb'] + t['weights_mb']:.1f}" if "program_mb" in t else "-"
            print(f"{r['height']}x{r['width']:<5} {k:>12} {t['median_ms'] / 1e3:9.3f} {t['images_per_s']:7.3f} "
                  f"{t['first_s']:8.1f} {ratio:7.2f} {diff:>13} {mb:>8}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, help="an LDCNet checkpoint (default: a random default-config one)")
    ap.add_argument("--sizes", type=parse_sizes, default=parse_sizes("352x1216,320x640"))
    ap.add_argument("--bc", type=int, default=LDCNetConfig().bc, help="base channels of the random model")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = args.checkpoint or save_random_ldcnet(Path(tmp) / "model", args.bc)
        rows = []
        for h, w in args.sizes:
            rows.append(measure_size(ckpt, h, w, args.runs, Path(tmp)))
            print_table(rows[-1:])
    print()
    print_table(rows)
    write_results(args.out, {
        "benchmark": "export_throughput", "jax": jax.__version__, "backend": jax.default_backend(),
        "cpu_count": os.cpu_count(), "platform": platform.platform(), **cpu_description(),
        "checkpoint": str(args.checkpoint) if args.checkpoint else f"random LDCNet, bc={args.bc}",
        "runs": args.runs, "peak_rss_gib": peak_rss_gib(), "rows": rows,
    })


if __name__ == "__main__":
    main()
