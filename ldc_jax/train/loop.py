"""The task-independent training loop: step, log, checkpoint, stop on signals or divergence.

Depth completion (``train_lib``) and low-light enhancement (``enhance_train``)
both drive their pure train step through ``run_loop``; they differ only in the
step, the data and what ``on_eval`` does.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ldc_jax import sharding
from ldc_jax.step_cache import StepCache
from ldc_jax.train.checkpoint import TrainCheckpointer
from ldc_jax.train.host_memory import trim_host_heap
from ldc_jax.train.tensorboard import ScalarWriter


class TrainingStopped(RuntimeError):
    """Training gave up (e.g. too many consecutive non-finite updates)."""


def step_counts(config: Any, train_source: Any) -> tuple[int, int]:
    """``(steps_per_epoch, total_steps)`` of ``config.train`` (``batch_size`` global, ``num_steps``,
    ``epochs``) over a training set of ``len(train_source)`` samples."""
    steps_per_epoch = max(len(train_source) // config.train.batch_size, 1)
    return steps_per_epoch, config.train.num_steps or config.train.epochs * steps_per_epoch


def compile_step(step_fn: Callable[..., Any], *args: Any, cache: StepCache | None = None) -> Callable[..., Any]:
    """``step_fn`` compiled ahead of time for ``args`` (a jitted function's ``lower(...).compile()``,
    or loaded from ``cache`` when an earlier run compiled the same step), then the compiler's
    freed scratch handed back to the OS (``host_memory.trim_host_heap``).

    Compiling inside the first call would leave that scratch in the process while the
    step's own buffers are allocated: at full size on a CPU 0.5-1.3 GiB more peak RSS
    (``benchmarks/train_step.py``). Functions without ``lower`` come back as they are.
    The compiled step takes only arguments of the same shapes, as a training loop's are.
    """
    lower = getattr(step_fn, "lower", None)
    if lower is None:
        return step_fn
    compiled = cache.compile(step_fn, *args) if cache is not None else lower(*args).compile()
    trim_host_heap()
    return compiled


class Logger:
    """``metrics.jsonl`` (one JSON object per logged step), TensorBoard events under
    ``tb/`` and stdout; process 0 only."""

    def __init__(self, workdir: Path):
        self.active = jax.process_index() == 0
        self.path = workdir / "metrics.jsonl"
        self._file = open(self.path, "a") if self.active else None
        self._tb = ScalarWriter(workdir / "tb") if self.active else None

    def write(self, record: dict) -> None:
        if self._file:
            self._file.write(json.dumps(record) + "\n")
            self._file.flush()
        if self._tb is not None:
            self._tb.add_scalars({f"train/{k}": v for k, v in record.items() if k != "step"}, record["step"])

    def info(self, msg: str) -> None:
        if self.active:
            print(msg, flush=True)

    def close(self) -> None:
        if self._file:
            self._file.close()
        if self._tb is not None:
            self._tb.close()


def progress_bar(total: int, initial: int, active: bool):
    """A tqdm bar on stdout (None without tqdm)."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, initial=initial, disable=not active, dynamic_ncols=True, file=sys.stdout)


def _count(x: Any) -> int:
    """A counter of the state as an int: the largest, where several runs are stacked
    (``train.seeds``)."""
    return int(np.max(np.asarray(jax.device_get(x))))


def run_loop(
    *,
    state: Any,
    step_fn: Callable[[Any, dict, jax.Array], tuple[Any, dict]],
    data: Iterator[dict],
    mesh: jax.sharding.Mesh,
    ckpt: TrainCheckpointer,
    log: Logger,
    total_steps: int,
    train_cfg: Any,
    seed: int,
    on_eval: Callable[[Any, int], None] | None = None,
    step_cache: StepCache | None = None,
) -> tuple[Any, int | None]:
    """Run ``step_fn`` from ``state.step`` to ``total_steps``. Returns ``(state, stopped_at)``.

    ``state`` has ``step``, ``skipped`` and ``skipped_total`` (``train_step.TrainState``);
    ``data`` yields per-process batches, turned into global arrays over ``mesh``.
    ``train_cfg`` supplies ``batch_size`` (global), ``log_every``, ``checkpoint_every``,
    ``eval_every`` (0: never; ``on_eval(state, step)`` runs before the last step only),
    ``max_consecutive_skips`` and ``debug_exit_after``. A checkpoint is written every
    ``checkpoint_every`` steps and at the end; on SIGTERM the loop saves and returns
    the step it stopped at; after ``max_consecutive_skips`` non-finite updates in a
    row it raises ``TrainingStopped`` (the last good checkpoint stays). ``step_cache``
    (``step_cache.StepCache``) keeps the compiled step on disk for the next run.
    """
    start = _count(state.step)
    stop: dict[str, Any] = {"signal": None}
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: stop.update(signal=signum))
    bar = progress_bar(total_steps, start, log.active)
    rng = jax.random.key(seed)
    images, t_log = 0, time.perf_counter()
    try:
        done = start
        step = None
        while done < total_steps:
            batch = sharding.global_batch(mesh, next(data))
            step_rng = jax.random.fold_in(rng, done)
            if step is None:
                step = compile_step(step_fn, state, batch, step_rng, cache=step_cache)
                if step_cache is not None and step_cache.last_hit:
                    how = " (in the background)" if step_cache.last_preloaded else ""
                    log.info(f"train step loaded from {step_cache.last_path}{how}")
            state, metrics = step(state, batch, step_rng)
            images += train_cfg.batch_size
            done += 1
            if done % train_cfg.log_every == 0 or done == total_steps:
                m = jax.device_get(metrics)
                dt = time.perf_counter() - t_log
                record = {"step": done, **{k: float(v) for k, v in m.items()}, "images_per_s": images / dt,
                          "skipped_total": _count(state.skipped_total)}
                log.write(record)
                if bar is not None:
                    bar.set_postfix(loss=f"{record['loss']:.4g}", lr=f"{record.get('lr', 0):.2g}",
                                    img_s=f"{record['images_per_s']:.2f}")
                images, t_log = 0, time.perf_counter()
            if bar is not None:
                bar.update(1)
            skipped = _count(state.skipped)
            if skipped >= train_cfg.max_consecutive_skips:
                raise TrainingStopped(
                    f"{skipped} consecutive steps had a non-finite loss or gradient (last at step {done}); "
                    f"stopping with the last good checkpoint at step {ckpt.latest_step()} in {ckpt.directory}"
                )
            if skipped == 0 and done % train_cfg.checkpoint_every == 0:
                ckpt.save(done, state, data)
                if done == train_cfg.debug_exit_after:
                    # Tests: die like a killed process, right after a complete checkpoint.
                    ckpt.wait()
                    os._exit(3)
            if on_eval is not None and train_cfg.eval_every and done % train_cfg.eval_every == 0 \
                    and done < total_steps:
                on_eval(state, done)
            if stop["signal"] is not None:
                ckpt.save(done, state, data)
                ckpt.wait()
                log.info(f"signal {stop['signal']}: saved step {done} and stopped")
                return state, done
        if ckpt.latest_step() != done and _count(state.skipped) == 0:
            ckpt.save(done, state, data)
        ckpt.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
        if bar is not None:
            bar.close()
    return state, None
