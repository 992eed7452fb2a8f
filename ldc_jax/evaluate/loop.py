"""Evaluate a model on a split: metrics as published, night-aware breakdown, predictions, panels.

Batches keep one shape: the last one is padded and carries a mask, so the
jitted forward compiles once. Everything is deterministic: no sampling of the
input at test time.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ldc_jax import sharding
from ldc_jax.data import image_io
from ldc_jax.data.pipeline import Source, eval_batches
from ldc_jax.evaluate import panels
from ldc_jax.evaluate.report import json_safe
from ldc_jax.metrics.depth import DepthMetrics, format_markdown
from ldc_jax.metrics.illumination import (
    illumination_markdown,
    illumination_metrics,
    map_percentiles,
    mean_illumination_metrics,
)
from ldc_jax.step_cache import CompiledPerSignature, StepCache


def make_predict(forward: Callable, *, flip_tta: bool) -> Callable:
    """``predict(params, batch_stats, batch) -> outputs``; with ``flip_tta`` the depth is the mean
    of the prediction and the flipped-back prediction of the horizontally flipped input."""

    def predict(params, batch_stats, batch):
        out = forward(params, batch_stats, batch)
        if flip_tta:
            flipped = {k: jnp.flip(v, axis=2) for k, v in batch.items() if k in ("rgb", "gray", "sparse")}
            out_f = forward(params, batch_stats, flipped)
            out = {**out, "depth": 0.5 * (out["depth"] + jnp.flip(out_f["depth"], axis=2))}
        return {k: out[k] for k in ("depth", "illumination", "enhanced")}

    return predict


def predict_context(model: str | None, model_config: Mapping[str, Any] | None, *, flip_tta: bool) -> str:
    """What ``make_predict``'s program depends on besides its arguments, as a ``StepCache``
    context: the network's kind and config, run with ``size_policy="pad"``, and the TTA (not the
    weights, which are arguments)."""
    return json.dumps({"model": model, "model_config": dict(model_config) if model_config is not None else None,
                       "size_policy": "pad", "flip_tta": flip_tta}, sort_keys=True)


def markdown(result: dict) -> str:
    """``format_markdown``'s depth tables, then the illumination's if the result has it."""
    text = format_markdown(result)
    if result.get("illumination"):
        text += "\n\n" + illumination_markdown(result["illumination"]) + "\n"
    return text


def evaluate(
    predict: Callable,
    params: Any,
    batch_stats: Any,
    source: Source,
    *,
    batch_size: int,
    mesh: jax.sharding.Mesh,
    out_dir: str | Path | None = None,
    num_panels: int = 4,
    save_predictions: bool = True,
    max_samples: int = 0,
    dark_threshold: float = 0.1,
    bright_threshold: float = 0.9,
    illumination: bool = True,
    log: Callable[[str], None] = print,
    step_cache: StepCache | None = None,
) -> dict:
    """Metrics of ``predict`` over ``source`` (optionally writing files under ``out_dir``).

    The result is ``DepthMetrics.result()``'s, plus ``illumination``: the enhancer's first-stage
    map and enhanced image scored by ``ldc_jax.metrics.illumination`` (gain, rho, spread; the
    map's mean and 5 / 95 % percentiles), means over the images; ``illumination=False`` skips
    that per-image NumPy work (a blur and two rankings of H x W values).
    Writes ``metrics.json``, ``metrics.md``, ``pred/<name>.png`` (16-bit, metres x 256),
    ``pred_color/<name>.png`` and ``panels/<name>.png`` for the first ``num_panels`` samples.
    ``step_cache`` (``predict_context``'s) keeps the compiled ``predict`` on disk for the next run.
    """
    if max_samples:
        source = _Head(source, max_samples)
    if batch_size % mesh.size:
        raise ValueError(f"eval batch size {batch_size} must be a multiple of the {mesh.size} devices")
    jitted = CompiledPerSignature(jax.jit(predict), step_cache)
    metrics = DepthMetrics(dark_threshold=dark_threshold, bright_threshold=bright_threshold)
    out_dir = Path(out_dir) if out_dir is not None else None
    written_panels = 0
    illumination_rows: list[dict[str, float]] = []
    n_batches = math.ceil(len(source) / batch_size)
    start = first_done = time.perf_counter()
    for b, batch in enumerate(eval_batches(source, batch_size=batch_size)):
        names = batch.pop("names")
        mask = batch.pop("mask")
        out = _run_global(jitted, params, batch_stats, batch, mesh)
        real = int(mask.sum())
        pred = np.maximum(out["depth"][:real], 0.0)
        metrics.add(pred, batch["gt"][:real], luma=batch["gray"][:real], name=names)
        for i in range(real if illumination else 0):
            illumination_rows.append({
                **illumination_metrics(batch["rgb"][i], out["illumination"][i], out["enhanced"][i]),
                **map_percentiles(out["illumination"][i])})
        if out_dir is not None:
            for i, name in enumerate(names):
                if save_predictions:
                    image_io.write_depth(out_dir / "pred" / f"{name}.png", pred[i])
                    vmax = float(np.percentile(pred[i], 99)) or 1.0
                    image_io.write_rgb(out_dir / "pred_color" / f"{name}.png", panels.colorize_depth(pred[i], vmax), bgr=True)
                if written_panels < num_panels:
                    panel = panels.sample_panel(
                        batch["rgb"][i], out["enhanced"][i], out["illumination"][i],
                        batch["sparse"][i], pred[i], batch["gt"][i], title=name,
                    )
                    image_io.write_rgb(out_dir / "panels" / f"{name}.png", panel, bgr=True)
                    written_panels += 1
        if b == 0:
            first_done = time.perf_counter()
            log(f"eval: 1/{n_batches} batches in {first_done - start:.0f} s (compiling included)")
        elif (b + 1) % 10 == 0 or b + 1 == n_batches:
            now = time.perf_counter()
            left = (now - first_done) / b * (n_batches - b - 1)  # from the batches after the compile
            log(f"eval: {b + 1}/{n_batches} batches, {now - start:.0f} s" + (f", about {left:.0f} s left" if left else ""))
    result = metrics.result()
    if illumination_rows:
        result["illumination"] = mean_illumination_metrics(illumination_rows)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").write_text(json.dumps(json_safe(result), indent=2))
        (out_dir / "metrics.md").write_text(markdown(result))
    return result


def _run_global(jitted: Callable, params: Any, batch_stats: Any, batch: dict, mesh: jax.sharding.Mesh) -> dict:
    """Run on the global batch: each process feeds its rows, every process gets all outputs."""
    pc, pi = jax.process_count(), jax.process_index()
    if pc == 1:
        return jax.device_get(jitted(params, batch_stats, sharding.global_batch(mesh, batch)))
    from jax.experimental import multihost_utils

    n = len(batch["rgb"]) // pc
    local = {k: v[pi * n : (pi + 1) * n] for k, v in batch.items()}
    out = jitted(params, batch_stats, sharding.global_batch(mesh, local))
    return multihost_utils.process_allgather(out, tiled=True)



class _Head:
    """The first ``n`` samples of a source."""

    def __init__(self, source: Source, n: int):
        self.source, self.n = source, min(n, len(source))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        if not 0 <= i < self.n:
            raise IndexError(i)
        return self.source[i]
