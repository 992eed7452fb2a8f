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
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import jax
from flax import nnx

from ldc_jax import checkpoint as model_checkpoint
from ldc_jax import eval_lib, optim, sharding
from ldc_jax import train_step as ts
from ldc_jax.data.pipeline import TrainAugment, train_dataset, train_iterator
from ldc_jax.data.sources import make_source
from ldc_jax.models.ldcnet import LDCNetConfig
from ldc_jax.train_checkpoint import TrainCheckpointer


class TrainingStopped(RuntimeError):
    """Training gave up (e.g. too many consecutive non-finite updates)."""


def model_config(config: Any) -> LDCNetConfig:
    fields = config.model.to_dict()
    fields["ricd_kernels"] = tuple(fields["ricd_kernels"])
    return LDCNetConfig.from_mapping(fields)


class _Logger:
    """``metrics.jsonl`` (one JSON object per logged step), TensorBoard events under
    ``tb/`` and stdout; process 0 only."""

    def __init__(self, workdir: Path):
        self.active = jax.process_index() == 0
        self.path = workdir / "metrics.jsonl"
        self._file = open(self.path, "a") if self.active else None
        self._tb = None
        if self.active:
            try:
                from tensorboardX import SummaryWriter

                self._tb = SummaryWriter(str(workdir / "tb"))
            except ImportError:  # pragma: no cover - optional at run time
                pass

    def write(self, record: dict) -> None:
        if self._file:
            self._file.write(json.dumps(record) + "\n")
            self._file.flush()
        if self._tb is not None:
            for key, value in record.items():
                if key != "step":
                    self._tb.add_scalar(f"train/{key}", value, record["step"])
            self._tb.flush()

    def info(self, msg: str) -> None:
        if self.active:
            print(msg, flush=True)

    def close(self) -> None:
        if self._file:
            self._file.close()
        if self._tb is not None:
            self._tb.close()


def _progress(total: int, initial: int, active: bool):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, initial=initial, disable=not active, dynamic_ncols=True, file=sys.stdout)


def build(config: Any, *, mesh: jax.sharding.Mesh | None = None) -> dict[str, Any]:
    """Everything a run needs, without running it: mesh, sources, optimiser, step functions."""
    mesh = mesh or sharding.make_mesh(config.train.num_devices or None)
    mcfg = model_config(config)
    train_source = make_source(config.data, "train", seed=config.seed)
    global_bs = config.train.batch_size
    if global_bs % mesh.size:
        raise ValueError(f"train.batch_size={global_bs} must be a multiple of the {mesh.size} devices")
    steps_per_epoch = max(len(train_source) // global_bs, 1)
    total = config.train.num_steps or config.train.epochs * steps_per_epoch
    tx, schedule = optim.make_optimizer(config.optim, steps_per_epoch)
    abstract = ts.abstract_model(mcfg)
    graphdef_train, _, _ = ts.split_model(abstract, train=True)
    graphdef_eval, _, _ = ts.split_model(abstract, train=False)
    rep, bat = sharding.replicated(mesh), sharding.batch_sharding(mesh)
    step = jax.jit(
        ts.make_train_step(graphdef_train, tx, config.loss, schedule=schedule, remat=config.train.remat),
        in_shardings=(rep, bat, rep), out_shardings=(rep, rep), donate_argnums=0,
    )
    predict = eval_lib.make_predict(ts.make_eval_forward(graphdef_eval), flip_tta=config.eval.flip_tta)
    return dict(
        mesh=mesh, model_config=mcfg, train_source=train_source, tx=tx, schedule=schedule,
        total_steps=total, steps_per_epoch=steps_per_epoch, step=step, predict=predict,
    )


def initial_state(config: Any, run: dict) -> ts.TrainState:
    rep = sharding.replicated(run["mesh"])
    if config.train.init_from:
        model = model_checkpoint.load_model(config.train.init_from)
        if getattr(model, "config", None) != run["model_config"]:
            raise ValueError(
                f"train.init_from={config.train.init_from} holds {getattr(model, 'config', model)}, "
                f"but the config asks for {run['model_config']}"
            )
        _, params, batch_stats = nnx.split(model, nnx.Param, nnx.BatchStat)
        params, batch_stats = sharding.replicate(run["mesh"], (params, batch_stats))
    else:
        params, batch_stats = ts.init_variables(run["model_config"], config.seed, out_shardings=rep)
    return jax.jit(lambda p, b: ts.create_train_state(p, b, run["tx"]), out_shardings=rep)(params, batch_stats)


def train_and_evaluate(config: Any, workdir: str | Path) -> dict[str, Any]:
    """Train (resuming if ``workdir`` holds checkpoints), then evaluate. Returns the final metrics."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = _Logger(workdir)
    log.info(f"process {jax.process_index()}/{jax.process_count()}, devices {jax.device_count()}")
    if jax.process_index() == 0:
        (workdir / "config.json").write_text(config.to_json(indent=2))
    run = build(config)
    mesh = run["mesh"]
    local_bs = config.train.batch_size // jax.process_count()
    augment = TrainAugment(config.data.crop_height, config.data.crop_width, config.data.flip, config.data.jitter)
    data = train_iterator(
        train_dataset(run["train_source"], batch_size=local_bs, augment=augment, seed=config.seed),
        workers=config.data.workers,
    )
    ckpt = TrainCheckpointer(workdir / "checkpoints", keep=config.train.keep_checkpoints)
    state = initial_state(config, run)
    if ckpt.latest_step() is not None:
        start, state = ckpt.restore(state, data)
        log.info(f"resumed from step {start}")
    start = int(jax.device_get(state.step))

    stop = {"signal": None}
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: stop.update(signal=signum))
    bar = _progress(run["total_steps"], start, log.active)
    rng = jax.random.key(config.seed)
    images, t_log = 0, time.perf_counter()
    last_eval = None
    best = _best_so_far(workdir)
    try:
        step_idx = start
        while step_idx < run["total_steps"]:
            batch = sharding.global_batch(mesh, next(data))
            state, metrics = run["step"](state, batch, jax.random.fold_in(rng, step_idx))
            images += config.train.batch_size
            step_idx = done = step_idx + 1
            if done % config.train.log_every == 0 or done == run["total_steps"]:
                m = jax.device_get(metrics)
                dt = time.perf_counter() - t_log
                record = {"step": done, **{k: float(v) for k, v in m.items()}, "images_per_s": images / dt,
                          "skipped_total": int(jax.device_get(state.skipped_total))}
                log.write(record)
                if bar is not None:
                    bar.set_postfix(loss=f"{record['loss']:.4g}", lr=f"{record.get('lr', 0):.2g}", img_s=f"{record['images_per_s']:.2f}")
                images, t_log = 0, time.perf_counter()
            if bar is not None:
                bar.update(1)
            skipped = int(jax.device_get(state.skipped))
            if skipped >= config.train.max_consecutive_skips:
                raise TrainingStopped(
                    f"{skipped} consecutive steps had a non-finite loss or gradient (last at step {done}); "
                    f"stopping with the last good checkpoint at step {ckpt.latest_step()} in {ckpt.directory}"
                )
            if skipped == 0 and done % config.train.checkpoint_every == 0:
                ckpt.save(done, state, data)
                if done == config.train.get("debug_exit_after", 0):
                    # Tests: die like a killed process, right after a complete checkpoint.
                    ckpt.wait()
                    os._exit(3)
            if config.train.eval_every and done % config.train.eval_every == 0 and done < run["total_steps"]:
                last_eval = _evaluate(config, run, state, workdir / f"eval_{done}", log)
                best = _keep_best(workdir, run, state, last_eval, done, best)
            if stop["signal"] is not None:
                ckpt.save(done, state, data)
                ckpt.wait()
                log.info(f"signal {stop['signal']}: saved step {done} and stopped")
                return {"stopped_at": done}
        final = step_idx
        if ckpt.latest_step() != final and int(jax.device_get(state.skipped)) == 0:
            ckpt.save(final, state, data)
        ckpt.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
        if bar is not None:
            bar.close()
        ckpt.close()
    if jax.process_index() == 0:
        export_model(workdir / "model", run, state)
    result = _evaluate(config, run, state, workdir / "eval", log)
    _keep_best(workdir, run, state, result, int(jax.device_get(state.step)), best)
    log.close()
    return result if result is not None else (last_eval or {})


def export_model(directory: Path, run: dict, state: ts.TrainState, extra: dict | None = None) -> None:
    """The trained model as an ldc_jax model checkpoint (what ``eval.py --checkpoint`` reads)."""
    model = ts.abstract_model(run["model_config"])
    graphdef, _, _ = ts.split_model(model, train=False)
    params, batch_stats = jax.device_get((state.params, state.batch_stats))
    model = nnx.merge(graphdef, params, batch_stats)
    meta = {"model": "ldcnet", "model_config": dataclasses.asdict(run["model_config"]), "step": int(state.step), **(extra or {})}
    model_checkpoint.save_model(directory, model, metadata=meta)


def _best_so_far(workdir: Path) -> float:
    meta = workdir / "best" / model_checkpoint.META_FILE
    return json.loads(meta.read_text()).get("rmse", float("inf")) if meta.exists() else float("inf")


def _keep_best(workdir: Path, run: dict, state: ts.TrainState, result: dict, step: int, best: float) -> float:
    """Export the model to ``WORKDIR/best`` when its validation RMSE (per-image mean) improves."""
    rmse = float(result["per_image_mean"]["rmse"])
    if jax.process_index() == 0 and rmse < best:
        export_model(workdir / "best", run, state, extra={"rmse": rmse, "step": step})
        return rmse
    return min(best, rmse)


def _evaluate(config: Any, run: dict, state: ts.TrainState, out_dir: Path, log: _Logger) -> dict:
    source = make_source(config.data, "test", seed=config.seed)
    result = eval_lib.evaluate(
        run["predict"], state.params, state.batch_stats, source,
        batch_size=config.eval.batch_size, mesh=run["mesh"],
        out_dir=out_dir if jax.process_index() == 0 else None,
        num_panels=config.eval.num_panels, max_samples=config.eval.max_samples,
        dark_threshold=config.eval.dark_threshold, bright_threshold=config.eval.bright_threshold,
        log=log.info,
    )
    pm = result["per_image_mean"]
    log.info(f"eval ({len(source)} images): RMSE {pm['rmse']:.3f} m, MAE {pm['mae']:.3f} m")
    return result
