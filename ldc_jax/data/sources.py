"""Build the dataset a config names (``config.data``) for a split."""

from __future__ import annotations

from typing import Any

from ldc_jax.data import readers, synthetic
from ldc_jax.data.pipeline import Source


def make_source(data_cfg: Any, split: str, *, seed: int = 0) -> Source:
    """The random-access source of ``split`` ("train" or "test") for ``data_cfg.name``.

    Synthetic scenes are drawn from ``data_cfg.seed`` when it is set (>= 0), else
    from ``seed`` (the run's), so experiments can vary the run seed over fixed data.
    """
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    name = data_cfg.name
    if name == "synthetic":
        cfg = synthetic.SyntheticNightConfig.night(data_cfg.height, data_cfg.width,
                                                   darkness=data_cfg.get("darkness", 0.0),
                                                   noise_scale=data_cfg.get("noise_scale", 1.0),
                                                   shadow_dropout=data_cfg.get("shadow_dropout", 0.0),
                                                   shadow_luma=data_cfg.get("shadow_luma", 0.1))
        seed = seed if data_cfg.seed < 0 else data_cfg.seed
        num = data_cfg.train_size if split == "train" else data_cfg.test_size
        return synthetic.SyntheticNightSource(num, seed, split, cfg)
    if name == "tfds":  # packed by python -m ldc_jax.data.tfds_builder; root = its --out
        # Imported here, not at the top: tensorflow-datasets takes seconds to import.
        from ldc_jax.data.tfds_builder import open_tfds  # noqa: PLC0415

        return open_tfds(data_cfg.root, split, config_name=data_cfg.tfds_config or "synthetic")
    options = {}
    if name == "kitti_raw":
        options = {"gt_root": data_cfg.get("gt_root", "") or None,
                   "cache_dir": data_cfg.get("cache_dir", "") or None}
    return readers.open_dataset(name, data_cfg.root, split, depth_scale=data_cfg.depth_scale, **options)
