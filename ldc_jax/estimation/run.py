"""``train_and_evaluate(config, workdir)`` for depth estimation: ``train.py`` calls it for
configs with ``task = "estimation"``.

The same loop as depth completion (``train.loop.run_loop``: progress bar, ``metrics.jsonl``,
TensorBoard, checkpoints of the whole state and the data iterator every
``train.checkpoint_every`` steps and on SIGTERM, exact resumption), around the steps of
``estimation.train_step``. At the end the model (S and G, in evaluation mode) is exported
to ``WORKDIR/model`` and evaluated on the test split by STEPS's protocol into
``WORKDIR/eval/metrics.json``, with panels.

Stages (``train.stage``): ``day`` trains Monodepth2 on the day subset (RNW's stage 1);
``mono`` Monodepth2 on the night subset (the table's Monodepth2 row); ``night`` STEPS's
night step with the config's enhancer and fusion, and with ``train.prior`` the frozen
day model of ``train.day_model`` and a discriminator.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax import sharding
from ldc_jax.data.image_io import DataError
from ldc_jax.data.pipeline import train_iterator
from ldc_jax.data.video.pipeline import sequence_train_dataset
from ldc_jax.data.video.sources import make_sequence_sources, train_augment
from ldc_jax.estimation import evaluate as est_eval
from ldc_jax.estimation import gan
from ldc_jax.estimation.model import EstimationConfig, EstimationNet, set_mode
from ldc_jax.estimation.networks.discriminator import PatchDiscriminator
from ldc_jax.estimation.networks.torchvision_weights import load_torchvision_resnet
from ldc_jax.estimation.train_step import EstimationState, make_optimizers, make_train_step
from ldc_jax.models import checkpoint as model_checkpoint
from ldc_jax.step_cache import StepCache, preload_for, run_context
from ldc_jax.train.checkpoint import TrainCheckpointer
from ldc_jax.train.loop import Logger, run_loop, step_counts
from ldc_jax.train.parallel import make_parallel_step

STAGES = ("day", "mono", "night")


def model_config(config: Any) -> EstimationConfig:
    fields = config.model.to_dict()
    if config.train.stage in ("day", "mono"):  # Monodepth2: no enhancer, no fusion
        fields.update(enhancer="none", fusion="none")
    return EstimationConfig.from_mapping(fields)


def build_model(config: Any, log: Logger | None = None) -> EstimationNet:
    """The run's networks, with ImageNet encoders where ``config.init`` names them."""
    model = EstimationNet(model_config(config), seed=config.seed)
    for field, encoder in (("depth_encoder", model.depth.encoder), ("pose_encoder", model.pose.encoder)):
        path = getattr(config.init, field)
        if path:
            report = load_torchvision_resnet(encoder, path)
            if log is not None:
                log.info(f"init.{field}: {path} ({len(report['missing'])} tensors left at init: "
                         f"{', '.join(report['missing'][:4])}{' ...' if len(report['missing']) > 4 else ''})")
        elif log is not None:
            log.info(f"init.{field} is not set: the {field.replace('_', ' ')} trains from scratch")
    return model


def load_estimation_model(directory: str | Path) -> EstimationNet:
    """An exported depth-estimation model (``WORKDIR/model``), in evaluation mode."""
    meta = model_checkpoint.read_metadata(directory)
    if meta.get("model") != "estimation":
        raise DataError(f"{directory}: holds a {meta.get('model')!r} model, not a depth-estimation one")
    return model_checkpoint.load_model(directory)


def export_model(directory: Path, model_cfg: EstimationConfig, graphdef: nnx.GraphDef,
                 state: EstimationState, extra: dict | None = None) -> None:
    params, batch_stats = jax.device_get((state.params, state.batch_stats))
    model = nnx.merge(graphdef, params, batch_stats)
    set_mode(model, train=False)
    meta = {"model": "estimation", "model_config": dataclasses.asdict(model_cfg), "step": int(state.step),
            **(extra or {})}
    model_checkpoint.save_model(directory, model, metadata=meta)


def _sources(config: Any):
    stage = config.train.stage
    if stage not in STAGES:
        raise ValueError(f"train.stage must be one of {', '.join(STAGES)}, got {stage!r}")
    if config.data.num_scales != 5:
        raise ValueError(f"data.num_scales must be 5 (DispNet's five disparity scales), got {config.data.num_scales}")
    prior = stage == "night" and bool(config.train.prior)
    data_cfg = config.data.copy_and_resolve_references()
    with data_cfg.unlocked():
        data_cfg.use_day = stage == "day" or prior
    night, day = make_sequence_sources(data_cfg, "train", seed=config.seed)
    if stage == "day":
        return day, None, prior
    return night, (day if prior else None), prior


def train_and_evaluate(config: Any, workdir: str | Path, *, step_cache: StepCache | None = None) -> dict[str, Any]:
    """Train (resuming from ``workdir``'s checkpoints), export and evaluate. Returns the metrics.

    ``step_cache``: ``ldc_jax.step_cache.preload_for(config)``, when the caller started the
    compiled step's load already (``train.py`` does)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = Logger(workdir)
    if jax.process_index() == 0:
        (workdir / "config.json").write_text(config.to_json(indent=2))
    if config.train.parallel != "jit":
        raise ValueError(f"train.parallel={config.train.parallel!r}: depth estimation runs with 'jit' "
                         "(the global batch sharded over the devices)")
    mesh = sharding.make_mesh(config.train.num_devices or None)
    primary, day_source, prior = _sources(config)
    global_bs = config.train.batch_size
    if global_bs % mesh.size:
        raise ValueError(f"train.batch_size={global_bs} must be a multiple of the {mesh.size} devices")
    steps_per_epoch, total = step_counts(config, primary)
    context = run_context(config, steps_per_epoch=steps_per_epoch, total_steps=total,
                          day_model=model_checkpoint.read_metadata(config.train.day_model)
                          if prior and config.train.day_model else None)
    if step_cache is None:
        step_cache = preload_for(config)  # overlaps the load of last run's step with building this one
    if step_cache is not None:
        step_cache = step_cache.for_context(context)
    frame_ids = tuple(config.data.frame_ids)
    data = train_iterator(
        sequence_train_dataset(primary, day_source, batch_size=global_bs // jax.process_count(),
                               augment=train_augment(config.data), seed=config.seed),
        workers=config.data.workers, read_threads=config.data.read_threads,
        prefetch_batches=config.data.prefetch_batches)

    model = build_model(config, log)
    mcfg = model.config
    graphdef, params, batch_stats = nnx.split(model, nnx.Param, nnx.BatchStat)
    tx, disc_tx, schedule = make_optimizers(config.optim, steps_per_epoch)
    disc_graphdef = day_graphdef = None
    disc_params = disc_opt = pool = day_params = day_stats = None
    if prior:
        if not config.train.day_model:
            raise ValueError("train.prior needs train.day_model: the exported model of a day-stage run "
                             "(train.py --config.train.stage=day ..., then WORKDIR/model)")
        day = load_estimation_model(config.train.day_model)
        day_graphdef, day_params, day_stats = nnx.split(day, nnx.Param, nnx.BatchStat)
        disc = PatchDiscriminator(3, rngs=nnx.Rngs(config.seed + 1))
        disc_graphdef, disc_params = nnx.split(disc, nnx.Param)
        disc_opt = disc_tx.init(disc_params)
        h, w = config.data.height, config.data.width
        pool = gan.pool_init(config.train.pool_size, (h, w, 3), jnp.float32)
    step_fn = make_train_step(graphdef, tx, config.loss, frame_ids,
                              stage="mono" if config.train.stage == "day" else config.train.stage,
                              disc_graphdef=disc_graphdef, disc_tx=disc_tx if prior else None,
                              day_graphdef=day_graphdef, schedule=schedule)
    step = make_parallel_step(lambda axis_name: step_fn, "jit", mesh)
    zero = jnp.zeros((), jnp.int32)
    state = EstimationState(step=zero, params=params, batch_stats=batch_stats, opt_state=tx.init(params),
                            disc_params=disc_params, disc_opt_state=disc_opt, pool=pool,
                            day_params=day_params, day_batch_stats=day_stats, skipped=zero, skipped_total=zero)
    # One buffer per leaf (the counters and optimiser moments would otherwise share some),
    # since the step donates the state.
    state = sharding.replicate(mesh, jax.tree.map(lambda x: jnp.array(x, copy=True), state))
    ckpt = TrainCheckpointer(workdir / "checkpoints", keep=config.train.keep_checkpoints)
    if ckpt.latest_step() is not None:
        start, state = ckpt.restore(state, data)
        log.info(f"resumed from step {start}")
    set_mode(model, train=False)
    eval_graphdef, _, _ = nnx.split(model, nnx.Param, nnx.BatchStat)

    def on_eval(state: EstimationState, step_no: int) -> None:
        export_model(workdir / f"model_{step_no}", mcfg, eval_graphdef, state)
        est_eval.evaluate_model(load_estimation_model(workdir / f"model_{step_no}"), config,
                                workdir / f"eval_{step_no}", log=log.info)

    try:
        state, stopped_at = run_loop(state=state, step_fn=step, data=data, mesh=mesh, ckpt=ckpt, log=log,
                                     total_steps=total, train_cfg=config.train, seed=config.seed,
                                     on_eval=on_eval, step_cache=step_cache)
    finally:
        ckpt.close()
    if stopped_at is not None:
        log.close()
        return {"stopped_at": stopped_at}
    export_model(workdir / "model", mcfg, eval_graphdef, state,
                 extra={"stage": config.train.stage, "prior": prior})
    result = est_eval.evaluate_model(load_estimation_model(workdir / "model"), config, workdir / "eval",
                                     log=log.info)
    log.close()
    return result


__all__ = ["STAGES", "build_model", "export_model", "load_estimation_model", "model_config",
           "train_and_evaluate"]
