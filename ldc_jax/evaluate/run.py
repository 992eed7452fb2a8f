"""Evaluate a saved model (and the classical baseline) on a config's test split; write the report."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax

from ldc_jax import sharding
from ldc_jax.baselines import interpolation, ip_basic
from ldc_jax.data.pipeline import eval_batches
from ldc_jax.data.sources import make_source
from ldc_jax.evaluate import loop as eval_loop
from ldc_jax.evaluate import report
from ldc_jax.evaluate.report import json_safe
from ldc_jax.metrics.depth import DepthMetrics
from ldc_jax.models import checkpoint, functional
from ldc_jax.step_cache import StepCache


def evaluate_baselines(config: Any, source: Any) -> dict[str, dict]:
    """DepthMetrics results of the classical completions (IP-Basic fast/multiscale, nearest and
    linear interpolation of the sparse input) on ``source``, keyed by method label."""
    classical = {
        "IP-Basic (fast)": lambda d: ip_basic.predict_batch(d, mode="fast"),
        "IP-Basic (multiscale)": lambda d: ip_basic.predict_batch(d, mode="multiscale"),
        "nearest-neighbour interpolation": lambda d: interpolation.predict_batch(d, method="nearest"),
        "linear interpolation": lambda d: interpolation.predict_batch(d, method="linear"),
    }
    kw = dict(dark_threshold=config.eval.dark_threshold, bright_threshold=config.eval.bright_threshold)
    results = {}
    for label, complete in classical.items():
        acc = DepthMetrics(**kw)
        for batch in eval_batches(source, batch_size=config.eval.batch_size):
            real = int(batch["mask"].sum())
            acc.add(complete(batch["sparse"][:real]), batch["gt"][:real], luma=batch["gray"][:real], name=batch["names"])
        results[label] = acc.result()
    return results


def evaluate_checkpoint(config: Any, checkpoint_dir: str | Path, out_dir: str | Path, *, baseline: bool = True,
                        metrics_jsonl: Path | None = None) -> dict[str, dict]:
    """Metrics of the model under ``checkpoint_dir`` (and of IP-Basic) on ``config``'s test split."""
    out_dir = Path(out_dir)
    model = checkpoint.load_model(checkpoint_dir, size_policy="pad")  # any image size, as predict
    mesh = sharding.make_mesh(config.train.num_devices or None)
    graphdef, params, batch_stats = functional.split_model(model, train=False)
    params, batch_stats = sharding.replicate(mesh, (params, batch_stats))
    predict = eval_loop.make_predict(functional.make_eval_forward(graphdef), flip_tta=config.eval.flip_tta)
    source = make_source(config.data, "test", seed=config.seed)
    kw = dict(dark_threshold=config.eval.dark_threshold, bright_threshold=config.eval.bright_threshold,
              illumination=config.eval.get("illumination", True))
    name = f"LDCNet ({model.config.variant}, bc={model.config.bc}{', flip TTA' if config.eval.flip_tta else ''})"
    results = {name: eval_loop.evaluate(
        predict, params, batch_stats, source, batch_size=config.eval.batch_size, mesh=mesh,
        out_dir=out_dir, num_panels=config.eval.num_panels, max_samples=config.eval.max_samples, **kw,
        step_cache=StepCache.for_jax_cache(eval_loop.predict_context(
            "ldcnet", dataclasses.asdict(model.config), flip_tta=config.eval.flip_tta)),
    )}
    if baseline:
        results.update(evaluate_baselines(config, source))
    if jax.process_index() == 0:
        (out_dir / "comparison.json").write_text(json.dumps(
            {k: json_safe(v["per_image_mean"]) for k, v in results.items()}, indent=2))
        notes = [
            f"Checkpoint: `{checkpoint_dir}`. Test split: {len(source)} images of `{config.data.name}` "
            f"({config.data.height} x {config.data.width}). Device: {jax.devices()[0].device_kind}.",
        ]
        report.write_report(out_dir, title="ldc_jax evaluation report", results=results, main=name,
                            panels_dir=out_dir / "panels", metrics_jsonl=metrics_jsonl, notes=notes)
    return results
