"""Load the authors' PyTorch checkpoints (LDCNet, SCI) into ldc_jax models.

Reads ``.pth``/``.pt`` (needs torch; the CPU wheel is enough) or ``.npz``
state dicts, with or without the ``{'net': ...}`` wrapper and the ``module.``
prefix of ``DataParallel``. Layouts: Conv2d OIHW -> HWIO, ConvTranspose2d
IOHW -> (kh, kw, I, O), BatchNorm weight/bias/running stats -> scale/bias/
mean/var. A module appended several times in PyTorch (SCI's shared blocks)
shows up under several keys holding one tensor: all of them must agree.

CLI::

    python -m ldc_jax.convert --input model.pth --output DIR [--model ldcnet|sci]

writes an orbax checkpoint of the model state that ``eval.py`` and
``train.py --config.init_from=DIR`` accept.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from absl import flags
from flax import nnx

from ldc_jax.cli import last_line, parse_command, print_error
from ldc_jax.models import checkpoint
from ldc_jax.models.enhancer import SCITestModel, sci_enhancer, sci_test_model
from ldc_jax.models.layers import BatchNorm, Conv, ConvTranspose, PReLU
from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig


class ConversionError(ValueError):
    """A state dict that does not fit the model: names the keys at fault."""


# ---------------------------------------------------------------- reading


def _one_line(error: BaseException) -> str:
    """``Type: cause`` of a reader's error on one line (``cli.last_line``, cut at 200 characters)."""
    return f"{type(error).__name__}: {last_line(error)[:200]}"


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """A flat ``{name: array}`` from a ``.pth``/``.pt`` or ``.npz`` file, wrapper and prefix removed."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                raw: Mapping[str, Any] = {k: data[k] for k in data.files}
        except Exception as e:  # numpy's zip/format errors vary; all mean the file is not a usable .npz
            raise ConversionError(f"{path}: not a readable .npz state dict ({_one_line(e)})") from e
    elif path.suffix in (".pth", ".pt", ".ckpt", ".tar"):
        try:
            import torch
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError(
                f"reading {path} needs PyTorch (pip install 'ldc_jax[torch]', the CPU wheel is "
                f"enough), or convert it to .npz elsewhere with numpy"
            ) from e
        try:
            raw = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch's unpickler raises many types for a damaged or foreign file
            raise ConversionError(f"{path}: not a readable PyTorch checkpoint ({_one_line(e)})") from e
    else:
        raise ConversionError(f"{path}: unknown checkpoint type {path.suffix!r} (want .pth, .pt or .npz)")
    return normalise_state_dict(raw, source=str(path))


def normalise_state_dict(raw: Mapping[str, Any], source: str = "state dict") -> dict[str, np.ndarray]:
    """Unwrap ``{'net'|'state_dict'|'model': ...}``, strip ``module.``, convert to NumPy."""
    for wrapper in ("net", "state_dict", "model"):
        if isinstance(raw, Mapping) and wrapper in raw and isinstance(raw[wrapper], Mapping):
            raw = raw[wrapper]
            break
    if not isinstance(raw, Mapping):
        raise ConversionError(f"{source}: expected a mapping of tensors, got {type(raw).__name__}")
    out = {}
    for key, value in raw.items():
        name = key[len("module.") :] if key.startswith("module.") else key
        if hasattr(value, "detach"):
            value = value.detach().cpu().numpy()
        out[name] = np.asarray(value)
    return out


# ---------------------------------------------------------------- name mapping

# (pattern on the PyTorch module path, replacement giving our module path).
# Several PyTorch paths may land on one of ours: shared blocks.
_ENHANCE_RULES = [
    (r"enhance\.in_conv\.0", "enhance.in_conv"),
    (r"enhance\.(?:conv|blocks\.\d+)\.0", "enhance.block.conv"),
    (r"enhance\.(?:conv|blocks\.\d+)\.1", "enhance.block.bn"),
    (r"enhance\.out_conv\.0", "enhance.out_conv"),
    (r"enhance\.final_out_conv\.0", "enhance.final_out_conv"),
    (r"enhance\.diff_conv\.conv1", "enhance.ricd.conv_large"),
    (r"enhance\.diff_conv\.conv2", "enhance.ricd.conv_small"),
    (r"enhance\.diff_conv\.relu1", "enhance.ricd.act_large"),
    (r"enhance\.diff_conv\.relu2", "enhance.ricd.act_small"),
    (r"calibrate\.in_conv\.0", "calibrate.in_conv.conv"),
    (r"calibrate\.in_conv\.1", "calibrate.in_conv.bn"),
    (r"calibrate\.(?:convs|blocks\.\d+)\.0", "calibrate.block_a.conv"),
    (r"calibrate\.(?:convs|blocks\.\d+)\.1", "calibrate.block_a.bn"),
    (r"calibrate\.(?:convs|blocks\.\d+)\.3", "calibrate.block_b.conv"),
    (r"calibrate\.(?:convs|blocks\.\d+)\.4", "calibrate.block_b.bn"),
    (r"calibrate\.out_conv\.0", "calibrate.out_conv"),
]


def _block_rules(torch_layer: str, ours: str) -> list[tuple[str, str]]:
    return [
        (rf"{torch_layer}\.(\d+)\.(conv1|bn1|conv2|bn2)", rf"{ours}.blocks.\1.\2"),
        (rf"{torch_layer}\.(\d+)\.downsample\.0", rf"{ours}.blocks.\1.downsample.conv"),
        (rf"{torch_layer}\.(\d+)\.downsample\.1", rf"{ours}.blocks.\1.downsample.bn"),
    ]


def _ldcnet_rules(transfer_convs: Mapping[int, int]) -> list[tuple[str, str]]:
    rules = [(r"enhancer\." + p, "enhancer." + r) for p, r in _ENHANCE_RULES]
    rules += [(r"conv_img\.conv\.0", "conv_img.conv"), (r"conv_img\.conv\.bn", "conv_img.bn")]
    rules += [(r"conv_lidar\.conv\.0", "conv_lidar")]
    for k in range(1, 6):
        rules += _block_rules(f"layer{k}_img", f"img_encoder.{k - 1}")
        rules += _block_rules(f"layer{k}_lidar", f"depth_encoder.{k - 1}")
    for k in range(2, 6):
        for branch, ours in ((f"layer{k}d_img", "img_decoder"), (f"layer{k}d", "depth_decoder")):
            rules += [(rf"{branch}\.(conv|bn)", rf"{ours}.{5 - k}.\1")]
    for k in range(1, 5):
        f = f"fusions.{k - 1}"
        n = transfer_convs[k]
        rules += [
            (rf"guide{k}\.conv", f"{f}.conv"),
            (rf"guide{k}\.conv_rgbd\.0", f"{f}.conv_rgbd.conv"),
            (rf"guide{k}\.conv_rgbd\.1", f"{f}.conv_rgbd.bn"),
            (rf"guide{k}\.transfer\.([0-{n - 1}])", rf"{f}.gates.convs.\1"),
            (rf"guide{k}\.transfer\.{n}", f"{f}.gates.bn"),
            (rf"guide{k}\.att\.query_conv", f"{f}.att.query"),
            (rf"guide{k}\.att\.key_conv", f"{f}.att.key"),
            (rf"guide{k}\.att\.value_conv", f"{f}.att.value"),
            # module-less parameters: the rule maps "guide1" + leaf "theta"
            (rf"guide{k}", f"{f}"),
            (rf"guide{k}\.att", f"{f}.att"),
        ]
    rules += [(r"layer1d\.0", "dec1.conv"), (r"layer1d\.1", "dec1.bn")]
    rules += [(r"ref\.(conv1|bn1|conv2|bn2)", r"refine.\1"), (r"conv", "out_conv")]
    return rules


_BN_LEAVES = {"weight": "scale", "bias": "bias", "running_mean": "mean", "running_var": "var"}


def _modules_by_path(model: nnx.Module) -> dict[str, Any]:
    out = {}
    for path, node in nnx.iter_graph(model):
        if isinstance(node, nnx.Module):
            out[".".join(str(p) for p in path)] = node
    return out


def _convert_leaf(module: Any, leaf: str, value: np.ndarray, key: str) -> tuple[str, np.ndarray] | None:
    """(our attribute, array in our layout), or None for keys we deliberately skip."""
    if isinstance(module, (Conv, ConvTranspose)):
        if leaf == "weight":
            if value.ndim != 4:
                raise ConversionError(f"{key}: expected a 4-D conv weight, got shape {value.shape}")
            perm = (2, 3, 1, 0) if isinstance(module, Conv) else (2, 3, 0, 1)
            return "kernel", np.transpose(value, perm)
        if leaf == "bias":
            return "bias", value
    elif isinstance(module, BatchNorm):
        if leaf == "num_batches_tracked":
            return None
        if leaf in _BN_LEAVES:
            return _BN_LEAVES[leaf], value
    elif isinstance(module, PReLU) and leaf == "weight":
        return "slope", value.reshape(-1)
    elif leaf in ("theta", "gamma"):
        return leaf, value.reshape(-1)
    raise ConversionError(f"{key}: no parameter {leaf!r} on {type(module).__name__}")


def load_state_dict_into(
    model: nnx.Module,
    state_dict: Mapping[str, np.ndarray],
    rules: list[tuple[str, str]],
    *,
    ignore: Callable[[str], bool] = lambda key: False,
    source: str = "state dict",
) -> None:
    """Copy a PyTorch state dict into ``model`` in place, following ``rules``.

    Raises ``ConversionError`` naming every unexpected key, every parameter of
    the model that no key fills, any shape mismatch, and shared keys that differ.
    """
    modules = _modules_by_path(model)
    compiled = [(re.compile(p + r"$"), r) for p, r in rules]
    assigned: dict[tuple[str, str], tuple[str, np.ndarray]] = {}
    unexpected = []
    for key, value in state_dict.items():
        if ignore(key):
            continue
        prefix, _, leaf = key.rpartition(".")
        target = None
        for pattern, repl in compiled:
            if pattern.match(prefix) and pattern.sub(repl, prefix) in modules:
                target = pattern.sub(repl, prefix)
                break
        if target is None:
            unexpected.append(key)
            continue
        converted = _convert_leaf(modules[target], leaf, value, key)
        if converted is None:
            continue
        attr, array = converted
        slot = (target, attr)
        if slot in assigned:
            first_key, first = assigned[slot]
            if first.shape != array.shape or not np.array_equal(first, array):
                raise ConversionError(
                    f"{source}: {key} and {first_key} fill the same shared parameter "
                    f"{target}.{attr} but hold different values"
                )
            continue
        assigned[slot] = (key, array)
    if unexpected:
        raise ConversionError(f"{source}: unexpected keys (no place in the model): {sorted(unexpected)}")

    missing = []
    for path, module in modules.items():
        for attr, var in vars(module).items():
            if isinstance(var, nnx.Variable) and not isinstance(var, nnx.RngState):
                if (path, attr) not in assigned:
                    missing.append(f"{path}.{attr}")
                    continue
                key, array = assigned[(path, attr)]
                if tuple(var.shape) != array.shape:
                    raise ConversionError(
                        f"{source}: {key} has shape {array.shape} but {path}.{attr} needs {tuple(var.shape)}"
                    )
                var.set_value(jnp.asarray(array, var.dtype))
    if missing:
        raise ConversionError(f"{source}: the model's parameters {sorted(missing)} are missing from it")


# ---------------------------------------------------------------- entry points


def infer_ldcnet_config(state_dict: Mapping[str, np.ndarray], **overrides: Any) -> LDCNetConfig:
    """The released network's ``LDCNetConfig`` from tensor shapes (``bc``, RICD kernels)."""
    try:
        width = state_dict["conv_img.conv.0.weight"].shape[0]
    except KeyError as e:
        raise ConversionError("not an LDCNet state dict: conv_img.conv.0.weight is missing") from e
    ks = tuple(
        int(state_dict[f"enhancer.enhance.diff_conv.conv{i}.weight"].shape[-1]) for i in (1, 2)
    ) if "enhancer.enhance.diff_conv.conv1.weight" in state_dict else (5, 3)
    fields = dict(variant="official", bc=width // 2, ricd_kernels=ks)
    fields.update(overrides)
    return LDCNetConfig(**fields)


def _transfer_convs(state_dict: Mapping[str, np.ndarray]) -> dict[int, int]:
    out = {}
    for k in range(1, 5):
        n = 0
        while f"guide{k}.transfer.{n}.weight" in state_dict and state_dict[f"guide{k}.transfer.{n}.weight"].ndim == 4:
            n += 1
        out[k] = n
    return out


def load_released_ldcnet(path: str | Path, **config_overrides: Any) -> LDCNet:
    """An ``LDCNet`` (``variant="official"``, GNS) holding the weights of a released checkpoint.

    ``model.eval()`` then ``model(rgb, gray, sparse)`` with NHWC float32 arrays;
    ``model.train()`` uses batch statistics.
    """
    sd = read_state_dict(path)
    cfg = infer_ldcnet_config(sd, **config_overrides)
    # Built abstractly (no random init) and filled from the checkpoint.
    model = nnx.eval_shape(lambda: LDCNet(cfg, rngs=nnx.Rngs(0)))
    load_state_dict_into(model, sd, _ldcnet_rules(_transfer_convs(sd)), source=str(path))
    return model


def load_released_sci(path: str | Path) -> SCITestModel:
    """SCI's test-time network from its released weights (``easy``/``medium``/``difficult.pt``).

    ``model(image)`` with (N, H, W, 3) in [0, 1] returns ``(illumination, enhanced)``;
    batch norm runs on the stored statistics. The ``calibrate.*`` keys, used
    only in training, are skipped.
    """
    sd = read_state_dict(path)
    if "enhance.in_conv.0.weight" not in sd:
        raise ConversionError(f"{path}: not an SCI state dict (enhance.in_conv.0.weight is missing)")
    channels = sd["enhance.in_conv.0.weight"].shape[0]
    layers = len({m.group(1) for k in sd if (m := re.match(r"enhance\.blocks\.(\d+)\.", k))}) or 1
    model = nnx.eval_shape(lambda: sci_test_model(channels, layers, rngs=nnx.Rngs(0)))
    load_state_dict_into(
        model, sd, _ENHANCE_RULES, ignore=lambda key: key.startswith("calibrate."), source=str(path)
    )
    model.eval()
    return model


def load_released_sci_training(path: str | Path, *, stages: int = 3):
    """The full SCI cascade (enhance + calibrate) from a released checkpoint, for fine-tuning."""
    sd = read_state_dict(path)
    model = nnx.eval_shape(lambda: sci_enhancer(stages=stages, rngs=nnx.Rngs(0)))
    load_state_dict_into(model, sd, _ENHANCE_RULES, source=str(path))
    return model


PROG = "python -m ldc_jax.convert"


def main(argv: list[str] | None = None) -> int:
    """``python -m ldc_jax.convert``: 0 when written, 2 for an unusable checkpoint (one line)."""
    fv = flags.FlagValues()
    flags.DEFINE_string("input", None, ".pth/.pt/.npz state dict", flag_values=fv, required=True)
    flags.DEFINE_string("output", None, "directory for the orbax checkpoint", flag_values=fv, required=True)
    flags.DEFINE_enum("model", "ldcnet", ["ldcnet", "sci"], "which network the state dict holds", flag_values=fv)
    args = parse_command(PROG, __doc__.split("\n\n")[0], fv, argv)
    try:
        model = load_released_ldcnet(args.input) if args.model == "ldcnet" else load_released_sci(args.input)
    except (ConversionError, FileNotFoundError, ImportError) as e:
        return print_error(PROG, e, 2)
    meta = {"source": str(args.input), "model": args.model}
    if args.model == "ldcnet":
        meta["model_config"] = dataclasses.asdict(model.config)
    else:
        meta.update(channels=int(model.enhance.in_conv.kernel.shape[-1]), layers=model.enhance.layers)
    checkpoint.save_model(args.output, model, metadata=meta)
    n = sum(int(x.size) for x in jax.tree.leaves(nnx.state(model, nnx.Param)))
    print(f"wrote {args.output}: {args.model}, {n:,} parameters, from {args.input}")
    return 0
