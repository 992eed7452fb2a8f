"""``train_and_evaluate(config, workdir)``: the training loop around the pure train step.

Resumes from the latest checkpoint in ``workdir`` (state and data iterator
together), logs ``metrics.jsonl`` and a progress bar from process 0 only,
checkpoints every ``train.checkpoint_every`` steps, at the end and on SIGTERM
(keeping the last ``train.keep_checkpoints``), evaluates on the test split at
the end (and every ``train.eval_every``), and exports the model with the best
validation RMSE to ``WORKDIR/best`` and the last one to ``WORKDIR/model``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import optax
from flax import nnx

from ldc_jax import sharding
from ldc_jax.data.pipeline import Source, TrainAugment, train_dataset, train_iterator
from ldc_jax.data.sources import make_source
from ldc_jax.evaluate import loop as eval_loop
from ldc_jax.models import checkpoint as model_checkpoint
from ldc_jax.models import functional
from ldc_jax.models.ldcnet import LDCNetConfig
from ldc_jax.step_cache import StepCache, preload_for, run_context
from ldc_jax.train import optim
from ldc_jax.train import step as ts
from ldc_jax.train.checkpoint import TrainCheckpointer
from ldc_jax.train.compiler import resolve_compiler_options
from ldc_jax.train.loop import (
    Logger,
    TrainingStopped,  # noqa: F401 (a re-export)
    run_loop,
    step_counts,
)
from ldc_jax.train.parallel import make_parallel_step


def model_config(config: Any) -> LDCNetConfig:
    fields = config.model.to_dict()
    fields["ricd_kernels"] = tuple(fields["ricd_kernels"])
    return LDCNetConfig.from_mapping(fields)


@dataclasses.dataclass(frozen=True)
class Run:
    """What a training run is made of, built from its config before any step runs."""

    mesh: jax.sharding.Mesh
    model_config: LDCNetConfig
    train_source: Source
    tx: optax.GradientTransformation
    schedule: optax.Schedule
    total_steps: int
    steps_per_epoch: int
    step: Callable  # (state, batch, rng) -> (state, metrics), run as train.parallel says
    predict: Callable  # (params, batch_stats, batch) -> outputs, eval mode


def build(config: Any, *, mesh: jax.sharding.Mesh | None = None, train_source: Source | None = None) -> Run:
    """Everything a run needs, without running it: mesh, sources (``train_source``, when the
    caller has made it already), optimiser, step functions."""
    mesh = mesh or sharding.make_mesh(config.train.num_devices or None)
    mcfg = model_config(config)
    if train_source is None:
        train_source = make_source(config.data, "train", seed=config.seed)
    if config.train.batch_size % mesh.size:
        raise ValueError(f"train.batch_size={config.train.batch_size} must be a multiple of the {mesh.size} devices")
    steps_per_epoch, total = step_counts(config, train_source)
    tx, schedule = optim.make_optimizer(config.optim, steps_per_epoch)
    abstract = functional.abstract_model(mcfg)
    # Evaluation edge-pads any image size to the model's multiple and crops back, as predict does.
    graphdef_eval, _, _ = functional.split_model(
        functional.abstract_model(dataclasses.replace(mcfg, size_policy="pad")), train=False)

    def make_step(axis_name: str | None):
        graphdef_train, _, _ = functional.split_model(abstract, train=True, axis_name=axis_name)
        return ts.make_train_step(
            graphdef_train, tx, config.loss, schedule=schedule, axis_name=axis_name,
            remat=config.train.remat, remat_impl=config.train.remat_impl,
            remat_segments=config.train.remat_segments)

    options = resolve_compiler_options(config.train.compiler_options, jax.default_backend())
    step = make_parallel_step(make_step, config.train.parallel, mesh, compiler_options=options or None)
    predict = eval_loop.make_predict(functional.make_eval_forward(graphdef_eval), flip_tta=config.eval.flip_tta)
    return Run(mesh=mesh, model_config=mcfg, train_source=train_source, tx=tx, schedule=schedule,
               total_steps=total, steps_per_epoch=steps_per_epoch, step=step, predict=predict)


def train_step_cache(config: Any, train_source: Source, early: StepCache | None = None) -> StepCache | None:
    """The train step's ``StepCache`` (None when JAX's cache is off), already loading the step
    that the same config last used, so that the load overlaps ``build`` and ``initial_state``.
    ``early``: ``preload_for(config)``'s cache, when the caller started the load before this."""
    base = early if early is not None else preload_for(config)
    if base is None:
        return None
    steps_per_epoch, total = step_counts(config, train_source)
    return base.for_context(run_context(config, steps_per_epoch=steps_per_epoch, total_steps=total))


def initial_state(config: Any, run: Run) -> ts.TrainState:
    rep = sharding.replicated(run.mesh)
    if config.train.init_from:
        model = model_checkpoint.load_model(config.train.init_from, conv_impl=run.model_config.conv_impl)
        if getattr(model, "config", None) != run.model_config:
            raise ValueError(
                f"train.init_from={config.train.init_from} holds {getattr(model, 'config', model)}, "
                f"but the config asks for {run.model_config}"
            )
        _, params, batch_stats = nnx.split(model, nnx.Param, nnx.BatchStat)
        params, batch_stats = sharding.replicate(run.mesh, (params, batch_stats))
    else:
        params, batch_stats = functional.init_variables(run.model_config, config.seed, out_shardings=rep)
    return jax.jit(lambda p, b: ts.create_train_state(p, b, run.tx), out_shardings=rep)(params, batch_stats)


def train_and_evaluate(config: Any, workdir: str | Path, *, step_cache: StepCache | None = None) -> dict[str, Any]:
    """Train (resuming if ``workdir`` holds checkpoints), then evaluate. Returns the final metrics.

    ``step_cache``: ``ldc_jax.step_cache.preload_for(config)``, when the caller started the
    compiled step's load already (``train.py`` does, before importing this module)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = Logger(workdir)
    log.info(f"process {jax.process_index()}/{jax.process_count()}, devices {jax.device_count()}")
    if jax.process_index() == 0:
        (workdir / "config.json").write_text(config.to_json(indent=2))
    train_source = make_source(config.data, "train", seed=config.seed)
    steps = train_step_cache(config, train_source, step_cache)
    run = build(config, train_source=train_source)
    mesh = run.mesh
    local_bs = config.train.batch_size // jax.process_count()
    augment = TrainAugment(config.data.crop_height, config.data.crop_width, config.data.flip, config.data.jitter)
    data = train_iterator(
        train_dataset(run.train_source, batch_size=local_bs, augment=augment, seed=config.seed),
        workers=config.data.workers, read_threads=config.data.read_threads,
        prefetch_batches=config.data.prefetch_batches,
    )
    ckpt = TrainCheckpointer(workdir / "checkpoints", keep=config.train.keep_checkpoints)
    state = initial_state(config, run)
    if ckpt.latest_step() is not None:
        start, state = ckpt.restore(state, data)
        log.info(f"resumed from step {start}")

    best = _best_so_far(workdir)
    last_eval: dict = {}

    def on_eval(state: ts.TrainState, step: int) -> None:
        nonlocal best, last_eval
        last_eval = evaluate_state(config, run, state, workdir / f"eval_{step}", log)
        best = _keep_best(workdir, run, state, last_eval, step, best)

    try:
        state, stopped_at = run_loop(
            state=state, step_fn=run.step, data=data, mesh=mesh, ckpt=ckpt, log=log,
            total_steps=run.total_steps, train_cfg=config.train, seed=config.seed, on_eval=on_eval,
            step_cache=steps,
        )
    finally:
        ckpt.close()
    if stopped_at is not None:
        log.close()
        return {"stopped_at": stopped_at}
    export_model(workdir / "model", run, state)  # by every process: orbax saves collectively
    result = evaluate_state(config, run, state, workdir / "eval", log)
    _keep_best(workdir, run, state, result, int(jax.device_get(state.step)), best)
    log.close()
    return result if result is not None else last_eval


def export_model(directory: Path, run: Run, state: ts.TrainState, extra: dict | None = None) -> None:
    """The trained model as an ldc_jax model checkpoint (what ``eval.py --checkpoint`` reads)."""
    model = functional.abstract_model(run.model_config)
    graphdef, _, _ = functional.split_model(model, train=False)
    params, batch_stats = jax.device_get((state.params, state.batch_stats))
    model = nnx.merge(graphdef, params, batch_stats)
    meta = {"model": "ldcnet", "model_config": dataclasses.asdict(run.model_config), "step": int(state.step), **(extra or {})}
    model_checkpoint.save_model(directory, model, metadata=meta)


def _best_so_far(workdir: Path) -> float:
    meta = workdir / "best" / model_checkpoint.META_FILE
    return json.loads(meta.read_text()).get("rmse", float("inf")) if meta.exists() else float("inf")


def _keep_best(workdir: Path, run: Run, state: ts.TrainState, result: dict, step: int, best: float) -> float:
    """Export the model to ``WORKDIR/best`` when its validation RMSE (per-image mean) improves."""
    rmse = float(result["per_image_mean"]["rmse"])
    if rmse < best:  # the same global metrics, so the same decision, in every process
        export_model(workdir / "best", run, state, extra={"rmse": rmse, "step": step})
        return rmse
    return min(best, rmse)


def evaluate_state(config: Any, run: Run, state: ts.TrainState, out_dir: Path, log: Logger) -> dict:
    """Evaluate ``state`` on the config's test split into ``out_dir`` (metrics.json, panels)."""
    source = make_source(config.data, "test", seed=config.seed)
    result = eval_loop.evaluate(
        run.predict, state.params, state.batch_stats, source,
        batch_size=config.eval.batch_size, mesh=run.mesh,
        out_dir=out_dir if jax.process_index() == 0 else None,
        num_panels=config.eval.num_panels, max_samples=config.eval.max_samples,
        dark_threshold=config.eval.dark_threshold, bright_threshold=config.eval.bright_threshold,
        illumination=config.eval.get("illumination", True), log=log.info,
        step_cache=StepCache.for_jax_cache(eval_loop.predict_context(
            "ldcnet", dataclasses.asdict(run.model_config), flip_tta=config.eval.flip_tta)),
    )
    pm = result["per_image_mean"]
    log.info(f"eval ({len(source)} images): RMSE {pm['rmse']:.3f} m, MAE {pm['mae']:.3f} m")
    return result
