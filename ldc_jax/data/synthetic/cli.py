"""The command line of the generator, ``python -m ldc_jax.data.synthetic``: ``main``
parses the flags, builds the ``SyntheticNightConfig`` for the requested size and calls
``write_dataset``; a bad size or an unwritable folder ends as ``PROG: error: ...`` on stderr
with exit status 2. (``__main__`` runs it; it lives here so that the package can
re-export ``main`` without importing ``__main__``.)
"""

from __future__ import annotations

import argparse
import sys

from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.dataset import write_dataset
from ldc_jax.data.synthetic.samples import SPLIT_IDS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m ldc_jax.data.synthetic",
        description="Write synthetic night street scenes in the KITTI depth-completion layout: "
                    "DIR/<split>/{image,day,velodyne_raw,groundtruth}/<name>.png and preview.png.")
    ap.add_argument("--out", required=True, help="output folder DIR")
    ap.add_argument("--num", type=int, required=True, help="number of samples")
    ap.add_argument("--split", default="train", choices=sorted(SPLIT_IDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first sample index")
    ap.add_argument("--height", type=int, default=SyntheticNightConfig.height)
    ap.add_argument("--width", type=int, default=SyntheticNightConfig.width)
    ap.add_argument("--focal", type=float, default=None,
                    help="focal length in pixels (default: 440 at width 576, scaled with it)")
    ap.add_argument("--preview", type=int, default=4, help="samples in preview.png (0: none)")
    args = ap.parse_args(argv)
    if args.num < 0:
        ap.error("--num must be non-negative")
    try:
        extra = {} if args.focal is None else {"focal": args.focal}
        cfg = SyntheticNightConfig.for_size(args.height, args.width, **extra)
        root = write_dataset(args.out, args.num, args.split, args.seed, cfg, args.start,
                             args.preview)
    except (ValueError, OSError) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.num} samples to {root}")
    return 0
