"""The depth-estimation networks of one run: the enhancer S, DispNet and PoseNet (G).

``EstimationConfig`` names the variant; the rows of the paper's table are:

- Monodepth2 / RNW's day model: ``enhancer="none"``, ``fusion="none"``;
- STEPS: ``enhancer="sci"`` (SCI on the grey frames, as STEPS runs it), ``fusion="none"``;
- LDCNet: ``enhancer="sci_ricd"`` (the same SCI with RICD in its illumination estimator),
  ``fusion="iaicd"`` (IAICD on DispNet's skips, ``networks.depth``).

STEPS's SCI is the grey one of LDCNet (``EnhanceNetwork(1 channel, 1 layer)``,
``CalibrateNetwork(16 channels, 3 layers)``, three stages, ``r = clamp(x / i, 0, 1)``,
``i = clamp(f + u, 1e-4, 1)``). SCI+RICD keeps that clamped output, the form that learns
when trained alone (``configs/enhance_sci_ricd.py``), rather than the sigmoid of LDCNet's
depth-completion release.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax.estimation.networks.depth import DispNet, Fusion
from ldc_jax.estimation.networks.pose import PoseNet
from ldc_jax.models.enhancer import CalibrateNetwork, EnhanceNetwork, StagedEnhancer, sci_init_

EnhancerKind = Literal["none", "sci", "sci_ricd"]
ENHANCERS = ("none", "sci", "sci_ricd")
LUMA = (0.299, 0.587, 0.114)  # cv2's RGB -> grey weights (STEPS's color_gray)


@dataclasses.dataclass(frozen=True)
class EstimationConfig:
    depth_layers: int = 50
    pose_layers: int = 18
    enhancer: EnhancerKind = "sci_ricd"
    fusion: Fusion = "iaicd"
    fusion_levels: tuple[int, ...] = (0, 1, 2, 3)
    ricd_kernels: tuple[int, int] = (5, 3)
    stages: int = 3

    def __post_init__(self):
        if self.enhancer not in ENHANCERS:
            raise ValueError(f"enhancer must be one of {ENHANCERS}, got {self.enhancer!r}")
        if self.fusion == "iaicd" and self.enhancer == "none":
            raise ValueError("fusion='iaicd' needs an enhancer's illumination (enhancer='sci' or 'sci_ricd')")

    @classmethod
    def from_mapping(cls, fields: Mapping[str, Any]) -> EstimationConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - names)
        if unknown:
            raise ValueError(f"unknown estimation model fields {unknown}; known: {sorted(names)}")
        kw = dict(fields)
        for key in ("fusion_levels", "ricd_kernels"):
            if key in kw:
                kw[key] = tuple(kw[key])
        return cls(**kw)


def grey(rgb: jax.Array) -> jax.Array:
    """(..., 3) RGB in [0, 1] -> (..., 1) luma."""
    return jnp.sum(rgb * jnp.asarray(LUMA, rgb.dtype), axis=-1, keepdims=True)


def steps_enhancer(kind: EnhancerKind, *, stages: int = 3, ricd_kernels: tuple[int, int] = (5, 3),
                   seed: int = 0, rngs: nnx.Rngs) -> StagedEnhancer | None:
    """STEPS's grey SCI (``"sci"``), with RICD (``"sci_ricd"``), or None (``"none"``),
    initialised as STEPS initialises it (conv kernels N(0, 0.02), biases 0)."""
    if kind == "none":
        return None
    enhance = EnhanceNetwork(1, 1, 1, ricd=kind == "sci_ricd", ricd_kernels=ricd_kernels,
                             illu_out="clamp", rngs=rngs)
    model = StagedEnhancer(enhance, CalibrateNetwork(1, 16, 3, rngs=rngs), stages=stages, r_squash="clamp")
    sci_init_(model, seed)
    return model


class EstimationNet(nnx.Module):
    """S (the enhancer, or None), G = (``depth`` DispNet, ``pose`` PoseNet).

    ``enhance(colour)``: colour (N, H, W, 3) in [0, 1] -> ``(illumination (N, H, W, 1),
    enhanced (N, H, W, 3), stage inputs, stage illuminations)``; the enhanced image is
    ``clamp(colour / i_0, 0, 1)`` with ``i_0`` the first stage's illumination (STEPS).
    Without an enhancer the illumination is ones and the colour passes unchanged.
    """

    def __init__(self, config: EstimationConfig, *, seed: int = 0):
        rngs = nnx.Rngs(seed)
        self.config = config
        self.enhancer = steps_enhancer(config.enhancer, stages=config.stages, ricd_kernels=config.ricd_kernels,
                                       seed=seed, rngs=rngs)
        self.depth = DispNet(config.depth_layers, fusion=config.fusion, fusion_levels=config.fusion_levels,
                             rngs=rngs)
        self.pose = PoseNet(config.pose_layers, rngs=rngs)

    def enhance(self, colour: jax.Array) -> tuple[jax.Array, jax.Array, list[jax.Array], list[jax.Array]]:
        if self.enhancer is None:
            ones = jnp.ones(colour.shape[:-1] + (1,), colour.dtype)
            return ones, colour, [], []
        inputs, illus = self.enhancer(grey(colour))
        return illus[0], jnp.clip(colour / illus[0], 0.0, 1.0), inputs, illus

    def predict_disparity(self, colour: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Inference: colour (N, H, W, 3) -> (disparity at full size (N, H, W, 1) in (0, 1),
        illumination (N, H, W, 1))."""
        illumination, enhanced, _, _ = self.enhance(colour)
        guide = illumination if self.config.fusion == "iaicd" else None
        return self.depth(enhanced, guide)[0], illumination


def set_mode(model: nnx.Module, *, train: bool) -> None:
    """Batch norm on batch statistics (training) or on the running ones (evaluation)."""
    model.set_attributes(use_running_average=not train, raise_if_not_found=False)
