"""Speed of the IP-Basic classical baseline (CPU, OpenCV), per image.

    python benchmarks/ip_basic.py [--sizes 320x576,352x1216] [--repeats 10]
        [--blurs gaussian,bilateral] [--cv2-threads 1] [--out results.json]

For each size (``HxW``) the inputs are sparse LiDAR maps of the procedural
night-scene generator at that size (``ldc_jax.data.synthetic``, seed 0, three
samples used in turn). Each mode ("fast", "multiscale") and blur is run twice
to warm up, then ``--repeats`` times; reported: the median and the minimum wall
time per image in ms, the process CPU time per image, and the MAE against the
generator's dense ground truth (on its valid pixels; a sanity figure, not a
benchmark of accuracy). OpenCV runs with ``--cv2-threads`` threads (default
1: per-core figures). Prints a markdown table; ``--out`` also writes JSON.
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

from ldc_jax.baselines.ip_basic import complete_depth  # noqa: E402
from ldc_jax.data.synthetic import SyntheticNightConfig, generate  # noqa: E402


def inputs(height: int, width: int, num: int = 3, seed: int = 0) -> list[dict]:
    cfg = SyntheticNightConfig.for_size(height, width)
    return [generate(i, seed, "val", cfg) for i in range(num)]


def measure(samples: list[dict], mode: str, blur: str, repeats: int) -> dict:
    for ex in samples[:2]:
        complete_depth(ex["sparse"], mode=mode, blur=blur)
    walls, outs = [], []
    c0 = time.process_time()
    for i in range(repeats):
        t = time.perf_counter()
        outs.append(complete_depth(samples[i % len(samples)]["sparse"], mode=mode, blur=blur))
        walls.append(time.perf_counter() - t)
    cpu = time.process_time() - c0
    maes = []
    for i, out in enumerate(outs):
        gt = samples[i % len(samples)]["gt"]
        maes.append(float(np.abs(out[gt > 0] - gt[gt > 0]).mean()))
    h, w = samples[0]["sparse"].shape[:2]
    return {
        "height": h, "width": w, "mode": mode, "blur": blur, "repeats": repeats,
        "median_ms": 1e3 * statistics.median(walls), "min_ms": 1e3 * min(walls),
        "cpu_ms": 1e3 * cpu / repeats, "mae_m": float(np.mean(maes)),
        "sparse_density": float(np.mean([(ex["sparse"] > 0).mean() for ex in samples])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="320x576,352x1216", help="comma-separated HxW")
    ap.add_argument("--repeats", type=int, default=10, help="timed runs per (size, mode, blur)")
    ap.add_argument("--modes", default="fast,multiscale")
    ap.add_argument("--blurs", default="gaussian,bilateral")
    ap.add_argument("--cv2-threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    cv2.setNumThreads(args.cv2_threads)
    rows = []
    for size in args.sizes.split(","):
        h, w = (int(t) for t in size.lower().split("x"))
        samples = inputs(h, w)
        for mode in args.modes.split(","):
            for blur in args.blurs.split(","):
                rows.append(measure(samples, mode, blur, args.repeats))
    print(f"IP-Basic, one image at a time, median of {args.repeats}, cv2 threads {args.cv2_threads}, "
          f"{platform.processor() or platform.machine()}\n")
    print("| size (HxW) | mode | blur | median ms | min ms | CPU ms | sparse % | MAE m (synthetic) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['height']}x{r['width']} | {r['mode']} | {r['blur']} | {r['median_ms']:.2f} "
              f"| {r['min_ms']:.2f} | {r['cpu_ms']:.2f} | {100 * r['sparse_density']:.2f} | {r['mae_m']:.3f} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"cv2_threads": args.cv2_threads, "python": platform.python_version(),
                "numpy": np.__version__, "opencv": cv2.__version__, "machine": platform.machine(),
                "inputs": "ldc_jax.data.synthetic seed 0 split val, samples 0-2"}
        args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
