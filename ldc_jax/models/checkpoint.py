"""Model checkpoints with orbax: the NNX state as a pure pytree plus a JSON description.

Layout of a model checkpoint directory::

    DIR/ldc_jax.json   {"model": "ldcnet" | "sci" | "estimation", "model_config": {...}, ...}
    DIR/state/         orbax StandardCheckpointer tree (params and batch stats)

``train.py --config.init_from=DIR`` and ``eval.py`` read this layout.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp
from flax import nnx

from ldc_jax.estimation.model import EstimationConfig, EstimationNet, set_mode
from ldc_jax.models.enhancer import sci_test_model
from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig

META_FILE = "ldc_jax.json"


def save_model(directory: str | Path, model: nnx.Module, *, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``model``'s state (every ``nnx.Variable``) and ``metadata`` under ``directory``.

    In a multi-process run every process calls it (orbax writes collectively)."""
    directory = Path(directory).resolve()
    directory.mkdir(parents=True, exist_ok=True)
    state = nnx.to_pure_dict(nnx.state(model))
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(directory / "state", state, force=True)
    checkpointer.wait_until_finished()
    if jax.process_index() == 0:  # every process saves the state (collectively); one writes the JSON
        (directory / META_FILE).write_text(json.dumps(metadata or {}, indent=2, default=str))
    return directory


def read_metadata(directory: str | Path) -> dict[str, Any]:
    path = Path(directory) / META_FILE
    if not path.exists():
        raise FileNotFoundError(f"{directory} is not an ldc_jax model checkpoint: {path} is missing")
    return json.loads(path.read_text())


def restore_into(directory: str | Path, model: nnx.Module) -> nnx.Module:
    """Fill ``model`` (concrete or ``nnx.eval_shape``-built) with the state saved under ``directory``."""
    directory = Path(directory).resolve()
    abstract = nnx.state(model)
    target = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), nnx.to_pure_dict(abstract)
    )
    try:
        restored = ocp.StandardCheckpointer().restore(directory / "state", target)
    except Exception as e:  # orbax raises several types for a tree that does not fit
        raise ValueError(f"{directory}: its state does not fit the model ({type(e).__name__}: {e})") from e
    nnx.replace_by_pure_dict(abstract, restored)
    nnx.update(model, abstract)
    return model


def load_model(directory: str | Path, **config_overrides: Any) -> nnx.Module:
    """The model saved under ``directory`` (LDCNet, SCI's test-time network, or a
    depth-estimation network in evaluation mode).

    ``config_overrides`` change non-structural LDCNet fields (e.g. ``size_policy="pad"``).
    """
    meta = read_metadata(directory)
    kind = meta.get("model")
    if kind == "ldcnet":
        fields = dict(meta["model_config"])
        fields["ricd_kernels"] = tuple(fields.get("ricd_kernels", (5, 3)))
        fields.update(config_overrides)
        cfg = LDCNetConfig.from_mapping(fields)
        model = nnx.eval_shape(lambda: LDCNet(cfg, rngs=nnx.Rngs(0)))
    elif kind == "sci":
        channels, layers = meta.get("channels", 3), meta.get("layers", 1)
        ricd, kernels = bool(meta.get("ricd", False)), tuple(meta.get("ricd_kernels", (5, 3)))
        model = nnx.eval_shape(
            lambda: sci_test_model(channels, layers, ricd=ricd, ricd_kernels=kernels, rngs=nnx.Rngs(0))
        )
    elif kind == "estimation":
        cfg = EstimationConfig.from_mapping(meta["model_config"])
        model = nnx.eval_shape(lambda: EstimationNet(cfg))
        set_mode(model, train=False)
    else:
        raise ValueError(f"{directory}: unknown model kind {kind!r} in {META_FILE}")
    return restore_into(directory, model)
