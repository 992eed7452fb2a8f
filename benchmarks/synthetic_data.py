"""Throughput of the synthetic night-scene generator, single process.

    python benchmarks/synthetic_data.py [--num 60] [--sizes 320x576,160x288] [--seed 0]
        [--cv2-threads 1] [--out results.json]

For each size (``HxW``; the config scales the focal length and the beams with
the size, keeping the field of view and the densities), renders ``--num``
consecutive samples after 3 warm-up samples and reports samples/s from wall-clock time and from the process's CPU time (the
per-core figure; it is the honest one on a machine shared with other jobs),
the median wall time per sample, and the mean sparse and ground-truth
densities. OpenCV runs with ``--cv2-threads`` threads (default 1, so the
figures are per core; NumPy's element-wise work is single-threaded anyway).
Prints a markdown table; ``--out`` also writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ldc_jax.data.synthetic import SyntheticNightConfig, generate  # noqa: E402


def measure(height: int, width: int, num: int, seed: int) -> dict:
    cfg = SyntheticNightConfig(height=height, width=width)
    for i in range(3):
        generate(10_000 + i, seed, "train", cfg)
    walls, sparse, gt = [], [], []
    c0, w0 = time.process_time(), time.perf_counter()
    for i in range(num):
        t = time.perf_counter()
        ex = generate(i, seed, "train", cfg)
        walls.append(time.perf_counter() - t)
        sparse.append(float((ex["sparse"] > 0).mean()))
        gt.append(float((ex["gt"] > 0).mean()))
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    return {
        "height": height, "width": width, "num": num,
        "samples_per_s_wall": num / wall, "samples_per_s_cpu": num / cpu,
        "median_ms": 1e3 * statistics.median(walls), "cpu_ms": 1e3 * cpu / num,
        "sparse_density": float(np.mean(sparse)), "gt_density": float(np.mean(gt)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--num", type=int, default=60, help="samples per size")
    ap.add_argument("--sizes", default="320x576,160x288", help="comma-separated HxW")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cv2-threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.cv2_threads)
    rows = []
    for size in args.sizes.split(","):
        h, w = (int(t) for t in size.lower().split("x"))
        rows.append(measure(h, w, args.num, args.seed))
    print(f"synthetic night scenes, single process, cv2 threads {args.cv2_threads}, "
          f"{platform.processor() or platform.machine()}\n")
    print("| size (HxW) | samples/s (CPU time) | samples/s (wall) | median ms | sparse % | gt % |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['height']}x{r['width']} | {r['samples_per_s_cpu']:.1f} "
              f"| {r['samples_per_s_wall']:.1f} | {r['median_ms']:.1f} "
              f"| {100 * r['sparse_density']:.2f} | {100 * r['gt_density']:.2f} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"cv2_threads": args.cv2_threads, "python": platform.python_version(),
                "numpy": np.__version__, "opencv": cv2.__version__, "machine": platform.machine()}
        args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
