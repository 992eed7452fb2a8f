"""Input pipeline throughput: synthetic generator samples/s and grain loader batches/s.

    python benchmarks/loader.py [--height 320 --width 576 --batch 4 --workers 0 2 --batches 20]
        [--read-threads 1 --prefetch-batches 2] [--out loader.json]

Compare with the train step's consumption (images/s in metrics.jsonl).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

from ldc_jax.data.pipeline import TrainAugment, train_dataset, train_iterator
from ldc_jax.data.synthetic import SyntheticNightConfig, SyntheticNightSource


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--width", type=int, default=576)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    p.add_argument("--batches", type=int, default=20)
    p.add_argument("--read-threads", type=int, default=1, help="data.read_threads (grain's own default: 16)")
    p.add_argument("--prefetch-batches", type=int, default=2, help="data.prefetch_batches (grain's own default: 500)")
    p.add_argument("--out", default="loader.json")
    a = p.parse_args()
    source = SyntheticNightSource(10_000, 0, "train", SyntheticNightConfig(height=a.height, width=a.width))
    ds = train_dataset(source, batch_size=a.batch, augment=TrainAugment(a.height, a.width), seed=0, shard_index=0, shard_count=1)
    rows = []
    for workers in a.workers:
        it = train_iterator(ds, workers=workers, read_threads=a.read_threads, prefetch_batches=a.prefetch_batches)
        next(it)  # start-up (worker processes, first sample) is not timed
        t0 = time.perf_counter()
        for _ in range(a.batches):
            next(it)
        dt = time.perf_counter() - t0
        rows.append(dict(workers=workers, batches_per_s=a.batches / dt, samples_per_s=a.batches * a.batch / dt))
    print(f"grain loader, synthetic {a.height} x {a.width}, batch {a.batch}, {a.read_threads} read threads, "
          f"{a.prefetch_batches} batches ahead, {platform.machine()}\n")
    print("| workers | batches/s | samples/s |")
    print("|---|---|---|")
    for r in rows:
        print(f"| {r['workers']} | {r['batches_per_s']:.2f} | {r['samples_per_s']:.1f} |")
    with open(a.out, "w") as f:
        json.dump(dict(args=vars(a), rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
