"""Losses: depth L2 and SCI's self-supervised illumination terms (paper Eq. 2, 9, 10).

All arrays NHWC. Depth in metres; images and illumination in [0, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

Reduction = Literal["valid", "all"]
YCbCrMode = Literal["true", "released"]

VALID_DEPTH = 1e-3  # metres: ground truth above this counts as valid

# SCI's RGB -> YCbCr matrix as its code multiplies it (row vector @ matrix) and offsets.
# NumPy, not jnp: a jnp constant would run on the device at import, before a script can
# configure JAX (e.g. turn the persistent compilation cache off).
_YCBCR = np.array([[0.257, -0.148, 0.439], [0.564, -0.291, -0.368], [0.098, 0.439, -0.071]], np.float32)
_YCBCR_BIAS = np.array([16.0, 128.0, 128.0], np.float32) / np.float32(255.0)


def depth_l2(
    pred: jax.Array, gt: jax.Array, *, reduction: Reduction = "valid", axis_name: str | None = None,
    share: bool = False,
) -> jax.Array:
    """Squared depth error over pixels with ``gt > 1e-3``.

    Args:
      pred, gt: (N, H, W, 1) depth in metres; gt 0 where unknown.
      reduction: ``"valid"`` (paper Eq. 9): mean over valid pixels (0 if there
        are none); ``"all"`` (released ``MSE``): the masked squared error
        averaged over all pixels, valid or not.
      axis_name: inside ``shard_map``/``pmap``, the device axis: the result is
        then that of the global batch (sums and counts reduced across devices).
      share: with ``axis_name``, return this device's share of the global loss
        instead (its own error sum over the global count): the shares sum to the
        global loss, and the gradient of a device's share is its part of the global
        gradient, for a step that sums gradients itself (``train.step``).
    """
    mask = (gt > VALID_DEPTH).astype(pred.dtype)
    err = jnp.square((gt - pred) * mask)
    if reduction == "all":
        total, count = jnp.sum(err), jnp.asarray(err.size, err.dtype)
    elif reduction == "valid":
        total, count = jnp.sum(err), jnp.sum(mask)
    else:
        raise ValueError(f"reduction must be 'valid' or 'all', got {reduction!r}")
    if axis_name is not None and share:
        count = jax.lax.psum(count, axis_name)
    elif axis_name is not None:
        total, count = jax.lax.psum((total, count), axis_name)
    if reduction == "valid":
        return total / jnp.maximum(count, 1.0)
    return total / count


def ycbcr(x: jax.Array, *, mode: YCbCrMode = "true") -> jax.Array:
    """The guide image of SCI's smoothness weights.

    Args:
      x: (N, H, W, C) in [0, 1] with C = 1 (a grey stage input) or 3 (RGB).
      mode: ``"true"``: per-pixel YCbCr for RGB, the luma Y for grey (R = G = B).
        ``"released"``: what both released codes compute, reproduced for
        parity: the NCHW memory of ``x`` cut into rows of 3 consecutive values,
        each row multiplied by the matrix, and the result viewed back as
        (N, C, H, W). That is not a colour transform (for grey it mixes
        neighbouring pixels) and needs N * C * H * W divisible by 3.

    Returns:
      (N, H, W, C') with C' = 3 for RGB and 1 for grey.
    """
    n, h, w, c = x.shape
    if c not in (1, 3):
        raise ValueError(f"ycbcr expects 1 or 3 channels, got shape {tuple(x.shape)}")
    if mode == "true":
        if c == 1:
            return x * jnp.sum(_YCBCR[:, 0]) + _YCBCR_BIAS[0]
        return x @ _YCBCR.astype(x.dtype) + _YCBCR_BIAS.astype(x.dtype)
    if mode == "released":
        if (n * c * h * w) % 3:
            raise ValueError(
                f"the released YCbCr reshape needs N*C*H*W divisible by 3, got shape {tuple(x.shape)}"
            )
        rows = jnp.transpose(x, (0, 3, 1, 2)).reshape(-1, 3)
        out = (rows @ _YCBCR.astype(x.dtype) + _YCBCR_BIAS.astype(x.dtype)).reshape(n, c, h, w)
        return jnp.transpose(out, (0, 2, 3, 1))
    raise ValueError(f"mode must be 'true' or 'released', got {mode!r}")


SMOOTH_OFFSETS: tuple[tuple[int, int], ...] = tuple(
    (dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if (dy, dx) != (0, 0)
)


def _offset_weights(n: int, h: int, w: int) -> np.ndarray:
    """(24, 1, H, W): for each of ``SMOOTH_OFFSETS`` o, ``1 / (N * pairs_o)`` where the
    neighbour ``p + o`` lies inside the image, 0 elsewhere: the per-offset means as one sum."""
    out = np.zeros((len(SMOOTH_OFFSETS), 1, h, w), np.float32)
    for k, (dy, dx) in enumerate(SMOOTH_OFFSETS):
        rows = slice(max(-dy, 0), h - max(dy, 0))
        cols = slice(max(-dx, 0), w - max(dx, 0))
        pairs = (h - abs(dy)) * (w - abs(dx))
        if pairs > 0:
            out[k, 0, rows, cols] = 1.0 / (n * pairs)
    return out


def sci_smoothness(
    illumination: jax.Array, stage_input: jax.Array, *, sigma: float = 10.0, ycbcr_mode: YCbCrMode = "true"
) -> jax.Array:
    """SCI's smoothness L_s: 24 neighbours of a 5x5 window, edge-aware weights.

    ``L_s = sum_{o in 5x5 \\ 0} mean_p( w_o(p) * sum_c |m_c(p + o) - m_c(p)| )``
    with ``w_o(p) = exp(-sum_c |Y_c(p + o) - Y_c(p)|^2 / (2 sigma^2))``, each mean over
    the pixels whose neighbour ``p + o`` lies inside the image (as released).

    The 24 neighbours are taken from one zero-padded copy and reduced together, each
    offset's mean becoming a weight of one sum (``_offset_weights``): one fused reduction
    in place of 24, which the compiler handles several times faster when the loss runs
    at many scales (depth estimation's enhancer).

    Args:
      illumination: (N, H, W, C) the estimate m.
      stage_input: (N, H, W, C) the stage input whose YCbCr gives the weights.
    """
    guide = ycbcr(stage_input, mode=ycbcr_mode).astype(jnp.float32)
    m = illumination.astype(jnp.float32)
    n, h, w = m.shape[:3]
    pad = ((0, 0), (2, 2), (2, 2), (0, 0))
    guide_p, m_p = jnp.pad(guide, pad), jnp.pad(m, pad)

    def neighbours(x: jax.Array) -> jax.Array:  # (24, N, H, W, C)
        return jnp.stack([x[:, 2 + dy:2 + dy + h, 2 + dx:2 + dx + w] for dy, dx in SMOOTH_OFFSETS])

    scale = -1.0 / (2.0 * sigma * sigma)
    weight = jnp.exp(jnp.sum(jnp.square(neighbours(guide_p) - guide), axis=-1) * scale)
    diff = jnp.sum(jnp.abs(neighbours(m_p) - m), axis=-1)
    return jnp.sum(weight * diff * jnp.asarray(_offset_weights(n, h, w)))


def sci_fidelity(illumination: jax.Array, stage_input: jax.Array) -> jax.Array:
    """SCI's fidelity L_f = mean((m - u)^2) over all pixels and channels."""
    return jnp.mean(jnp.square(illumination.astype(jnp.float32) - stage_input.astype(jnp.float32)))


def sci_loss(
    stage_illuminations: Sequence[jax.Array],
    stage_inputs: Sequence[jax.Array],
    *,
    fidelity_weight: float,
    smooth_weight: float = 1.0,
    sigma: float = 10.0,
    ycbcr_mode: YCbCrMode = "true",
) -> dict[str, jax.Array]:
    """Sum over stages of ``fidelity_weight * L_f + smooth_weight * L_s``.

    LDCNet as released: fidelity 0.5, smoothness 1; SCI itself: 1.5 and 1.

    Returns:
      ``{"fidelity": sum_s L_f, "smoothness": sum_s L_s, "total": weighted sum}``.
    """
    if len(stage_illuminations) != len(stage_inputs):
        raise ValueError(
            f"{len(stage_illuminations)} stage illuminations but {len(stage_inputs)} stage inputs"
        )
    fid = sum(sci_fidelity(m, u) for m, u in zip(stage_illuminations, stage_inputs))
    smooth = sum(
        sci_smoothness(m, u, sigma=sigma, ycbcr_mode=ycbcr_mode)
        for m, u in zip(stage_illuminations, stage_inputs)
    )
    return {"fidelity": fid, "smoothness": smooth, "total": fidelity_weight * fid + smooth_weight * smooth}


def sci_collapse_balance(
    x: jax.Array, *, fidelity_weight: float, sigma: float = 10.0, ycbcr_mode: YCbCrMode = "true"
) -> dict[str, jax.Array]:
    """What SCI's loss ``fidelity_weight * L_f + L_s`` charges, on the images ``x``, for its two
    extreme illuminations.

    - ``follow``: the map equal to its input (m = x, the Retinex ideal the fidelity asks for),
      whose fidelity is 0: ``L_s(x, x)``.
    - ``collapse``: the map at the top of the estimator's clamp (m = 1 everywhere), whose
      smoothness is 0: ``fidelity_weight * L_f(1, x)``.
    - ``balance``: ``follow / collapse``. Above 1 the flat map costs less than one that follows
      the light, and a model at the clamp's top gets no gradient back.

    Args:
      x: (N, H, W, C) stage inputs in [0, 1] (C = 1 or 3), e.g. the training crops.
      fidelity_weight: SCI's 1.5; LDCNet's and STEPS's 0.5 (``alpha / beta``).
    """
    follow = sci_smoothness(x, x, sigma=sigma, ycbcr_mode=ycbcr_mode)
    collapse = fidelity_weight * sci_fidelity(jnp.ones_like(x), x)
    return {"follow": follow, "collapse": collapse, "balance": follow / collapse}


def ldcnet_loss(
    outputs: dict,
    gt: jax.Array,
    *,
    reduction: Reduction = "valid",
    alpha: float = 0.15,
    beta: float = 0.3,
    ycbcr_mode: YCbCrMode = "true",
    axis_name: str | None = None,
    share: bool = False,
) -> dict[str, jax.Array]:
    """Paper Eq. 10: ``L = L2 + alpha * L_f + beta * L_s`` with L_f, L_s summed over stages.

    The released ``MSE_and_SCI`` is ``L2 + 0.3 * sum_s (0.5 L_f + L_s)``: the same
    with alpha = 0.15, beta = 0.3 and ``reduction="all"``.

    Args:
      outputs: the model's dict (``depth``, ``stage_inputs``, ``stage_illuminations``).
      gt: (N, H, W, 1) ground-truth depth, metres.
      axis_name: the device axis inside ``shard_map``/``pmap``: every term is
        then the global batch's (the SCI terms are means over equal shards).
      share: with ``axis_name``, every term is this device's share instead
        (``depth_l2``'s ``share``; the SCI terms over the device count), so that
        ``psum`` of the terms gives the global ones.

    Returns:
      ``total``, ``depth_l2``, ``sci_fidelity``, ``sci_smoothness`` and
      ``sci_sum`` (= sum_s (alpha/beta L_f + L_s), the released ``loss2``).
    """
    l2 = depth_l2(outputs["depth"], gt, reduction=reduction, axis_name=axis_name, share=share)
    zero = jnp.zeros((), jnp.float32)
    terms = {"depth_l2": l2, "sci_fidelity": zero, "sci_smoothness": zero, "sci_sum": zero}
    total = l2
    if outputs.get("stage_illuminations"):
        sci = sci_loss(
            outputs["stage_illuminations"],
            outputs["stage_inputs"],
            fidelity_weight=alpha / beta if beta else 0.0,
            ycbcr_mode=ycbcr_mode,
        )
        if axis_name is not None and share:
            sci = jax.tree.map(lambda v: v / jax.lax.psum(1, axis_name), sci)
        elif axis_name is not None:
            sci = jax.lax.pmean(sci, axis_name)
        terms.update(sci_fidelity=sci["fidelity"], sci_smoothness=sci["smoothness"], sci_sum=sci["total"])
        total = l2 + alpha * sci["fidelity"] + beta * sci["smoothness"]
    terms["total"] = total
    return terms
