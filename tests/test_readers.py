"""Dataset readers (every layout, every error) and LiDAR projection / accumulation."""

from __future__ import annotations

import pickle
import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from ldc_jax.data import lidar, readers, synthetic
from ldc_jax.data.image_io import (
    DataError,
    check_example,
    gray_of,
    read_depth,
    write_depth,
    write_rgb,
)
from ldc_jax.data.readers import (
    CarlaNightDC,
    DataWarning,
    KittiDepthCompletion,
    KittiLikeFolder,
    ListDataset,
    RobotCarNightDC,
    open_dataset,
)
from tests.conftest import require_fixtures

H, W = 12, 16


def _example(seed: int, h: int = H, w: int = W) -> dict:
    """Random rgb, a ~10 % sparse and a ~50 % gt map whose depths are multiples of 1/256 m."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    gt = np.round(rng.uniform(2, 60, (h, w)) * 256) / 256
    gt[rng.random((h, w)) < 0.5] = 0
    sparse = np.where(rng.random((h, w)) < 0.1, np.round(rng.uniform(2, 60, (h, w)) * 256) / 256, 0)
    sparse.flat[0] = 5.0  # never empty
    return {"rgb": rgb, "sparse": sparse.astype(np.float32), "gt": gt.astype(np.float32)}


def _write(ex: dict, rgb_path: Path, sparse_path: Path, gt_path: Path,
           scale: float = 256.0) -> None:
    write_rgb(rgb_path, ex["rgb"])
    write_depth(sparse_path, ex["sparse"], scale=scale)
    write_depth(gt_path, ex["gt"], scale=scale)


def _assert_sample(sample: dict, ex: dict, name: str, tol: float = 1e-6) -> None:
    assert sample["name"] == name
    assert sample["rgb"].dtype == np.uint8 and sample["rgb"].shape == ex["rgb"].shape
    np.testing.assert_array_equal(sample["rgb"], ex["rgb"])
    np.testing.assert_array_equal(sample["gray"], gray_of(ex["rgb"]))
    for key in ("sparse", "gt"):
        assert sample[key].dtype == np.float32 and sample[key].shape == ex[key].shape + (1,)
        np.testing.assert_allclose(sample[key][..., 0], ex[key], atol=tol)


def _kitti_like(root: Path, names, split: str = "train") -> dict:
    exs = {}
    for i, n in enumerate(names):
        ex = _example(i)
        d = root / split
        _write(ex, d / "image" / f"{n}.png", d / "velodyne_raw" / f"{n}.png",
               d / "groundtruth" / f"{n}.png")
        exs[n] = ex
    return exs


# --------------------------------------------------------------------------- layouts


def test_kitti_like_folder_reads_what_the_synthetic_cli_writes(tmp_path):
    cfg = synthetic.SyntheticNightConfig.for_size(48, 64)
    synthetic.write_dataset(tmp_path, 2, "train", seed=3, config=cfg, preview=0,
                            log=lambda *_: None)
    ds = open_dataset("kitti_like", tmp_path, "train", depth_scale=256.0)
    assert isinstance(ds, KittiLikeFolder) and len(ds) == 2
    for i in range(2):
        ref = synthetic.generate(i, 3, "train", cfg)
        s = ds[i]
        assert s["name"] == ref["name"]
        np.testing.assert_array_equal(s["rgb"], ref["rgb"])
        for key in ("sparse", "gt"):
            np.testing.assert_allclose(s[key], ref[key], atol=0.5 / 256 + 1e-6)
    assert ds[-1]["name"] == ds[1]["name"]
    with pytest.raises(IndexError):
        ds[2]


def test_kitti_like_folder_names_and_test_falls_back_to_val(tmp_path):
    exs = _kitti_like(tmp_path, ["b", "a"], split="val")
    ds = KittiLikeFolder(tmp_path, "test")
    assert ds.names == ["a", "b"]
    _assert_sample(ds[1], exs["b"], "b")
    with pytest.raises(DataError, match="split folder does not exist"):
        KittiLikeFolder(tmp_path, "train")


def test_kitti_official_tree_with_raw_rgb(tmp_path):
    drive = "2011_09_26_drive_0001_sync"
    exs = {}
    frames = (("image_02", "0000000005"), ("image_02", "0000000006"), ("image_03", "0000000005"))
    for cam, frame in frames:
        ex = _example(len(exs))
        pd = tmp_path / "train" / drive / "proj_depth"
        if cam == "image_02":  # KITTI raw as unzipped
            rgb = tmp_path / "raw" / "2011_09_26" / drive / cam / "data" / f"{frame}.png"
        else:  # raw images merged into the depth tree
            rgb = tmp_path / "train" / drive / cam / "data" / f"{frame}.png"
        _write(ex, rgb, pd / "velodyne_raw" / cam / f"{frame}.png",
               pd / "groundtruth" / cam / f"{frame}.png")
        exs[f"{drive}_{cam}_{frame}"] = ex
    ds = open_dataset("kitti", tmp_path, "train", depth_scale=256.0)
    assert isinstance(ds, KittiDepthCompletion) and len(ds) == 3
    for i, name in enumerate(sorted(exs)):
        _assert_sample(ds[i], exs[name], name)
    assert len(KittiDepthCompletion(tmp_path, "train", cameras=("image_03",))) == 1
    # A separate raw root (rgb_root) holds the images in <rgb_root>/<date>/<drive>/<cam>/data/.
    shutil.move(str(tmp_path / "raw"), str(tmp_path / "elsewhere"))
    with pytest.raises(DataError, match="missing"):
        KittiDepthCompletion(tmp_path, "train")
    assert len(KittiDepthCompletion(tmp_path, "train", rgb_root=tmp_path / "elsewhere")) == 3
    # No val_selection_cropped: split "test" is the val tree.
    shutil.copytree(tmp_path / "train", tmp_path / "val")
    ds = KittiDepthCompletion(tmp_path, "test", rgb_root=tmp_path / "elsewhere")
    assert "KITTI val" in ds.description


def test_kitti_val_selection_cropped_naming(tmp_path):
    vsc = tmp_path / "depth_selection" / "val_selection_cropped"
    exs = {}
    for i, frame in enumerate(("0000000005", "0000000013")):
        ex = _example(10 + i)
        d = "2011_09_26_drive_0002_sync"
        _write(ex, vsc / "image" / f"{d}_image_{frame}_image_02.png",
               vsc / "velodyne_raw" / f"{d}_velodyne_raw_{frame}_image_02.png",
               vsc / "groundtruth_depth" / f"{d}_groundtruth_depth_{frame}_image_02.png")
        exs[f"{d}_image_{frame}_image_02"] = ex
    for split in ("val_selection_cropped", "test"):
        ds = open_dataset("kitti", tmp_path, split, depth_scale=None)
        assert len(ds) == 2
        for i, name in enumerate(sorted(exs)):
            _assert_sample(ds[i], exs[name], name)
    assert len(KittiDepthCompletion(vsc, "val_selection_cropped")) == 2  # root = the folder itself


def test_carla_released_lists_and_depth_as_stored(tmp_path):
    stamps = [("night-0001", "1-20220815131626035"), ("night-0011", "11-20220815133103035")]
    exs = {}
    for i, (seq, stamp) in enumerate(stamps):
        ex = _example(20 + i)
        _write(ex, tmp_path / "rgb" / seq / f"{stamp}_rgb.png",
               tmp_path / "sparse" / seq / f"{stamp}_depth.png",
               tmp_path / "semi" / seq / f"{stamp}_depth.png", scale=1.0)
        exs[stamp] = {**ex, "sparse": np.round(ex["sparse"]), "gt": np.round(ex["gt"])}
    lists = tmp_path / "carla_datalist"
    lists.mkdir()
    # The released lists: relative to <root>/rgb/; the test list: relative to <root>.
    (lists / "carla_train.txt").write_text("".join(f"{s}/{t}_rgb.png\n" for s, t in stamps))
    (tmp_path / "test.txt").write_text(f"rgb/{stamps[1][0]}/{stamps[1][1]}_rgb.png\n\n")
    ds = open_dataset("carla", tmp_path, "train", depth_scale=None)  # default: as stored
    assert isinstance(ds, CarlaNightDC) and ds.depth_scale == 1.0 and len(ds) == 2
    for i, (_, stamp) in enumerate(stamps):
        _assert_sample(ds[i], exs[stamp], stamp)
    ds = CarlaNightDC(tmp_path, "test")
    assert len(ds) == 1 and ds[0]["name"] == stamps[1][1]
    assert ds.sparse_paths[0].endswith(f"/sparse/{stamps[1][0]}/{stamps[1][1]}_depth.png")
    assert ds.gt_paths[0].endswith(f"/semi/{stamps[1][0]}/{stamps[1][1]}_depth.png")
    custom = tmp_path / "mine.txt"
    custom.write_text(f"{stamps[0][0]}/{stamps[0][1]}_rgb.png\n")
    ds = CarlaNightDC(tmp_path, "whatever", list_file=custom, depth_scale=2.0)
    np.testing.assert_allclose(ds[0]["gt"][..., 0], exs[stamps[0][1]]["gt"] / 2.0)
    with pytest.raises(DataError, match="no list file"):
        CarlaNightDC(tmp_path, "val")
    (tmp_path / "bad.txt").write_text("night-0001/foo.png\n")
    with pytest.raises(DataError, match="line 1"):
        CarlaNightDC(tmp_path, "bad")


def test_robotcar_timestamp_lists_and_templates(tmp_path):
    stamps = ["1418757162925551", "1418757162988042"]
    exs = {}
    for i, s in enumerate(stamps):
        ex = _example(30 + i)
        _write(ex, tmp_path / "rgb" / f"{s}.png", tmp_path / "sparse" / f"{s}.png",
               tmp_path / "gt" / f"{s}.png")
        exs[s] = ex
    (tmp_path / "robotcar_test.txt").write_text("\n".join(stamps) + "\n")
    ds = open_dataset("robotcar", tmp_path, "test", depth_scale=256.0)
    assert isinstance(ds, RobotCarNightDC) and len(ds) == 2
    for i, s in enumerate(stamps):
        _assert_sample(ds[i], exs[s], s)
    # Another layout through the templates.
    for s in stamps:
        for sub in ("left", "lidar", "dense"):
            src = {"left": "rgb", "lidar": "sparse", "dense": "gt"}[sub]
            dst = tmp_path / "test" / sub / f"{s}.png"
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(tmp_path / src / f"{s}.png", dst)
    ds = RobotCarNightDC(tmp_path, "test", rgb_template="{split}/left/{stamp}.png",
                         sparse_template="{split}/lidar/{stamp}.png",
                         gt_template="{split}/dense/{stamp}.png")
    _assert_sample(ds[1], exs[stamps[1]], stamps[1])


def test_list_dataset_and_open_dataset_list(tmp_path):
    exs = {}
    lines = ["# rgb sparse gt"]
    for i, d in enumerate(("d1", "d2")):
        ex = _example(40 + i)
        _write(ex, tmp_path / d / "img" / "0005.png", tmp_path / d / "lidar" / "0005.png",
               tmp_path / d / "gt" / "0005.png")
        lines.append(f"{d}/img/0005.png {d}/lidar/0005.png   {d}/gt/0005.png")
        exs[f"{d}_img_0005"] = ex
    (tmp_path / "train.txt").write_text("\n".join(lines) + "\n")
    ds = open_dataset("list", tmp_path, "train", depth_scale=256.0)
    assert isinstance(ds, ListDataset) and len(ds) == 2
    for i, name in enumerate(sorted(exs)):  # repeated stems: named by the path
        _assert_sample(ds[i], exs[name], name)
    (tmp_path / "one.txt").write_text("d1/img/0005.png d1/lidar/0005.png d1/gt/0005.png\n")
    assert ListDataset(tmp_path / "one.txt")[0]["name"] == "0005"
    (tmp_path / "bad.txt").write_text("a.png b.png\nc.png d.png e.png f.png\n")
    with pytest.raises(DataError, match=r"line 1.*\n.*line 2"):
        ListDataset(tmp_path / "bad.txt")


def test_open_dataset_dispatch_and_scale(tmp_path):
    _kitti_like(tmp_path, ["a"])
    assert open_dataset("kitti_like", tmp_path, "train", depth_scale=0).depth_scale == 256.0
    ds = open_dataset("kitti_like", tmp_path, "train", depth_scale=128.0, density_range=None)
    assert ds.depth_scale == 128.0 and ds.density_range is None
    with pytest.raises(ValueError, match="unknown dataset"):
        open_dataset("nyu", tmp_path, "train", depth_scale=256.0)
    with pytest.raises(DataError, match="does not exist"):
        open_dataset("kitti", tmp_path / "nope", "train", depth_scale=256.0)
    with pytest.raises(DataError, match="no root"):
        open_dataset("kitti", "", "train", depth_scale=256.0)
    with pytest.raises(ValueError, match="depth_scale"):
        open_dataset("kitti_like", tmp_path, "train", depth_scale=-1.0)


def test_readers_pickle_and_give_the_same_samples(tmp_path):
    _kitti_like(tmp_path, ["a", "b"])
    ds = KittiLikeFolder(tmp_path, "train")
    back = pickle.loads(pickle.dumps(ds))
    assert len(back) == 2 and repr(back) == repr(ds)
    a, b = ds[1], back[1]
    assert a["name"] == b["name"]
    assert all(np.array_equal(a[k], b[k]) for k in ("rgb", "gray", "sparse", "gt"))


def test_sources_make_source_reaches_the_readers(tmp_path):
    from types import SimpleNamespace

    from ldc_jax.data.sources import make_source

    _kitti_like(tmp_path, ["a"], split="test")
    cfg = SimpleNamespace(name="kitti_like", root=str(tmp_path), depth_scale=256.0)
    assert len(make_source(cfg, "test")) == 1


# --------------------------------------------------------------------------- errors


def test_missing_files_are_listed_all_at_once(tmp_path):
    _kitti_like(tmp_path, ["a", "b", "c", "d"])
    d = tmp_path / "train"
    gone = [d / "velodyne_raw" / "a.png", d / "groundtruth" / "b.png", d / "velodyne_raw" / "d.png"]
    for p in gone:
        p.unlink()
    with pytest.raises(DataError) as e:
        KittiLikeFolder(tmp_path, "train")
    msg = str(e.value)
    assert "3 file(s) missing" in msg
    for p in gone:
        assert str(p) in msg


def test_many_missing_files_show_twenty_and_the_count(tmp_path):
    (tmp_path / "train.txt").write_text("".join(f"r{i}.png s{i}.png g{i}.png\n" for i in range(10)))
    with pytest.raises(DataError) as e:
        open_dataset("list", tmp_path, "train", depth_scale=256.0)
    msg = str(e.value)
    assert "30 file(s) missing" in msg and "... and 10 more" in msg
    assert msg.count("\n  ") == 21  # 20 paths and the count line


def test_empty_list_file(tmp_path):
    (tmp_path / "train.txt").write_text("\n   \n# only a comment\n")
    for name in ("list", "carla", "robotcar"):
        with pytest.raises(DataError, match=r"train\.txt: list file is empty"):
            open_dataset(name, tmp_path, "train", depth_scale=None)


def test_truncated_png_names_the_file(tmp_path):
    _kitti_like(tmp_path, ["a"])
    ds = KittiLikeFolder(tmp_path, "train")
    for sub in ("groundtruth", "image"):
        p = tmp_path / "train" / sub / "a.png"
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
        with pytest.raises(DataError, match=rf"{p}: not a readable"):
            ds[0]


def test_8bit_depth_is_refused_unless_allowed(tmp_path):
    _kitti_like(tmp_path, ["a"])
    p = tmp_path / "train" / "velodyne_raw" / "a.png"
    raw8 = np.zeros((H, W), np.uint8)
    raw8[2, 3] = 200
    cv2.imwrite(str(p), raw8)
    with pytest.raises(DataError, match=rf"{p}: depth must be a 16-bit PNG"):
        KittiLikeFolder(tmp_path, "train")[0]
    ds = KittiLikeFolder(tmp_path, "train", allow_8bit_depth=True, depth_scale=1.0,
                         median_depth_range=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        assert ds[0]["sparse"][2, 3, 0] == 200.0


def test_size_mismatch_names_the_depth_file(tmp_path):
    _kitti_like(tmp_path, ["a"])
    p = tmp_path / "train" / "groundtruth" / "a.png"
    write_depth(p, np.ones((H, W - 2), np.float32))
    msg = rf"{p}: the ground truth is {W - 2}x{H} but its image .* is {W}x{H}"
    with pytest.raises(DataError, match=msg):
        KittiLikeFolder(tmp_path, "train")[0]


def test_negative_and_non_finite_depth_are_refused_by_check_example():
    # uint16 PNGs with a positive scale cannot hold either, so the shared check is tested directly.
    zeros = np.zeros((H, W, 1), np.float32)
    ex = {"rgb": np.zeros((H, W, 3), np.uint8), "gray": zeros, "sparse": zeros, "gt": zeros,
          "name": "x"}
    check_example(ex, "ok")
    bad = dict(ex, sparse=ex["sparse"].copy())
    bad["sparse"][0, 0] = -1.0
    with pytest.raises(DataError, match="src: sparse holds negative depth"):
        check_example(bad, "src")
    bad["sparse"][0, 0] = np.nan
    with pytest.raises(DataError, match="src: sparse holds non-finite depth"):
        check_example(bad, "src")
    with pytest.raises(ValueError, match="depth_scale"):
        readers.PairedDepthDataset([("a", "a", "b", "c")], depth_scale=-256.0, description="x")


def test_grey_and_rgba_images_are_converted(tmp_path):
    exs = _kitti_like(tmp_path, ["a", "b"])
    grey = exs["a"]["rgb"][..., 0]
    cv2.imwrite(str(tmp_path / "train" / "image" / "a.png"), grey)
    bgra = np.dstack([exs["b"]["rgb"][..., ::-1], np.full((H, W), 128, np.uint8)])
    cv2.imwrite(str(tmp_path / "train" / "image" / "b.png"), bgra)
    ds = KittiLikeFolder(tmp_path, "train")
    a, b = ds[0], ds[1]
    assert a["rgb"].shape == (H, W, 3)
    np.testing.assert_array_equal(a["rgb"], np.repeat(grey[..., None], 3, 2))
    np.testing.assert_array_equal(b["rgb"], exs["b"]["rgb"])


def test_density_and_scale_warnings_name_the_file(tmp_path):
    exs = _kitti_like(tmp_path, ["a", "b"])
    dense = tmp_path / "train" / "velodyne_raw" / "a.png"
    shutil.copy(tmp_path / "train" / "groundtruth" / "a.png", dense)  # ~50 % valid
    ds = KittiLikeFolder(tmp_path, "train")
    with pytest.warns(DataWarning, match=rf"{dense}: the sparse depth has .*% valid pixels"):
        ds[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds[1]  # ~10 %: fine
        KittiLikeFolder(tmp_path, "train", density_range=(0.0, 0.6))[0]
        KittiLikeFolder(tmp_path, "train", density_range=None)[0]
    with pytest.warns(DataWarning, match=r"b\.png: the sparse depth has"):
        KittiLikeFolder(tmp_path, "train", density_range=(0.2, 0.3))[1]
    # A wrong depth_scale: medians 256 times too large.
    with pytest.warns(DataWarning, match=r"median sparse depth .* is depth_scale=1 right"):
        KittiLikeFolder(tmp_path, "train", depth_scale=1.0)[1]
    # At most max_warnings, then one note.
    ds = KittiLikeFolder(tmp_path, "train", max_warnings=2)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        for _ in range(5):
            ds[0]
    msgs = [str(w.message) for w in got if issubclass(w.category, DataWarning)]
    assert len(msgs) == 3 and "further ones are not shown" in msgs[-1]
    assert exs  # the samples exist


# --------------------------------------------------------------------------- real KITTI frames


def _scan_lines(gt: np.ndarray, f: float = 721.5, cx: float = 609.6,
                cy: float = 172.9) -> np.ndarray:
    """The ground truth on 64 simulated LiDAR beams (HDL-64-like, +2..-24.8 deg, 1 px thin)."""
    h, w = gt.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    elev = np.arctan2(-(v - cy) / f, np.hypot(1.0, (u - cx) / f))
    beams = np.radians(np.linspace(2.0, -24.8, 64))
    near = np.abs(elev[..., None] - beams).min(-1) < 0.5 / f
    return np.where(near, gt, 0).astype(np.float32)


def test_kitti_reader_on_real_frames(tmp_path):
    demo = require_fixtures("kitti_demo")
    frames = sorted(p.stem for p in (demo / "rgb").glob("*.png"))
    assert frames
    vsc = tmp_path / "val_selection_cropped"
    drive = "2011_09_26_drive_0002_sync"
    drawn = {}
    for fr in frames:
        name = f"{drive}_image_{fr}_image_02"
        for sub in ("image", "groundtruth_depth"):
            (vsc / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(demo / "rgb" / f"{fr}.png", vsc / "image" / f"{name}.png")
        shutil.copy(demo / "depth" / f"{fr}.png",
                    vsc / "groundtruth_depth" / f"{drive}_groundtruth_depth_{fr}_image_02.png")
        gt = read_depth(demo / "depth" / f"{fr}.png")[..., 0]
        sparse = _scan_lines(gt)
        write_depth(vsc / "velodyne_raw" / f"{drive}_velodyne_raw_{fr}_image_02.png", sparse)
        drawn[name] = (gt, sparse)
    ds = open_dataset("kitti", tmp_path, "test", depth_scale=256.0)
    assert len(ds) == len(frames)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)  # real densities are inside the defaults
        for i, name in enumerate(sorted(drawn)):
            s = ds[i]
            gt, sparse = drawn[name]
            assert s["name"] == name
            assert s["rgb"].shape == (375, 1242, 3) and s["gt"].shape == (375, 1242, 1)
            np.testing.assert_array_equal(s["gt"][..., 0], gt)
            np.testing.assert_allclose(s["sparse"][..., 0], sparse, atol=1 / 256)
            assert np.all((s["sparse"][..., 0] > 0) == (sparse > 0))
            density = float((sparse > 0).mean())
            assert 0.01 < density < 0.08
            valid = s["gt"] > 0
            assert 1.0 < float(np.median(s["gt"][valid])) < 80.0


# --------------------------------------------------------------------------- LiDAR

K = np.array([[100.0, 0, 8], [0, 100.0, 6], [0, 0, 1]])
# KITTI-like LiDAR axes (x forward, y left, z up) to the camera's (x right, y down, z forward);
# the LiDAR sits 0.1 m above the camera.
T_CL = np.array([[0, -1, 0, 0], [0, 0, -1, -0.1], [1, 0, 0, 0], [0, 0, 0, 1]], np.float64)


def test_project_points_by_hand():
    pts = np.array([[10.0, 0, -0.1],      # camera (0, 0, 10) -> (8, 6)
                    [10.0, -1.0, -0.6],   # camera (1, 0.5, 10) -> (18, 11)
                    [20.0, 0.4, -0.1],    # camera (-0.4, 0, 20) -> (6, 6)
                    [-10.0, 0, -0.1],     # behind the camera (would land on (8, 6))
                    [10.0, -5.0, -0.1],   # right of the image
                    [90.0, 0, -0.1]])     # beyond max_depth
    d = lidar.project_points(pts, K, T_CL, 15, 20, max_depth=50.0)
    assert d.shape == (15, 20) and d.dtype == np.float32
    expected = np.zeros((15, 20), np.float32)
    expected[6, 8], expected[11, 18], expected[6, 6] = 10.0, 10.0, 20.0
    np.testing.assert_allclose(d, expected, atol=1e-5)
    d4 = lidar.project_points(np.c_[pts, np.ones(len(pts))], K, T_CL, 15, 20)  # (N, 4), no max
    assert d4[6, 8] == pytest.approx(10.0) and np.count_nonzero(d4) == 3  # the 90 m point is hidden
    # Rounding: a pixel covers [u - 0.5, u + 0.5).
    edge = lidar.project_points(np.array([[0.0449, 0, 10], [-0.0851, 0, 10]]), K, np.eye(4), 15, 20)
    assert edge[6, 8] == pytest.approx(10.0) and edge[6, 7] == pytest.approx(10.0)
    with pytest.raises(ValueError):
        lidar.project_points(np.zeros((3, 2)), K, T_CL, 15, 20)


def test_project_points_z_buffer_keeps_the_nearest():
    near, far = [5.0, 0, -0.1], [10.0, 0, -0.1]  # both on pixel (8, 6)
    for pts in ([near, far], [far, near], [far, near, far]):
        d = lidar.project_points(np.array(pts), K, T_CL, 15, 20)
        assert d[6, 8] == pytest.approx(5.0) and np.count_nonzero(d) == 1
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(2, 30, 5000), rng.uniform(-3, 3, 5000), rng.uniform(-1, 0.5, 5000)]
    d = lidar.project_points(pts, K, T_CL, 15, 20)
    ref = np.full((15, 20), np.inf)
    cam = pts @ T_CL[:3, :3].T + T_CL[:3, 3]
    for x, y, z in cam:  # the slow reference z-buffer
        u, v = int(np.floor(100 * x / z + 8 + 0.5)), int(np.floor(100 * y / z + 6 + 0.5))
        if 0 <= u < 20 and 0 <= v < 15:
            ref[v, u] = min(ref[v, u], z)
    np.testing.assert_allclose(d, np.where(np.isinf(ref), 0, ref), rtol=1e-6)


def test_accumulate_two_scans_with_known_poses():
    # The world is the reference camera; scan B's LiDAR is 2 m ahead of scan A's.
    T_wl_a = T_CL.copy()  # LiDAR A -> world = LiDAR A -> camera A
    T_wl_b = T_wl_a.copy()
    T_wl_b[2, 3] += 2.0
    scan_a = np.array([[10.0, 0, -0.1, 0.7]])  # (N, 4); world (0, 0, 10) -> (8, 6)
    # In B's camera (0.8, 0, 8) and (0, 0, 3); in the world (0.8, 0, 10) -> (16, 6) and
    # (0, 0, 5) -> (8, 6), nearer than A's point there.
    scan_b = np.array([[8.0, -0.8, -0.1], [3.0, 0, -0.1]])
    d = lidar.accumulate_scans([(scan_a, T_wl_a), (scan_b, T_wl_b)], np.eye(4), K, T_CL, 15, 20)
    expected = np.zeros((15, 20), np.float32)
    expected[6, 8], expected[6, 16] = 5.0, 10.0
    np.testing.assert_allclose(d, expected, atol=1e-5)
    # None: the reference is the first posed scan's camera (B's); a plain array is in that
    # LiDAR's frame.
    d2 = lidar.accumulate_scans([(scan_b, T_wl_b), scan_a], None, K, T_CL, 15, 20)
    expected = np.zeros((15, 20), np.float32)
    expected[6, 8], expected[6, 18] = 3.0, 8.0  # A's (0, 0, 10) loses to B's (0, 0, 3)
    np.testing.assert_allclose(d2, expected, atol=1e-5)
    # A reference camera 0.5 m right of the world origin sees A's point 0.5 m to its left.
    T_wc = np.eye(4)
    T_wc[0, 3] = 0.5
    d3 = lidar.accumulate_scans([(scan_a, T_wl_a)], T_wc, K, T_CL, 15, 20)
    assert d3[6, 3] == pytest.approx(10.0) and np.count_nonzero(d3) == 1


def test_kitti_velodyne_and_calib_files(tmp_path):
    pts = np.array([[10.0, 1.0, -0.5, 0.3], [20.0, -2.0, 0.2, 0.9]], np.float32)
    pts.tofile(tmp_path / "scan.bin")
    np.testing.assert_array_equal(lidar.read_kitti_velodyne(tmp_path / "scan.bin"), pts)
    (tmp_path / "bad.bin").write_bytes(pts.tobytes()[:-4])
    with pytest.raises(DataError, match="bad.bin.*multiple of 4"):
        lidar.read_kitti_velodyne(tmp_path / "bad.bin")
    P2 = np.array([[721.5, 0, 609.6, 44.86], [0, 721.5, 172.9, 0.2164], [0, 0, 1, 0.002746]])
    R_rect = np.array([[0.9999, 0.0098, -0.0074], [-0.0099, 0.9999, -0.0043],
                       [0.0074, 0.0044, 0.9999]])
    R = np.array([[0.0075, -0.99997, -0.0006], [0.0148, 0.0007, -0.9999], [0.9999, 0.0075, 0.0148]])
    t = np.array([-0.0041, -0.0763, -0.2718])
    fmt = lambda a: " ".join(f"{x:.12e}" for x in np.ravel(a))  # noqa: E731
    (tmp_path / "calib_cam_to_cam.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nR_rect_00: {fmt(R_rect)}\n"
        f"P_rect_00: {fmt(np.c_[P2[:, :3], np.zeros(3)])}\nP_rect_02: {fmt(P2)}\n")
    (tmp_path / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {fmt(R)}\nT: {fmt(t)}\ndelta_f: 0 0\n")
    c2c, v2c = tmp_path / "calib_cam_to_cam.txt", tmp_path / "calib_velo_to_cam.txt"
    Kc, T = lidar.read_kitti_calib(c2c, v2c, cam=2)
    np.testing.assert_allclose(Kc, P2[:, :3])
    # KITTI's own chain: P_rect_02 @ R_rect_00 @ [R | T] @ x.
    rect = np.eye(4)
    rect[:3, :3] = R_rect
    velo = np.eye(4)
    velo[:3, :3], velo[:3, 3] = R, t
    x = np.c_[pts[:, :3], np.ones(2)].T
    uvw = P2 @ rect @ velo @ x
    np.testing.assert_allclose(Kc @ (T @ x)[:3], uvw, rtol=1e-9)
    d = lidar.project_points(pts, Kc, T, 375, 1242)
    for (u, v, w) in uvw.T:
        assert d[int(np.floor(v / w + 0.5)), int(np.floor(u / w + 0.5))] > 0
    with pytest.raises(DataError, match="P_rect_03"):
        lidar.read_kitti_calib(c2c, v2c, cam=3)
    with pytest.raises(DataError, match="does not exist"):
        lidar.read_kitti_calib(tmp_path / "nope.txt", tmp_path / "calib_velo_to_cam.txt")
