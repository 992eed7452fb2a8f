"""Train-step images/s on 1, 2, 4 ... devices at a fixed per-device batch (issue #10).

    python benchmarks/scaling.py [--config configs/demo.py] [--devices 1 2 4]
        [--per-device-batch 2] [--runs 5] [--platform auto|cpu|gpu] [--set key=value ...]
        [--out scaling.json]

Each device count runs ``benchmarks/train_step.py --mode train`` in its own
process (the real jitted step of ``ldc_jax.train.run.build`` over a 1-D
``"data"`` mesh of that many devices, global batch = devices x per-device
batch), so the table shows compile time, median step time, images/s, the
speed-up over the smallest count and the per-device efficiency.

- CPU (``--platform cpu``, or ``auto`` without an accelerator): the devices are
  fake, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set per child,
  before it imports jax). They share the same CPU cores (2 on the dev machine),
  so CPU "scaling" measures the overhead of partitioning the step (collectives,
  per-device launches, smaller per-device ops), not a speed-up; ideal is a flat
  images/s.
- GPU: the real devices; counts above ``jax.device_count()`` are skipped.

The default config is the demo's (bc=4, 64x128 crops), small enough for a
2-core CPU.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import train_step as tsb  # noqa: E402

FAKE_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def child_env(platform: str, devices: int) -> dict[str, str]:
    """The environment of one child: on CPU ``devices`` fake host devices (replacing any
    device-count flag already in ``XLA_FLAGS``, keeping the others)."""
    env = dict(os.environ)
    if platform == "cpu":
        flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith(FAKE_DEVICES_FLAG)]
        env["XLA_FLAGS"] = " ".join([*flags, f"{FAKE_DEVICES_FLAG}={devices}"])
        env["JAX_PLATFORMS"] = "cpu"
    return env


def measure(opts: tsb.Options, platform: str, devices: int, timeout: float | None) -> dict[str, Any]:
    """The train-step result of ``train_step.py`` on ``devices`` devices, with images/s."""
    part = tsb.spawn("train", opts, env=child_env(platform, devices), timeout=timeout)
    tsb.derive(part, None, None)
    part["requested_devices"] = devices
    return part


def add_speedups(rows: list[dict[str, Any]]) -> None:
    """Speed-up over the first successful row and per-device efficiency (1.0: linear)."""
    base = next((r for r in rows if "images_per_s" in r), None)
    for r in rows:
        if base is None or "images_per_s" not in r:
            continue
        r["speedup"] = r["images_per_s"] / base["images_per_s"]
        r["efficiency"] = r["speedup"] * base["requested_devices"] / r["requested_devices"]


def markdown(results: dict[str, Any]) -> str:
    head = (
        f"Train-step scaling, {results['platform']}{' (fake devices sharing the same cores)' if results['platform'] == 'cpu' else ''}, "
        f"config {results['config']}, per-device batch {results['per_device_batch']}, "
        f"{results['runs']} timed steps, {results['env']['cpu_count']} CPU cores, load {results['env']['loadavg'][0]:.1f}"
    )
    lines = [
        head,
        "",
        "| devices | global batch | compile (s) | median step (ms) | images/s | speed-up | efficiency | CPU cores busy | peak memory (GiB) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results["rows"]:
        n = r["requested_devices"]
        if "error" in r:
            lines.append(f"| {n} | - | failed: {r['error']} |||||||")
            continue
        mem = r["device_peak_gib"] if r.get("device_peak_gib") is not None else r["peak_rss_gib"]
        lines.append(
            f"| {n} | {r['setting']['batch']} | {r['compile_s']:.1f} | {r['median_ms']:.1f} | {r['images_per_s']:.2f} | "
            f"{r.get('speedup', float('nan')):.2f} | {r.get('efficiency', float('nan')):.2f} | "
            f"{r.get('cpu_cores_used', float('nan')):.2f} | {mem:.2f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "demo.py"))
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--per-device-batch", type=int, default=2)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--platform", default="auto", choices=["auto", "cpu", "gpu"])
    p.add_argument("--timeout", type=float, default=None, help="seconds per device count")
    p.add_argument("--no-compile-cache", dest="compile_cache", action="store_false")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)

    platform, _, available = ("cpu", "cpu", max(args.devices)) if args.platform == "cpu" else tsb.probe_backend()
    if args.platform == "gpu" and platform == "cpu":
        raise SystemExit("--platform gpu: no accelerator found")
    rows = []
    for n in sorted(set(args.devices)):
        if platform != "cpu" and n > available:
            print(f"skipping {n} devices: only {available} {platform} devices", flush=True)
            continue
        opts = tsb.Options(
            config=args.config, sets=list(args.sets), batch=n * args.per_device_batch, devices=n,
            runs=args.runs, compile_cache=args.compile_cache,
        )
        rows.append(measure(opts, platform, n, args.timeout))
    add_speedups(rows)
    results = {
        "platform": platform, "fake_devices": platform == "cpu", "config": args.config,
        "per_device_batch": args.per_device_batch, "runs": args.runs, "env": tsb.environment(), "rows": rows,
    }
    print(markdown(results))
    if args.out is not None:
        tsb.write_json(args.out, results)
        print(f"wrote {args.out}")
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
