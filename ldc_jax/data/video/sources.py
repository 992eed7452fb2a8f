"""The night and day sources a depth-estimation config names (``config.data``).

``data_config()`` holds the defaults, in one place; ``train_augment(data_cfg)`` the
batches' augmentation; ``make_sequence_sources(data_cfg, split)`` opens the night source of a split and, for training with ``use_day``, the day
source that trains with it (STEPS's ``multiple_robotcar``, master night). Names:

- ``synthetic``: clips rendered on the fly (``SyntheticClipSource``); the day set is
  other streets (seed + 1), as RobotCar's day and night sets are other drives.
  ``darkness`` and ``noise_scale`` set the nights (``SyntheticNightConfig.night``).
- ``synthetic_clips``: what ``python -m ldc_jax.data.synthetic --task estimation`` wrote
  under ``root`` (the RobotCar layout, packages ``synthetic-night`` and ``synthetic-day``,
  read at the size written).
- ``robotcar``: RobotCar-Night as STEPS lays it out, packages ``night_package`` and
  ``day_package`` under ``root``; STEPS's crop 1152 x 640, then ``width`` x ``height``.
- ``nuscenes``: nuScenes-Night as STEPS lays it out under ``root``, resized to ``width``
  x ``height`` when they are set (STEPS: 768 x 384 as stored).
- ``list``: ``list_file`` (default ``<root>/<split>.txt``) and ``day_list_file``.

A subset the config asks for and the disk lacks is one ``DataError`` line naming the
folder and the config field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import ml_collections

from ldc_jax.data.image_io import DataError
from ldc_jax.data.pipeline import Source
from ldc_jax.data.synthetic.clip_dataset import DAY_PACKAGE as SYNTH_DAY
from ldc_jax.data.synthetic.clip_dataset import NIGHT_PACKAGE as SYNTH_NIGHT
from ldc_jax.data.synthetic.clip_dataset import SyntheticClipSource
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.video.listfile import SequenceList
from ldc_jax.data.video.nuscenes import NuScenesSequences
from ldc_jax.data.video.pipeline import SequenceAugment
from ldc_jax.data.video.robotcar import CROP, DAY_PACKAGE, NIGHT_PACKAGE, RobotCarSequences

NAMES = ("synthetic", "synthetic_clips", "robotcar", "nuscenes", "list")


def data_config() -> ml_collections.ConfigDict:
    """Defaults of the depth-estimation data (``config.data`` of an estimation config)."""
    c = ml_collections.ConfigDict()
    c.name = "synthetic"  # synthetic | synthetic_clips | robotcar | nuscenes | list
    c.root = ""
    c.night_package = ""  # robotcar: default 2014-12-16-18-44-24; synthetic_clips: synthetic-night
    c.day_package = ""  # robotcar: default 2014-12-09-13-21-02; synthetic_clips: synthetic-day
    c.list_file = ""  # list: default <root>/<split>.txt
    c.day_list_file = ""  # list: the day subset's list
    c.use_day = True  # train with a day subset beside the night one (the RNW/STEPS prior)
    c.frame_ids = (0, -1, 1)  # the centre frame first, as STEPS
    c.height = 320  # synthetic render size; robotcar and nuscenes output size (0: as stored)
    c.width = 576
    c.train_size = 2000  # synthetic: clips in the train split
    c.test_size = 100
    c.seed = -1  # synthetic clips' seed; -1: the run's seed
    c.darkness = 0.0  # synthetic: light divided by 2**darkness (1-3: darker; noisier once gain is needed)
    c.noise_scale = 1.0  # synthetic: multiplies the night camera's shot and read noise
    c.flip = True
    c.colour_jitter = 0.0  # Monodepth2's jitter strength; STEPS: none
    c.num_scales = 5  # image pyramid levels in a batch (STEPS: scales 0-4)
    return c


def train_augment(data_cfg: Any) -> SequenceAugment:
    """The training batches' flip, jitter and pyramid a config asks for."""
    return SequenceAugment(flip=bool(data_cfg.flip), colour_jitter=float(data_cfg.colour_jitter),
                           num_scales=int(data_cfg.num_scales))


def _package(root: Path, package: str, field: str, which: str) -> Path:
    folder = root / package
    if not folder.is_dir():
        hint = " (or --config.data.use_day=False to train without one)" if which == "day" else ""
        raise DataError(f"{folder}: the {which} subset is absent (data.{field}={package!r}){hint}")
    return folder


def _size(data_cfg: Any) -> tuple[int, int] | None:
    return (data_cfg.width, data_cfg.height) if data_cfg.width > 0 and data_cfg.height > 0 else None


def make_sequence_sources(data_cfg: Any, split: str, *, seed: int = 0
                          ) -> tuple[Source, Source | None]:
    """``(night, day)`` sources of ``split`` ("train" or "test"); ``day`` is None for the
    test split and when ``data_cfg.use_day`` is off. Test items are single frames with
    ground-truth depth."""
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    name = data_cfg.name
    want_day = split == "train" and bool(data_cfg.use_day)
    ids = tuple(data_cfg.frame_ids) if split == "train" else (0,)
    root = Path(data_cfg.root) if data_cfg.root else None
    if name == "synthetic":
        cfg = SyntheticNightConfig.night(data_cfg.height, data_cfg.width, darkness=data_cfg.darkness,
                                         noise_scale=data_cfg.noise_scale)
        s = seed if data_cfg.seed < 0 else data_cfg.seed
        num = data_cfg.train_size if split == "train" else data_cfg.test_size
        night = SyntheticClipSource(num, s, split, ids, "night", cfg)
        day = SyntheticClipSource(num, s + 1, split, ids, "day", cfg) if want_day else None
        return night, day
    if name not in NAMES:
        raise ValueError(f"unknown depth-estimation dataset {name!r}; known: {', '.join(NAMES)}")
    if root is None:
        raise ValueError(f"data.name={name!r} needs data.root")
    if name in ("synthetic_clips", "robotcar"):
        synthetic = name == "synthetic_clips"
        night_pkg = data_cfg.night_package or (SYNTH_NIGHT if synthetic else NIGHT_PACKAGE)
        day_pkg = data_cfg.day_package or (SYNTH_DAY if synthetic else DAY_PACKAGE)
        kw = {"crop": None, "size": None} if synthetic else {"crop": CROP, "size": _size(data_cfg)}
        _package(root, night_pkg, "night_package", "night")
        night = RobotCarSequences(root, night_pkg, split, frame_ids=ids, **kw)
        day = None
        if want_day:
            _package(root, day_pkg, "day_package", "day")
            day = RobotCarSequences(root, day_pkg, split, frame_ids=ids, **kw)
        return night, day
    if name == "nuscenes":
        night = NuScenesSequences(root, "night", split, frame_ids=ids, size=_size(data_cfg))
        day = (NuScenesSequences(root, "day", split, frame_ids=ids, size=_size(data_cfg))
               if want_day else None)
        return night, day
    list_file = Path(data_cfg.list_file) if data_cfg.list_file else root / f"{split}.txt"
    if want_day and not data_cfg.day_list_file:
        raise DataError(f"{list_file}: the day subset is absent (data.day_list_file is not "
                        "set; or --config.data.use_day=False to train without one)")
    night = SequenceList(list_file, root, frame_ids=ids, size=_size(data_cfg))
    day = (SequenceList(data_cfg.day_list_file, root, frame_ids=ids, size=_size(data_cfg))
           if want_day else None)
    return night, day
