"""Pack a dataset reader's splits into ArrayRecord with TFDS, and read them back.

``build_tfds(name, root, split, out_dir, ...)`` writes the split(s) of any
reader of ``ldc_jax.data.readers`` (``open_dataset``) or of the synthetic
scenes (``name="synthetic"``: ``SyntheticNightSource(num, seed, split,
SyntheticNightConfig(height, width))``) as a TensorFlow Datasets dataset in
ArrayRecord files, ``<out_dir>/ldc_depth/<config_name>/1.0.0/``, with the
features

- ``rgb``: ``tfds.features.Image`` uint8 (H, W, 3), stored as PNG (lossless);
- ``sparse``, ``gt``: ``tfds.features.Tensor`` float32 (H, W, 1), metres as the
  reader returned them (zlib-compressed, bit-exact);
- ``name``: ``tfds.features.Text``.

``gray`` is not stored: ``open_tfds(out_dir, split, config_name=...)`` opens
the split through ``tfds.data_source`` and returns a random-access source of
the common format (``gray`` recomputed with ``image_io.gray_of``), which
``ldc_jax.data.pipeline.train_dataset`` / ``eval_batches`` take as is.
Examples keep the reader's order (``disable_shuffling``). The synthetic
scenes' ``day_rgb`` is not stored.

No TensorFlow is needed, only ``tensorflow-datasets`` (>= 4.9.10: 4.9.9 fails
on protobuf 7, ``FieldDescriptor.label``) with ``array_record`` (a grain
dependency already) and OpenCV. (``LdcDepth.code_path`` sidesteps TFDS's
import of ``importlib_resources``, which it does not declare on Python >= 3.9:
tensorflow/datasets#11212.) TFDS would encode an ``Image`` given as an array with
``tf.image.encode_png``, so the images are given to it as PNG bytes encoded
here with OpenCV; reading decodes them with OpenCV too.

CLI::

    python -m ldc_jax.data.tfds_builder --name synthetic --num 8 --height 64 --width 96 \
        --out DIR
    python -m ldc_jax.data.tfds_builder --name carla --root /data/carla --split train \
        --split test --out DIR
"""

from __future__ import annotations

import inspect
import json
import shutil
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

try:
    import tensorflow_datasets as tfds
    from etils import epath
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "ldc_jax.data.tfds_builder needs tensorflow-datasets (no TensorFlow): "
        "pip install 'tensorflow-datasets>=4.9.10,<4.10'"
    ) from e

from absl import flags

from ldc_jax.cli import parse_command, print_error
from ldc_jax.data import synthetic
from ldc_jax.data.image_io import DataError, check_example, gray_of
from ldc_jax.data.readers import open_dataset

DATASET_NAME = "ldc_depth"  # the builder's TFDS name (snake case of LdcDepth)
VERSION = "1.0.0"
SOURCE_INFO = "ldc_source.json"  # what was packed, written beside TFDS's own files


def features() -> tfds.features.FeaturesDict:
    """The stored features (see the module doc)."""
    return tfds.features.FeaturesDict({
        "rgb": tfds.features.Image(shape=(None, None, 3), dtype=np.uint8, encoding_format="png"),
        "sparse": tfds.features.Tensor(shape=(None, None, 1), dtype=np.float32, encoding="zlib"),
        "gt": tfds.features.Tensor(shape=(None, None, 1), dtype=np.float32, encoding="zlib"),
        "name": tfds.features.Text(),
    })


def _png_bytes(rgb: np.ndarray, what: str) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise DataError(f"{what}: could not encode the colour image as PNG")
    return buf.tobytes()


def encode_example(example: Mapping[str, Any], what: str = "example") -> dict[str, Any]:
    """A common-format example -> the values TFDS stores (rgb as PNG bytes, gray dropped)."""
    rgb = np.asarray(example["rgb"])
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DataError(f"{what}: rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    out = {"rgb": _png_bytes(rgb, what), "name": str(example.get("name", what))}
    for key in ("sparse", "gt"):
        d = np.asarray(example[key], np.float32)
        if d.ndim == 2:
            d = d[..., None]
        if d.ndim != 3 or d.shape[2] != 1 or d.shape[:2] != rgb.shape[:2]:
            raise DataError(f"{what}: {key} must be (H, W, 1) like the image {rgb.shape[:2]}, "
                            f"got {d.shape}")
        out[key] = np.ascontiguousarray(d)
    return out


def decode_example(record: Mapping[str, Any], what: str = "record") -> dict[str, Any]:
    """What ``tfds.data_source`` returns -> the common format (gray recomputed)."""
    rgb = np.ascontiguousarray(record["rgb"], dtype=np.uint8)
    name = record["name"]
    if isinstance(name, bytes):
        name = name.decode("utf-8")
    example = {
        "rgb": rgb,
        "gray": gray_of(rgb),
        "sparse": np.asarray(record["sparse"], np.float32),
        "gt": np.asarray(record["gt"], np.float32),
        "name": str(name),
    }
    return check_example(example, what)


class LdcDepth(tfds.core.GeneratorBasedBuilder, skip_registration=True):
    """Depth-completion samples of the common format from in-memory sources, one per split.

    Not registered with TFDS (it has no data of its own): construct it with
    ``sources={split: source}`` and a ``config`` (a ``tfds.core.BuilderConfig``
    naming the packed dataset) to build; read the result back from its files
    (``open_tfds`` / ``tfds.data_source("ldc_depth/<config>", data_dir=...)``).
    """

    VERSION = tfds.core.Version(VERSION)
    RELEASE_NOTES = {str(VERSION): "rgb PNG, sparse / gt float32 metres (zlib), name."}

    def __init__(self, *, sources: Mapping[str, Any] | None = None,
                 description: str = "", **kwargs):
        self._sources = dict(sources or {})
        self._description = description
        super().__init__(**kwargs)

    @tfds.core.utils.classproperty
    @classmethod
    def code_path(cls):
        # TFDS's own code_path reaches `importlib_resources` for classes in packages, which
        # TFDS 4.9.10 does not declare on Python >= 3.9 (tensorflow/datasets#11212); it is
        # only used to look for a checksums file next to the class, which this one has not.
        return epath.Path(inspect.getfile(cls))

    def _info(self) -> tfds.core.DatasetInfo:
        return tfds.core.DatasetInfo(
            builder=self,
            description=self._description or "ldc_jax depth-completion samples",
            features=features(),
            disable_shuffling=True,  # keep the reader's order
        )

    def _split_generators(self, dl_manager):
        del dl_manager
        if not self._sources:
            raise ValueError("LdcDepth has nothing to build: pass sources={split: source}")
        return {split: self._generate_examples(split, src) for split, src in self._sources.items()}

    def _generate_examples(self, split: str, source):
        for i in range(len(source)):
            yield i, encode_example(source[i], f"{split} sample {i}")


# --------------------------------------------------------------------------- building


def _as_splits(split: str | Sequence[str]) -> tuple[str, ...]:
    splits = (split,) if isinstance(split, str) else tuple(split)
    if not splits:
        raise ValueError("no split given")
    if len(set(splits)) != len(splits):
        raise ValueError(f"splits repeat: {splits}")
    return splits


def source_for(name: str, root: str | Path | None, split: str, *, depth_scale: float | None = None,
               num: int = 8, seed: int = 0, height: int | None = None, width: int | None = None,
               **options):
    """The random-access source of ``split``: a reader (``open_dataset``) or synthetic scenes."""
    if name == "synthetic":
        base = synthetic.SyntheticNightConfig()
        cfg = synthetic.SyntheticNightConfig(height=height or base.height,
                                             width=width or base.width)
        return synthetic.SyntheticNightSource(num, seed, split, cfg)
    if root is None:
        raise ValueError(f"dataset {name!r} needs a root folder")
    return open_dataset(name, root, split, depth_scale=depth_scale, **options)


def dataset_dir(out_dir: str | Path, config_name: str) -> Path:
    """Where ``build_tfds`` writes: ``<out_dir>/ldc_depth/<config_name>/1.0.0``."""
    return Path(out_dir) / DATASET_NAME / config_name / VERSION


def build_tfds_from_sources(sources: Mapping[str, Any], out_dir: str | Path, *, config_name: str,
                            description: str = "", source_info: Mapping[str, Any] | None = None,
                            overwrite: bool = False) -> Path:
    """Write ``{split: source}`` as ArrayRecord under ``out_dir``; the dataset folder.

    An existing dataset of the same ``config_name`` is an error unless
    ``overwrite`` (then it is replaced): TFDS would otherwise silently keep it.
    """
    if not config_name or not config_name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"config_name must be letters, digits, '_' or '-', got {config_name!r}")
    for split, src in sources.items():
        if len(src) == 0:
            raise ValueError(f"split {split!r} is empty")
    target = dataset_dir(out_dir, config_name)
    if target.exists():
        if not overwrite:
            raise FileExistsError(f"{target} exists: pass overwrite=True (--overwrite) to replace "
                                  f"it, or another config_name")
        shutil.rmtree(target)
    builder = LdcDepth(sources=sources, description=description, data_dir=str(out_dir),
                       config=tfds.core.BuilderConfig(name=config_name, description=description),
                       file_format="array_record")
    with tempfile.TemporaryDirectory(prefix="ldc_tfds_dl_") as dl:
        builder.download_and_prepare(
            download_dir=dl,
            download_config=tfds.download.DownloadConfig(try_download_gcs=False),
        )
    info = {"dataset": DATASET_NAME, "config": config_name, "version": VERSION,
            "splits": {s: len(src) for s, src in sources.items()},
            "sources": {s: repr(src) for s, src in sources.items()}, **dict(source_info or {})}
    (target / SOURCE_INFO).write_text(json.dumps(info, indent=2, default=str) + "\n")
    return target


def build_tfds(name: str, root: str | Path | None, split: str | Sequence[str],
               out_dir: str | Path, *, depth_scale: float | None = None,
               config_name: str | None = None, num: int = 8, seed: int = 0,
               height: int | None = None, width: int | None = None, overwrite: bool = False,
               **options) -> Path:
    """Pack reader ``name``'s split(s) under ``root`` into ArrayRecord; the dataset folder.

    ``split``: one split or several (each becomes a TFDS split of that name).
    ``depth_scale`` and ``options`` go to ``open_dataset`` (e.g. ``list_file``,
    ``rgb_root``); for ``name="synthetic"`` (``root`` unused) ``num``, ``seed``,
    ``height`` and ``width`` pick the scenes (``num`` per split). The TFDS config
    is ``config_name`` (default: ``name``).
    """
    splits = _as_splits(split)
    sources = {s: source_for(name, root, s, depth_scale=depth_scale, num=num, seed=seed,
                             height=height, width=width, **options) for s in splits}
    meta = {"reader": name, "root": None if root is None else str(root),
            "depth_scale": depth_scale, "options": options}
    if name == "synthetic":
        meta.update(num=num, seed=seed, height=height, width=width)
    return build_tfds_from_sources(sources, out_dir, config_name=config_name or name,
                                   description=f"{name} at {root}" if root else name,
                                   source_info=meta, overwrite=overwrite)


# --------------------------------------------------------------------------- reading


class TfdsDepthSource:
    """A split written by ``build_tfds`` as a random-access source of the common format.

    Opens ``tfds.data_source`` lazily (and again after unpickling), so it can
    be handed to grain workers.
    """

    def __init__(self, out_dir: str | Path, split: str, *, config_name: str):
        self.out_dir = str(out_dir)
        self.split = str(split)
        self.config_name = str(config_name)
        self._source = None
        self._len = len(self._open())

    def _open(self):
        if self._source is None:
            if not dataset_dir(self.out_dir, self.config_name).is_dir():
                raise DataError(f"{dataset_dir(self.out_dir, self.config_name)}: no dataset "
                                f"(build it with python -m ldc_jax.data.tfds_builder)")
            try:
                self._source = tfds.data_source(
                    f"{DATASET_NAME}/{self.config_name}:{VERSION}", split=self.split,
                    data_dir=self.out_dir, download=False)
            except (KeyError, ValueError) as e:
                raise DataError(f"{dataset_dir(self.out_dir, self.config_name)}: cannot open "
                                f"split {self.split!r} ({e})") from e
        return self._source

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, index) -> dict[str, Any]:
        i = int(index)
        if i < 0:
            i += self._len
        if not 0 <= i < self._len:
            raise IndexError(f"index {index} out of range for {self._len} samples of {self!r}")
        return decode_example(self._open()[i], f"{self!r} record {i}")

    def __getstate__(self):
        return {**self.__dict__, "_source": None}

    def __repr__(self) -> str:
        return (f"TfdsDepthSource({dataset_dir(self.out_dir, self.config_name)}, "
                f"split={self.split!r}, {self._len} samples)")


def open_tfds(out_dir: str | Path, split: str, *, config_name: str) -> TfdsDepthSource:
    """The split ``split`` of the dataset ``config_name`` built under ``out_dir``."""
    return TfdsDepthSource(out_dir, split, config_name=config_name)


# --------------------------------------------------------------------------- CLI


PROG = "python -m ldc_jax.data.tfds_builder"


def main(argv: list[str] | None = None) -> int:
    fv = flags.FlagValues()
    flags.DEFINE_string("name", None, "synthetic | kitti | kitti_like | carla | robotcar | list", flag_values=fv,
                        required=True)
    flags.DEFINE_string("root", None, "dataset root folder (not for synthetic)", flag_values=fv)
    flags.DEFINE_multi_string("split", None, "split to pack; repeat for several (default: train)", flag_values=fv)
    flags.DEFINE_string("out", None, "TFDS data_dir to write under", flag_values=fv, required=True)
    flags.DEFINE_string("config-name", None, "TFDS config name (default: --name)", flag_values=fv)
    flags.DEFINE_float("depth-scale", None, "stored depth / scale = metres (default: the reader's)", flag_values=fv)
    flags.DEFINE_string("list-file", None, "list file for carla / robotcar", flag_values=fv)
    flags.DEFINE_integer("num", 8, "synthetic: samples per split", flag_values=fv)
    flags.DEFINE_integer("seed", 0, "synthetic: seed", flag_values=fv)
    flags.DEFINE_integer("height", None, "synthetic: image height", flag_values=fv)
    flags.DEFINE_integer("width", None, "synthetic: image width", flag_values=fv)
    flags.DEFINE_bool("overwrite", False, "replace an existing build", flag_values=fv)
    args = parse_command(PROG, "Pack a dataset's split(s) into TFDS ArrayRecord files "
                       "(<out>/ldc_depth/<config>/1.0.0/).", fv, argv)
    options = {} if args.list_file is None else {"list_file": args.list_file}
    try:
        target = build_tfds(args.name, args.root, args.split or ["train"], args.out,
                            depth_scale=args.depth_scale, config_name=args.config_name,
                            num=args.num, seed=args.seed, height=args.height, width=args.width,
                            overwrite=args.overwrite, **options)
    except (DataError, FileExistsError, ValueError) as e:
        return print_error(PROG, e, 1)
    config = args.config_name or args.name
    for split in args.split or ["train"]:
        src = open_tfds(args.out, split, config_name=config)
        ex = src[0]
        print(f"{split}: {len(src)} samples, first {ex['name']!r} "
              f"{ex['rgb'].shape[1]}x{ex['rgb'].shape[0]}")
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
