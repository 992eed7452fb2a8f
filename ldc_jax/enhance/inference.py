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

import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.data.image_io import DataError, list_images, read_rgb, to_float, to_uint8, write_rgb
from ldc_jax.models import checkpoint
from ldc_jax.models.convert import load_released_sci

WEIGHT_SUFFIXES: tuple[str, ...] = (".pt", ".pth", ".npz")
ILLUMINATION_SUFFIX = "_illumination"


# ---------------------------------------------------------------- model


def load_weights(weights: str | Path) -> nnx.Module:
    """The SCI test-time model of a released ``.pt``/``.pth``/``.npz`` state dict, or of an
    ldc_jax model checkpoint directory (``enhance train`` writes ``WORKDIR/model``), in eval mode."""
    weights = Path(weights)
    if not weights.exists():
        raise DataError(f"weights file {weights} does not exist")
    if weights.is_dir():
        meta = checkpoint.read_metadata(weights)
        if meta.get("model") != "sci":
            raise DataError(f"{weights} holds a {meta.get('model')!r} model, not an enhancer (SCI)")
        model = checkpoint.load_model(weights)
        model.eval()
        return model
    if weights.suffix.lower() not in WEIGHT_SUFFIXES:
        raise DataError(
            f"weights file {weights}: unknown type {weights.suffix!r} "
            f"(want {', '.join(WEIGHT_SUFFIXES)} or a model checkpoint directory)"
        )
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
            raise DataError(
                f"{stems[p.stem].name} and {p.name} in {input_dir} would both be written "
                f"as {p.stem}.png"
            )
        stems[p.stem] = p
    if output_dir.exists():
        inputs = {p.resolve() for p in images}
        for stem in stems:
            for name in (f"{stem}.png", f"{stem}{ILLUMINATION_SUFFIX}.png"):
                if (output_dir / name).resolve() in inputs:
                    raise DataError(
                        f"writing {output_dir / name} would overwrite an input image; "
                        f"choose an output directory other than {input_dir}"
                    )

    model = weights if isinstance(weights, nnx.Module) else load_weights(weights)
    output_dir.mkdir(parents=True, exist_ok=True)

    written: list[Path] = []
    total = time.perf_counter()
    for n, path in enumerate(images, 1):
        start = time.perf_counter()
        rgb = to_float(read_rgb(path))
        illu, enhanced = enhance_image(model, rgb)
        written.append(write_rgb(output_dir / f"{path.stem}.png", to_uint8(enhanced)))
        illu_path = output_dir / f"{path.stem}{ILLUMINATION_SUFFIX}.png"
        written.append(write_rgb(illu_path, to_uint8(illu)))
        if log is not None:
            h, w = rgb.shape[:2]
            log(f"[{n}/{len(images)}] {path.name}  {w}x{h}  {time.perf_counter() - start:.2f} s")
    if log is not None:
        log(f"wrote {len(written)} files for {len(images)} images to {output_dir} "
            f"in {time.perf_counter() - total:.1f} s")
    return written
