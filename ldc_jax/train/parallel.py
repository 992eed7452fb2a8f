"""One train step, three ways to run it over the devices (``train.parallel``).

- ``"jit"`` (default): the global-batch step (``make_train_step(axis_name=None)``),
  jitted with the batch sharded on ``"data"`` and the state replicated; XLA partitions
  it.
- ``"shard_map"``: the per-device step (``axis_name="data"``, explicit ``psum`` of the
  gradients and loss terms) under ``jax.shard_map(..., check_vma=False)``, jitted.
- ``"pmap"``: the same per-device step under ``jax.pmap``.

Every mode takes and returns the same arrays: the state replicated over the mesh, the
batch a global array sharded on its leading axis, so the loop, the checkpoints and the
evaluation do not depend on the mode, and a checkpoint written under one restores under
another. For pmap the wrapper views each device's copy of the state (and its rows of
the batch) as that device's slice of a stacked array, and back, inside ``shard_map``
programs that move no data between devices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from ldc_jax import sharding

MODES = ("jit", "shard_map", "pmap")

Step = Callable[[Any, dict, jax.Array], tuple[Any, dict]]


def _local_view(mesh: Mesh, fn: Callable, in_spec: P, out_spec: P) -> Callable:
    return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=(in_spec,), out_specs=out_spec,
                                 check_vma=False))


def make_parallel_step(make_step: Callable[[str | None], Step], mode: str, mesh: Mesh, *,
                       compiler_options: dict | None = None) -> Step:
    """``step(state, batch, rng) -> (state, metrics)`` run the ``mode`` way.

    ``make_step(axis_name)`` builds the pure step: the global-batch form for
    ``axis_name=None`` (jit), the per-device form for ``"data"`` (shard_map, pmap).
    """
    if mode not in MODES:
        raise ValueError(f"train.parallel must be one of {', '.join(MODES)}, got {mode!r}")
    data = sharding.DATA_AXIS
    rep, bat = sharding.replicated(mesh), sharding.batch_sharding(mesh)
    if mode == "jit":
        return jax.jit(make_step(None), in_shardings=(rep, bat, rep), out_shardings=(rep, rep),
                       donate_argnums=0, compiler_options=compiler_options)
    per_device = make_step(data)
    if mode == "shard_map":
        return jax.jit(jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P(data), P()),
                                     out_specs=(P(), P()), check_vma=False),
                       donate_argnums=0, compiler_options=compiler_options)
    stack = _local_view(mesh, lambda t: jax.tree.map(lambda x: x[None], t), P(), P(data))
    split_rows = _local_view(mesh, lambda t: jax.tree.map(lambda x: x[None], t), P(data), P(data))
    unstack = _local_view(mesh, lambda t: jax.tree.map(lambda x: x[0], t), P(data), P())
    pmapped = jax.pmap(per_device, axis_name=data, in_axes=(0, 0, None),
                       devices=list(mesh.devices.flat), donate_argnums=(0,))

    def step(state, batch, rng):
        return unstack(pmapped(stack(state), split_rows(batch), rng))

    return step
