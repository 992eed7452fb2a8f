"""Throughput of the synthetic clip renderer (depth estimation), single process.

    python benchmarks/synthetic_clips.py [--clips 20] [--frames 3] [--sizes 320x576,160x288]
        [--seed 0] [--cv2-threads 1] [--out results.json]

For each size (``HxW``), renders ``--clips`` clips of ``--frames`` frames (each frame by
night and by day, with depth) after one warm-up clip, and reports clips/s and frames/s
from the process's CPU time (the per-core figure) and from wall-clock time, and the
median wall time per clip. It then times the training pipeline's per-item work on the
same clips (``SyntheticClipSource`` for night and day, flip and a 5-scale pyramid,
batch 1): what a training loop waits for per sample when the data is rendered on the
fly. Prints a markdown table; ``--out`` also writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, write_results  # noqa: E402
from ldc_jax.data.synthetic import SyntheticClipSource, SyntheticNightConfig, render_clip  # noqa: E402
from ldc_jax.data.video.pipeline import SequenceAugment, sequence_train_dataset  # noqa: E402


def measure(height: int, width: int, clips: int, frames: int, seed: int) -> dict:
    cfg = SyntheticNightConfig(height=height, width=width)
    render_clip(10_000, seed, "train", frames, cfg)
    walls = []
    c0, w0 = time.process_time(), time.perf_counter()
    for c in range(clips):
        t = time.perf_counter()
        render_clip(c, seed, "train", frames, cfg)
        walls.append(time.perf_counter() - t)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    night = SyntheticClipSource(clips, seed, "train", config=cfg)
    day = SyntheticClipSource(clips, seed + 1, "train", view="day", config=cfg)
    ds = sequence_train_dataset(night, day, batch_size=1, seed=0, shard_index=0, shard_count=1,
                                augment=SequenceAugment(num_scales=5))
    ds[0]
    p0, q0 = time.process_time(), time.perf_counter()
    for i in range(1, clips + 1):
        ds[i]
    pipe_wall, pipe_cpu = time.perf_counter() - q0, time.process_time() - p0
    return {"height": height, "width": width, "clips": clips, "frames": frames,
            "clips_per_s_cpu": clips / cpu, "clips_per_s_wall": clips / wall,
            "frames_per_s_cpu": clips * frames / cpu, "median_ms_per_clip": 1e3 * statistics.median(walls),
            "pipeline_items_per_s_cpu": clips / pipe_cpu, "pipeline_items_per_s_wall": clips / pipe_wall}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=int, default=20, help="clips per size")
    ap.add_argument("--frames", type=int, default=3, help="frames per clip")
    ap.add_argument("--sizes", default="320x576,160x288", help="comma-separated HxW")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cv2-threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.cv2_threads)
    rows = []
    for size in args.sizes.split(","):
        h, w = (int(t) for t in size.lower().split("x"))
        rows.append(measure(h, w, args.clips, args.frames, args.seed))
    cpu = cpu_description()
    print(f"synthetic clips of {args.frames} frames, single process, cv2 threads "
          f"{args.cv2_threads}, {cpu['cpu_model']} ({cpu['cpu_vector_isa']})\n")
    print("| size (HxW) | clips/s (CPU time) | frames/s (CPU time) | clips/s (wall) "
          "| median ms/clip | pipeline items/s (CPU time, night + day) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['height']}x{r['width']} | {r['clips_per_s_cpu']:.2f} | {r['frames_per_s_cpu']:.1f} "
              f"| {r['clips_per_s_wall']:.2f} | {r['median_ms_per_clip']:.0f} "
              f"| {r['pipeline_items_per_s_cpu']:.2f} |")
    write_results(args.out, {"meta": {**cpu, "cv2_threads": args.cv2_threads,
                                      "python": platform.python_version()}, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
