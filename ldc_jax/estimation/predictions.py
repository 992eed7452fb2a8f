"""Score a folder of predicted depth (or disparity) maps against ground truth, STEPS's way.

    python -m ldc_jax.estimation.predictions --predictions DIR --groundtruth DIR \
        [--out DIR] [--max-depth 60] [--min-depth 1e-5] [--no-median-scaling] \
        [--pred-kind depth|disparity] [--crop WxH]

Files are paired by stem (``a.npy`` with ``a.png``). A prediction is a ``.npy`` array
(H, W) or (H, W, 1) in metres (``--pred-kind disparity``: any positive disparity, scored
as depth ``1 / disp``; median scaling absorbs its scale) or a 16-bit PNG of metres x 256;
ground truth is a ``.npy`` in metres or such a PNG, 0 = no depth. ``--crop WxH``
centre-crops the ground truth first (RobotCar: ``1152x640``). The metrics are
:func:`ldc_jax.estimation.metrics.estimation_image_metrics`, averaged per image.

Prediction and ground truth must then have the same size: a mismatched size, a file
without its partner, a non-finite prediction, a ground truth with no valid pixel or a
non-positive median raises ``DataError`` with one line naming the file(s); the command
line prints ``PROG: error: <message>`` to stderr and exits with status 2. Ground-truth
values that are not finite are simply not valid pixels.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from absl import flags

from ldc_jax.cli import parse_command, print_error
from ldc_jax.data.image_io import DataError, read_depth
from ldc_jax.estimation.metrics import (
    METRIC_KEYS,
    centre_crop_gt,
    estimation_image_metrics,
    mean_metrics,
)
from ldc_jax.evaluate.report import json_safe

PROG = "python -m ldc_jax.estimation.predictions"
SUFFIXES = (".npy", ".png")
PRED_KINDS = ("depth", "disparity")


def _files_by_stem(folder: Path, what: str) -> dict[str, Path]:
    if not folder.is_dir():
        raise DataError(f"{folder}: {what} folder does not exist")
    files: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() not in SUFFIXES or not path.is_file():
            continue
        if path.stem in files:
            raise DataError(f"{path}: two {what} files named {path.stem} ({files[path.stem].name} too)")
        files[path.stem] = path
    if not files:
        raise DataError(f"{folder}: holds no {what} files ({', '.join(SUFFIXES)})")
    return files


def _listing(folder: Path, names: Sequence[str], limit: int = 3) -> str:
    shown = ", ".join(str(folder / n) for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _read_map(path: Path) -> np.ndarray:
    """A depth-like map (H, W) float64 from ``.npy`` or a 16-bit PNG (value / 256)."""
    if path.suffix.lower() == ".png":
        return read_depth(path)[..., 0].astype(np.float64)
    try:
        x = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise DataError(f"{path}: not a readable .npy array ({' '.join(str(e).split())})") from None
    if x.dtype.kind not in "fiu":
        raise DataError(f"{path}: expected a numeric array, got dtype {x.dtype}")
    x = np.asarray(x, np.float64)
    if x.ndim == 3 and x.shape[-1] == 1:
        x = x[..., 0]
    elif x.ndim == 3 and x.shape[0] == 1:
        x = x[0]
    if x.ndim != 2:
        raise DataError(f"{path}: expected an (H, W) or (H, W, 1) map, got shape {x.shape}")
    return x


def read_prediction(path: str | Path, pred_kind: str = "depth") -> np.ndarray:
    """A prediction file as depth (H, W) float64: metres, or ``1 / disparity`` for
    ``pred_kind="disparity"``. ``DataError`` naming the file for a non-finite value or a
    disparity that is not positive."""
    path = Path(path)
    if pred_kind not in PRED_KINDS:
        raise DataError(f"pred_kind must be one of {', '.join(PRED_KINDS)}, got {pred_kind!r}")
    x = _read_map(path)
    bad = int((~np.isfinite(x)).sum())
    if bad:
        raise DataError(f"{path}: the prediction holds {bad} NaN or infinite value(s)")
    if pred_kind == "disparity":
        non_positive = int((x <= 0).sum())
        if non_positive:
            raise DataError(f"{path}: {non_positive} disparity value(s) are not positive")
        x = 1.0 / x
    return x


def score_prediction_folders(pred_dir: str | Path, gt_dir: str | Path, *, pred_kind: str = "depth",
                             max_depth: float = 60.0, min_depth: float = 1e-5, median_scaling: bool = True,
                             crop: Sequence[int] | None = None) -> dict:
    """Score every prediction in ``pred_dir`` against the ground truth of the same stem in ``gt_dir``.

    ``crop = (width, height)`` centre-crops each ground truth first. Returns
    ``{"per_image_mean": {METRIC_KEYS}, "n_images", "median_scaling", "max_depth",
    "min_depth", "pred_kind", "crop", "per_image": {stem: metrics}}``, each image's metrics
    as :func:`~ldc_jax.estimation.metrics.estimation_image_metrics` returns them. Raises
    ``DataError`` (one line, naming the file) as the module docstring lists.
    """
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    preds = _files_by_stem(pred_dir, "prediction")
    gts = _files_by_stem(gt_dir, "ground-truth")
    no_pred = sorted(set(gts) - set(preds))
    if no_pred:
        names = [gts[s].name for s in no_pred]
        raise DataError(f"{len(no_pred)} ground-truth file(s) have no prediction in {pred_dir}: "
                        f"{_listing(gt_dir, names)}")
    no_gt = sorted(set(preds) - set(gts))
    if no_gt:
        names = [preds[s].name for s in no_gt]
        raise DataError(f"{len(no_gt)} prediction(s) have no ground truth in {gt_dir}: "
                        f"{_listing(pred_dir, names)}")

    per_image: dict[str, dict] = {}
    for stem in sorted(gts):
        pred_path, gt_path = preds[stem], gts[stem]
        pred = read_prediction(pred_path, pred_kind)
        gt = _read_map(gt_path)
        if crop is not None:
            gt = centre_crop_gt(gt, int(crop[0]), int(crop[1]))
        if pred.shape != gt.shape:
            cropped = " (after the crop)" if crop is not None else ""
            raise DataError(f"{pred_path} is {pred.shape[1]}x{pred.shape[0]} but {gt_path} is "
                            f"{gt.shape[1]}x{gt.shape[0]}{cropped}")
        try:
            per_image[stem] = estimation_image_metrics(pred, gt, min_depth=min_depth, max_depth=max_depth,
                                                       median_scaling=median_scaling)
        except DataError as e:
            # Only a ground truth without valid pixels is the ground truth's fault.
            culprit = gt_path if str(e).startswith("no valid ground-truth") else pred_path
            raise DataError(f"{culprit}: {e}") from None
    return {
        "per_image_mean": mean_metrics(list(per_image.values())),
        "n_images": len(per_image),
        "median_scaling": median_scaling,
        "max_depth": max_depth,
        "min_depth": min_depth,
        "pred_kind": pred_kind,
        "crop": None if crop is None else [int(crop[0]), int(crop[1])],
        "per_image": per_image,
    }


def write_metrics_json(result: dict, out_dir: str | Path) -> Path:
    """Write ``result`` to ``out_dir/metrics.json`` (strict JSON: non-finite numbers become
    strings) atomically, through a temporary file in the same folder. Returns the path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / "metrics.json"
    text = json.dumps(json_safe(result), indent=2, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=".metrics.", suffix=".json.tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


_HEADERS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")


def format_markdown(result: dict) -> str:
    """A one-row markdown table of ``result["per_image_mean"]`` with the protocol on a line above."""
    scaling = "median-scaled" if result["median_scaling"] else "no median scaling"
    lines = [f"{result['n_images']} images, {scaling}, {result['min_depth']:g} < gt < {result['max_depth']:g} m",
             "",
             "| " + " | ".join(_HEADERS) + " |",
             "|" + "---|" * len(_HEADERS),
             "| " + " | ".join(f"{result['per_image_mean'][k]:.3f}" for k in METRIC_KEYS) + " |"]
    return "\n".join(lines) + "\n"


def _parse_crop(text: str) -> tuple[int, int] | None:
    if not text:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise DataError(f"--crop: expected WxH such as 1152x640, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise DataError(f"--crop: width and height must be positive, got {text!r}")
    return w, h


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns 0, or 2 for bad input (one ``PROG: error:`` line on stderr)."""
    fv = flags.FlagValues()
    flags.DEFINE_string("predictions", None, "folder of predictions (.npy or 16-bit PNG)", flag_values=fv,
                        required=True)
    flags.DEFINE_string("groundtruth", None, "folder of ground truth (.npy or 16-bit PNG, metres)",
                        flag_values=fv, required=True)
    flags.DEFINE_string("out", None, "write metrics.json here", flag_values=fv)
    flags.DEFINE_float("max-depth", 60.0, "valid ground truth is below this (m); predictions are clipped to it",
                       flag_values=fv)
    flags.DEFINE_float("min-depth", 1e-5, "valid ground truth is above this (m)", flag_values=fv)
    flags.DEFINE_bool("no-median-scaling", False, "score the predictions as they are, without per-image "
                      "median scaling", flag_values=fv)
    flags.DEFINE_enum("pred-kind", "depth", list(PRED_KINDS), "depth: metres; disparity: scored as 1/disp",
                      flag_values=fv)
    flags.DEFINE_string("crop", "", "centre-crop the ground truth to WxH first (RobotCar: 1152x640)",
                        flag_values=fv)
    args = parse_command(PROG, "Monocular depth metrics (STEPS's protocol) of predictions against ground "
                         "truth, paired by file stem.", fv, argv)
    try:
        result = score_prediction_folders(
            args.predictions, args.groundtruth, pred_kind=args.pred_kind, max_depth=args.max_depth,
            min_depth=args.min_depth, median_scaling=not args.no_median_scaling, crop=_parse_crop(args.crop))
        if args.out:
            write_metrics_json(result, args.out)
    except (DataError, ValueError, OSError) as e:
        return print_error(PROG, " ".join(str(e).split()), 2)
    print(format_markdown(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
