"""Evaluate LDCNet.

    python eval.py --config configs/demo.py --checkpoint runs/demo/model --out runs/demo/report
    python eval.py --predictions DIR --groundtruth DIR [--images DIR] [--out DIR]   # any method's 16-bit PNGs
    python eval.py --task estimation --predictions DIR --groundtruth DIR [--max-depth 60] [--no-median-scaling]
    python eval.py --task estimation --config configs/estimation_demo.py --checkpoint runs/est/model [--out DIR]

The first form evaluates a model checkpoint (trained, or converted with
``python -m ldc_jax.convert``) on the config's test split, with the classical
IP-Basic baseline beside it, and writes metrics.json, metrics.md, 16-bit and
coloured predictions, panels and report.md. The second is the KITTI-devkit-like
mode over saved depth maps. The third scores monocular depth estimates (``.npy`` metres
or disparity, or 16-bit PNGs) by STEPS's protocol, per-image median scaling included,
into OUT/metrics.json (``ldc_jax.estimation.predictions``; OUT defaults to
PREDICTIONS/../eval). The fourth evaluates an exported depth-estimation model on its
config's test split by the same protocol (``ldc_jax.estimation.evaluate``), with panels.
"""

from __future__ import annotations

from pathlib import Path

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
_CACHE = flags.DEFINE_bool("compile_cache", True, "JAX's persistent compilation cache (ldc_jax.compile_cache)")
_TASK = flags.DEFINE_enum("task", "completion", ["completion", "estimation"],
                          "completion: depth completion; estimation: monocular depth (a model or saved predictions)")
_MAX_DEPTH = flags.DEFINE_float("max-depth", 60.0, "estimation: valid ground truth is below this (m)")
_NO_MEDIAN = flags.DEFINE_bool("no-median-scaling", False, "estimation: no per-image median scaling")
_PRED_KIND = flags.DEFINE_enum("pred-kind", "depth", ["depth", "disparity"],
                               "estimation: .npy predictions hold depth (m) or disparity")


def main(argv: list[str]) -> None:
    del argv
    logging.set_verbosity(logging.WARNING)
    # Imported after flag parsing, so that --help and a bad flag answer before JAX starts up.
    from ldc_jax.compile_cache import enable_compilation_cache  # noqa: PLC0415
    from ldc_jax.evaluate.predictions import score_folders  # noqa: PLC0415
    from ldc_jax.evaluate.report import comparison_table  # noqa: PLC0415
    from ldc_jax.evaluate.run import evaluate_checkpoint  # noqa: PLC0415

    enable_compilation_cache(_CACHE.value)

    if _TASK.value == "estimation" and not (_PRED.value or _GT.value):
        workdir = Path(_WORKDIR.value) if _WORKDIR.value else None
        ckpt = Path(_CKPT.value) if _CKPT.value else (workdir / "model" if workdir else None)
        if ckpt is None:
            raise app.UsageError("--task estimation: give --checkpoint (or --workdir), or --predictions "
                                 "with --groundtruth")
        from ldc_jax.estimation.evaluate import evaluate_model  # noqa: PLC0415
        from ldc_jax.estimation.predictions import format_markdown  # noqa: PLC0415
        from ldc_jax.estimation.run import load_estimation_model  # noqa: PLC0415

        out = Path(_OUT.value) if _OUT.value else ckpt.resolve().parent / "eval"
        with input_errors_in_one_line("eval.py"):
            result = evaluate_model(load_estimation_model(ckpt), _CONFIG.value, out)
        print(format_markdown(result), end="")
        print(f"metrics: {out / 'metrics.json'}")
        return

    if _TASK.value == "estimation":
        if not (_PRED.value and _GT.value):
            raise app.UsageError("--task estimation scores saved predictions: give --predictions and --groundtruth")
        from ldc_jax.estimation.predictions import (  # noqa: PLC0415
            format_markdown,
            score_prediction_folders,
            write_metrics_json,
        )

        with input_errors_in_one_line("eval.py"):
            result = score_prediction_folders(_PRED.value, _GT.value, pred_kind=_PRED_KIND.value,
                                              max_depth=_MAX_DEPTH.value, median_scaling=not _NO_MEDIAN.value)
            out = Path(_OUT.value) if _OUT.value else Path(_PRED.value).resolve().parent / "eval"
            path = write_metrics_json(result, out)
        print(format_markdown(result), end="")
        print(f"metrics: {path}")
        return

    if _PRED.value or _GT.value:
        if not (_PRED.value and _GT.value):
            raise app.UsageError("--predictions and --groundtruth go together")
        with input_errors_in_one_line("eval.py"):
            print(score_folders(Path(_PRED.value), Path(_GT.value), images=Path(_IMAGES.value) if _IMAGES.value else None,
                                out=Path(_OUT.value) if _OUT.value else None), end="")
        return

    workdir = Path(_WORKDIR.value) if _WORKDIR.value else None
    ckpt = Path(_CKPT.value) if _CKPT.value else (workdir / "model" if workdir else None)
    if ckpt is None:
        raise app.UsageError("give --checkpoint, --workdir, or --predictions with --groundtruth")
    out = Path(_OUT.value) if _OUT.value else (workdir / "report" if workdir else ckpt.parent / "eval")
    metrics_jsonl = workdir / "metrics.jsonl" if workdir else None
    with input_errors_in_one_line("eval.py"):
        results = evaluate_checkpoint(_CONFIG.value, ckpt, out, baseline=not _NO_BASELINE.value,
                                      metrics_jsonl=metrics_jsonl)
    print(comparison_table(results))
    print(f"report: {out / 'report.md'}")


if __name__ == "__main__":
    app.run(main, flags_parser=parse_flags)
