"""Evaluate a depth-estimation model on a config's test split by STEPS's protocol.

For each test frame the model predicts the disparity of the full frame; ``disp_to_depth``
(0.1-100 m) turns it into depth, which is resized to the ground truth's size by nearest
neighbour (STEPS's ``interpolate(mode="nearest")``), after the ground truth's centre crop
where ``eval.crop`` names one (RobotCar: 1152 x 640). Then per-image median scaling, the
mask ``eval.min_depth < gt < eval.max_depth``, and the per-image means of
``estimation.metrics``. Writes ``metrics.json`` (``per_image_mean`` with ``METRIC_KEYS``)
and ``panels/`` (night input, enhanced, illumination, uncertain-pixel mask, disparity, GT
depth, absolute relative error). ``breakdown`` is depth completion's night-aware one
(``metrics.depth.DepthMetrics``: dark / normal / over-exposed pixels by the input's luma,
and ground-truth depth bins, pooled over pixels) of the median-scaled predictions.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import jax
import numpy as np
from flax import nnx

from ldc_jax.data.video.pipeline import sequence_eval_batches
from ldc_jax.data.video.sources import make_sequence_sources
from ldc_jax.estimation.geometry import disp_to_depth
from ldc_jax.estimation.losses import uncertain_pixel_mask
from ldc_jax.estimation.metrics import (
    centre_crop_gt,
    estimation_image_metrics,
    mean_metrics,
    resize_prediction,
)
from ldc_jax.estimation.model import EstimationNet
from ldc_jax.estimation.predictions import write_metrics_json
from ldc_jax.evaluate.panels import _rgb_to_bgr8, _titled, colorize_depth
from ldc_jax.metrics.depth import DepthMetrics
from ldc_jax.step_cache import CompiledPerSignature, StepCache


def grey_u8(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB in [0, 1] -> (H, W) uint8 luma (OpenCV's weights), the breakdown's luma."""
    return cv2.cvtColor((np.clip(rgb, 0, 1) * 255).round().astype(np.uint8), cv2.COLOR_RGB2GRAY)


def predict_context(model: EstimationNet) -> str:
    """What ``make_predict``'s program depends on besides its arguments, as a ``StepCache``
    context: the network's config (not its weights, which are arguments)."""
    return json.dumps({"model": "estimation", "model_config": dataclasses.asdict(model.config)}, sort_keys=True)


def make_predict(model: EstimationNet,
                 step_cache: StepCache | None = None) -> Callable[[jax.Array], dict[str, jax.Array]]:
    """A jitted ``colour (B, H, W, 3) -> {"depth", "disp", "illumination", "enhanced", "mask"}``,
    all (B, H, W, 1) but ``enhanced`` (B, H, W, 3); depth in metres, before median scaling.
    Through ``step_cache`` (one for ``predict_context(model)``) when given: one program per
    batch shape, from disk when an earlier process compiled it."""
    graphdef, state = nnx.split(model)

    @jax.jit
    def predict(state, colour):
        net = nnx.merge(graphdef, state)
        illumination, enhanced, _, illus = net.enhance(colour)
        guide = illumination if net.config.fusion == "iaicd" else None
        disp = net.depth(enhanced, guide)[0]
        _, depth = disp_to_depth(disp, 0.1, 100.0)
        mask = uncertain_pixel_mask(illus[-1]) if illus else jax.numpy.ones_like(disp)
        return {"depth": depth, "disp": disp, "illumination": illumination, "enhanced": enhanced, "mask": mask}

    compiled = CompiledPerSignature(predict, step_cache)
    return lambda colour: compiled(state, colour)


PANEL_MIN_WIDTH = 192  # small inputs are enlarged (nearest) so that the tiles and titles stay legible


def estimation_panel(rgb: np.ndarray, out: dict[str, np.ndarray], gt: np.ndarray, pred_scaled: np.ndarray,
                     max_depth: float) -> np.ndarray:
    """One row of tiles (BGR uint8) at the input's size (an integer multiple of it below
    ``PANEL_MIN_WIDTH``); ``gt`` and ``pred_scaled`` at the ground truth's size are resized
    to it for display."""
    h, w = rgb.shape[:2]
    k = -(-PANEL_MIN_WIDTH // w)
    if k > 1:
        def up(x: np.ndarray) -> np.ndarray:
            return np.repeat(np.repeat(x, k, axis=0), k, axis=1)

        rgb, out, h, w = up(rgb), {key: up(v) for key, v in out.items()}, h * k, w * k
    size = (w, h)
    gt_show = cv2.resize(gt.astype(np.float32), size, interpolation=cv2.INTER_NEAREST)
    pred_show = cv2.resize(pred_scaled.astype(np.float32), size, interpolation=cv2.INTER_NEAREST)
    valid = gt_show > 0
    err = np.where(valid, np.abs(pred_show - gt_show) / np.maximum(gt_show, 1e-6), 0.0)
    disp = out["disp"][..., 0]
    tiles = [
        _titled(_rgb_to_bgr8(rgb), "night input"),
        _titled(_rgb_to_bgr8(out["enhanced"]), "enhanced"),
        _titled(_rgb_to_bgr8(out["illumination"]), "illumination"),
        _titled(_rgb_to_bgr8(out["mask"]), "uncertain mask"),
        _titled(cv2.applyColorMap((np.clip(disp / max(disp.max(), 1e-6), 0, 1) * 255).astype(np.uint8),
                                  cv2.COLORMAP_MAGMA), "disparity"),
        _titled(colorize_depth(gt_show, max_depth), f"GT 0-{max_depth:g} m"),
        _titled(colorize_depth(np.where(valid, err, 0.0), 0.5), "abs rel err 0-0.5"),
    ]
    return np.concatenate(tiles, axis=1)


def evaluate_model(model: EstimationNet, config: Any, out_dir: str | Path, *,
                   log: Callable[[str], None] = print) -> dict:
    """Score ``model`` (evaluation mode) on ``config.data``'s test split into ``out_dir``. Its
    program goes through the step cache when JAX's persistent cache is on."""
    out_dir = Path(out_dir)
    ev = config.eval
    source, _ = make_sequence_sources(config.data, "test", seed=config.seed)
    predict = make_predict(model, StepCache.for_jax_cache(predict_context(model)))
    crop = tuple(int(v) for v in ev.crop) if len(ev.crop) else None
    per_image: dict[str, dict] = {}
    night_aware = DepthMetrics()
    panels: list[np.ndarray] = []
    limit = ev.max_samples or len(source)
    for batch in sequence_eval_batches(source, batch_size=ev.batch_size):
        if "depth" not in batch:
            raise ValueError(f"the test split of data.name={config.data.name!r} has no ground-truth depth")
        out = jax.device_get(predict(batch["frames"][:, 0]))
        for i, name in enumerate(batch["names"]):
            if len(per_image) >= limit:
                break
            gt = batch["depth"][i]
            if crop is not None:
                gt = centre_crop_gt(gt, *crop)
            pred = resize_prediction(out["depth"][i], gt.shape[:2])
            m = estimation_image_metrics(pred, gt, min_depth=ev.min_depth, max_depth=ev.max_depth,
                                         median_scaling=ev.median_scaling)
            per_image[name] = m
            scaled = np.clip(pred * m["ratio"], ev.min_depth, ev.max_depth)
            rgb = batch["frames"][i, 0]  # readers crop the frames as the ground truth is cropped here
            luma = cv2.resize(grey_u8(rgb), (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_AREA)
            night_aware.add(scaled, gt, luma=luma, mask=(gt > ev.min_depth) & (gt < ev.max_depth), name=name)
            if len(panels) < ev.num_panels:
                panels.append(estimation_panel(batch["frames"][i, 0], {k: v[i] for k, v in out.items()},
                                               gt, scaled, ev.max_depth))
        if len(per_image) >= limit:
            break
    result = {
        "per_image_mean": mean_metrics(list(per_image.values())),
        "n_images": len(per_image),
        "median_scaling": bool(ev.median_scaling),
        "min_depth": float(ev.min_depth),
        "max_depth": float(ev.max_depth),
        "crop": None if crop is None else list(crop),
        "model_config": {k: v for k, v in vars(model.config).items()} if hasattr(model, "config") else {},
        "breakdown": night_aware.result()["breakdown"],
        "per_image": per_image,
    }
    write_metrics_json(result, out_dir)
    if panels:
        (out_dir / "panels").mkdir(parents=True, exist_ok=True)
        for k, panel in enumerate(panels):
            cv2.imwrite(str(out_dir / "panels" / f"{k:03d}.png"), panel)
    pm = result["per_image_mean"]
    log(f"eval ({len(per_image)} images): Abs Rel {pm['abs_rel']:.3f}, RMSE {pm['rmse']:.3f} m, "
        f"delta1 {pm['delta1']:.3f}")
    return result
