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

``KittiRaw(root, split, gt_root=...)`` (``"kitti_raw"``, scale 256 for the
ground truth): KITTI raw drives (``<root>/<date>/<drive>/<cam>/data/*.png`` with
``velodyne_points/data/*.bin`` and the date's calibration files), each sweep
projected into its camera on first use and cached; the ground truth is the
annotated depth-completion tree under ``gt_root``, or the sweep itself
(``ldc_jax.data.kitti_raw``'s module doc).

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
from collections.abc import Sequence
from pathlib import Path

from ldc_jax.data.image_io import KITTI_DEPTH_SCALE, DataError, read_list_lines
from ldc_jax.data.kitti_raw import KittiRaw
from ldc_jax.data.paired import (
    DEFAULT_DENSITY_RANGE,
    DEFAULT_MEDIAN_DEPTH_RANGE,
    DataWarning,
    PairedDepthDataset,
    listing,
)

__all__ = ["DEFAULT_DENSITY_RANGE", "DEFAULT_MEDIAN_DEPTH_RANGE", "READERS", "CarlaNightDC", "DataWarning",
           "KittiDepthCompletion", "KittiLikeFolder", "KittiRaw", "ListDataset", "PairedDepthDataset",
           "RobotCarNightDC", "open_dataset"]

_IMAGE_EXTS = (".png", ".jpg", ".jpeg")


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
                    + listing([str(c) for c in candidates])
                    + "\n  (pass list_file=..., or put the released list there)")


def _resolve(root: Path, p: str) -> str:
    q = Path(p)
    return str(q if q.is_absolute() else root / q)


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
                            f"KITTI's naming (<drive>_image_<frame>_<cam>.png):" + listing(bad))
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
                            f"under an rgb/ folder:" + listing(bad))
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
                            + listing(bad))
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
    "kitti_raw": KittiRaw,
    "carla": CarlaNightDC,
    "robotcar": RobotCarNightDC,
    "list": ListDataset,
}


def open_dataset(name: str, root: str | Path, split: str, *, depth_scale: float | None = None,
                 **options) -> PairedDepthDataset:
    """The reader ``name`` of ``split`` under ``root``.

    ``name``: 'kitti' | 'kitti_like' | 'kitti_raw' | 'carla' | 'robotcar' | 'list'.

    ``depth_scale`` (stored value / scale = metres) is passed on as given;
    ``None`` or 0 takes the reader's own default (256 for KITTI, KITTI-like,
    RobotCar and lists; 1 for CARLA, as released). For 'list' the list is
    ``<root>/<split>.txt`` with paths relative to ``root``. ``options`` go to
    the reader (e.g. ``rgb_root``, ``list_file``, ``gt_root``, ``cache_dir``, ``density_range``).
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
