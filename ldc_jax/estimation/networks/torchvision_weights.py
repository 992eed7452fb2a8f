"""Load torchvision ResNet state dicts (ImageNet weights) into ``ResNetEncoder``.

A state dict comes as a ``.pth`` (needs torch, an optional dependency), as a ``.npz``
whose array names are torchvision's keys (no torch needed), or as a mapping in memory.
Turn a ``.pth`` into a ``.npz`` once where torch is installed::

    python -m ldc_jax.estimation.networks.torchvision_weights resnet18.pth resnet18.npz

Key mapping (see ``ldc_jax.estimation.networks.resnet``): ``P.weight`` of a conv ->
``P.kernel`` (OIHW -> HWIO); BN ``weight / bias / running_mean / running_var`` ->
``scale / bias / mean / var``; ``layerL.B.downsample.0 / .1`` -> ``layerL.B.downsample_conv
/ downsample_bn``. ``fc.*`` and ``*.num_batches_tracked`` are ignored (listed nowhere).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.estimation.networks.resnet import ResNetEncoder
from ldc_jax.models.layers import BatchNorm, Conv

_BN_FIELDS = (("scale", "weight"), ("bias", "bias"), ("mean", "running_mean"), ("var", "running_var"))


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _is_ignored(key: str) -> bool:
    return key.startswith("fc.") or key.endswith("num_batches_tracked")


def _submodules(model: ResNetEncoder) -> Iterator[tuple[str, str, Conv | BatchNorm]]:
    """(model path, torchvision module name, module) for every conv and BN of ``model``."""
    yield "conv1", "conv1", model.conv1
    yield "bn1", "bn1", model.bn1
    for li, layer in enumerate((model.layer1, model.layer2, model.layer3, model.layer4), start=1):
        for bi, block in enumerate(layer):
            prefix = f"layer{li}.{bi}"
            for name in ("conv1", "bn1", "conv2", "bn2", "conv3", "bn3"):
                module = getattr(block, name, None)
                if module is not None:
                    yield f"{prefix}.{name}", f"{prefix}.{name}", module
            if block.downsample_conv is not None:
                yield f"{prefix}.downsample_conv", f"{prefix}.downsample.0", block.downsample_conv
                yield f"{prefix}.downsample_bn", f"{prefix}.downsample.1", block.downsample_bn


def _variables(model: ResNetEncoder) -> Iterator[tuple[str, str, nnx.Variable]]:
    """(model variable path, torchvision key, variable) for every Param and BatchStat."""
    for path, name, module in _submodules(model):
        if isinstance(module, Conv):
            yield f"{path}.kernel", f"{name}.weight", module.kernel
        else:
            for field, torch_field in _BN_FIELDS:
                yield f"{path}.{field}", f"{name}.{torch_field}", getattr(module, field)


def torchvision_keys(model: ResNetEncoder) -> dict[str, str]:
    """Model variable path (``"layer1.0.downsample_conv.kernel"``, as ``nnx.state``'s paths
    joined by dots) -> torchvision state-dict key (``"layer1.0.downsample.0.weight"``)."""
    return {path: key for path, key, _ in _variables(model)}


def _to_numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor (bfloat16 has no NumPy dtype)
        value = value.detach().cpu()
        if value.is_floating_point():
            value = value.float()
        return value.numpy()
    return np.asarray(value)


def _read_pth(path: Path) -> dict[str, np.ndarray]:
    try:
        import torch
    except ImportError:
        raise ValueError(
            f"{path}: reading a .pth needs torch, which is not installed; convert it to .npz on a machine "
            f"with torch: python -m ldc_jax.estimation.networks.torchvision_weights {path} OUT.npz"
        ) from None
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path}: cannot read the .pth ({type(e).__name__}: {_one_line(e)[:300]})") from None
    if isinstance(obj, Mapping) and isinstance(obj.get("state_dict"), Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping):
        raise ValueError(f"{path}: holds a {type(obj).__name__}, not a state dict")
    return {str(k): _to_numpy(v) for k, v in obj.items()}


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as e:
        raise ValueError(f"{path}: cannot read the .npz ({type(e).__name__}: {_one_line(e)[:300]})") from None


def read_state_dict(source: str | Path | Mapping[str, Any]) -> tuple[dict[str, np.ndarray], str]:
    """The state dict as NumPy arrays, and the name errors give it (the path, or ``"<mapping>"``).

    ``source``: a ``.pth`` / ``.pt`` (``torch.load``, weights only; a ``{"state_dict": ...}``
    checkpoint is unwrapped), an ``.npz`` of arrays named by the keys, or a mapping.
    """
    if isinstance(source, Mapping):
        return {str(k): _to_numpy(v) for k, v in source.items()}, "<mapping>"
    path = Path(source)
    suffix = path.suffix.lower()
    if suffix in (".pth", ".pt"):
        return _read_pth(path), str(path)
    if suffix == ".npz":
        return _read_npz(path), str(path)
    raise ValueError(f"{path}: not a torchvision state dict file (expected .pth or .npz)")


def load_torchvision_resnet(
    model: ResNetEncoder, source: str | Path | Mapping[str, np.ndarray]
) -> dict[str, list[str]]:
    """Fill ``model``'s Params and BatchStats in place from a torchvision ResNet state dict.

    Conv weights (O, I, kh, kw) become HWIO kernels. With ``model.num_input_images = n > 1``
    a (64, 3, 7, 7) ``conv1.weight`` is repeated n times along the input channels and
    divided by n (Monodepth2's / STEPS's pose encoder); a (64, 3n, 7, 7) one loads as is.
    Everything is checked before anything is written.

    Returns ``{"missing": [...], "unused": [...]}``: the model variable paths the state
    dict has no key for (left at their init, e.g. ``layer1.0.downsample_*`` of a
    ``maxpool=False`` ResNet-18 from torchvision's resnet18, which STEPS loads with
    ``strict=False``), and the state-dict keys nothing used. ``fc.*`` and
    ``*.num_batches_tracked`` are ignored: in neither list.

    Raises:
      ValueError (one line, naming the file or ``"<mapping>"``): a shape mismatch (and
      its key), a file that is neither .pth nor .npz, an unreadable file, a .pth without
      torch installed.
    """
    state, name = read_state_dict(source)
    n = model.num_input_images
    updates: list[tuple[nnx.Variable, np.ndarray]] = []
    missing: list[str] = []
    used: set[str] = set()
    for path, key, variable in _variables(model):
        if key not in state:
            missing.append(path)
            continue
        value = state[key]
        if key == "conv1.weight" and n > 1 and value.ndim == 4 and value.shape[1] == 3:
            value = np.concatenate([value] * n, axis=1) / n
        if path.endswith(".kernel") and value.ndim == 4:
            value = value.transpose(2, 3, 1, 0)  # OIHW -> HWIO
        expected = tuple(variable.shape)
        if tuple(value.shape) != expected:
            raise ValueError(
                f"{name}: {key} has shape {tuple(state[key].shape)}, which does not fit {path} "
                f"of shape {expected} (HWIO for kernels)"
            )
        updates.append((variable, value))
        used.add(key)
    for variable, value in updates:
        variable.set_value(jnp.asarray(value, dtype=variable.dtype))
    unused = [k for k in state if k not in used and not _is_ignored(k)]
    return {"missing": missing, "unused": unused}


def save_npz(state_dict_path: str | Path, out_path: str | Path) -> Path:
    """Write the state dict in ``state_dict_path`` (.pth or .npz) as an ``.npz`` of arrays
    named by its keys, which ``load_torchvision_resnet`` then reads without torch."""
    state, _ = read_state_dict(state_dict_path)
    out = Path(out_path)
    if out.suffix.lower() != ".npz":
        raise ValueError(f"{out}: the output must end in .npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **state)
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m ldc_jax.estimation.networks.torchvision_weights IN.pth OUT.npz``; exit status 1 on bad input."""
    parser = argparse.ArgumentParser(
        description="Convert a torchvision ResNet state dict (.pth) into an .npz that loads without torch."
    )
    parser.add_argument("input", type=Path, help="state dict, .pth (or .npz)")
    parser.add_argument("output", type=Path, help="the .npz to write")
    args = parser.parse_args(argv)
    try:
        out = save_npz(args.input, args.output)
    except ValueError as e:
        parser.exit(1, f"error: {e}\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
