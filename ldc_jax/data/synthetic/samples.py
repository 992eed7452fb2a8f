"""One sample from its (seed, split, index): the split ids, the sample names,
``SyntheticSample``, and ``render`` / ``generate``, which seed a random generator with
``[seed, split_id, index]`` and run the layout, the camera cast, the LiDAR scan, the
ground-truth sampling and the shading, in that order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ldc_jax.data.image_io import DataError, gray_of
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.raycast import _cast
from ldc_jax.data.synthetic.scene import _layout
from ldc_jax.data.synthetic.sensor import _camera_rays, _drop_in_shadow, _gt_mask, _lidar
from ldc_jax.data.synthetic.shading import _shade

SPLIT_IDS = {"train": 0, "val": 1, "test": 2}
_SHADOW_STREAM = 7


@dataclass
class SyntheticSample:
    """One rendered sample with the extras the generator knows (tests, previews)."""

    rgb: np.ndarray        # night, uint8 (H, W, 3)
    day_rgb: np.ndarray    # day, uint8 (H, W, 3)
    sparse: np.ndarray     # float32 (H, W, 1) metres, 0 = none
    gt: np.ndarray         # float32 (H, W, 1) metres, 0 = none
    depth: np.ndarray      # exact dense depth, float32 (H, W), inf on the sky
    material: np.ndarray   # uint8 (H, W) material per pixel (SKY, ROAD, ...)
    lights_uv: np.ndarray  # (K, 2) float pixel positions of the visible light sources (glare)
    name: str

    def example(self) -> dict:
        return {"rgb": self.rgb, "day_rgb": self.day_rgb, "gray": gray_of(self.rgb),
                "sparse": self.sparse, "gt": self.gt, "name": self.name}


def _split_id(split) -> int:
    if split not in SPLIT_IDS:
        raise DataError(f"unknown split {split!r}: expected one of {', '.join(SPLIT_IDS)}")
    return SPLIT_IDS[split]


def sample_name(index: int, seed: int) -> str:
    return f"synth_s{seed}_{index:06d}"


def render(index: int, seed: int = 0, split: str = "train",
           config: SyntheticNightConfig | None = None) -> SyntheticSample:
    """Render sample ``index`` of (``seed``, ``split``) with all its extras."""
    cfg = config or SyntheticNightConfig()
    index, seed = int(index), int(seed)
    if index < 0 or seed < 0:
        raise ValueError(f"index and seed must be non-negative, got {index}, {seed}")
    rng = np.random.default_rng([seed, _split_id(split), index])
    sc = _layout(rng, cfg)
    cam = _camera_rays(cfg)
    s, pid, face = _cast(cam, sc)
    sparse = _lidar(rng, cfg, sc)
    depth = s
    valid = depth <= cfg.max_range
    mask, m = _gt_mask(cfg)
    du, dv = (int(t) for t in rng.integers(0, 2 * m + 1, 2))
    gmask = mask[dv:dv + cfg.height, du:du + cfg.width] & valid
    gt = np.where(gmask, depth, np.float32(0)).astype(np.float32)
    rgb, day, mat, luv, _ = _shade(rng, cfg, sc, cam, s, pid, face)
    if cfg.shadow_dropout > 0:
        shadow_rng = np.random.default_rng([seed, _split_id(split), index, _SHADOW_STREAM])
        sparse = _drop_in_shadow(shadow_rng, cfg, sparse, gray_of(rgb)[..., 0])
    return SyntheticSample(rgb=rgb, day_rgb=day, sparse=sparse[..., None], gt=gt[..., None],
                           depth=depth, material=mat, lights_uv=luv, name=sample_name(index, seed))


def generate(index: int, seed: int = 0, split: str = "train",
             config: SyntheticNightConfig | None = None) -> dict:
    """Sample ``index`` of (``seed``, ``split``) as a dict. Deterministic.

    ``rgb`` (night) and ``day_rgb``: uint8 (H, W, 3); ``gray``: float32 (H, W, 1),
    ``depth_io.gray_of(rgb)``; ``sparse`` and ``gt``: float32 (H, W, 1) metres, 0 = no
    depth; ``name``: ``synth_s{seed}_{index:06d}``.
    """
    return render(index, seed, split, config).example()
