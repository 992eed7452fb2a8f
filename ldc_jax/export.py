"""Depth completion as a serialised ``jax.export`` program, callable without ldc_jax.

    python -m ldc_jax.export --checkpoint DIR --out model.jaxexport --height H --width W
        [--batch B|dynamic] [--platforms cpu,cuda] [--weights-as-args]

Writes ``OUT`` (``Exported.serialize()`` bytes) and ``OUT.json`` (what the inputs and
the output are, the model config, versions); with ``--weights-as-args`` also
``OUT.weights.npz``. Each file is written to a temporary file in the same folder and
renamed, so none is ever half-written.

The exported function is LDCNet in evaluation mode (running batch statistics), the
function ``python -m ldc_jax.predict`` computes without ``--flip-tta``, clamped at 0 as
``predict`` clamps (with the weights as arguments its numbers are predict's to the bit;
baked in, XLA folds constants at compile time and the last float32 bits may differ)::

    depth = f(rgb, gray, sparse)                        # weights baked in (default)
    depth = f(params, batch_stats, rgb, gray, sparse)   # --weights-as-args

with ``rgb`` (N, H, W, 3) in [0, 1], ``gray`` (N, H, W, 1) its luma in [0, 1] (OpenCV's
RGB->GRAY of the 8-bit image / 255), ``sparse`` (N, H, W, 1) LiDAR depth in metres
(0 = no return), all float32 NHWC, and ``depth`` (N, H, W, 1) float32 metres. H and W
must be multiples of the model's size multiple (16, or 32 with ``first_stride=2``).
``params`` and ``batch_stats`` are flat lists of arrays (``jax.tree.leaves`` order of
the model's NNX state), stored in the npz as ``params_0000``, ``params_0001``, ... and
``batch_stats_0000``, ...; ``OUT.json`` lists their counts, paths, shapes and dtypes.

Reading it back needs only jax (and numpy)::

    import jax, json, numpy as np
    meta = json.load(open("model.jaxexport.json"))
    exp = jax.export.deserialize(bytearray(open("model.jaxexport", "rb").read()))
    depth = exp.call(rgb, gray, sparse)
    # --weights-as-args:
    w = np.load("model.jaxexport.weights.npz")
    params = [w[f"params_{i:04d}"] for i in range(meta["weights"]["params"]["count"])]
    batch_stats = [w[f"batch_stats_{i:04d}"] for i in range(meta["weights"]["batch_stats"]["count"])]
    depth = exp.call(params, batch_stats, rgb, gray, sparse)
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from absl import flags

from ldc_jax.cli import REPO_ROOT, parse_command, print_error
from ldc_jax.data.image_io import KITTI_DEPTH_SCALE
from ldc_jax.evaluate import loop as eval_loop
from ldc_jax.models import checkpoint, functional
from ldc_jax.models.ldcnet import LDCNetConfig

PROG = "python -m ldc_jax.export"
INPUT_NAMES = ("rgb", "gray", "sparse")
_CHANNELS = {"rgb": 3, "gray": 1, "sparse": 1}
_UNITS = {
    "rgb": "colour in [0, 1] (8-bit RGB / 255)",
    "gray": "luma in [0, 1]: OpenCV's RGB->GRAY of the 8-bit RGB (0.299 R + 0.587 G + 0.114 B), / 255",
    "sparse": "LiDAR depth in metres, 0 = no LiDAR return",
}
PLATFORMS = ("cpu", "cuda", "rocm", "tpu")
FORMAT_VERSION = 1


class ExportError(ValueError):
    """An unusable request (size, batch, platform, checkpoint), with a one-line message."""


def check_serializable() -> None:
    """Raise ``ExportError`` when ``Exported.serialize`` cannot run (jax needs the flatbuffers package)."""
    if importlib.util.find_spec("flatbuffers") is None:
        raise ExportError("jax.export serialisation needs the flatbuffers package: pip install flatbuffers")


def metadata_path(out: str | Path) -> Path:
    """``OUT.json``: the description written beside the exported program."""
    return Path(f"{out}.json")


def weights_path(out: str | Path) -> Path:
    """``OUT.weights.npz``: the weights written beside the program with ``--weights-as-args``."""
    return Path(f"{out}.weights.npz")


def check_size(height: int, width: int, multiple: int) -> None:
    """Raise ``ExportError`` unless ``height`` and ``width`` (pixels) are positive multiples of ``multiple``."""
    if height <= 0 or width <= 0 or height % multiple or width % multiple:
        def up(n: int) -> int:
            return max(multiple, -(-n // multiple) * multiple)

        raise ExportError(
            f"size {height}x{width} (HxW): height and width must be positive multiples of {multiple}, "
            f"the model's size multiple; pad or crop the inputs, e.g. to {up(height)}x{up(width)}"
        )


def parse_batch(value: str) -> int | None:
    """``--batch``: a positive batch size, or None for ``dynamic`` (a symbolic batch dimension)."""
    if value.strip().lower() == "dynamic":
        return None
    try:
        batch = int(value)
    except ValueError:
        batch = 0
    if batch <= 0:
        raise ExportError(f"--batch={value}: expected a positive integer or 'dynamic'")
    return batch


def parse_platforms(value: str | Sequence[str]) -> tuple[str, ...]:
    """``--platforms``: comma-separated jax.export platform names, e.g. ``cpu,cuda``."""
    names = value.split(",") if isinstance(value, str) else list(value)
    names = [n.strip().lower() for n in names if n.strip()]
    unknown = [n for n in names if n not in PLATFORMS]
    if not names or unknown:
        raise ExportError(f"--platforms={','.join(names)}: expected some of {', '.join(PLATFORMS)}"
                          + (f"; unknown: {', '.join(unknown)}" if unknown else ""))
    return tuple(dict.fromkeys(names))


def git_commit(root: Path = REPO_ROOT) -> str | None:
    """``git rev-parse --short HEAD`` in ``root``, or None when git or the repository is unavailable."""
    try:
        proc = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    return proc.stdout.strip() or None


def read_ldcnet_metadata(checkpoint_dir: str | Path) -> tuple[dict[str, Any], LDCNetConfig]:
    """The checkpoint's metadata and its LDCNet config; ``ExportError`` naming the directory otherwise."""
    try:
        meta = checkpoint.read_metadata(checkpoint_dir)
        if meta.get("model") != "ldcnet":
            raise ExportError(f"{checkpoint_dir}: not an LDCNet checkpoint (model {meta.get('model')!r} in "
                              f"{checkpoint.META_FILE}); only depth completion is exported")
        fields = dict(meta["model_config"])
        fields["ricd_kernels"] = tuple(fields.get("ricd_kernels", (5, 3)))
        return meta, LDCNetConfig.from_mapping(fields)
    except ExportError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as e:
        text = " ".join(str(e).split())
        raise ExportError(text if str(checkpoint_dir) in text else f"{checkpoint_dir}: {text}") from e


def depth_function(checkpoint_dir: str | Path, *, weights_as_args: bool) -> tuple[Callable[..., jax.Array], Any, Any]:
    """The depth-completion function of the checkpoint, as ``predict`` builds it.

    Returns ``(fn, params, batch_stats)`` (the NNX state trees). Without ``weights_as_args``,
    ``fn(rgb, gray, sparse)`` closes over the weights; with it, ``fn(params, batch_stats,
    rgb, gray, sparse)`` takes the two flat lists (``jax.tree.leaves`` order of the NNX
    state). Inputs NHWC float32: ``rgb`` (N, H, W, 3) and ``gray`` (N, H, W, 1) in [0, 1],
    ``sparse`` (N, H, W, 1) metres (0 = none); output ``depth`` (N, H, W, 1) metres, >= 0.
    """
    try:
        model = checkpoint.load_model(checkpoint_dir, size_policy="pad")
    except (OSError, ValueError) as e:
        text = " ".join(str(e).split())
        raise ExportError(text if str(checkpoint_dir) in text else f"{checkpoint_dir}: {text}") from e
    graphdef, params, batch_stats = functional.split_model(model, train=False)
    predict = eval_loop.make_predict(functional.make_eval_forward(graphdef), flip_tta=False)
    param_leaves, param_tree = jax.tree.flatten(params)
    stat_leaves, stat_tree = jax.tree.flatten(batch_stats)

    def depth(p: Any, s: Any, rgb: jax.Array, gray: jax.Array, sparse: jax.Array) -> jax.Array:
        out = predict(p, s, {"rgb": rgb, "gray": gray, "sparse": sparse})
        return jnp.maximum(out["depth"].astype(jnp.float32), 0.0)  # predict's np.maximum(depth, 0)

    # The state is rebuilt from its leaves inside the traced function (NNX variables made
    # outside a trace cannot be merged into a model inside it).
    if weights_as_args:
        def fn(p_leaves: list, s_leaves: list, rgb: jax.Array, gray: jax.Array, sparse: jax.Array) -> jax.Array:
            return depth(jax.tree.unflatten(param_tree, p_leaves), jax.tree.unflatten(stat_tree, s_leaves),
                         rgb, gray, sparse)
    else:
        # Baked in, the weights are constants that XLA folds where it can (batch norm's
        # rsqrt of the variance, ...) with its compile-time evaluator, whose last bits differ
        # from the compiled kernels': the depth then differs from predict's in float32
        # rounding (a few 1e-5 m with a random-init network), where the weights-as-arguments
        # program gives predict's numbers to the bit.
        def fn(rgb: jax.Array, gray: jax.Array, sparse: jax.Array) -> jax.Array:
            return depth(jax.tree.unflatten(param_tree, param_leaves), jax.tree.unflatten(stat_tree, stat_leaves),
                         rgb, gray, sparse)

    return fn, params, batch_stats


def _leaf_table(tree: Any) -> dict[str, Any]:
    """Count, paths, shapes and dtypes of ``tree``'s leaves in ``jax.tree.leaves`` order."""
    with_paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {
        "count": len(with_paths),
        "paths": [jax.tree_util.keystr(p) for p, _ in with_paths],
        "shapes": [list(np.shape(x)) for _, x in with_paths],
        "dtypes": [str(x.dtype) for _, x in with_paths],
    }


def export_depth(
    checkpoint_dir: str | Path,
    *,
    height: int,
    width: int,
    batch: int | None = 1,
    platforms: Sequence[str] = ("cpu",),
    weights_as_args: bool = False,
) -> tuple[jax.export.Exported, dict[str, Any], dict[str, np.ndarray] | None]:
    """Export the checkpoint's depth completion for (batch, height, width) inputs.

    ``batch`` None: a symbolic batch dimension ``b``. Returns the ``Exported``, the
    metadata written as ``OUT.json`` and, with ``weights_as_args``, the npz arrays
    (``params_%04d``, ``batch_stats_%04d``). Raises ``ExportError`` (one line) for a
    size that is not a multiple of the model's, or an unusable checkpoint.
    """
    platforms = parse_platforms(platforms)
    meta, cfg = read_ldcnet_metadata(checkpoint_dir)
    check_size(height, width, cfg.multiple)
    fn, params, batch_stats = depth_function(checkpoint_dir, weights_as_args=weights_as_args)
    param_leaves, stat_leaves = jax.tree.leaves(params), jax.tree.leaves(batch_stats)

    n = jax.export.symbolic_shape("b")[0] if batch is None else batch
    specs = [jax.ShapeDtypeStruct((n, height, width, _CHANNELS[k]), jnp.float32) for k in INPUT_NAMES]
    if weights_as_args:
        specs = [[jax.ShapeDtypeStruct(np.shape(x), x.dtype) for x in leaves]
                 for leaves in (param_leaves, stat_leaves)] + specs
    exported = jax.export.export(jax.jit(fn), platforms=platforms)(*specs)

    def shape(channels: int) -> list[int | str]:
        return ["b" if batch is None else batch, height, width, channels]

    weights = None
    weights_meta = None
    if weights_as_args:
        weights = {f"params_{i:04d}": np.asarray(x) for i, x in enumerate(param_leaves)}
        weights |= {f"batch_stats_{i:04d}": np.asarray(x) for i, x in enumerate(stat_leaves)}
        weights_meta = {
            "file": None,  # OUT.weights.npz, named by write_export
            "format": "npz (numpy.load); keys params_0000.. and batch_stats_0000.., in jax.tree.leaves order "
                      "of the model's NNX Param and BatchStat state; pass them as two lists",
            "params": _leaf_table(params),
            "batch_stats": _leaf_table(batch_stats),
        }
    info = {
        "format": "jax.export",
        "format_version": FORMAT_VERSION,
        "function": "LDCNet depth completion in evaluation mode, as `python -m ldc_jax.predict` (no flip TTA), "
                    "clamped at 0 as predict clamps",
        "call": ("exported.call(params, batch_stats, rgb, gray, sparse)" if weights_as_args
                 else "exported.call(rgb, gray, sparse)"),
        "weights_as_args": weights_as_args,
        "arguments": (["params", "batch_stats"] if weights_as_args else []) + list(INPUT_NAMES),
        "inputs": [
            {"name": k, "layout": "NHWC", "dtype": "float32", "shape": shape(_CHANNELS[k]), "units": _UNITS[k]}
            for k in INPUT_NAMES
        ],
        "outputs": [
            {"name": "depth", "layout": "NHWC", "dtype": "float32", "shape": shape(1),
             "units": "depth in metres (>= 0)"},
        ],
        "batch": "dynamic" if batch is None else batch,
        "height": height,
        "width": width,
        "size_multiple": cfg.multiple,
        "png_depth_scale": KITTI_DEPTH_SCALE,
        "png_depth_note": "16-bit depth PNGs (predict's --sparse and --output) store round(metres * 256); 0 = none",
        "model": meta.get("model"),
        "model_config": meta.get("model_config"),
        "checkpoint": str(Path(checkpoint_dir).resolve()),
        "checkpoint_step": meta.get("step"),
        "platforms": list(exported.platforms),
        "calling_convention_version": exported.calling_convention_version,
        "weights": weights_meta,
        "jax_version": jax.__version__,
        "git_commit": git_commit(),
    }
    return exported, info, weights


def _write_temporary(path: Path, write: Callable[[Any], None]) -> Path:
    """Write ``path``'s contents to a new temporary file in its folder and return that file (renamed later)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(f.fileno(), 0o666 & ~umask)  # mkstemp's 0600 -> what open() would have made
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def write_export(out: str | Path, exported: jax.export.Exported, info: dict[str, Any],
                 weights: dict[str, np.ndarray] | None = None) -> list[Path]:
    """Write ``out``, ``out.json`` and (with ``weights``) ``out.weights.npz``; returns the paths.

    All are written to temporary files first and renamed once every one is complete."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    info = {"file": out.name, **info}
    if info.get("weights") is not None:
        info["weights"] = dict(info["weights"], file=weights_path(out).name)
    jobs: list[tuple[Path, Callable[[Any], None]]] = []
    if weights is not None:
        jobs.append((weights_path(out), lambda f: np.savez(f, **weights)))
    jobs.append((out, lambda f: f.write(exported.serialize())))
    jobs.append((metadata_path(out), lambda f: f.write((json.dumps(info, indent=2) + "\n").encode())))
    temps: list[tuple[Path, Path]] = []
    try:
        for path, write in jobs:
            temps.append((_write_temporary(path, write), path))
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    for tmp, path in temps:
        os.replace(tmp, path)
    return [path for _, path in temps]


def main(argv: list[str] | None = None) -> int:
    """``python -m ldc_jax.export``: 0 when written, 2 for an unusable request (one line, nothing written)."""
    fv = flags.FlagValues()
    flags.DEFINE_string("checkpoint", None, "model directory: a trained WORKDIR/model or best, or "
                        "`python -m ldc_jax.convert` output", flag_values=fv, required=True)
    flags.DEFINE_string("out", None, "where the serialised program goes (OUT.json and, with "
                        "--weights-as-args, OUT.weights.npz beside it)", flag_values=fv, required=True)
    flags.DEFINE_integer("height", None, "input height in pixels (a multiple of 16)", flag_values=fv, required=True)
    flags.DEFINE_integer("width", None, "input width in pixels (a multiple of 16)", flag_values=fv, required=True)
    flags.DEFINE_string("batch", "1", "batch size, or 'dynamic' for a symbolic batch dimension", flag_values=fv)
    flags.DEFINE_string("platforms", "cpu", "comma-separated platforms to lower for: cpu, cuda, rocm, tpu",
                        flag_values=fv)
    flags.DEFINE_bool("weights-as-args", False, "take the weights as arguments (written to OUT.weights.npz) "
                      "instead of baking them into the program", flag_values=fv)
    a = parse_command(PROG, "Serialise depth completion with jax.export (callable without ldc_jax).", fv, argv)
    try:
        batch = parse_batch(a.batch)
        if Path(a.out).is_dir():
            raise ExportError(f"--out={a.out} is a directory; name the file to write")
        check_serializable()
        exported, info, weights = export_depth(
            a.checkpoint, height=a.height, width=a.width, batch=batch,
            platforms=parse_platforms(a.platforms), weights_as_args=a.weights_as_args,
        )
    except ExportError as e:
        return print_error(PROG, e, 2)
    paths = write_export(a.out, exported, info, weights)
    n = "b" if batch is None else batch
    print(f"wrote {', '.join(map(str, paths))} (inputs {n}x{a.height}x{a.width}, platforms "
          f"{','.join(info['platforms'])}{', weights as arguments' if a.weights_as_args else ''})")
    return 0


__all__ = ["ExportError", "check_size", "depth_function", "export_depth", "main", "metadata_path",
           "weights_path", "write_export"]

if __name__ == "__main__":
    sys.exit(main())
