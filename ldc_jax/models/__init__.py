"""Flax NNX models composed from ``ldc_jax.ops``."""

from ldc_jax.models.enhancer import SCITestModel, StagedEnhancer, ldcnet_enhancer, sci_enhancer
from ldc_jax.models.ldcnet import PRESETS, LDCNet, LDCNetConfig, count_params, preset

__all__ = [
    "LDCNet",
    "LDCNetConfig",
    "PRESETS",
    "SCITestModel",
    "StagedEnhancer",
    "count_params",
    "ldcnet_enhancer",
    "preset",
    "sci_enhancer",
]
