"""Several seeds of one config trained as one program: the state of every seed stacked on a
leading axis and the pure train step ``vmap``ped over it (``experiment.vmap_seeds``).

Seed k's run is what ``train_and_evaluate`` would do with ``config.seed = seeds[k]``: its
own initialisation, its own shuffle and augmentation of the training data (and its own
synthetic scenes when ``data.seed`` is -1), the same number of steps. One step of the
stacked program does the work of k steps; on an accelerator, where a small model leaves
most of the chip idle, that is k runs for about the price of one
(``benchmarks/vmap_seeds.py`` measures it on the CPU).

The loop is ``run_loop``'s: its checkpoints (``WORKDIR/checkpoints``) hold the stacked
state and the stacked data iterator, so an interrupted sweep resumes exactly (a step on
which any seed's loss or gradient is not finite is skipped by all of them); its
``metrics.jsonl`` holds every seed's terms as ``<term>@<seed>``, and ``loss`` their mean.
Afterwards each seed's model is exported and evaluated into its own run folder, as a
separate run would be, so the ablation tables read them unchanged. One device only: the
seeds axis takes the place of the data-parallel one.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import grain
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from ldc_jax import sharding
from ldc_jax.data.pipeline import TrainAugment, train_dataset, train_iterator
from ldc_jax.models import functional
from ldc_jax.train import run as train_run
from ldc_jax.train import step as ts
from ldc_jax.train.checkpoint import TrainCheckpointer
from ldc_jax.train.loop import Logger, run_loop


def stack_trees(trees: Sequence[Any]) -> Any:
    """Pytrees of equal structure -> one pytree of arrays with a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def unstack_tree(tree: Any, k: int) -> list[Any]:
    """The inverse of ``stack_trees``: ``k`` pytrees."""
    return [jax.tree.map(lambda x, i=i: x[i], tree) for i in range(k)]


def seed_config(config: Any, seed: int) -> Any:
    """A copy of ``config`` with ``seed`` set."""
    c = ml_collections.ConfigDict(copy.deepcopy(config.to_dict()))
    c.seed = int(seed)
    return c


class _StackBatches:
    """Batch i of every seed's training dataset, stacked (seeds, B, ...): a picklable map."""

    def __init__(self, datasets: Sequence[grain.MapDataset]):
        self.datasets = list(datasets)

    def __call__(self, index: int) -> dict[str, np.ndarray]:
        batches = [ds[index] for ds in self.datasets]
        return {k: np.stack([b[k] for b in batches]) for k in batches[0]}


def make_vmapped_step(run: train_run.Run, config: Any, seeds: Sequence[int]):
    """The jitted ``(stacked state, stacked batch, rng) -> (stacked state, flat metrics)``:
    each seed folds its own seed into ``rng``; the metrics are ``<term>@<seed>`` scalars."""
    graphdef, _, _ = functional.split_model(functional.abstract_model(run.model_config), train=True)
    step = ts.make_train_step(graphdef, run.tx, config.loss, schedule=run.schedule,
                              remat=config.train.remat, remat_impl=config.train.remat_impl,
                              remat_segments=config.train.remat_segments, gate_nonfinite=False)
    vstep = jax.vmap(step)

    def stacked_step(state, batch, rng):
        # rng: one key for the step; each seed gets its own by folding its seed in.
        rngs = jax.vmap(lambda s: jax.random.fold_in(rng, s))(jnp.asarray(seeds))
        new, metrics = vstep(state, batch, rngs)
        # One predicate for all seeds (an unbatched lax.cond): a step on which any seed is
        # not finite is skipped by every seed, and counted by the seeds that failed.
        skip = state.replace(step=new.step, skipped=new.skipped, skipped_total=new.skipped_total)
        state = jax.lax.cond(jnp.all(metrics["finite"] > 0), lambda: new, lambda: skip)
        flat = {f"{k}@{s}": v[i] for k, v in metrics.items() for i, s in enumerate(seeds)}
        flat["loss"] = jnp.mean(metrics["loss"])
        if "lr" in metrics:
            flat["lr"] = metrics["lr"][0]
        return state, flat

    return jax.jit(stacked_step, donate_argnums=0)


def train_seeds_vmapped(config: Any, seeds: Sequence[int], workdir: str | Path,
                        run_dirs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Train ``config`` once per seed as one vmapped program under ``workdir``; export and
    evaluate seed ``seeds[k]`` into ``run_dirs[k]``. Returns each seed's final metrics."""
    seeds = [int(s) for s in seeds]
    if len(seeds) != len(run_dirs) or not seeds:
        raise ValueError(f"need one run folder per seed, got {len(seeds)} seeds, {len(run_dirs)} folders")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = Logger(workdir)
    mesh = sharding.make_mesh(1)
    configs = [seed_config(config, s) for s in seeds]
    runs = [train_run.build(c, mesh=mesh) for c in configs]
    run = runs[0]
    augment = TrainAugment(config.data.crop_height, config.data.crop_width, config.data.flip,
                           config.data.jitter)
    datasets = [train_dataset(r.train_source, batch_size=config.train.batch_size, augment=augment,
                              seed=c.seed, shard_index=0, shard_count=1) for r, c in zip(runs, configs)]
    stacked_ds = grain.MapDataset.range(len(datasets[0])).map(_StackBatches(datasets))
    data = train_iterator(stacked_ds, workers=config.data.workers, read_threads=config.data.read_threads,
                          prefetch_batches=config.data.prefetch_batches)
    state = stack_trees([train_run.initial_state(c, r) for c, r in zip(configs, runs)])
    ckpt = TrainCheckpointer(workdir / "checkpoints", keep=config.train.keep_checkpoints)
    if ckpt.latest_step() is not None:
        start, state = ckpt.restore(state, data)
        log.info(f"resumed {len(seeds)} stacked seeds from step {start}")

    def on_eval(state, step: int) -> None:
        for c, r, s, d in zip(configs, runs, unstack_tree(state, len(seeds)), run_dirs):
            train_run.evaluate_state(c, r, s, Path(d) / f"eval_{step}", log)

    try:
        state, stopped_at = run_loop(
            state=state, step_fn=make_vmapped_step(run, config, seeds), data=data, mesh=mesh,
            ckpt=ckpt, log=log, total_steps=run.total_steps, train_cfg=config.train, seed=config.seed,
            on_eval=on_eval)
    finally:
        ckpt.close()
    if stopped_at is not None:
        log.close()
        raise train_run.TrainingStopped(f"stopped at step {stopped_at}; rerun to resume from {workdir}")
    results = []
    for c, r, s, d in zip(configs, runs, unstack_tree(state, len(seeds)), run_dirs):
        d = Path(d)
        d.mkdir(parents=True, exist_ok=True)
        (d / "config.json").write_text(c.to_json(indent=2))
        train_run.export_model(d / "model", r, s)
        results.append(train_run.evaluate_state(c, r, s, d / "eval", log))
    log.close()
    return results
