"""Readers of video datasets for self-supervised depth estimation at night (STEPS's and RNW's
layouts), and the intrinsics-aware transforms they use.

Every reader is a picklable random-access source (``__len__``, ``__getitem__``) of frame tuples
cut from runs of consecutive frames, as STEPS's ``make_sequence`` cuts them, never across a run
boundary. An item is a dict::

    frames  uint8 (F, H, W, 3) RGB, in frame_ids order (default (0, -1, 1): t, t-1, t+1)
    K       float32 (4, 4) intrinsics for the output image size (absent for nuScenes test)
    name    str, frame 0's name (a RobotCar stamp, a nuScenes "<scene>/<stem>" or token)
    depth   float32 (H, W) metres, frame 0's ground truth, where the split has one
    pose    float64 (F, 4, 4) camera-to-world, only where the layout stores poses

Layouts (details in each module):

- ``RobotCarSequences`` (``robotcar``): ``<root>/<package>/rgb/<stamp>.png``,
  ``depth/<stamp>.npy``, ``intrinsic.npy`` and a ``<split>_split.txt`` (else STEPS's packaged
  one for the day and night packages); centre crop 1152x640, then resize to 576x320.
- ``NuScenesSequences`` (``nuscenes``): STEPS's nuScenes-Night folders ``splits/``,
  ``sequences/<scene>/`` (``file_list.txt``, ``intrinsic.npy``) and ``test/{color,gt}/``.
- ``SequenceList`` (``listfile``): one ``<t-1> <t> <t+1> <K> [<gt>]`` line a sample, for
  other sets; ``carla_epe`` reads CARLA-EPE that way.

``intrinsics`` holds the crops, resize and flip that keep K right; ``splits`` the split-file
format and STEPS's split files, shipped in ``split_files/`` (MIT, see its README).
``open_sequences(name, root, split, **kw)`` builds a reader from a config.
"""

from __future__ import annotations

from pathlib import Path

from ldc_jax.data.video.intrinsics import (
    as_4x4,
    center_crop,
    crop,
    hflip,
    inverse,
    load_intrinsics,
    resize,
    scale_intrinsics,
)
from ldc_jax.data.video.listfile import SequenceList, carla_epe
from ldc_jax.data.video.nuscenes import NuScenesSequences
from ldc_jax.data.video.robotcar import (
    CROP,
    DAY_PACKAGE,
    HALF_SIZE,
    NIGHT_PACKAGE,
    RobotCarSequences,
    read_depth_npy,
    read_pose_npy,
)
from ldc_jax.data.video.splits import packaged_split, read_chunks, sequence_items

__all__ = [
    "CROP", "DAY_PACKAGE", "HALF_SIZE", "NIGHT_PACKAGE", "NuScenesSequences", "RobotCarSequences",
    "SequenceList", "as_4x4", "carla_epe", "center_crop", "crop", "hflip", "inverse",
    "load_intrinsics", "open_sequences", "packaged_split", "read_chunks", "read_depth_npy",
    "read_pose_npy", "resize", "scale_intrinsics", "sequence_items",
]

NAMES = ("robotcar", "nuscenes", "list")


def open_sequences(name: str, root: str | Path, split: str, **kw
                   ) -> RobotCarSequences | NuScenesSequences | SequenceList:
    """The video reader ``name`` ("robotcar", "nuscenes" or "list") of ``split`` under ``root``.

    "robotcar": ``package=`` names the recording under ``root``; without it ``root`` must be the
    package folder itself (its name a known package, or holding ``rgb/``). "nuscenes":
    ``weather=`` (default "night"). "list": the list is ``list_file=``, default
    ``<root>/<split>.txt``, with paths relative to ``root``. Other ``kw`` go to the reader.
    """
    if name == "robotcar":
        package = kw.pop("package", None)
        root = Path(root)
        if package is None:
            if root.name not in (DAY_PACKAGE, NIGHT_PACKAGE) and not (root / "rgb").is_dir():
                raise ValueError(f"robotcar: give package= (e.g. {NIGHT_PACKAGE!r}), or a root "
                                 f"that is a package folder; {root} is neither")
            package, root = root.name, root.parent
        return RobotCarSequences(root, package, split, **kw)
    if name == "nuscenes":
        return NuScenesSequences(root, kw.pop("weather", "night"), split, **kw)
    if name == "list":
        list_file = kw.pop("list_file", None) or Path(root) / f"{split}.txt"
        return SequenceList(list_file, root, **kw)
    raise ValueError(f"unknown video dataset {name!r}; known: {', '.join(NAMES)}")
