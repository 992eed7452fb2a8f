"""Readers of depth-completion datasets as published: random-access sources of the common format.

Every reader is a picklable object with ``__len__`` and ``__getitem__`` (a
grain ``RandomAccessDataSource``) whose samples are
``{"rgb": uint8 (H, W, 3), "gray": float32 (H, W, 1), "sparse": float32 (H, W, 1)
metres, "gt": float32 (H, W, 1) metres, "name": str}`` (0 = no depth), the
format of ``image_io.check_example``. ``open_dataset(name, root, split,
depth_scale=...)`` builds one from a config.

Layouts (``<root>`` is the folder given; depth PNGs are 16-bit, metres =
stored value / ``depth_scale``):

``KittiDepthCompletion(root, split)`` (name ``"kitti"``, scale 256), the
official KITTI depth-completion download:

- ``split`` "train" / "val": ``<root>/<split>/<drive>/proj_depth/groundtruth/<cam>/<frame>.png``
  (one sample per ground-truth file), its input
  ``<root>/<split>/<drive>/proj_depth/velodyne_raw/<cam>/<frame>.png`` and its
  colour image, looked up per drive in the first of these folders that exists:
  ``<rgb_root>/<date>/<drive>/<cam>/data/`` (KITTI raw as unzipped, ``<date>``
  = the drive's first 10 characters, e.g. 2011_09_26), ``<rgb_root>/<drive>/<cam>/data/``,
  ``<root>/<split>/<drive>/<cam>/data/`` (raw images merged into the depth
  tree). ``rgb_root`` defaults to ``<root>/raw``; ``cameras`` to image_02
  and image_03.
- ``split`` "val_selection_cropped": ``<vsc>/image/<drive>_image_<frame>_<cam>.png``
  with ``<vsc>/velodyne_raw/<drive>_velodyne_raw_<frame>_<cam>.png`` and
  ``<vsc>/groundtruth_depth/<drive>_groundtruth_depth_<frame>_<cam>.png``, where
  ``<vsc>`` is ``<root>/val_selection_cropped``, ``<root>/depth_selection/val_selection_cropped``
  or ``<root>`` itself when it is named val_selection_cropped.
- ``split`` "test": val_selection_cropped when it is there, else "val".
  (test_depth_completion_anonymous has no ground truth and is not read.)

``KittiLikeFolder(root, split)`` (``"kitti_like"``, scale 256), what
``python -m ldc_jax.data.synthetic`` writes:
``<root>/<split>/image/<name>.png`` with ``<root>/<split>/velodyne_raw/<name>.png``
and ``<root>/<split>/groundtruth/<name>.png``; split "test" falls back to
``<root>/val`` when there is no ``<root>/test``.

``CarlaNightDC(root, split)`` (``"carla"``, scale 1: depth as stored, as the
released loader reads it): a list file of colour images, one a line, e.g.
``night-0001/1-20220815131626035_rgb.png``, resolved against ``<root>/rgb/``
(the released lists) or against ``<root>`` when the line starts with ``rgb/``
(or absolute). The inputs are the same path with the ``/rgb/`` folder
replaced by ``/sparse/`` and ``/semi/`` (ground truth) and ``_rgb.png`` by
``_depth.png``: ``<root>/rgb/<seq>/<stamp>_rgb.png``, ``<root>/sparse/<seq>/<stamp>_depth.png``,
``<root>/semi/<seq>/<stamp>_depth.png``. The list is ``list_file`` or the first
of ``<root>/<split>.txt``, ``<root>/carla_<split>.txt``,
``<root>/carla_datalist/carla_<split>.txt`` (the released lists, splits
"train" / "test"). Names are the stamps (``<stamp>``), as released.

``RobotCarNightDC(root, split)`` (``"robotcar"``, scale 256 — an assumption:
the released code has no RobotCar loader, only its timestamp lists, and the
RobotCar-Night-DC files themselves are not published): a list of timestamps,
one a line (``list_file`` or the first of ``<root>/<split>.txt``,
``<root>/robotcar_<split>.txt``, ``<root>/carla_datalist/robotcar_<split>.txt``),
each giving ``<root>/rgb/<stamp>.png``, ``<root>/sparse/<stamp>.png`` and
``<root>/gt/<stamp>.png``; the three templates are arguments
(``rgb_template="rgb/{stamp}.png"`` etc., relative to ``<root>`` unless
absolute; ``{split}`` may appear too). The released lists are the
RobotCar-Night split of RNW (w2kun/RNW ``split_files/robotcar/2014-12-16-18-44-24/``,
also STEPS'): the 411 test stamps are its test split, the 10,290 train lines
a subset of its train split, in its format ``<stamp> <chunk>`` (the chunk is
ignored); ``robotcar_train_video.txt`` (split ``"train_video"``) also has its
``-----`` chunk separators, which are skipped. RNW's own layout
(``<seq>/rgb/<stamp>.png``, ground truth ``<seq>/depth/<stamp>.npy``) has no
sparse input, so it is not a RobotCar-Night-DC layout (the paper's 576x320
is half of the 1152x640 centre crop STEPS takes of the 1280x960 images).

``ListDataset(list_file, root)`` (``"list"``: ``<root>/<split>.txt``, scale
256): one ``rgb sparse gt`` triple of paths a line, whitespace-separated,
relative to ``root`` (default: the list file's folder) unless absolute;
blank lines and lines starting with ``#`` are skipped. Names are the colour
images' stems, or their root-relative paths joined with ``_`` when stems repeat.

Checks. When a dataset is opened: every file of every sample exists (all
the missing paths are gathered and reported at once: the first 20 and the
count), a list file exists and is not empty, its lines parse. When a sample
is read (``DataError`` naming the file): unreadable or truncated PNGs, depth
that is not single-channel 16-bit (8-bit only with ``allow_8bit_depth``), a
depth map whose size differs from its image, negative or non-finite depth.
Colour images that are grey or RGBA are converted. Warnings
(``DataWarning``, naming the file, at most ``max_warnings`` per dataset
object): a sparse input whose share of valid pixels is outside
``density_range`` (default 0.5 % .. 30 %; the LiDAR inputs of KITTI,
RobotCar-Night-DC and the synthetic data hold ~4-7 %), or whose median
depth is outside ``median_depth_range`` metres (default 0.5 .. 500: a wrong
``depth_scale`` gives medians 256 times too small or too large). Pass
``None`` to turn either off.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ldc_jax.data.image_io import (
    KITTI_DEPTH_SCALE,
    DataError,
    check_example,
    gray_of,
    read_depth,
    read_list_lines,
    read_rgb,
)

DEFAULT_DENSITY_RANGE = (0.005, 0.30)
DEFAULT_MEDIAN_DEPTH_RANGE = (0.5, 500.0)
MAX_LISTED = 20
_IMAGE_EXTS = (".png", ".jpg", ".jpeg")


class DataWarning(UserWarning):
    """A sample that can be read but looks unlike the training data."""


def _listing(paths: Sequence[str], limit: int = MAX_LISTED) -> str:
    shown = "\n  ".join(str(p) for p in paths[:limit])
    more = f"\n  ... and {len(paths) - limit} more" if len(paths) > limit else ""
    return f"\n  {shown}{more}"


def _check_scale(depth_scale: float) -> float:
    s = float(depth_scale)
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"depth_scale must be a positive number, got {depth_scale!r}")
    return s


def _check_range(value, what: str):
    if value is None:
        return None
    lo, hi = (float(v) for v in value)
    if not lo <= hi:
        raise ValueError(f"{what} must be (low, high) with low <= high, got {value!r}")
    return (lo, hi)


def _read_lines(list_file: Path) -> list[tuple[int, str]]:
    """(line number, stripped text) of the non-blank, non-comment lines; DataError when none."""
    lines = read_list_lines(list_file)
    if not lines:
        raise DataError(f"{list_file}: list file is empty (no samples)")
    return lines


def _find_list(root: Path, split: str, names: Sequence[str], list_file) -> Path:
    if list_file is not None:
        p = Path(list_file)
        return p if p.is_absolute() or p.exists() else root / p
    candidates = [root / n.format(split=split) for n in names]
    for c in candidates:
        if c.is_file():
            return c
    raise DataError(f"{root}: no list file for split {split!r}; looked for"
                    + _listing([str(c) for c in candidates])
                    + "\n  (pass list_file=..., or put the released list there)")


def _resolve(root: Path, p: str) -> str:
    q = Path(p)
    return str(q if q.is_absolute() else root / q)


class PairedDepthDataset:
    """Samples as (name, rgb, sparse, gt) paths: the reading and the checks of every reader."""

    def __init__(self, samples: Sequence[tuple[str, str, str, str]], *, depth_scale: float,
                 description: str, density_range=DEFAULT_DENSITY_RANGE,
                 median_depth_range=DEFAULT_MEDIAN_DEPTH_RANGE, max_warnings: int = 5,
                 allow_8bit_depth: bool = False):
        self.description = str(description)
        self.depth_scale = _check_scale(depth_scale)
        self.density_range = _check_range(density_range, "density_range")
        self.median_depth_range = _check_range(median_depth_range, "median_depth_range")
        self.max_warnings = int(max_warnings)
        self.allow_8bit_depth = bool(allow_8bit_depth)
        if not samples:
            raise DataError(f"{self.description}: no samples found")
        self.names = [str(s[0]) for s in samples]
        self.rgb_paths = [str(s[1]) for s in samples]
        self.sparse_paths = [str(s[2]) for s in samples]
        self.gt_paths = [str(s[3]) for s in samples]
        self._warnings_given = 0
        self._check_files()

    def _check_files(self) -> None:
        missing = []
        seen = set()
        for paths in zip(self.rgb_paths, self.sparse_paths, self.gt_paths, strict=True):
            for p in paths:
                if p not in seen and not os.path.isfile(p):
                    missing.append(p)
                    seen.add(p)
        if missing:
            raise DataError(f"{self.description}: {len(missing)} file(s) missing "
                            f"({len(self.names)} samples):" + _listing(missing))

    def __len__(self) -> int:
        return len(self.names)

    def _index(self, index) -> int:
        i = int(index)
        n = len(self.names)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"index {index} out of range for {n} samples of {self.description}")
        return i

    def _read_depth(self, path: str) -> np.ndarray:
        if not self.allow_8bit_depth:
            return read_depth(path, scale=self.depth_scale)
        if not os.path.isfile(path):
            raise DataError(f"{path}: depth file does not exist")
        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DataError(f"{path}: not a readable PNG (corrupt or truncated)")
        if raw.dtype not in (np.uint8, np.uint16):
            raise DataError(f"{path}: depth must be an 8- or 16-bit PNG, got {raw.dtype}")
        if raw.ndim != 2:
            raise DataError(f"{path}: depth must have one channel, got shape {raw.shape}")
        return (raw.astype(np.float32) / np.float32(self.depth_scale))[..., None]

    def _warn(self, message: str) -> None:
        n = self._warnings_given
        if self.max_warnings <= 0 or n > self.max_warnings:
            return
        self._warnings_given = n + 1
        if n == self.max_warnings:
            message = (f"{self.description}: more than {self.max_warnings} data warnings; "
                       f"further ones are not shown")
        warnings.warn(message, DataWarning, stacklevel=4)

    def _check_sparse(self, sparse: np.ndarray, path: str) -> None:
        valid = sparse > 0
        if self.density_range is not None:
            lo, hi = self.density_range
            density = float(valid.mean()) if valid.size else 0.0
            if not lo <= density <= hi:
                self._warn(f"{path}: the sparse depth has {density:.2%} valid pixels, outside the "
                           f"{lo:.1%}..{hi:.1%} of the training data (a ground-truth or dense map "
                           f"given as the input, a wrong folder, or a resized LiDAR map?)")
        if self.median_depth_range is not None and valid.any():
            lo, hi = self.median_depth_range
            med = float(np.median(sparse[valid]))
            if not lo <= med <= hi:
                self._warn(f"{path}: the median sparse depth is {med:.4g} m, outside "
                           f"{lo:g}..{hi:g} m: is depth_scale={self.depth_scale:g} right for "
                           f"this dataset?")

    def __getitem__(self, index) -> dict[str, Any]:
        i = self._index(index)
        rgb_path, sparse_path, gt_path = self.rgb_paths[i], self.sparse_paths[i], self.gt_paths[i]
        rgb = read_rgb(rgb_path)
        sparse = self._read_depth(sparse_path)
        gt = self._read_depth(gt_path)
        h, w = rgb.shape[:2]
        for what, path, d in (("sparse depth", sparse_path, sparse), ("ground truth", gt_path, gt)):
            if d.shape[:2] != (h, w):
                raise DataError(f"{path}: the {what} is {d.shape[1]}x{d.shape[0]} but its image "
                                f"{rgb_path} is {w}x{h}")
        self._check_sparse(sparse, sparse_path)
        example = {"rgb": rgb, "gray": gray_of(rgb), "sparse": sparse, "gt": gt,
                   "name": self.names[i]}
        return check_example(example, f"{rgb_path} (sparse {sparse_path}, gt {gt_path})")

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.description}, {len(self)} samples, "
                f"depth_scale={self.depth_scale:g})")


# --------------------------------------------------------------------------- KITTI


def _val_selection_dir(root: Path) -> Path | None:
    for c in (root / "val_selection_cropped", root / "depth_selection" / "val_selection_cropped"):
        if c.is_dir():
            return c
    if root.name == "val_selection_cropped" and root.is_dir():
        return root
    return None


class KittiDepthCompletion(PairedDepthDataset):
    """KITTI depth completion: the train / val drive trees or val_selection_cropped (module doc)."""

    def __init__(self, root: str | Path, split: str = "train", *,
                 rgb_root: str | Path | None = None,
                 cameras: Sequence[str] = ("image_02", "image_03"),
                 depth_scale: float = KITTI_DEPTH_SCALE, **checks):
        self.root = str(root)
        self.split = str(split)
        root = Path(root)
        vsc = _val_selection_dir(root)
        if split == "val_selection_cropped" or (split == "test" and vsc is not None):
            if vsc is None:
                raise DataError(f"{root}: no val_selection_cropped folder (looked for "
                                f"{root / 'val_selection_cropped'} and "
                                f"{root / 'depth_selection' / 'val_selection_cropped'})")
            samples, desc = self._val_selection(vsc), f"KITTI val_selection_cropped at {vsc}"
        else:
            tree = "val" if split == "test" else split
            rgb_base = Path(rgb_root) if rgb_root is not None else root / "raw"
            samples = self._tree(root, tree, rgb_base, tuple(cameras))
            desc = f"KITTI {tree} at {root / tree}"
        super().__init__(samples, depth_scale=depth_scale, description=desc, **checks)

    @staticmethod
    def _val_selection(vsc: Path) -> list[tuple[str, str, str, str]]:
        image_dir = vsc / "image"
        if not image_dir.is_dir():
            raise DataError(f"{image_dir}: image folder of val_selection_cropped does not exist")
        images = sorted(p for p in image_dir.iterdir() if p.suffix.lower() == ".png")
        if not images:
            raise DataError(f"{image_dir}: no PNG images")
        bad = [str(p) for p in images if "_image_" not in p.name]
        if bad:
            raise DataError(f"{image_dir}: {len(bad)} image name(s) without the '_image_' token of "
                            f"KITTI's naming (<drive>_image_<frame>_<cam>.png):" + _listing(bad))
        samples = []
        for p in images:
            sparse = vsc / "velodyne_raw" / p.name.replace("_image_", "_velodyne_raw_", 1)
            gt = vsc / "groundtruth_depth" / p.name.replace("_image_", "_groundtruth_depth_", 1)
            samples.append((p.stem, str(p), str(sparse), str(gt)))
        return samples

    @staticmethod
    def _tree(root: Path, split: str, rgb_base: Path,
              cameras: tuple[str, ...]) -> list[tuple[str, str, str, str]]:
        base = root / split
        if not base.is_dir():
            raise DataError(f"{base}: split folder does not exist (expected <root>/{split}/"
                            f"<drive>/proj_depth/{{velodyne_raw,groundtruth}}/<cam>/)")
        samples = []
        for drive in sorted(d for d in base.iterdir() if d.is_dir()):
            for cam in cameras:
                gt_dir = drive / "proj_depth" / "groundtruth" / cam
                if not gt_dir.is_dir():
                    continue
                frames = sorted(p.name for p in gt_dir.iterdir() if p.suffix.lower() == ".png")
                if not frames:
                    continue
                candidates = [rgb_base / drive.name[:10] / drive.name / cam / "data",
                              rgb_base / drive.name / cam / "data", drive / cam / "data"]
                rgb_dir = next((c for c in candidates if c.is_dir()), candidates[0])
                sparse_dir = drive / "proj_depth" / "velodyne_raw" / cam
                for f in frames:
                    samples.append((f"{drive.name}_{cam}_{Path(f).stem}", str(rgb_dir / f),
                                    str(sparse_dir / f), str(gt_dir / f)))
        if not samples:
            raise DataError(f"{base}: no ground-truth PNGs under <drive>/proj_depth/groundtruth/"
                            f"{{{','.join(cameras)}}}/")
        return samples


class KittiLikeFolder(PairedDepthDataset):
    """``<root>/<split>/{image,velodyne_raw,groundtruth}/<name>.png``: the synthetic CLI's."""

    def __init__(self, root: str | Path, split: str = "train", *,
                 depth_scale: float = KITTI_DEPTH_SCALE, image_dir: str = "image",
                 sparse_dir: str = "velodyne_raw", gt_dir: str = "groundtruth", **checks):
        self.root = str(root)
        self.split = str(split)
        root = Path(root)
        base = root / split
        if not base.is_dir() and split == "test" and (root / "val").is_dir():
            base = root / "val"
        if not base.is_dir():
            raise DataError(f"{base}: split folder does not exist (expected "
                            f"<root>/<split>/{{{image_dir},{sparse_dir},{gt_dir}}}/<name>.png)")
        idir = base / image_dir
        if not idir.is_dir():
            raise DataError(f"{idir}: image folder does not exist")
        images = sorted(p for p in idir.iterdir() if p.suffix.lower() in _IMAGE_EXTS)
        if not images:
            raise DataError(f"{idir}: no images (.png / .jpg)")
        samples = [(p.stem, str(p), str(base / sparse_dir / f"{p.stem}.png"),
                    str(base / gt_dir / f"{p.stem}.png")) for p in images]
        super().__init__(samples, depth_scale=depth_scale,
                         description=f"KITTI-like folder {base}", **checks)


# --------------------------------------------------------------------------- night datasets


class CarlaNightDC(PairedDepthDataset):
    """CARLA-Night-DC: rgb/, sparse/, semi/ trees paired as the released loader (module doc)."""

    LIST_NAMES = ("{split}.txt", "carla_{split}.txt", "carla_datalist/carla_{split}.txt")

    def __init__(self, root: str | Path, split: str = "train",
                 list_file: str | Path | None = None, *, depth_scale: float = 1.0, **checks):
        self.root = str(root)
        self.split = str(split)
        root = Path(root)
        lf = _find_list(root, split, self.LIST_NAMES, list_file)
        self.list_file = str(lf)
        samples, bad = [], []
        for lineno, line in _read_lines(lf):
            rel = line.split()[0]
            if Path(rel).is_absolute():
                rgb = rel
            elif rel.startswith("rgb/"):
                rgb = str(root / rel)
            else:
                rgb = str(root / "rgb" / rel)
            rgb = rgb.replace(os.sep, "/")
            cut = rgb.rfind("/rgb/")
            if cut < 0 or not rgb.endswith("_rgb.png"):
                bad.append(f"line {lineno}: {line!r}")
                continue
            head, tail = rgb[:cut], rgb[cut + len("/rgb/"):-len("_rgb.png")]
            sparse = f"{head}/sparse/{tail}_depth.png"
            gt = f"{head}/semi/{tail}_depth.png"
            samples.append((Path(tail).name, rgb, sparse, gt))
        if bad:
            raise DataError(f"{lf}: {len(bad)} line(s) are not rgb paths ending in _rgb.png "
                            f"under an rgb/ folder:" + _listing(bad))
        super().__init__(samples, depth_scale=depth_scale,
                         description=f"CARLA-Night-DC {split} ({lf})", **checks)


class RobotCarNightDC(PairedDepthDataset):
    """RobotCar-Night-DC: timestamp lists and rgb / sparse / gt templates (see the module doc)."""

    LIST_NAMES = ("{split}.txt", "robotcar_{split}.txt", "carla_datalist/robotcar_{split}.txt")

    def __init__(self, root: str | Path, split: str = "train",
                 list_file: str | Path | None = None, *,
                 depth_scale: float = KITTI_DEPTH_SCALE, rgb_template: str = "rgb/{stamp}.png",
                 sparse_template: str = "sparse/{stamp}.png", gt_template: str = "gt/{stamp}.png",
                 **checks):
        self.root = str(root)
        self.split = str(split)
        root = Path(root)
        lf = _find_list(root, split, self.LIST_NAMES, list_file)
        self.list_file = str(lf)
        templates = (rgb_template, sparse_template, gt_template)
        samples = []
        for _, line in _read_lines(lf):
            stamp = line.split()[0]
            if set(stamp) == {"-"}:  # a chunk separator of the RNW-format lists
                continue
            if stamp.lower().endswith(".png"):
                stamp = stamp[:-4]
            try:
                paths = [_resolve(root, t.format(stamp=stamp, split=split)) for t in templates]
            except (KeyError, IndexError) as e:
                raise ValueError(f"templates may use {{stamp}} and {{split}} only, "
                                 f"got {templates}") from e
            samples.append((stamp, *paths))
        super().__init__(samples, depth_scale=depth_scale,
                         description=f"RobotCar-Night-DC {split} ({lf})", **checks)


class ListDataset(PairedDepthDataset):
    """A list file of ``rgb sparse gt`` path triples, one a line, relative to ``root``."""

    def __init__(self, list_file: str | Path, root: str | Path | None = None, *,
                 depth_scale: float = KITTI_DEPTH_SCALE, **checks):
        lf = Path(list_file)
        self.list_file = str(lf)
        root = lf.parent if root is None else Path(root)
        self.root = str(root)
        triples, bad = [], []
        for lineno, line in _read_lines(lf):
            parts = line.split()
            if len(parts) != 3:
                bad.append(f"line {lineno}: {len(parts)} field(s): {line!r}")
                continue
            triples.append(parts)
        if bad:
            raise DataError(f"{lf}: {len(bad)} line(s) are not 'rgb sparse gt' triples:"
                            + _listing(bad))
        stems = [Path(t[0]).stem for t in triples]
        if len(set(stems)) < len(stems):  # repeated stems: name by the path instead
            stems = [str(Path(t[0]).with_suffix("")).replace("\\", "/").strip("/").replace("/", "_")
                     for t in triples]
        samples = [(n, *(_resolve(root, p) for p in t))
                   for n, t in zip(stems, triples, strict=True)]
        super().__init__(samples, depth_scale=depth_scale, description=f"list {lf}", **checks)


# --------------------------------------------------------------------------- entry point

READERS = {
    "kitti": KittiDepthCompletion,
    "kitti_like": KittiLikeFolder,
    "carla": CarlaNightDC,
    "robotcar": RobotCarNightDC,
    "list": ListDataset,
}


def open_dataset(name: str, root: str | Path, split: str, *, depth_scale: float | None = None,
                 **options) -> PairedDepthDataset:
    """The reader ``name`` of ``split`` under ``root``.

    ``name``: 'kitti' | 'kitti_like' | 'carla' | 'robotcar' | 'list'.

    ``depth_scale`` (stored value / scale = metres) is passed on as given;
    ``None`` or 0 takes the reader's own default (256 for KITTI, KITTI-like,
    RobotCar and lists; 1 for CARLA, as released). For 'list' the list is
    ``<root>/<split>.txt`` with paths relative to ``root``. ``options`` go to
    the reader (e.g. ``rgb_root``, ``list_file``, ``density_range``).
    """
    if name not in READERS:
        raise ValueError(f"unknown dataset {name!r}; known: {', '.join(sorted(READERS))} "
                         f"(and 'synthetic', built by ldc_jax.data.sources)")
    if not str(root):
        raise DataError(f"dataset {name!r}: no root folder given (set data.root)")
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset root folder does not exist")
    if depth_scale is not None and float(depth_scale) != 0.0:
        options["depth_scale"] = depth_scale
    if name == "list":
        return ListDataset(root / f"{split}.txt", root, **options)
    return READERS[name](root, split, **options)
