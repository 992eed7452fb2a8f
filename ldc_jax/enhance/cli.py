"""``python -m ldc_jax.enhance run | train | compare``: the enhancement command line.

``run`` and ``compare`` take their own flags; ``train`` takes the config flags of
``train.py`` (``--config FILE --config.a.b=value --workdir DIR``), all parsed by absl.
Bad input ends in one line naming the program and exit status 1; bad usage in status 2.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from absl import flags

from ldc_jax.cli import define_config_file, exit_with, parse_command, parse_flags, print_error
from ldc_jax.data.image_io import DataError
from ldc_jax.enhance import compare
from ldc_jax.enhance.inference import run
from ldc_jax.enhance.train import train
from ldc_jax.models.convert import ConversionError

PROG = "python -m ldc_jax.enhance"


USAGE = f"""usage: {PROG} {{run,train,compare}} [flags]

  run       enhance a folder of images (--weights W --input DIR --output DIR)
  train     train SCI or SCI+RICD self-supervised (--config FILE --workdir DIR)
  compare   the NIQE / DE / PSNR / SSIM table of several methods

{PROG} COMMAND --help lists a command's flags."""


def _run_main(argv: Sequence[str]) -> int:
    fv = flags.FlagValues()
    flags.DEFINE_string("weights", None, "released SCI state dict (.pt, .pth or .npz) or a model directory "
                        "written by 'train'", flag_values=fv, required=True)
    flags.DEFINE_string("input", None, "folder of PNG/JPEG/BMP images", flag_values=fv, required=True)
    flags.DEFINE_string("output", None, "folder for the outputs (created if missing)", flag_values=fv, required=True)
    args = parse_command(f"{PROG} run", "Enhance a folder of images.", fv, argv)
    try:
        run(args.weights, args.input, args.output)
    except (DataError, ConversionError, FileNotFoundError, ImportError) as e:
        return print_error(f"{PROG} run", e, 1)
    return 0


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
        return print_error(f"{PROG} train", e, 1)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 bad input, 2 usage)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command, rest = (argv[0], argv[1:]) if argv else (None, [])
    commands = {"run": _run_main, "train": _train_main, "compare": compare.main}
    if command in ("-h", "--help"):
        print(USAGE)
        return 0
    if command not in commands:
        exit_with(PROG, f"{'no command' if command is None else f'unknown command {command!r}'}: "
                        "give run, train or compare (--help says more)")
    return commands[command](rest)
