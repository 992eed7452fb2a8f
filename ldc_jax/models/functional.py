"""LDCNet as pure functions: the split into a static graph and state pytrees, an
abstract (shape-only) model, fresh variables, and the eval-mode forward.

Shared by training (``ldc_jax.train``), evaluation (``ldc_jax.evaluate``) and the
ablations; nothing here depends on an optimiser or a loss.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any

import jax
from flax import nnx

from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig

Batch = dict[str, jax.Array]


def split_model(model: nnx.Module, *, train: bool, axis_name: str | None = None):
    """``(graphdef, params, batch_stats)`` with BN in train or eval mode and its device axis."""
    model.set_attributes(axis_name=axis_name, raise_if_not_found=False)
    model.train() if train else model.eval()
    return nnx.split(model, nnx.Param, nnx.BatchStat)


def abstract_model(cfg: LDCNetConfig | Mapping[str, Any]) -> LDCNet:
    """LDCNet with ``jax.ShapeDtypeStruct`` leaves: its structure, no memory. A fresh copy
    each call (the caller may set its modes); the structure is built once per config."""
    if not isinstance(cfg, LDCNetConfig):
        cfg = LDCNetConfig.from_mapping(cfg)
    model = nnx.clone(_structure(dataclasses.replace(cfg, size_policy="error")))
    model.config = cfg  # size_policy is read by LDCNet.__call__ only, never by a layer
    return model


@functools.cache
def _structure(cfg: LDCNetConfig) -> LDCNet:
    # Built eagerly, then stripped to shapes: tracing the constructor (``nnx.eval_shape``) is
    # slower than running it, since NNX builds a message for every RNG counter it updates under
    # a tracer, and the small programs the eager build compiles are the ones that
    # ``init_variables`` runs next. Cloning the result is cheap.
    graphdef, state = nnx.split(LDCNet(cfg, rngs=nnx.Rngs(0)))
    return nnx.merge(graphdef, jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), state))


def init_variables(cfg: LDCNetConfig, seed: int, *, out_shardings: Any = None) -> tuple[Any, Any]:
    """Freshly initialised ``(params, batch_stats)`` (drawn on the host from ``seed``), placed
    with ``out_shardings`` when given."""
    _, params, batch_stats = nnx.split(LDCNet(cfg, rngs=nnx.Rngs(seed)), nnx.Param, nnx.BatchStat)
    if out_shardings is not None:
        params, batch_stats = jax.device_put((params, batch_stats), out_shardings)
    return params, batch_stats


def make_eval_forward(graphdef: nnx.GraphDef) -> Callable[[Any, Any, Batch], dict[str, Any]]:
    """``forward(params, batch_stats, batch) -> model outputs`` in eval mode (running statistics).

    ``batch``: ``rgb`` (N, H, W, 3) in [0, 1], ``gray`` (N, H, W, 1), ``sparse`` (N, H, W, 1) metres;
    the outputs are LDCNet's dict (``depth`` (N, H, W, 1) metres, ``illumination``, ...)."""

    def forward(params, batch_stats, batch):
        model = nnx.merge(graphdef, params, batch_stats)
        return model(batch["rgb"], batch["gray"], batch["sparse"])

    return forward
