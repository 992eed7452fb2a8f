"""Evaluate LDCNet.

    python eval.py --config configs/demo.py --checkpoint runs/demo/model --out runs/demo/report
    python eval.py --predictions DIR --groundtruth DIR [--images DIR] [--out DIR]   # any method's 16-bit PNGs

The first form evaluates a model checkpoint (trained, or converted with
``python -m ldc_jax.convert``) on the config's test split, with the classical
IP-Basic baseline beside it, and writes metrics.json, metrics.md, 16-bit and
coloured predictions, panels and report.md. The second is the KITTI-devkit-like
mode over saved depth maps.
"""

from __future__ import annotations

import sys

from absl import app, flags, logging

from ldc_jax.cli import define_config_file, input_errors_in_one_line, parse_flags

_CONFIG = define_config_file("config", "configs/demo.py", "experiment config file", lock_config=True)
_CKPT = flags.DEFINE_string("checkpoint", None, "model checkpoint directory (default: WORKDIR/model)")
_WORKDIR = flags.DEFINE_string("workdir", None, "a training workdir: its model/ and metrics.jsonl are used")
_OUT = flags.DEFINE_string("out", None, "output directory (default: WORKDIR/report or CHECKPOINT/../eval)")
_PRED = flags.DEFINE_string("predictions", None, "directory of predicted 16-bit depth PNGs")
_GT = flags.DEFINE_string("groundtruth", None, "directory of ground-truth 16-bit depth PNGs")
_IMAGES = flags.DEFINE_string("images", None, "optional RGB images (same names) for the night-aware breakdown")
_NO_BASELINE = flags.DEFINE_bool("no_baseline", False, "skip the IP-Basic baseline")


def main(argv: list[str]) -> None:
    del argv
    logging.set_verbosity(logging.WARNING)
    from pathlib import Path

    if _PRED.value or _GT.value:
        from ldc_jax import evaluate_predictions

        args = ["--predictions", _PRED.value or "", "--groundtruth", _GT.value or ""]
        if _IMAGES.value:
            args += ["--images", _IMAGES.value]
        if _OUT.value:
            args += ["--out", _OUT.value]
        sys.exit(evaluate_predictions.main(args))

    from ldc_jax.eval_run import evaluate_checkpoint

    workdir = Path(_WORKDIR.value) if _WORKDIR.value else None
    ckpt = Path(_CKPT.value) if _CKPT.value else (workdir / "model" if workdir else None)
    if ckpt is None:
        raise app.UsageError("give --checkpoint, --workdir, or --predictions with --groundtruth")
    out = Path(_OUT.value) if _OUT.value else (workdir / "report" if workdir else ckpt.parent / "eval")
    metrics_jsonl = workdir / "metrics.jsonl" if workdir else None
    with input_errors_in_one_line("eval.py"):
        results = evaluate_checkpoint(_CONFIG.value, ckpt, out, baseline=not _NO_BASELINE.value,
                                      metrics_jsonl=metrics_jsonl)
    from ldc_jax.report import comparison_table

    print(comparison_table(results))
    print(f"report: {out / 'report.md'}")


if __name__ == "__main__":
    app.run(main, flags_parser=parse_flags)
