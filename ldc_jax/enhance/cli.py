"""``python -m ldc_jax.enhance run | train | compare``: the enhancement command line.

``run`` and ``compare`` take argparse flags; ``train`` takes the absl / ml_collections
config flags of ``train.py`` (``--config FILE --config.a.b=value --workdir DIR``).
Bad input ends in one line naming the program and exit status 1; bad usage in status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from absl import flags

from ldc_jax.cli import define_config_file, exit_with, parse_flags
from ldc_jax.data.image_io import DataError
from ldc_jax.enhance import compare
from ldc_jax.enhance.inference import run
from ldc_jax.enhance.train import train
from ldc_jax.models.convert import ConversionError

PROG = "python -m ldc_jax.enhance"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Low-light enhancement with SCI / SCI+RICD: run, train, compare.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="{run,train,compare}")
    p_run = sub.add_parser("run", help="enhance a folder of images")
    p_run.add_argument(
        "--weights", required=True,
        help="released SCI state dict (.pt, .pth or .npz) or a model directory written by 'train'",
    )
    p_run.add_argument("--input", required=True, help="folder of PNG/JPEG/BMP images")
    p_run.add_argument("--output", required=True, help="folder for the outputs (created if missing)")
    # train's options are absl/ml_collections flags, parsed by _train_main's own flag set.
    sub.add_parser("train", help="train SCI or SCI+RICD self-supervised (--config FILE --workdir DIR)",
                   add_help=False)
    sub.add_parser("compare", help="the NIQE / DE / PSNR / SSIM table of several methods "
                                   "(python -m ldc_jax.enhance compare --help)", add_help=False)
    return parser


def _train_main(argv: Sequence[str]) -> int:
    command = [f"{PROG} train", *argv]
    fv = flags.FlagValues()
    define_config_file("config", "configs/enhance_sci.py", "enhancement config file", flag_values=fv,
                       lock_config=True, sys_argv=command)
    flags.DEFINE_string("workdir", None, "checkpoints, logs, previews and the exported model", flag_values=fv)
    parse_flags(command, fv)  # bad flags or config overrides: one line on stderr, exit status 2
    if not fv.workdir:
        exit_with(f"{PROG} train", "--workdir is required")
    try:
        train(fv.config, fv.workdir)
    except DataError as e:  # an unusable image folder: one line naming it, no traceback
        print(f"{PROG} train: error: {e}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 bad input, 2 usage)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv else None
    if command == "train":
        return _train_main(argv[1:])
    if command == "compare":
        return compare.main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        run(args.weights, args.input, args.output)
    except (DataError, ConversionError, FileNotFoundError, ImportError) as e:
        print(f"{PROG} run: error: {e}", file=sys.stderr)
        return 1
    return 0
