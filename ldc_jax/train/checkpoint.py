"""Training checkpoints: train state and the grain iterator's position, saved together by orbax.

Under ``WORKDIR/checkpoints/<step>/`` orbax writes ``state`` (every leaf of
the ``TrainState``, named by its pytree path) and ``data_iter`` (grain's
per-process iterator state). orbax writes into a temporary folder and renames
it when complete, so a run killed while saving restarts from the previous
complete checkpoint. Restoring takes the target shardings, so a checkpoint
written on N devices restores on M.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import grain
import jax
import orbax.checkpoint as ocp


def _named_leaves(tree: Any) -> dict[str, Any]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    named = {jax.tree_util.keystr(path): leaf for path, leaf in flat}
    if len(named) != len(flat):
        raise ValueError("train state has leaves with colliding path names")
    return named


def _from_named(named: dict[str, Any], like: Any) -> Any:
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    return jax.tree_util.tree_unflatten(treedef, [named[jax.tree_util.keystr(p)] for p, _ in flat])


class TrainCheckpointer:
    """Keep the last ``keep`` checkpoints; the caller decides when to save."""

    def __init__(self, directory: str | Path, *, keep: int = 3):
        self.directory = Path(directory).resolve()
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True),
            item_names=("state", "data_iter"),
        )

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state: Any, data_iter: grain.DatasetIterator | None) -> bool:
        items = {"state": ocp.args.StandardSave(_named_leaves(state))}
        if data_iter is not None:
            items["data_iter"] = grain.checkpoint.CheckpointSave(data_iter)
        return self.manager.save(step, args=ocp.args.Composite(**items), force=True)

    def restore(self, abstract_state: Any, data_iter: grain.DatasetIterator | None, step: int | None = None) -> tuple[int, Any]:
        """``(step, state)``; ``abstract_state`` leaves carry the target shapes, dtypes and shardings.
        ``data_iter`` is moved to the saved position in place."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.directory}")
        target = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)),
            _named_leaves(abstract_state),
        )
        items = {"state": ocp.args.StandardRestore(target)}
        if data_iter is not None:
            items["data_iter"] = grain.checkpoint.CheckpointRestore(data_iter)
        restored = self.manager.restore(step, args=ocp.args.Composite(**items))
        return step, _from_named(restored["state"], abstract_state)

    def wait(self) -> None:
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()
