"""The prepared GPU check of issue #10: train and inference images/s, float32 and bfloat16.

    python benchmarks/gpu_suite.py [--out-dir DIR] [--budget-s 330] [--peak-tflops 989] [--dry-run] [--no-sweep]

Run by ``benchmarks/gpu.sh`` (which finds a Python with jax first). On one
GPU, at 320x576 (the default config's training crop), global batch 12, bc=16,
it measures with ``benchmarks/train_step.py`` (each part in its own process):

1. the matmul ceiling (8192^2 ``jnp.dot``, float32 and bfloat16);
2. ``model.dtype=float32``: the real train step and jitted inference;
3. ``model.dtype=bfloat16`` (float32 params): the same.

A train step that runs out of memory (on XLA:CPU the step's buffers are
~5.4 GiB per 320x640 image, so batch 12 is near the H100's 80 GB) is retried
with ``train.remat=True`` (``--remat auto``, the default; ``on``/``off``).

It prints one table with images/s, achieved TFLOP/s (XLA's FLOP count of the
compiled program over the median time), the fraction of the measured matmul
ceiling of the compute dtype and the fraction of a stated peak: by default
989 TFLOP/s, the H100 SXM's dense bfloat16 tensor-core peak (NVIDIA's data
sheet; 1979 is with 2:4 sparsity). float32 on GPU uses TF32 by JAX's default
matmul precision. Results go to ``DIR/gpu_suite.json`` (everything),
``DIR/gpu_suite.md`` (the table) and ``DIR/gpu_<dtype>.json``.

All parts together get ``--budget-s`` seconds (a part that would run past it
is killed and reported as failed); the exit status is non-zero if any part
failed, or, without ``--dry-run``, if JAX sees no GPU.

Then the sweep (``--no-sweep`` skips it): the float32 train step at batch 4 and 32 (JAX's
default matmul precision), and at batch 12 with ``jax_default_matmul_precision`` ``high``
and ``highest`` (set through ``JAX_DEFAULT_MATMUL_PRECISION`` in the child: on a GPU
``highest`` is true float32, the default TF32), five timed steps each, as one more table
(``DIR/gpu_sweep.json``, in ``gpu_suite.md`` too). It runs last, so a sweep cut short by the
budget leaves the main table whole.

``--dry-run``: tiny sizes (64x128, batch 2, bc=4, 1024^2 matmul; the sweep at one point, batch 4 at ``highest``)
on whatever backend there is, to check the script end to end on a CPU machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import train_step as tsb  # noqa: E402

H100_SXM_BF16_DENSE_TFLOPS = 989.0
DTYPES = ("float32", "bfloat16")


def suite_options(dtype: str, *, dry_run: bool) -> tsb.Options:
    """The setting of one dtype: 320x576, batch 12, bc=16 on one device (tiny when ``dry_run``)."""
    if dry_run:
        return tsb.Options(height=64, width=128, batch=2, bc=4, dtype=dtype, runs=2, infer_runs=2, ceiling_size=1024)
    return tsb.Options(height=320, width=576, batch=12, bc=16, dtype=dtype, runs=10, infer_runs=20)


def sweep_points(*, dry_run: bool) -> list[tuple[int, str]]:
    """``(batch, matmul precision)`` of the float32 train-step sweep: the other batches at JAX's
    default precision, then the main batch at the two higher precisions (``dry_run``: one point)."""
    if dry_run:  # one point off the main run's batch and precision: each point is a child that compiles its step
        return [(4, "highest")]
    main = suite_options("float32", dry_run=dry_run).batch
    return [(b, "default") for b in (4, 32)] + [(main, p) for p in ("high", "highest")]


def measure_sweep(ceiling: dict[str, Any], peak_tflops: float, deadline: float, *,
                  dry_run: bool) -> list[dict[str, Any]]:
    """The float32 train step at each of ``sweep_points`` within ``deadline`` (``time.monotonic``):
    one row each, ``batch``, ``precision`` and the train part (or its error). A point that runs out
    of memory is tried once more with ``train.remat=True``, as the main table's step is."""
    rows = []
    for batch, precision in sweep_points(dry_run=dry_run):
        opts = dataclasses.replace(suite_options("float32", dry_run=dry_run), batch=batch, runs=2 if dry_run else 5)
        env = dict(os.environ)
        if precision == "default":
            env.pop("JAX_DEFAULT_MATMUL_PRECISION", None)
        else:
            env["JAX_DEFAULT_MATMUL_PRECISION"] = precision
        remaining = deadline - time.monotonic()
        if remaining <= 1.0:
            train = {"mode": "train", "error": "not run: the budget was spent"}
        else:
            train = tsb.benchmark(opts, modes=("train",), ceiling=ceiling, peak_tflops=peak_tflops,
                                  timeout=remaining, env=env)["train"]
            if _out_of_memory(train) and deadline - time.monotonic() > 1.0:
                print(f"[gpu_suite] sweep batch {batch}: {train['error']}; retrying with train.remat=True", flush=True)
                remat = dataclasses.replace(opts, sets=[*opts.sets, "train.remat=True"])
                retry = tsb.benchmark(remat, modes=("train",), ceiling=ceiling, peak_tflops=peak_tflops,
                                      timeout=max(deadline - time.monotonic(), 0.0), env=env)["train"]
                retry["remat_retry_after"] = train["error"]
                train = retry
        rows.append({"batch": batch, "precision": precision, "train": train})
    return rows


def sweep_markdown(rows: list[dict[str, Any]]) -> str:
    """The sweep's table: one float32 train-step row per (batch, precision)."""
    lines = [
        "Sweep: float32 train step",
        "",
        "| batch | matmul precision | compile (s) | median (ms) | images/s | TFLOP/s | % peak | peak memory (GiB) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        part = row["train"]
        if "error" in part:
            lines.append(f"| {row['batch']} | {row['precision']} | failed: {part['error']} ||||||")
            continue
        precision = row["precision"] + (" (remat)" if part.get("remat_retry_after") else "")
        mem = _memory_gib(part)
        lines.append(
            f"| {row['batch']} | {precision} | {part['compile_s']:.1f} | {part['median_ms']:.1f} | "
            f"{part['images_per_s']:.1f} | {_tflops(part)} | {tsb._pct(part.get('fraction_of_peak'))} | {mem:.2f} |"
        )
    return "\n".join(lines)


def _out_of_memory(part: dict[str, Any]) -> bool:
    """Whether a part failed for lack of memory (or was killed without a word, as by the OOM killer)."""
    error = part.get("error", "").lower()
    return any(sign in error for sign in ("resource_exhausted", "out of memory", "no result written"))


def measure_dtype(
    opts: tsb.Options, ceiling: dict[str, Any], peak_tflops: float, deadline: float, *, retry_remat: bool
) -> dict[str, Any]:
    """Train and inference of one setting within ``deadline`` (``time.monotonic``). With
    ``retry_remat``, a train step that ran out of memory is tried once more with
    ``train.remat=True`` (activations recomputed in the backward pass)."""
    results = tsb.benchmark(
        opts, modes=("train", "infer"), ceiling=ceiling, peak_tflops=peak_tflops,
        timeout=max(deadline - time.monotonic(), 0.0),
    )
    train = results["train"]
    if retry_remat and _out_of_memory(train):
        print(f"[gpu_suite] train step failed ({train['error']}); retrying with train.remat=True", flush=True)
        remat = dataclasses.replace(opts, sets=[*opts.sets, "train.remat=True"])
        retry = tsb.benchmark(
            remat, modes=("train",), ceiling=ceiling, peak_tflops=peak_tflops,
            timeout=max(deadline - time.monotonic(), 0.0),
        )
        retry["train"]["remat_retry_after"] = train["error"]
        results["train"] = retry["train"]
        results["failed"] = [m for m in ("train", "infer") if "error" in results[m]]
        results["reference_rows"] = tsb.reference_rows(results)
    return results


def _memory_gib(part: dict[str, Any]) -> float:
    """The device's peak memory where the backend reports it, else the process's peak RSS (GiB)."""
    return part["device_peak_gib"] if part.get("device_peak_gib") is not None else part["peak_rss_gib"]


def _tflops(part: dict[str, Any]) -> str:
    return "-" if part.get("achieved_gflops") is None else f"{part['achieved_gflops'] / 1e3:.1f}"


def markdown(summary: dict[str, Any]) -> str:
    """One table of both dtypes, train and inference."""
    ceiling = summary.get("ceiling", {})
    head = (
        f"LDCNet on {summary['device']} ({summary['platform']}): {summary['setting']}; "
        f"peak used: {summary['peak_tflops']:g} TFLOP/s ({summary['peak_source']})"
    )
    lines = [
        head,
        "",
        "| compute | mode | compile (s) | median (ms) | images/s | TFLOP/image | TFLOP/s | % matmul ceiling | % peak | peak memory (GiB) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for dtype in DTYPES:
        results = summary["runs"].get(dtype, {})
        for key in ("train", "infer"):
            part = results.get(key)
            if part is None:
                continue
            label = "train step" if key == "train" else "inference"
            remat_on = "train.remat=True" in results.get("options", {}).get("sets", [])
            if key == "train" and (remat_on or part.get("remat_retry_after")):
                label += " (remat)"
            if "error" in part:
                lines.append(f"| {dtype} | {label} | failed: {part['error']} ||||||||")
                continue
            mem = _memory_gib(part)
            per_image = "-" if part.get("gflop_per_image") is None else f"{part['gflop_per_image'] / 1e3:.3f}"
            lines.append(
                f"| {dtype} | {label} | {part['compile_s']:.1f} | {part['median_ms']:.1f} | {part['images_per_s']:.1f} | "
                f"{per_image} | {_tflops(part)} | {tsb._pct(part.get('fraction_of_ceiling'))} | "
                f"{tsb._pct(part.get('fraction_of_peak'))} | {mem:.2f} |"
            )
    if "error" in ceiling:
        lines += ["", f"Matmul ceiling failed: {ceiling['error']}"]
    elif ceiling:
        bf16 = f", bfloat16 {ceiling['bfloat16_gflops'] / 1e3:.1f} TFLOP/s" if "bfloat16_gflops" in ceiling else ""
        lines += ["", f"Matmul ceiling ({ceiling['size']}^2 jnp.dot): float32 {ceiling['float32_gflops'] / 1e3:.1f} TFLOP/s{bf16}."]
    lines += ["", f"Total wall time {summary['wall_s']:.0f} s of a {summary['budget_s']:.0f} s budget."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out-dir", type=Path, default=Path(os.environ.get("OUT") or ROOT / "benchmarks" / "results"))
    p.add_argument("--budget-s", type=float, default=330.0, help="seconds for all parts together")
    p.add_argument("--peak-tflops", type=float, default=H100_SXM_BF16_DENSE_TFLOPS)
    p.add_argument("--dry-run", action="store_true", help="tiny sizes on any backend (CPU check)")
    p.add_argument("--no-sweep", dest="sweep", action="store_false",
                   help="skip the batch and matmul-precision sweep of the float32 train step")
    p.add_argument("--remat", default="auto", choices=["auto", "on", "off"],
                   help="train.remat: auto retries a failed (e.g. out-of-memory) train step with it")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    deadline = t0 + args.budget_s

    platform, device, count = tsb.probe_backend()
    print(f"[gpu_suite] backend {platform}: {count} x {device}", flush=True)
    if platform != "gpu" and not args.dry_run:
        print("[gpu_suite] no GPU visible to JAX (is jax[cuda12] installed?); use --dry-run on CPU", file=sys.stderr)
        return 2

    peak_source = (
        "H100 SXM dense bfloat16, NVIDIA data sheet" if args.peak_tflops == H100_SXM_BF16_DENSE_TFLOPS else "--peak-tflops"
    )
    first = suite_options(DTYPES[0], dry_run=args.dry_run)
    ceiling = tsb.spawn("ceiling", first, timeout=max(deadline - time.monotonic(), 1.0))
    runs: dict[str, Any] = {}
    failed: list[str] = ["ceiling"] if "error" in ceiling else []
    for dtype in DTYPES:
        opts = suite_options(dtype, dry_run=args.dry_run)
        if args.remat == "on":
            opts.sets.append("train.remat=True")
        runs[dtype] = measure_dtype(opts, ceiling, args.peak_tflops, deadline, retry_remat=args.remat == "auto")
        failed += [f"{dtype}/{m}" for m in runs[dtype]["failed"]]
        tsb.write_json(args.out_dir / f"gpu_{dtype}.json", runs[dtype])
    sweep: list[dict[str, Any]] = []
    if args.sweep:
        sweep = measure_sweep(ceiling, args.peak_tflops, deadline, dry_run=args.dry_run)
        failed += [f"sweep/batch{r['batch']}/{r['precision']}" for r in sweep if "error" in r["train"]]
        tsb.write_json(args.out_dir / "gpu_sweep.json", sweep)
    summary = {
        "platform": platform, "device": device, "device_count": count, "dry_run": args.dry_run,
        "sweep": sweep,
        "setting": f"{first.height}x{first.width}, batch {first.batch}, bc={first.bc}, 1 device",
        "peak_tflops": args.peak_tflops, "peak_source": peak_source, "ceiling": ceiling, "runs": runs,
        "failed": failed, "budget_s": args.budget_s, "wall_s": time.monotonic() - t0, "env": tsb.environment(),
    }
    tsb.write_json(args.out_dir / "gpu_suite.json", summary)
    table = markdown(summary) + ("\n\n" + sweep_markdown(sweep) if sweep else "")
    (args.out_dir / "gpu_suite.md").write_text(table + "\n")
    print(table)
    written = "gpu_suite.json, gpu_suite.md, gpu_float32.json, gpu_bfloat16.json"
    written += ", gpu_sweep.json" if sweep else ""
    print(f"[gpu_suite] wrote {written} in {args.out_dir}", flush=True)
    if failed:
        print(f"[gpu_suite] FAILED: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
