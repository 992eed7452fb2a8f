"""Score a folder of predicted depth PNGs against a folder of ground truth, KITTI-devkit style.

    python -m ldc_jax.evaluate.predictions --predictions DIR --groundtruth DIR \
        [--images DIR] [--out DIR] [--units m|kitti]

Both folders hold 16-bit PNGs (value / ``scale`` = metres, 0 = no depth).
Unlike the devkit, which pairs files by sorted position, files are paired by
name: a ground-truth file without a prediction, or a prediction without ground
truth, is an error naming the file(s). As in the devkit, holes (0) in a
prediction are filled before scoring (:func:`ldc_jax.metrics.depth.kitti_fill_holes`;
``--no-fill`` scores the prediction as it is) and every image weighs the same
in the mean. The metrics are those of :mod:`ldc_jax.metrics.depth` (released
LDCNet forms and devkit forms side by side); ``--images`` names a folder of the
input RGB images (same names) for the dark / normal / overexposed breakdown.

Every unusable file (missing, unreadable, truncated, not 16-bit, wrong size)
raises ``DataError`` naming it; the command line prints ``PROG: error: <message>``
on one line to stderr and exits with status 2.
"""

from __future__ import annotations

import json
import struct
import sys
import zlib
from collections.abc import Sequence
from pathlib import Path

from absl import flags

from ldc_jax.cli import parse_command, print_error
from ldc_jax.data.image_io import KITTI_DEPTH_SCALE, DataError, gray_of, read_depth, read_rgb
from ldc_jax.evaluate.report import json_safe
from ldc_jax.metrics.depth import (
    DEFAULT_BRIGHT_THRESHOLD,
    DEFAULT_DARK_THRESHOLD,
    DEFAULT_DEPTH_EDGES,
    DepthMetrics,
    format_markdown,
    kitti_fill_holes,
    to_kitti_units,
)

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_png_file(path: str | Path) -> None:
    """Walk the PNG chunk structure of ``path``; raise ``DataError`` if it is not a whole PNG.

    libpng reports some truncations on stderr by itself before OpenCV gives up;
    checking the signature, every chunk's length and CRC and the closing IEND
    first keeps a broken file to one clear message.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file does not exist")
    data = path.read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        raise DataError(f"{path}: not a PNG file (bad signature)")
    pos = len(_PNG_SIGNATURE)
    first = True
    while True:
        if pos + 8 > len(data):
            raise DataError(
                f"{path}: truncated PNG (ends at byte {len(data)} without an IEND chunk)"
            )
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 12 + length
        name = ctype.decode("latin-1")
        if end > len(data):
            raise DataError(
                f"{path}: truncated PNG (chunk {name} at byte {pos} needs {end} bytes, "
                f"the file has {len(data)})"
            )
        if first and ctype != b"IHDR":
            raise DataError(f"{path}: corrupt PNG (first chunk is {name!r}, not IHDR)")
        first = False
        (crc,) = struct.unpack(">I", data[end - 4 : end])
        if zlib.crc32(data[pos + 4 : end - 4]) != crc:
            raise DataError(f"{path}: corrupt PNG (CRC mismatch in chunk {name} at byte {pos})")
        if ctype == b"IEND":
            return
        pos = end


def _png_names(folder: Path, what: str) -> list[str]:
    if not folder.is_dir():
        raise DataError(f"{folder}: {what} folder does not exist")
    return sorted(p.name for p in folder.iterdir() if p.suffix == ".png" and p.is_file())


def _listing(folder: Path, names: Sequence[str], limit: int = 5) -> str:
    shown = ", ".join(str(folder / n) for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def evaluate_prediction_dirs(
    pred_dir: str | Path,
    gt_dir: str | Path,
    *,
    scale: float = KITTI_DEPTH_SCALE,
    luma_dir: str | Path | None = None,
    fill_holes: bool = True,
    dark_threshold: float = DEFAULT_DARK_THRESHOLD,
    bright_threshold: float = DEFAULT_BRIGHT_THRESHOLD,
    depth_edges: Sequence[float] = DEFAULT_DEPTH_EDGES,
) -> dict:
    """Metrics of the predictions in ``pred_dir`` against ``gt_dir`` (``*.png`` paired by name).

    Args:
      pred_dir, gt_dir: folders of 16-bit depth PNGs, value / ``scale`` metres.
      scale: PNG value per metre (256 for KITTI).
      luma_dir: optional folder of the input RGB images, same file names, for
        the night-aware breakdown.
      fill_holes: fill prediction holes as the devkit does before scoring.
      dark_threshold, bright_threshold, depth_edges: see ``DepthMetrics``.

    Returns:
      ``DepthMetrics.result()`` (metres, 1/m) plus ``sources``: the folders,
      scale, whether holes were filled, and how the files were paired.

    Raises:
      DataError: naming the file(s), for unpaired files, an empty ground-truth
        folder, an unreadable / truncated / non-16-bit file, a size mismatch,
        or a ground-truth map without a valid pixel (the devkit refuses those too).
    """
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    gt_names = _png_names(gt_dir, "ground-truth")
    pred_names = _png_names(pred_dir, "prediction")
    if not gt_names:
        raise DataError(f"{gt_dir}: no *.png ground-truth files")
    missing = sorted(set(gt_names) - set(pred_names))
    if missing:
        raise DataError(
            f"{len(missing)} ground-truth file(s) without a prediction in {pred_dir}: "
            + _listing(gt_dir, missing)
        )
    extra = sorted(set(pred_names) - set(gt_names))
    if extra:
        raise DataError(
            f"{len(extra)} prediction file(s) without ground truth in {gt_dir}: "
            + _listing(pred_dir, extra)
        )
    img_dir = None if luma_dir is None else Path(luma_dir)
    if img_dir is not None and not img_dir.is_dir():
        raise DataError(f"{img_dir}: image folder does not exist")

    acc = DepthMetrics(
        dark_threshold=dark_threshold, bright_threshold=bright_threshold, depth_edges=depth_edges
    )
    for name in gt_names:
        gt_path, pred_path = gt_dir / name, pred_dir / name
        check_png_file(gt_path)
        gt = read_depth(gt_path, scale=scale)
        if not (gt > 0).any():
            raise DataError(f"{gt_path}: ground truth has no valid pixel")
        check_png_file(pred_path)
        pred = read_depth(pred_path, scale=scale)
        if pred.shape != gt.shape:
            raise DataError(
                f"{pred_path}: prediction is {pred.shape[1]}x{pred.shape[0]} but the ground "
                f"truth {gt_path} is {gt.shape[1]}x{gt.shape[0]}"
            )
        luma = None
        if img_dir is not None:
            img_path = img_dir / name
            check_png_file(img_path)
            rgb = read_rgb(img_path)
            if rgb.shape[:2] != gt.shape[:2]:
                raise DataError(
                    f"{img_path}: image is {rgb.shape[1]}x{rgb.shape[0]} but the ground truth "
                    f"{gt_path} is {gt.shape[1]}x{gt.shape[0]}"
                )
            luma = gray_of(rgb)
        if fill_holes:
            pred = kitti_fill_holes(pred)
        acc.add(pred, gt, luma=luma, name=name)
    result = acc.result()
    result["sources"] = {
        "predictions": str(pred_dir),
        "groundtruth": str(gt_dir),
        "images": None if img_dir is None else str(img_dir),
        "scale": float(scale),
        "fill_holes": bool(fill_holes),
        "pairing": "by file name (*.png)",
    }
    return result


def score_folders(
    predictions: Path,
    groundtruth: Path,
    *,
    images: Path | None = None,
    out: Path | None = None,
    units: str = "m",
    scale: float = KITTI_DEPTH_SCALE,
    fill_holes: bool = True,
    dark_threshold: float = DEFAULT_DARK_THRESHOLD,
    bright_threshold: float = DEFAULT_BRIGHT_THRESHOLD,
    depth_edges: Sequence[float] = DEFAULT_DEPTH_EDGES,
    per_image: bool = False,
) -> str:
    """Score the folders (``evaluate_prediction_dirs``); with ``out``, write ``metrics.json``
    (in ``units``) and ``metrics.md`` there. Returns the markdown; raises ``DataError``."""
    result = evaluate_prediction_dirs(
        predictions, groundtruth, scale=scale, luma_dir=images, fill_holes=fill_holes,
        dark_threshold=dark_threshold, bright_threshold=bright_threshold, depth_edges=tuple(depth_edges),
    )
    text = format_markdown(result, units=units, per_image=per_image)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        saved = to_kitti_units(result) if units == "kitti" else result
        (out / "metrics.json").write_text(json.dumps(json_safe(saved), indent=2, allow_nan=False) + "\n")
        (out / "metrics.md").write_text(text)
    return text


PROG = "python -m ldc_jax.evaluate.predictions"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns 0, or 2 for bad input (one ``PROG: error:`` line on stderr)."""
    fv = flags.FlagValues()
    flags.DEFINE_string("predictions", None, "folder of predicted 16-bit PNGs", flag_values=fv, required=True)
    flags.DEFINE_string("groundtruth", None, "folder of ground-truth 16-bit PNGs", flag_values=fv, required=True)
    flags.DEFINE_string("images", None, "folder of input RGB images (same names)", flag_values=fv)
    flags.DEFINE_string("out", None, "write metrics.json and metrics.md here", flag_values=fv)
    flags.DEFINE_enum("units", "m", ["m", "kitti"], "m: m, 1/m; kitti: mm, 1/km", flag_values=fv)
    flags.DEFINE_float("scale", KITTI_DEPTH_SCALE, "PNG value per metre", flag_values=fv)
    flags.DEFINE_bool("no-fill", False, "do not fill prediction holes first", flag_values=fv)
    flags.DEFINE_float("dark-threshold", DEFAULT_DARK_THRESHOLD, "mean luma below which an image is dark",
                       flag_values=fv)
    flags.DEFINE_float("bright-threshold", DEFAULT_BRIGHT_THRESHOLD, "mean luma above which an image is "
                       "overexposed", flag_values=fv)
    flags.DEFINE_string("depth-edges", ",".join(f"{e:g}" for e in DEFAULT_DEPTH_EDGES),
                        "comma-separated inner edges (m) of the gt-depth bins", flag_values=fv)
    flags.DEFINE_bool("per-image", False, "add a per-image table", flag_values=fv)
    args = parse_command(PROG, "Depth metrics of predicted PNGs against ground truth (paired by file name).", fv,
                         argv)
    try:
        try:
            edges = tuple(float(x) for x in args.depth_edges.split(",") if x.strip())
        except ValueError as e:
            raise DataError(f"--depth-edges: {e}") from None
        text = score_folders(
            Path(args.predictions), Path(args.groundtruth), images=Path(args.images) if args.images else None,
            out=Path(args.out) if args.out else None, units=args.units, scale=args.scale,
            fill_holes=not args.no_fill, dark_threshold=args.dark_threshold,
            bright_threshold=args.bright_threshold, depth_edges=edges, per_image=args.per_image,
        )
    except (DataError, ValueError, OSError) as e:
        message = " ".join(str(e).split())
        return print_error(PROG, message, 2)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
