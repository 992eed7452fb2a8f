"""Build the dataset a config names (``config.data``) for a split."""

from __future__ import annotations

from typing import Any

from ldc_jax.data.pipeline import Source


def make_source(data_cfg: Any, split: str, *, seed: int = 0) -> Source:
    """The random-access source of ``split`` ("train" or "test") for ``data_cfg.name``."""
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    name = data_cfg.name
    if name == "synthetic":
        from ldc_jax.data import synthetic

        cfg = synthetic.SyntheticNightConfig(height=data_cfg.height, width=data_cfg.width)
        num = data_cfg.train_size if split == "train" else data_cfg.test_size
        return synthetic.SyntheticNightSource(num, seed, split, cfg)
    try:
        from ldc_jax.data import readers
    except ImportError as e:
        raise NotImplementedError(
            f"data.name={name!r}: the readers of published datasets are not in this build yet "
            f"(only 'synthetic' is); see issue 5"
        ) from e
    return readers.open_dataset(name, data_cfg.root, split, depth_scale=data_cfg.depth_scale)
