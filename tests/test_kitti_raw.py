"""The ``kitti_raw`` reader: sweeps built with known geometry land at their pixels, the same map
``predict --velodyne`` projects; annotated ground truth pairs by drive and frame; the projection
cache is used, and refreshed when the sweep, the calibration or the entry changes; bad trees are
one error naming the file; training and evaluation run on raw drives."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from configs import tiny
from ldc_jax.data import image_io, kitti_raw, lidar
from ldc_jax.data.image_io import DataError
from ldc_jax.data.readers import DataWarning, KittiRaw, open_dataset
from ldc_jax.data.sources import make_source
from ldc_jax.predict import main as predict_main
from ldc_jax.train.run import train_and_evaluate
from tests.conftest import save_tiny_ldcnet
from tests.kitti_calibration import POINTS, H, W, random_pixels, write_calibration, write_rgb, write_sweep

DATE = "2011_09_26"
DRIVES = (f"{DATE}_drive_0001_sync", f"{DATE}_drive_0002_sync")
FRAMES = ("0000000000", "0000000001", "0000000002")


def _frame_pixels(drive: int, frame: int) -> list[tuple[int, int, float]]:
    return [*POINTS, *random_pixels(10 * drive + frame, 120)]


def _expected(pixels) -> np.ndarray:
    out = np.zeros((H, W, 1), np.float32)
    for u, v, d in pixels:
        out[v, u, 0] = d
    return out


def make_raw_tree(root: Path) -> Path:
    """Two drives of three frames each: images, sweeps of known pixels, one calibration."""
    (root / DATE).mkdir(parents=True)
    write_calibration(root / DATE)
    for d, drive in enumerate(DRIVES):
        for f, frame in enumerate(FRAMES):
            img = root / DATE / drive / "image_02" / "data"
            velo = root / DATE / drive / "velodyne_points" / "data"
            img.mkdir(parents=True, exist_ok=True)
            velo.mkdir(parents=True, exist_ok=True)
            write_rgb(img / f"{frame}.png", 10 * d + f)
            write_sweep(velo / f"{frame}.bin", _frame_pixels(d, f))
    return root


def make_annotated_tree(gt_root: Path) -> dict[str, np.ndarray]:
    """KITTI's annotated layout: train has drive 1's frames 1 and 2 and a drive absent from raw;
    val has drive 2's frames 1 and 2. Returns the ground truth written, by sample name."""
    written = {}
    rng = np.random.default_rng(5)
    for split, drive, frames in (("train", DRIVES[0], FRAMES[1:]), ("train", f"{DATE}_drive_0099_sync", FRAMES[:1]),
                                 ("val", DRIVES[1], FRAMES[1:])):
        folder = gt_root / split / drive / "proj_depth" / "groundtruth" / "image_02"
        folder.mkdir(parents=True, exist_ok=True)
        for frame in frames:
            gt = np.where(rng.random((H, W)) < 0.3, rng.uniform(1.0, 70.0, (H, W)), 0.0)
            image_io.write_depth(folder / f"{frame}.png", gt)
            written[f"{drive}_image_02_{frame}"] = image_io.read_depth(folder / f"{frame}.png")
    return written


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    return make_raw_tree(tmp_path_factory.mktemp("raw"))


def test_each_sweep_lands_at_its_pixels_as_predict_projects_it(raw, tmp_path):
    ds = KittiRaw(raw, "train", drives=[DRIVES[1]], cache_dir=tmp_path / "cache")
    assert len(ds) == 3 and ds.names == [f"{DRIVES[1]}_image_02_{f}" for f in FRAMES]
    for f in range(3):
        ex = ds[f]
        expected = _expected(_frame_pixels(1, f))
        np.testing.assert_array_equal(ex["sparse"] > 0, expected > 0)
        np.testing.assert_allclose(ex["sparse"], expected, rtol=2e-6)
        velo = raw / DATE / DRIVES[1] / "velodyne_points" / "data" / f"{FRAMES[f]}.bin"
        np.testing.assert_array_equal(ex["sparse"], lidar.sparse_from_velodyne(
            velo, raw / DATE / "calib_cam_to_cam.txt", raw / DATE / "calib_velo_to_cam.txt", H, W))
        np.testing.assert_array_equal(ex["gt"], ex["sparse"])  # no gt_root: the sweep is the target
        assert ex["rgb"].shape == (H, W, 3)
    # Picklable, as grain's worker processes need, and the copy reads the same.
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(ds))[2]["sparse"], ds[2]["sparse"])


def test_predict_from_the_raw_files_saves_the_readers_map(raw, tmp_path, capsys):
    date, frame = raw / DATE, raw / DATE / DRIVES[0]
    assert predict_main(["--checkpoint", str(save_tiny_ldcnet(tmp_path / "model")),
                         "--image", str(frame / "image_02" / "data" / f"{FRAMES[1]}.png"),
                         "--velodyne", str(frame / "velodyne_points" / "data" / f"{FRAMES[1]}.bin"),
                         "--calib-cam-to-cam", str(date / "calib_cam_to_cam.txt"),
                         "--calib-velo-to-cam", str(date / "calib_velo_to_cam.txt"),
                         "--output", str(tmp_path / "dense.png"), "--save-sparse", str(tmp_path / "sparse.png")]) == 0
    assert capsys.readouterr().err == ""
    sparse = KittiRaw(raw, "train", drives=[DRIVES[0]], cache_dir="off")[1]["sparse"]
    saved = image_io.read_depth(tmp_path / "sparse.png")  # 16-bit: metres rounded to 1/256
    np.testing.assert_array_equal(saved, np.round(sparse * 256.0) / 256.0)
    assert (saved > 0).sum() == len(_frame_pixels(0, 1))


def test_annotated_ground_truth_pairs_by_drive_and_frame(raw, tmp_path):
    written = make_annotated_tree(tmp_path / "annotated")
    with pytest.warns(DataWarning, match=r"1 of 2 drives are not under .* skipped"):
        train = open_dataset("kitti_raw", raw, "train", gt_root=tmp_path / "annotated", cache_dir="off")
    assert train.names == [f"{DRIVES[0]}_image_02_{f}" for f in FRAMES[1:]]
    test = open_dataset("kitti_raw", raw, "test", gt_root=tmp_path / "annotated", cache_dir="off")
    assert test.names == [f"{DRIVES[1]}_image_02_{f}" for f in FRAMES[1:]]
    for ds in (train, test):
        for i, name in enumerate(ds.names):
            ex = ds[i]
            np.testing.assert_array_equal(ex["gt"], written[name])
            d, f = DRIVES.index(name[:len(DRIVES[0])]), FRAMES.index(name[-10:])
            np.testing.assert_allclose(ex["sparse"], _expected(_frame_pixels(d, f)), rtol=2e-6)


def test_split_lists_choose_the_drives(raw, tmp_path):
    tree = make_raw_tree(tmp_path / "listed")
    (tree / "test_drives.txt").write_text(f"# held out\n{DRIVES[0]}\n")
    assert KittiRaw(tree, "test", cache_dir="off").names == [f"{DRIVES[0]}_image_02_{f}" for f in FRAMES]
    with pytest.warns(DataWarning, match="split 'train' is every drive"):
        assert len(KittiRaw(tree, "train", cache_dir="off")) == 6
    (tree / "train_drives.txt").write_text(f"{DATE}_drive_0042_sync\n")
    with pytest.raises(DataError, match=r"(?s)train_drives.txt: 1 drive folder\(s\) missing .*0042"):
        KittiRaw(tree, "train")


def test_the_cache_is_read_instead_of_the_sweep(raw, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    first = KittiRaw(raw, "train", drives=[DRIVES[0]], cache_dir=cache)[1]["sparse"]
    entries = sorted(cache.rglob("*.npz"))
    assert [p.relative_to(cache).parts[1:] for p in entries] == [(DRIVES[0], "image_02", "0000000001.npz")]
    assert not list(cache.rglob("*.tmp*"))

    def no_sweeps(path):
        raise AssertionError(f"read {path}")

    monkeypatch.setattr(lidar, "read_kitti_velodyne", no_sweeps)
    np.testing.assert_array_equal(KittiRaw(raw, "train", drives=[DRIVES[0]], cache_dir=cache)[1]["sparse"], first)
    with pytest.raises(AssertionError, match="0000000002.bin"):  # not cached yet
        KittiRaw(raw, "train", drives=[DRIVES[0]], cache_dir=cache)[2]
    with pytest.raises(AssertionError, match="0000000001.bin"):  # "off" reads the sweep
        KittiRaw(raw, "train", drives=[DRIVES[0]], cache_dir="off")[1]


def test_a_stale_or_broken_entry_is_projected_again(tmp_path):
    tree = make_raw_tree(tmp_path / "raw")
    cache = tmp_path / "cache"
    sparse_ok = {"density_range": None}  # two points a sweep
    velo = tree / DATE / DRIVES[0] / "velodyne_points" / "data" / f"{FRAMES[0]}.bin"
    KittiRaw(tree, "train", drives=[DRIVES[0]], cache_dir=cache)[0]
    (entry,) = cache.rglob("*.npz")
    # A new sweep of another size under the same name.
    write_sweep(velo, POINTS[:2])
    np.testing.assert_allclose(KittiRaw(tree, "train", drives=[DRIVES[0]], cache_dir=cache, **sparse_ok)[0]["sparse"],
                               _expected(POINTS[:2]), rtol=2e-6)
    # A broken entry.
    entry.write_bytes(b"not an npz")
    np.testing.assert_allclose(KittiRaw(tree, "train", drives=[DRIVES[0]], cache_dir=cache, **sparse_ok)[0]["sparse"],
                               _expected(POINTS[:2]), rtol=2e-6)
    assert np.load(entry)["index"].size == 2  # repaired
    # Another calibration is another cache folder: a point moves by the new principal point.
    c2c = tree / DATE / "calib_cam_to_cam.txt"
    c2c.write_text(c2c.read_text().replace("3.450000000000e+01", "3.550000000000e+01"))
    moved = KittiRaw(tree, "train", drives=[DRIVES[0]], cache_dir=cache, **sparse_ok)[0]["sparse"]
    assert len({p.relative_to(cache).parts[0] for p in cache.rglob("*.npz")}) == 2
    assert not np.array_equal(moved > 0, _expected(POINTS[:2]) > 0)


def test_bad_trees_are_one_error_naming_the_file(tmp_path):
    tree = make_raw_tree(tmp_path / "raw")
    velo = tree / DATE / DRIVES[0] / "velodyne_points" / "data"
    velo.joinpath(f"{FRAMES[1]}.bin").write_bytes(velo.joinpath(f"{FRAMES[1]}.bin").read_bytes()[:-5])
    np.array([[-5.0, 0.0, 0.0, 0.5]], "<f4").tofile(velo / f"{FRAMES[2]}.bin")  # behind the camera
    ds = KittiRaw(tree, "train", drives=[DRIVES[0]], cache_dir="off")
    with pytest.raises(DataError, match=rf"{FRAMES[1]}.bin: velodyne scan is \d+ bytes, not a multiple"):
        ds[1]
    with pytest.raises(DataError, match=rf"{FRAMES[2]}.bin: none of its 1 points projects into the 70x40"):
        ds[2]
    velo.joinpath(f"{FRAMES[0]}.bin").unlink()
    with pytest.raises(DataError, match=rf"1 file\(s\) missing .*\n.*{FRAMES[0]}.bin"):
        KittiRaw(tree, "train", drives=[DRIVES[0]])
    write_calibration(tree / DATE, drop="R_rect_00")
    with pytest.raises(DataError, match=r"calib_cam_to_cam.txt: no R_rect_00 entry"):
        KittiRaw(tree, "train", drives=[DRIVES[1]])
    (tree / DATE / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(DataError, match=r"KITTI raw calibration missing:\n.*calib_velo_to_cam.txt"):
        KittiRaw(tree, "train", drives=[DRIVES[1]])
    with pytest.raises(DataError, match=r"annotated/val: split folder of the annotated depth does not exist"):
        KittiRaw(tree, "test", gt_root=tmp_path / "annotated")
    with pytest.raises(ValueError, match="image_00 .. image_03"):
        KittiRaw(tree, "train", cameras=["image_2"])


def test_training_and_evaluation_run_on_raw_drives(raw, tmp_path):
    make_annotated_tree(tmp_path / "annotated")
    config = tiny.get_config()
    config.data.name, config.data.root = "kitti_raw", str(raw)
    config.data.gt_root, config.data.cache_dir = str(tmp_path / "annotated"), str(tmp_path / "cache")
    config.train.num_steps, config.train.checkpoint_every = 2, 2
    with pytest.warns(DataWarning, match="skipped"):
        assert len(make_source(config.data, "train")) == 2
    with pytest.warns(DataWarning, match="skipped"):
        train_and_evaluate(config, tmp_path / "run")
    metrics = json.loads(next((tmp_path / "run").rglob("metrics.json")).read_text())
    names = sorted(r["name"] for r in metrics["per_image"])
    assert names == [f"{DRIVES[1]}_image_02_{f}" for f in FRAMES[1:]]
    cached = sorted(p.parent.parent.name for p in (tmp_path / "cache").rglob("*.npz"))
    assert cached == [DRIVES[0], DRIVES[0], DRIVES[1], DRIVES[1]]  # the train frames and the test frames
    assert kitti_raw.default_cache_dir().name == "kitti_raw"
