"""The TFDS ArrayRecord builder: packing sources / readers and reading them back bit-exactly."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

tfds = pytest.importorskip("tensorflow_datasets")

from ldc_jax.data import pipeline, synthetic, tfds_builder  # noqa: E402
from ldc_jax.data.image_io import DataError, write_depth, write_rgb  # noqa: E402
from ldc_jax.data.readers import open_dataset  # noqa: E402

H, W, N = 64, 96, 4
KEYS = ("rgb", "gray", "sparse", "gt")


def _synthetic(split: str, num: int = N) -> synthetic.SyntheticNightSource:
    cfg = synthetic.SyntheticNightConfig(height=H, width=W)
    return synthetic.SyntheticNightSource(num, 3, split, cfg)


def _assert_same(got: dict, want: dict) -> None:
    assert got["name"] == want["name"]
    for k in KEYS:
        assert got[k].dtype == want[k].dtype, k
        assert got[k].shape == want[k].shape, k
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("tfds")
    sources = {"train": _synthetic("train"), "test": _synthetic("test", 2)}
    path = tfds_builder.build_tfds_from_sources(sources, out, config_name="synth")
    return out, sources, path


def test_round_trip_every_array_of_every_sample(built):
    out, sources, path = built
    assert path == out / "ldc_depth" / "synth" / "1.0.0"
    assert sorted(p.name for p in path.glob("*.array_record-*")) == [
        "ldc_depth-test.array_record-00000-of-00001", "ldc_depth-train.array_record-00000-of-00001"]
    for split, src in sources.items():
        packed = tfds_builder.open_tfds(out, split, config_name="synth")
        assert len(packed) == len(src)
        for i in range(len(src)):  # same order as the source
            _assert_same(packed[i], src[i])
        _assert_same(packed[-1], src[len(src) - 1])
        with pytest.raises(IndexError):
            packed[len(src)]
    info = json.loads((path / tfds_builder.SOURCE_INFO).read_text())
    assert info["splits"] == {"train": N, "test": 2}


def test_plain_tfds_data_source_reads_it_without_tensorflow(built):
    import sys

    out, sources, _ = built
    ds = tfds.data_source("ldc_depth/synth", split="train", data_dir=out, download=False)
    rec = ds[1]
    assert set(rec) == {"rgb", "sparse", "gt", "name"}
    np.testing.assert_array_equal(rec["rgb"], sources["train"][1]["rgb"])
    np.testing.assert_array_equal(rec["gt"], sources["train"][1]["gt"])
    assert "tensorflow" not in sys.modules


def test_pipeline_consumes_it_and_it_pickles(built):
    out, sources, _ = built
    packed = pickle.loads(pickle.dumps(tfds_builder.open_tfds(out, "train", config_name="synth")))
    _assert_same(packed[2], sources["train"][2])
    aug = pipeline.TrainAugment(height=32, width=48)
    ds = pipeline.train_dataset(packed, batch_size=2, augment=aug, seed=0, shard_index=0,
                                shard_count=1)
    batch = ds[0]
    assert batch["rgb"].shape == (2, 32, 48, 3) and batch["gt"].shape == (2, 32, 48, 1)
    ref = pipeline.train_dataset(sources["train"], batch_size=2, augment=aug, seed=0,
                                 shard_index=0, shard_count=1)[0]
    for k in KEYS:
        np.testing.assert_array_equal(batch[k], ref[k], err_msg=k)
    test = tfds_builder.open_tfds(out, "test", config_name="synth")
    (ev,) = pipeline.eval_batches(test, batch_size=2)
    assert ev["names"] == [sources["test"][i]["name"] for i in range(2)]


def test_build_tfds_from_a_reader_and_the_cli(tmp_path):
    root = tmp_path / "kl"
    rng = np.random.default_rng(0)
    for i in range(3):
        rgb = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
        write_rgb(root / "train" / "image" / f"f{i}.png", rgb)
        sparse = np.where(rng.random((24, 32)) < 0.05, rng.integers(256, 20000, (24, 32)) / 256, 0)
        write_depth(root / "train" / "velodyne_raw" / f"f{i}.png", sparse)
        gt = np.where(rng.random((24, 32)) < 0.3, rng.integers(256, 20000, (24, 32)) / 256, 0)
        write_depth(root / "train" / "groundtruth" / f"f{i}.png", gt)
    out = tmp_path / "out"
    path = tfds_builder.build_tfds("kitti_like", root, "train", out, density_range=None)
    assert path == tfds_builder.dataset_dir(out, "kitti_like")
    src = open_dataset("kitti_like", root, "train", density_range=None)
    packed = tfds_builder.open_tfds(out, "train", config_name="kitti_like")
    assert len(packed) == 3
    for i in range(3):
        _assert_same(packed[i], src[i])
    with pytest.raises(FileExistsError):  # TFDS would silently keep the old build
        tfds_builder.build_tfds("kitti_like", root, "train", out, density_range=None)
    tfds_builder.build_tfds("kitti_like", root, "train", out, overwrite=True, density_range=None)
    with pytest.raises(DataError):
        tfds_builder.open_tfds(out, "train", config_name="nothing_here")

    rc = tfds_builder.main(["--name", "synthetic", "--num", "2", "--height", "32", "--width", "48",
                            "--seed", "5", "--out", str(out)])
    assert rc == 0
    cli = tfds_builder.open_tfds(out, "train", config_name="synthetic")
    cfg = synthetic.SyntheticNightConfig(height=32, width=48)
    want = synthetic.SyntheticNightSource(2, 5, "train", cfg)
    _assert_same(cli[1], want[1])
    exists = ["--name", "synthetic", "--num", "2", "--out", str(out)]
    assert tfds_builder.main(exists) == 1  # the build exists and --overwrite is not given


def test_a_config_trains_from_it_through_make_source(built):
    from configs import tiny
    from ldc_jax.data.sources import make_source

    out, sources, _ = built
    config = tiny.get_config()
    config.data.name, config.data.root, config.data.tfds_config = "tfds", str(out), "synth"
    source = make_source(config.data, "test")
    assert len(source) == 2
    _assert_same(source[1], sources["test"][1])
