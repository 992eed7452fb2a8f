"""The self-supervised objective of one training batch (STEPS / RNW / Monodepth2).

``view_synthesis_losses`` is the part every variant shares: for each disparity scale s
(upsampled bilinearly to the input size), the source frames are warped into the target
with the predicted depth and poses, and the per-pixel minimum of the warped and
identity reprojection losses (auto-masking) is averaged; the mean-normalised disparity's
edge-aware smoothness is added with weight ``smoothness / 2^s``. Both are divided by the
number of scales. The photometric target and sources are the *raw* frames and the
smoothness edges the raw frame at that scale (STEPS: ``use_equ`` off).

``night_objective`` adds, for the night step of STEPS/LDCNet, the enhancer (SCI's loss of
frame 0 at every scale, weight ``sci_weight``, divided by the number of scales), the
uncertain-pixel mask of STEPS (``loss.uncertain_mask``) and the generator's LSGAN term
against the discriminator (RNW's prior, weight ``g_weight``).

Batches are those of ``ldc_jax.data.video.pipeline``: ``<view>`` (B, F, H, W, 3) in frame-id
order, ``<view>_<s>`` the area-halved pyramid, ``K``/``inv_K`` (B, S, 4, 4) (``day_K`` ...
for the day view). Loss settings come from the config's ``loss`` group (``loss_config``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import nnx

from ldc_jax import losses as sci_losses
from ldc_jax.estimation import gan
from ldc_jax.estimation.geometry import disp_to_depth, pose_from_network, pose_input_order, warp
from ldc_jax.estimation.losses import (
    automask_min,
    reprojection_loss,
    smooth_loss,
    uncertain_pixel_mask,
)
from ldc_jax.estimation.model import EstimationNet

Batch = dict[str, jax.Array]


def loss_config() -> ml_collections.ConfigDict:
    """Defaults of the loss group (STEPS's ``steps_rc.yaml`` and the paper's method)."""
    c = ml_collections.ConfigDict()
    c.min_depth = 0.1
    c.max_depth = 100.0
    c.smoothness = 1e-3
    c.robust_l1 = True  # STEPS's sqrt((p - t)^2 + 1e-6); False: Monodepth2's |p - t|
    c.automask = True
    c.sci_weight = 0.1
    c.sci_fidelity = 0.5  # STEPS's SCI loss: 0.5 fidelity + smoothness
    c.ycbcr_mode = "released"  # SCI's grey smoothness guide as the released code computes it
    c.uncertain_mask = True  # STEPS's bridge-shaped mask (the paper; off in steps_rc.yaml)
    c.mask_identity = False  # STEPS multiplies the identity losses only under its static mask (off)
    c.mask_p = 5.0
    c.mask_q = 5.0
    c.illu_min = 0.05
    c.illu_max = 0.1
    c.lb_floor = 0.92
    c.g_weight = 4e-4
    c.d_weight = 4e-4
    return c


def frame_index(frame_ids: tuple[int, ...], frame_id: int) -> int:
    """Where ``frame_id`` sits on the batch's frame axis."""
    return frame_ids.index(frame_id)


def predict_poses(model: EstimationNet, enhanced: dict[int, jax.Array], frame_ids: tuple[int, ...]
                  ) -> dict[int, jax.Array]:
    """``cam_T_cam[0, f]`` (B, 4, 4) for every source frame f, from PoseNet on the enhanced
    frames; the pairs go through PoseNet as one batch (B x sources)."""
    sources = [f for f in frame_ids if f != 0]
    pairs = [pose_input_order(f) for f in sources]
    first = jnp.concatenate([enhanced[a] for a, _ in pairs])
    second = jnp.concatenate([enhanced[b] for _, b in pairs])
    axisangle, translation = model.pose(first, second)
    b = enhanced[0].shape[0]
    return {f: pose_from_network(axisangle[k * b:(k + 1) * b], translation[k * b:(k + 1) * b], f)
            for k, f in enumerate(sources)}


def view_synthesis_losses(disps: list[jax.Array], frames: jax.Array, pyramid: list[jax.Array],
                          poses: dict[int, jax.Array], K: jax.Array, inv_K: jax.Array,
                          frame_ids: tuple[int, ...], cfg: Any, key: jax.Array,
                          mask: jax.Array | None = None) -> dict[str, jax.Array]:
    """``{"photometric", "smoothness"}`` (scalars) over the disparity scales.

    ``disps``: per scale (B, H/2^s, W/2^s, 1); ``frames`` (B, F, H, W, 3) raw, in
    ``frame_ids`` order; ``pyramid[s]`` the raw target frame at scale s (B, H/2^s, W/2^s, 3);
    ``K``/``inv_K`` (B, 4, 4) at full size; ``mask`` (B, H, W, 1) the uncertain-pixel weights.
    """
    b, _, h, w, _ = frames.shape
    target = frames[:, frame_index(frame_ids, 0)]
    sources = [f for f in frame_ids if f != 0]
    identity = jnp.concatenate(
        [reprojection_loss(frames[:, frame_index(frame_ids, f)], target, robust=cfg.robust_l1)
         for f in sources], axis=-1)
    if mask is not None and cfg.mask_identity:
        identity = identity * mask
    n = len(disps)
    photometric = jnp.zeros((), jnp.float32)
    smooth = jnp.zeros((), jnp.float32)
    for s, disp in enumerate(disps):
        full = jax.image.resize(disp, (b, h, w, 1), "bilinear") if disp.shape[1:3] != (h, w) else disp
        _, depth = disp_to_depth(full, cfg.min_depth, cfg.max_depth)
        warped = []
        for f in sources:
            image, _ = warp(frames[:, frame_index(frame_ids, f)], depth, poses[f], K, inv_K)
            loss = reprojection_loss(image, target, robust=cfg.robust_l1)
            warped.append(loss if mask is None else loss * mask)
        warped = jnp.concatenate(warped, axis=-1)
        if cfg.automask:
            least, _ = automask_min(warped, identity, jax.random.fold_in(key, s))
        else:
            least = jnp.min(warped, axis=-1, keepdims=True)
        photometric = photometric + jnp.mean(least) / n
        smooth = smooth + cfg.smoothness * smooth_loss(disp, pyramid[s]) / (2 ** s) / n
    return {"photometric": photometric, "smoothness": smooth}


def _pyramid(batch: Batch, view: str, frame: int, scales: int) -> list[jax.Array]:
    return [batch[view][:, frame]] + [batch[f"{view}_{s}"][:, frame] for s in range(1, scales)]


def mono_objective(model: EstimationNet, batch: Batch, cfg: Any, frame_ids: tuple[int, ...],
                   key: jax.Array) -> dict[str, jax.Array]:
    """Monodepth2 on the batch's primary view ``night`` (RNW's day stage feeds day frames
    there; the Monodepth2 row night frames): view synthesis and smoothness only, no
    enhancer, no prior. ``"total"`` is their sum."""
    frames = batch["night"]
    enhanced = {f: frames[:, frame_index(frame_ids, f)] for f in frame_ids}
    disps = model.depth(enhanced[0])
    poses = predict_poses(model, enhanced, frame_ids)
    pyramid = _pyramid(batch, "night", frame_index(frame_ids, 0), len(disps))
    terms = view_synthesis_losses(disps, frames, pyramid, poses, batch["K"][:, 0], batch["inv_K"][:, 0],
                                  frame_ids, cfg, key)
    terms["total"] = terms["photometric"] + terms["smoothness"]
    return terms


def night_objective(model: EstimationNet, batch: Batch, cfg: Any, frame_ids: tuple[int, ...],
                    key: jax.Array, discriminator: nnx.Module | None = None,
                    maps: jax.Array | None = None) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
    """STEPS's generator objective on the night view. Returns ``(terms, aux)``: ``terms``
    with ``"total"``; ``aux`` with ``disp`` (B, H, W, 1), the full-size night disparity the
    discriminator step reuses, ``illumination`` and ``mask``.

    The enhancer runs on the target frame at every pyramid scale (its SCI loss) and on the
    source frames at full size (PoseNet's inputs); STEPS also enhances the source frames at
    the smaller scales, whose outputs no loss uses. ``discriminator`` (its instance
    norm has no state) scores ``[height, width, disp / mean]`` (``maps`` from
    ``gan.position_maps``) when RNW's prior is on.
    """
    frames = batch["night"]
    i0 = frame_index(frame_ids, 0)
    scales = 1 + sum(1 for k in batch if k.startswith("night_"))
    pyramid = _pyramid(batch, "night", i0, scales)
    terms: dict[str, jax.Array] = {}
    enhanced: dict[int, jax.Array] = {}
    sci_total = jnp.zeros((), jnp.float32)
    mask = None
    illumination = jnp.ones(frames.shape[:1] + frames.shape[2:4] + (1,), frames.dtype)
    for s, colour in enumerate(pyramid):
        illu, enh, inputs, illus = model.enhance(colour)
        if s == 0:
            enhanced[0], illumination = enh, illu
            if illus and cfg.uncertain_mask:
                mask = uncertain_pixel_mask(illus[-1], p=cfg.mask_p, q=cfg.mask_q, illu_min=cfg.illu_min,
                                            illu_max=cfg.illu_max, lb_floor=cfg.lb_floor)
        if illus:
            sci = sci_losses.sci_loss(illus, inputs, fidelity_weight=cfg.sci_fidelity,
                                      ycbcr_mode=cfg.ycbcr_mode)
            sci_total = sci_total + sci["total"] / scales
        if model.enhancer is None:
            break
    for f in frame_ids:
        if f != 0:
            enhanced[f] = model.enhance(frames[:, frame_index(frame_ids, f)])[1]
    guide = illumination if model.config.fusion == "iaicd" else None
    disps = model.depth(enhanced[0], guide)
    poses = predict_poses(model, enhanced, frame_ids)
    terms.update(view_synthesis_losses(disps, frames, pyramid, poses, batch["K"][:, 0], batch["inv_K"][:, 0],
                                       frame_ids, cfg, key, mask))
    total = terms["photometric"] + terms["smoothness"]
    if model.enhancer is not None:
        terms["sci"] = sci_total
        total = total + cfg.sci_weight * sci_total
    if discriminator is not None:
        terms["g_adv"] = gan.lsgan_loss(discriminator(gan.discriminator_input(disps[0], maps)), True)
        total = total + cfg.g_weight * terms["g_adv"]
    terms["total"] = total
    aux = {"disp": disps[0], "illumination": illumination}
    if mask is not None:
        aux["mask"] = mask
    return terms, aux


