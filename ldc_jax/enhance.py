"""Low-light enhancement: a folder of images through SCI or SCI+RICD (released or trained weights).

CLI::

    python -m ldc_jax.enhance run --weights medium.pt --input DIR --output DIR
    python -m ldc_jax.enhance run --weights runs/enhance_sci/model --input DIR --output DIR
    python -m ldc_jax.enhance train --config configs/enhance_sci.py --workdir runs/enhance_sci
    python -m ldc_jax.enhance compare --method SCI=medium.pt --synthetic 24 --folder DIR ...

``run`` reads every PNG/JPEG/BMP file directly inside ``--input`` (sorted by
name, any size, one image at a time, no resizing) and writes, for each input
``<stem>.<ext>``, into ``--output`` (created if missing):

- ``<stem>.png``: the enhanced image ``clamp(x / m, 0, 1)``, 8-bit RGB;
- ``<stem>_illumination.png``: the illumination map ``m`` (8-bit, one channel
  per model output channel: colour for SCI).

The I/O follows SCI's ``test.py``: the image is read as 8-bit RGB divided by
255, and the outputs are converted to 8-bit by truncation,
``np.clip(x * 255, 0, 255).astype(uint8)`` (not rounding), so that the PNG
results match SCI's published ones to within one grey level.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp")
WEIGHT_SUFFIXES: tuple[str, ...] = (".pt", ".pth", ".npz")
ILLUMINATION_SUFFIX = "_illumination"


class EnhanceError(ValueError):
    """Bad input to ``run``: a missing or empty folder, an unreadable image, unusable weights."""


# ---------------------------------------------------------------- image I/O


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as float32 RGB, shape (H, W, 3), values in [0, 1] (8-bit value / 255).

    Grey images are expanded to three channels and an alpha channel is dropped,
    as PIL's ``convert('RGB')`` does in SCI's loader. EXIF orientation is
    ignored (PIL does not apply it either). Raises ``EnhanceError`` naming the
    file when it cannot be read or decoded.
    """
    path = Path(path)
    try:
        # np.fromfile + imdecode rather than imread: works for any path encoding
        # and tells a missing file from an undecodable one.
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise EnhanceError(f"cannot read image {path}: {e.strerror or e}") from e
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) if buf.size else None
    if bgr is None:
        raise EnhanceError(f"cannot read image {path}: not a decodable PNG/JPEG/BMP file")
    if bgr.dtype != np.uint8:  # pragma: no cover - IMREAD_COLOR always gives 8-bit
        raise EnhanceError(f"cannot read image {path}: expected 8-bit data, got {bgr.dtype}")
    return np.ascontiguousarray(bgr[:, :, ::-1]).astype(np.float32) / np.float32(255.0)


def to_uint8(x: np.ndarray | jax.Array) -> np.ndarray:
    """Values in [0, 1] (any shape, e.g. HxWxC) to uint8 by truncation, as SCI's ``test.py``.

    ``np.clip(x * 255, 0, 255).astype(uint8)`` computed in float32: 0.999 * 255
    becomes 254, not 255. Rounding instead would change about half of the values
    relative to SCI's published results.
    """
    xf = np.asarray(x, dtype=np.float32)
    return np.clip(xf * np.float32(255.0), 0.0, 255.0).astype(np.uint8)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an 8-bit image, (H, W) grey, (H, W, 1) grey or (H, W, 3) RGB, as PNG."""
    path = Path(path)
    if image.dtype != np.uint8:
        raise ValueError(f"write_png wants uint8 data, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        image = np.ascontiguousarray(image[:, :, ::-1])  # cv2 writes BGR
    elif image.ndim != 2:
        raise ValueError(f"write_png wants (H, W), (H, W, 1) or (H, W, 3), got shape {image.shape}")
    ok, encoded = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - PNG encoding of uint8 data does not fail
        raise OSError(f"cannot encode {path} as PNG")
    encoded.tofile(path)
    return path


def list_images(input_dir: str | Path) -> list[Path]:
    """The PNG/JPEG/BMP files directly inside ``input_dir``, sorted by name.

    Raises ``EnhanceError`` naming the folder when it does not exist, is not a
    folder, or holds no such image.
    """
    input_dir = Path(input_dir)
    if not input_dir.exists():
        raise EnhanceError(f"input directory {input_dir} does not exist")
    if not input_dir.is_dir():
        raise EnhanceError(f"input {input_dir} is not a directory")
    images = sorted(
        (p for p in input_dir.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
        key=lambda p: p.name,
    )
    if not images:
        raise EnhanceError(
            f"input directory {input_dir} holds no images ({', '.join(IMAGE_SUFFIXES)})"
        )
    return images


# ---------------------------------------------------------------- model


def load_weights(weights: str | Path) -> nnx.Module:
    """The SCI test-time model of a released ``.pt``/``.pth``/``.npz`` state dict, or of an
    ldc_jax model checkpoint directory (``enhance train`` writes ``WORKDIR/model``), in eval mode."""
    weights = Path(weights)
    if not weights.exists():
        raise EnhanceError(f"weights file {weights} does not exist")
    if weights.is_dir():
        from ldc_jax import checkpoint

        meta = checkpoint.read_metadata(weights)
        if meta.get("model") != "sci":
            raise EnhanceError(f"{weights} holds a {meta.get('model')!r} model, not an enhancer (SCI)")
        model = checkpoint.load_model(weights)
        model.eval()
        return model
    if weights.suffix.lower() not in WEIGHT_SUFFIXES:
        raise EnhanceError(
            f"weights file {weights}: unknown type {weights.suffix!r} "
            f"(want {', '.join(WEIGHT_SUFFIXES)} or a model checkpoint directory)"
        )
    from ldc_jax.convert import load_released_sci

    return load_released_sci(weights)


@nnx.jit
def _forward(model: nnx.Module, image: jax.Array) -> tuple[jax.Array, jax.Array]:
    return model(image)


def enhance_image(model: nnx.Module, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run ``model`` (e.g. ``SCITestModel``, in eval mode) on one image.

    Args:
      model: maps (N, H, W, 3) in [0, 1] to ``(illumination, enhanced)``.
      rgb: float RGB image, (H, W, 3), values in [0, 1].

    Returns:
      ``(illumination, enhanced)`` as float32 NumPy arrays of shape (H, W, C)
      (C = 3 for SCI): illumination in [1e-4, 1], enhanced in [0, 1].

    The forward pass is jit-compiled (once per image size) and runs at full
    float32 precision (``default_matmul_precision("highest")``): SCI's batch
    norm multiplies by about 316 (running variance ~1e-6 against eps 1e-5), so
    reduced-precision (TF32/bf16) convolutions on a GPU would cost parity.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"enhance_image wants an (H, W, 3) RGB image, got shape {rgb.shape}")
    with jax.default_matmul_precision("highest"):
        illu, enhanced = _forward(model, jnp.asarray(rgb[None]))
    return np.asarray(illu[0], dtype=np.float32), np.asarray(enhanced[0], dtype=np.float32)


# ---------------------------------------------------------------- folder runner


def run(
    weights: str | Path | nnx.Module,
    input_dir: str | Path,
    output_dir: str | Path,
    *,
    log: Callable[[str], None] | None = print,
) -> list[Path]:
    """Enhance every image of ``input_dir`` into ``output_dir``.

    Args:
      weights: a released SCI state dict (``.pt``/``.pth``/``.npz``) or an
        already loaded model.
      input_dir: folder of PNG/JPEG/BMP images (not searched recursively).
      output_dir: created if missing; gets ``<stem>.png`` (enhanced, 8-bit RGB)
        and ``<stem>_illumination.png`` (8-bit) per input.
      log: receives one progress line per image (name, size, seconds); None for quiet.

    Returns:
      The written paths, in input order, enhanced then illumination per image.
    """
    images = list_images(input_dir)
    output_dir = Path(output_dir)

    stems: dict[str, Path] = {}
    for p in images:
        if p.stem in stems:
            raise EnhanceError(
                f"{stems[p.stem].name} and {p.name} in {input_dir} would both be written "
                f"as {p.stem}.png"
            )
        stems[p.stem] = p
    if output_dir.exists():
        inputs = {p.resolve() for p in images}
        for stem in stems:
            for name in (f"{stem}.png", f"{stem}{ILLUMINATION_SUFFIX}.png"):
                if (output_dir / name).resolve() in inputs:
                    raise EnhanceError(
                        f"writing {output_dir / name} would overwrite an input image; "
                        f"choose an output directory other than {input_dir}"
                    )

    model = weights if isinstance(weights, nnx.Module) else load_weights(weights)
    output_dir.mkdir(parents=True, exist_ok=True)

    written: list[Path] = []
    total = time.perf_counter()
    for n, path in enumerate(images, 1):
        start = time.perf_counter()
        rgb = read_rgb(path)
        illu, enhanced = enhance_image(model, rgb)
        written.append(write_png(output_dir / f"{path.stem}.png", to_uint8(enhanced)))
        illu_path = output_dir / f"{path.stem}{ILLUMINATION_SUFFIX}.png"
        written.append(write_png(illu_path, to_uint8(illu)))
        if log is not None:
            h, w = rgb.shape[:2]
            log(f"[{n}/{len(images)}] {path.name}  {w}x{h}  {time.perf_counter() - start:.2f} s")
    if log is not None:
        log(f"wrote {len(written)} files for {len(images)} images to {output_dir} "
            f"in {time.perf_counter() - total:.1f} s")
    return written


# ---------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m ldc_jax.enhance",
        description="Low-light enhancement with SCI / SCI+RICD: run, train, compare.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="{run,train,compare}")
    p_run = sub.add_parser("run", help="enhance a folder of images")
    p_run.add_argument(
        "--weights", required=True,
        help="released SCI state dict (.pt, .pth or .npz) or a model directory written by 'train'",
    )
    p_run.add_argument("--input", required=True, help="folder of PNG/JPEG/BMP images")
    p_run.add_argument(
        "--output", required=True, help="folder for the outputs (created if missing)"
    )
    # The train options are absl/ml_collections flags (--config, --config.x.y=..., --workdir),
    # parsed by ldc_jax.enhance_train's own flag set.
    sub.add_parser("train", help="train SCI or SCI+RICD self-supervised (--config FILE --workdir DIR)",
                   add_help=False)
    sub.add_parser("compare", help="the NIQE / DE / PSNR / SSIM table of several methods "
                                   "(python -m ldc_jax.enhance compare --help)", add_help=False)
    return parser


def _train_main(argv: Sequence[str]) -> int:
    from absl import flags

    from ldc_jax.cli import define_config_file, parse_flags

    command = ["python -m ldc_jax.enhance train", *argv]
    fv = flags.FlagValues()
    define_config_file("config", "configs/enhance_sci.py", "enhancement config file", flag_values=fv,
                       lock_config=True, sys_argv=command)
    flags.DEFINE_string("workdir", None, "checkpoints, logs, previews and the exported model", flag_values=fv)
    parse_flags(command, fv)  # bad flags or config overrides: one line on stderr, exit status 2
    if not fv.workdir:
        print("python -m ldc_jax.enhance train: error: --workdir is required", file=sys.stderr)
        return 2
    from ldc_jax.enhance_train import train

    try:
        train(fv.config, fv.workdir)
    except EnhanceError as e:  # an unusable image folder: one line naming it, no traceback
        print(f"python -m ldc_jax.enhance train: error: {e}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 bad input, 2 usage)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    command = argv[0] if argv else None
    if command == "train":
        return _train_main(argv[1:])
    if command == "compare":
        from ldc_jax.enhance_compare import main as compare_main

        return compare_main(argv[1:])
    args = parser.parse_args(argv)
    from ldc_jax.convert import ConversionError

    try:
        run(args.weights, args.input, args.output)
    except (EnhanceError, ConversionError, FileNotFoundError, ImportError) as e:
        print(f"{parser.prog} run: error: {e}", file=sys.stderr)
        return 1
    return 0


__all__ = [
    "EnhanceError",
    "IMAGE_SUFFIXES",
    "build_parser",
    "enhance_image",
    "list_images",
    "load_weights",
    "main",
    "read_rgb",
    "run",
    "to_uint8",
    "write_png",
]


if __name__ == "__main__":
    # Run the importable module's main: the data pipeline raises ldc_jax.enhance.EnhanceError,
    # which is not this __main__ copy's class.
    from ldc_jax.enhance import main as _main

    sys.exit(_main())
