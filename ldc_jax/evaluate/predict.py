"""One image and its sparse depth in, a dense depth PNG out.

    python -m ldc_jax.predict --checkpoint DIR --image rgb.png --sparse sparse.png --output dense.png
        [--sparse-scale 256] [--color dense_color.png] [--flip-tta]

Any image size works: the input is edge-padded to a multiple of 16 and the
prediction cropped back. Depth PNGs are 16-bit, value / scale = metres.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from absl import flags

from ldc_jax import sharding
from ldc_jax.cli import parse_command, print_error
from ldc_jax.compile_cache import enable_compilation_cache
from ldc_jax.data import image_io
from ldc_jax.data.pipeline import to_model_inputs
from ldc_jax.evaluate import loop as eval_loop
from ldc_jax.evaluate import panels
from ldc_jax.models import checkpoint, functional


def predict_depth(checkpoint_dir: str | Path, rgb: np.ndarray, sparse: np.ndarray, *, flip_tta: bool = False) -> np.ndarray:
    """Dense depth (H, W, 1) metres from uint8 RGB (H, W, 3) and sparse metres (H, W, 1)."""
    model = checkpoint.load_model(checkpoint_dir, size_policy="pad")
    graphdef, params, batch_stats = functional.split_model(model, train=False)
    batch = {k: v[None] for k, v in to_model_inputs({"rgb": rgb, "sparse": sparse, "gt": sparse}).items()}
    predict = jax.jit(eval_loop.make_predict(functional.make_eval_forward(graphdef), flip_tta=flip_tta))
    mesh = sharding.make_mesh(1)
    out = predict(params, batch_stats, sharding.global_batch(mesh, batch))
    return np.maximum(np.asarray(jax.device_get(out["depth"]))[0], 0.0)


PROG = "python -m ldc_jax.predict"


def main(argv: list[str] | None = None) -> int:
    """``python -m ldc_jax.predict``: 0 when written, 2 for unusable inputs (one line)."""
    fv = flags.FlagValues()
    flags.DEFINE_string("checkpoint", None, "model directory: a trained WORKDIR/model or best, or "
                        "`python -m ldc_jax.convert` output", flag_values=fv, required=True)
    flags.DEFINE_string("image", None, "8-bit colour image (PNG/JPEG)", flag_values=fv, required=True)
    flags.DEFINE_string("sparse", None, "16-bit sparse depth PNG, 0 = no return", flag_values=fv, required=True)
    flags.DEFINE_string("output", None, "where the 16-bit dense depth PNG goes", flag_values=fv, required=True)
    flags.DEFINE_float("sparse-scale", image_io.KITTI_DEPTH_SCALE,
                       "PNG value per metre of --sparse (--output is always written at 256)", flag_values=fv)
    flags.DEFINE_string("color", "", "also write a colour-mapped picture of the prediction here", flag_values=fv)
    flags.DEFINE_bool("flip-tta", False, "average with the prediction of the mirrored input", flag_values=fv)
    flags.DEFINE_bool("compile-cache", True, "JAX's persistent compilation cache (ldc_jax.compile_cache)",
                      flag_values=fv)
    a = parse_command(PROG, "Dense depth from one image and its sparse depth.", fv, argv)
    try:
        rgb = image_io.read_rgb(a.image)
        sparse = image_io.read_depth(a.sparse, scale=a.sparse_scale)
        if sparse.shape[:2] != rgb.shape[:2]:
            raise image_io.DataError(f"{a.sparse}: {sparse.shape[1]}x{sparse.shape[0]} but {a.image} is {rgb.shape[1]}x{rgb.shape[0]}")
        checkpoint.read_metadata(a.checkpoint)  # before compiling anything
    except (image_io.DataError, FileNotFoundError) as e:
        return print_error(PROG, e, 2)
    enable_compilation_cache(a.compile_cache)
    dense = predict_depth(a.checkpoint, rgb, sparse, flip_tta=a.flip_tta)
    image_io.write_depth(a.output, dense)
    if a.color:
        image_io.write_rgb(a.color, panels.colorize_depth(dense, float(np.percentile(dense, 99)) or 1.0), bgr=True)
    print(f"wrote {a.output} ({dense.shape[1]}x{dense.shape[0]}, {float(dense.min()):.2f}-{float(dense.max()):.2f} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
