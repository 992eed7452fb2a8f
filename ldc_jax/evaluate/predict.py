"""Dense depth PNGs from images and their sparse depth, or their raw LiDAR sweeps.

One frame, with a sparse depth PNG or a KITTI Velodyne sweep and its calibration::

    python -m ldc_jax.predict --checkpoint DIR --image rgb.png --sparse sparse.png --output dense.png
        [--sparse-scale 256] [--color dense_color.png] [--flip-tta]
    python -m ldc_jax.predict --checkpoint DIR --image rgb.png --velodyne 0000000005.bin
        --calib-cam-to-cam calib_cam_to_cam.txt --calib-velo-to-cam calib_velo_to_cam.txt
        --output dense.png [--save-sparse sparse.png]

A folder of frames (paired by file stem: ``IMAGES/x.png`` with ``SPARSE/x.png`` or
``VELODYNE/x.bin``; KITTI val_selection_cropped's ``<drive>_image_<frame>_<cam>.png`` also finds
its ``<drive>_velodyne_raw_<frame>_<cam>.png``), in batches of ``--batch-size`` frames of one size::

    python -m ldc_jax.predict --checkpoint DIR --images IMAGES (--sparse SPARSE | --velodyne VELODYNE
        --calib-cam-to-cam F --calib-velo-to-cam F) --output OUT [--color COLOR_DIR] [--save-sparse DIR]
        [--batch-size 4] [--kitti-submission]

A sweep is projected into rectified camera 2 at the image's own size
(``P_rect_02 @ R_rect_00 @ [R | T]``, ``sparse_from_velodyne``). Any image size
works: the model edge-pads to a multiple of 16 and crops back. Depth PNGs are
16-bit, value / scale = metres; outputs are always written at 256 (KITTI's
convention), each through a temporary file renamed into place, so an interrupted
run leaves no partial PNG under an output name.

In folder mode a frame whose image, sparse PNG or sweep is missing or unusable
is skipped with a one-line warning naming the file; the last line says how many
were written and skipped. The exit status is 0 when at least one frame was
written, 2 when none was, or when the command line, the folders, the calibration
or the checkpoint are unusable (one line, nothing written).
"""

from __future__ import annotations

import os
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
from absl import flags
from tqdm import tqdm

from ldc_jax import sharding
from ldc_jax.cli import parse_command, print_error
from ldc_jax.compile_cache import enable_compilation_cache
from ldc_jax.data import image_io, lidar
from ldc_jax.data.image_io import DataError
from ldc_jax.data.pipeline import to_model_inputs
from ldc_jax.evaluate import loop as eval_loop
from ldc_jax.evaluate import panels
from ldc_jax.models import checkpoint, functional
from ldc_jax.step_cache import CompiledPerSignature, StepCache


def make_predictor(checkpoint_dir: str | Path, *,
                   flip_tta: bool = False) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``predict(rgb, sparse) -> depth``: uint8 RGB (N, H, W, 3) and sparse metres
    (N, H, W, 1) to dense metres (N, H, W, 1), clamped at 0.

    The model runs with ``size_policy="pad"`` (edge-padded to its multiple of 16, cropped
    back); one program is compiled per batch shape, kept on disk beside JAX's cache when that
    is on (``ldc_jax.step_cache``).
    """
    meta = checkpoint.read_metadata(checkpoint_dir)
    cache = StepCache.for_jax_cache(
        eval_loop.predict_context(meta.get("model"), meta.get("model_config"), flip_tta=flip_tta))
    if cache is not None:
        cache.preload()  # the program of the last image size, loading while the weights do
    model = checkpoint.load_model(checkpoint_dir, size_policy="pad")
    graphdef, params, batch_stats = functional.split_model(model, train=False)
    predict = CompiledPerSignature(
        jax.jit(eval_loop.make_predict(functional.make_eval_forward(graphdef), flip_tta=flip_tta)), cache)
    mesh = sharding.make_mesh(1)

    def run(rgb: np.ndarray, sparse: np.ndarray) -> np.ndarray:
        examples = [to_model_inputs({"rgb": r, "sparse": s, "gt": s}) for r, s in zip(rgb, sparse, strict=True)]
        batch = {k: np.stack([e[k] for e in examples]) for k in examples[0]}
        out = predict(params, batch_stats, sharding.global_batch(mesh, batch))
        return np.maximum(np.asarray(jax.device_get(out["depth"])), 0.0)

    return run


def predict_depth(checkpoint_dir: str | Path, rgb: np.ndarray, sparse: np.ndarray, *,
                  flip_tta: bool = False) -> np.ndarray:
    """Dense depth (H, W, 1) metres from uint8 RGB (H, W, 3) and sparse metres (H, W, 1)."""
    return make_predictor(checkpoint_dir, flip_tta=flip_tta)(rgb[None], sparse[None])[0]


def _write_atomically(path: Path, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` to a hidden ``.png`` beside ``path``, then rename it to ``path``: a
    crash leaves either the old file or the whole new one, never a partial PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_depth_png(path: str | Path, depth_m: np.ndarray) -> Path:
    """Metres (H, W) or (H, W, 1) as a 16-bit PNG of round(depth * 256), atomically."""
    return _write_atomically(Path(path), lambda tmp: image_io.write_depth(tmp, depth_m))


def write_color_png(path: str | Path, depth_m: np.ndarray) -> Path:
    """A colour map of metres (H, W, 1), scaled to their 99th percentile, as an 8-bit PNG, atomically."""
    vmax = float(np.percentile(depth_m, 99)) or 1.0
    return _write_atomically(Path(path), lambda tmp: image_io.write_rgb(tmp, panels.colorize_depth(depth_m, vmax),
                                                                         bgr=True))


PROG = "python -m ldc_jax.predict"


def _define_flags() -> flags.FlagValues:
    fv = flags.FlagValues()
    flags.DEFINE_string("checkpoint", None, "model directory: a trained WORKDIR/model or best, or "
                        "`python -m ldc_jax.convert` output", flag_values=fv, required=True)
    flags.DEFINE_string("image", None, "8-bit colour image (PNG/JPEG): one frame", flag_values=fv)
    flags.DEFINE_string("images", None, "folder of 8-bit colour images: one prediction per image, paired with "
                        "--sparse or --velodyne (then folders) by file stem", flag_values=fv)
    flags.DEFINE_string("sparse", None, "16-bit sparse depth PNG, 0 = no return (with --images: their folder, "
                        "STEM.png)", flag_values=fv)
    flags.DEFINE_string("velodyne", None, "KITTI Velodyne sweep (.bin: float32 x, y, z, reflectance), instead of "
                        "--sparse; projected into rectified camera 2 at the image's size (with --images: their "
                        "folder, STEM.bin)", flag_values=fv)
    flags.DEFINE_string("calib-cam-to-cam", None, "with --velodyne: KITTI raw calib_cam_to_cam.txt (P_rect_02, "
                        "R_rect_00)", flag_values=fv)
    flags.DEFINE_string("calib-velo-to-cam", None, "with --velodyne: KITTI raw calib_velo_to_cam.txt (R, T)",
                        flag_values=fv)
    flags.DEFINE_string("output", None, "the 16-bit dense depth PNG (value / 256 = metres); with --images, the "
                        "folder for STEM.png", flag_values=fv, required=True)
    flags.DEFINE_string("save-sparse", "", "with --velodyne: also write the projected sparse depth as a 16-bit "
                        "PNG here (with --images: a folder)", flag_values=fv)
    flags.DEFINE_float("sparse-scale", image_io.KITTI_DEPTH_SCALE,
                       "PNG value per metre of --sparse (--output is always written at 256)", flag_values=fv)
    flags.DEFINE_string("color", "", "also write a colour-mapped picture of the prediction here (with --images: "
                        "a folder)", flag_values=fv)
    flags.DEFINE_integer("batch-size", 4, "with --images: frames per forward pass (all of one size)",
                         lower_bound=1, flag_values=fv)
    flags.DEFINE_bool("kitti-submission", False, "with --images: KITTI's depth completion benchmark layout: each "
                      "prediction named exactly as its image (image/NNNNNNNNNN.png -> OUTPUT/NNNNNNNNNN.png), one "
                      "flat folder, uint16 = round(depth * 256); only PNG images; no --color", flag_values=fv)
    flags.DEFINE_bool("flip-tta", False, "average with the prediction of the mirrored input", flag_values=fv)
    flags.DEFINE_bool("compile-cache", True, "JAX's persistent compilation cache (ldc_jax.compile_cache)",
                      flag_values=fv)
    return fv


def _check_command_line(a: types.SimpleNamespace) -> None:
    """``DataError`` for a combination of flags that cannot work."""
    if (a.image is None) == (a.images is None):
        raise DataError("give exactly one of --image (one frame) and --images (a folder)")
    if (a.sparse is None) == (a.velodyne is None):
        raise DataError("give exactly one of --sparse and --velodyne")
    calib = {"--calib-cam-to-cam": a.calib_cam_to_cam, "--calib-velo-to-cam": a.calib_velo_to_cam}
    if a.velodyne is not None:
        missing = [name for name, value in calib.items() if value is None]
        if missing:
            raise DataError(f"--velodyne needs {' and '.join(missing)}")
    else:
        given = [name for name, value in calib.items() if value is not None]
        if given:
            raise DataError(f"{' and '.join(given)} only go{'es' if len(given) == 1 else ''} with --velodyne")
        if a.save_sparse:
            raise DataError("--save-sparse only goes with --velodyne (with --sparse the map is the input)")
    if a.images is None:
        if a.kitti_submission:
            raise DataError("--kitti-submission goes with --images (a folder of frames)")
        for name, value in (("--output", a.output), ("--save-sparse", a.save_sparse)):
            if value and Path(value).suffix.lower() != ".png":
                raise DataError(f"{name}={value}: depth is written as a 16-bit PNG; give a .png path")
    elif a.kitti_submission and a.color:
        raise DataError("--kitti-submission writes depth PNGs only; drop --color")


def _same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name the same file or folder (neither need exist)."""
    return Path(a).resolve() == Path(b).resolve()


def _predict_one(a: types.SimpleNamespace) -> int:
    """One frame: ``--image`` with ``--sparse`` or ``--velodyne``."""
    try:
        for name, out in (("--output", a.output), ("--save-sparse", a.save_sparse), ("--color", a.color)):
            for source in (a.image, a.sparse, a.velodyne):
                if out and source and _same_file(out, source):
                    raise DataError(f"{name}={out} would overwrite the input {source}")
        rgb = image_io.read_rgb(a.image)
        h, w = rgb.shape[:2]
        if a.velodyne is not None:
            sparse = lidar.sparse_from_velodyne(a.velodyne, a.calib_cam_to_cam, a.calib_velo_to_cam, h, w)
        else:
            sparse = image_io.read_depth(a.sparse, scale=a.sparse_scale)
            if sparse.shape[:2] != (h, w):
                raise DataError(f"{a.sparse}: {sparse.shape[1]}x{sparse.shape[0]} but {a.image} is {w}x{h}")
        checkpoint.read_metadata(a.checkpoint)  # before compiling anything
    except (DataError, FileNotFoundError) as e:
        return print_error(PROG, e, 2)
    enable_compilation_cache(a.compile_cache)
    dense = predict_depth(a.checkpoint, rgb, sparse, flip_tta=a.flip_tta)
    try:
        write_depth_png(a.output, dense)
        if a.save_sparse:
            write_depth_png(a.save_sparse, sparse)
        if a.color:
            write_color_png(a.color, dense)
    except (DataError, OSError) as e:
        return print_error(PROG, e, 1)
    print(f"wrote {a.output} ({w}x{h}, {float(dense.min()):.2f}-{float(dense.max()):.2f} m)")
    return 0


@dataclass(frozen=True)
class Frame:
    """One frame of folder mode: its input files and where its outputs go."""

    image: Path
    depth: Path  # the sparse PNG or the Velodyne sweep
    output: Path
    save_sparse: Path | None
    color: Path | None


def _folder(path: str, flag: str) -> Path:
    """``path`` as a folder; ``DataError`` naming it and ``flag`` otherwise."""
    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: {flag} folder does not exist")
    if not p.is_dir():
        raise DataError(f"{p}: {flag} must be a folder with --images")
    return p


def _sparse_png(folder: Path, stem: str) -> Path:
    """``folder/<stem>.png``, or KITTI val_selection_cropped's name for the image's sparse
    input (``<drive>_image_<frame>_<cam>`` -> ``<drive>_velodyne_raw_<frame>_<cam>``) where only that exists."""
    same = folder / f"{stem}.png"
    if not same.exists() and "_image_" in stem:
        kitti = folder / f"{stem.replace('_image_', '_velodyne_raw_', 1)}.png"
        if kitti.exists():
            return kitti
    return same


def _frames(a: types.SimpleNamespace) -> list[Frame]:
    """The frames of ``--images``, paired by stem; ``DataError`` for an unusable layout."""
    images = image_io.list_images(a.images)
    velodyne = a.velodyne is not None
    depth_dir = _folder(a.velodyne, "--velodyne") if velodyne else _folder(a.sparse, "--sparse")
    out_dir = Path(a.output)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"{out_dir}: --output must be a folder with --images")
    outputs = {"--output": out_dir}
    if a.save_sparse:
        outputs["--save-sparse"] = Path(a.save_sparse)
    if a.color:
        outputs["--color"] = Path(a.color)
    for name, folder in outputs.items():
        for source in (Path(a.images), depth_dir):
            if _same_file(folder, source):
                raise DataError(f"{name}={folder} is the input folder {source}: its files would be overwritten")
    if len(set(outputs.values())) < len(outputs):
        raise DataError(f"{', '.join(outputs)} must be different folders")
    by_stem: dict[str, Path] = {}
    for image in images:
        if image.stem in by_stem:
            raise DataError(f"{image} and {by_stem[image.stem]} share the stem {image.stem!r}: their outputs "
                            f"would collide")
        by_stem[image.stem] = image
        if a.kitti_submission and image.suffix.lower() != ".png":
            raise DataError(f"{image}: --kitti-submission names each prediction as its image, and KITTI's images "
                            f"are .png")
    frames = []
    for image in images:
        name = image.name if a.kitti_submission else f"{image.stem}.png"
        frames.append(Frame(
            image=image,
            depth=depth_dir / f"{image.stem}.bin" if velodyne else _sparse_png(depth_dir, image.stem),
            output=out_dir / name,
            save_sparse=Path(a.save_sparse) / f"{image.stem}.png" if a.save_sparse else None,
            color=Path(a.color) / f"{image.stem}.png" if a.color else None,
        ))
    return frames


def _progress(total: int) -> tqdm:
    """A tqdm bar of frames and frames/s on stderr; off where stderr is not a terminal."""
    return tqdm(total=total, unit="frame", desc="predict", dynamic_ncols=True, file=sys.stderr, disable=None)


def _predict_folder(a: types.SimpleNamespace) -> int:
    """``--images`` with ``--sparse`` or ``--velodyne`` folders: one PNG per frame."""
    try:
        frames = _frames(a)
        calib = None
        if a.velodyne is not None:
            calib = lidar.read_kitti_calib(a.calib_cam_to_cam, a.calib_velo_to_cam, cam=lidar.KITTI_CAMERA)
        checkpoint.read_metadata(a.checkpoint)  # before compiling anything
    except (DataError, FileNotFoundError) as e:
        return print_error(PROG, e, 2)
    enable_compilation_cache(a.compile_cache)
    predict = make_predictor(a.checkpoint, flip_tta=a.flip_tta)

    def load(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        rgb = image_io.read_rgb(frame.image)
        h, w = rgb.shape[:2]
        if calib is not None:
            sparse = lidar.project_sweep(lidar.read_kitti_velodyne(frame.depth), *calib, h, w, source=frame.depth)
        else:
            sparse = image_io.read_depth(frame.depth, scale=a.sparse_scale)
            if sparse.shape[:2] != (h, w):
                raise DataError(f"{frame.depth}: {sparse.shape[1]}x{sparse.shape[0]} but {frame.image} is {w}x{h}")
        return rgb, sparse

    written = skipped = 0
    bar = _progress(len(frames))
    start = time.perf_counter()

    def run(group: list[tuple[Frame, np.ndarray, np.ndarray]]) -> None:
        nonlocal written
        # A short last batch is padded with its last frame: one compiled program per image size.
        padded = group + [group[-1]] * (a.batch_size - len(group))
        dense = predict(np.stack([g[1] for g in padded]), np.stack([g[2] for g in padded]))
        for (frame, _, sparse), depth in zip(group, dense[:len(group)], strict=True):
            write_depth_png(frame.output, depth)
            if frame.save_sparse is not None:
                write_depth_png(frame.save_sparse, sparse)
            if frame.color is not None:
                write_color_png(frame.color, depth)
            written += 1
            bar.update(1)

    pending: dict[tuple[int, int], list[tuple[Frame, np.ndarray, np.ndarray]]] = {}
    try:
        for frame in frames:
            try:
                rgb, sparse = load(frame)
            except DataError as e:
                skipped += 1
                bar.update(1)
                tqdm.write(f"{PROG}: warning: skipping {frame.image.name}: {e}", file=sys.stderr)
                continue
            group = pending.setdefault(rgb.shape[:2], [])
            group.append((frame, rgb, sparse))
            if len(group) == a.batch_size:
                run(pending.pop(rgb.shape[:2]))
        for group in pending.values():
            run(group)
    except (DataError, OSError) as e:
        bar.close()
        return print_error(PROG, e, 1)
    bar.close()
    seconds = time.perf_counter() - start
    summary = f"written {written}, skipped {skipped} of {len(frames)} frames in {a.output} ({seconds:.1f} s"
    summary += f", {written / seconds:.2f} frames/s, compiling included)" if written else ")"
    print(summary)
    if a.kitti_submission and skipped:
        print(f"{PROG}: warning: the submission in {a.output} is incomplete: {skipped} of {len(frames)} "
              f"predictions are missing", file=sys.stderr)
    if not written:
        return print_error(PROG, f"no frame of {a.images} could be predicted", 2)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m ldc_jax.predict``: 0 when written, 2 for unusable inputs (one line), 1 when writing fails."""
    a = parse_command(PROG, "Dense depth from images and their sparse depth or LiDAR sweeps.", _define_flags(), argv)
    try:
        _check_command_line(a)
    except DataError as e:
        return print_error(PROG, e, 2)
    return _predict_one(a) if a.images is None else _predict_folder(a)


if __name__ == "__main__":
    sys.exit(main())
