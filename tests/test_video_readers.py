"""ldc_jax.data.video readers on tiny hand-made layouts: split files, RobotCar (STEPS/RNW),
nuScenes-Night, list files; items, neighbours, K, depth, pose, and one-line errors naming
the file."""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from ldc_jax.data.image_io import DataError, write_depth, write_rgb
from ldc_jax.data.video import (
    NIGHT_PACKAGE,
    NuScenesSequences,
    RobotCarSequences,
    SequenceList,
    carla_epe,
    open_sequences,
    packaged_split,
    read_chunks,
    sequence_items,
)
from ldc_jax.data.video.splits import SPLIT_DIR, read_numbered_chunks

H, W = 24, 40
K3 = np.array([[20.0, 0, 20], [0, 20, 12], [0, 0, 1]])
CHUNK_A = ["1000", "1001", "1002", "1003"]
CHUNK_B = ["2000", "2001", "2002"]
# lines 1..11; the stamps of CHUNK_B are on lines 7, 9 and 11
SPLIT = ("# train split of a tiny recording\n"
         "1000 1\n1001 1\n1002 1\n1003 1\n"
         "------------------------------\n"
         "2000 2\n\n2001 2\n#2001 commented\n2002 2\n")


def _raises(match: str, fn, *args, **kw) -> str:
    """Call fn, expect DataError whose one-line message contains ``match``; return it."""
    with pytest.raises(DataError, match=re.escape(match)) as e:
        fn(*args, **kw)
    message = str(e.value)
    assert "\n" not in message, message
    return message


def _code(stamp: str) -> int:
    return (int(stamp) * 7) % 250


def _frame(stamp: str, h: int = H, w: int = W) -> np.ndarray:
    """Random colours with channel 2 constant, a code of the stamp that survives crop/resize."""
    img = np.random.default_rng(int(stamp)).integers(0, 256, (h, w, 3), dtype=np.uint8)
    img[..., 2] = _code(stamp)
    return img


def _depth(stamp: str) -> np.ndarray:
    return (np.random.default_rng(int(stamp) + 1).random((H, W)) * 50).astype(np.float32)


def _pose(stamp: str) -> np.ndarray:
    p = np.eye(4)
    p[:3, 3] = [int(stamp), 1.0, 2.0]
    return p


def _robotcar(tmp_path: Path, package: str = "pkg", *, pose: bool = False) -> Path:
    folder = tmp_path / package
    for s in CHUNK_A + CHUNK_B:
        write_rgb(folder / "rgb" / f"{s}.png", _frame(s))
        (folder / "depth").mkdir(exist_ok=True)
        np.save(folder / "depth" / f"{s}.npy", _depth(s))
        if pose:
            (folder / "pose").mkdir(exist_ok=True)
            np.save(folder / "pose" / f"{s}.npy", _pose(s))
    np.save(folder / "intrinsic.npy", K3)
    (folder / "train_split.txt").write_text(SPLIT)
    (folder / "test_split.txt").write_text("1001\n2001\n")
    return folder


def _tiny(tmp_path: Path, split: str = "train", **kw) -> RobotCarSequences:
    return RobotCarSequences(tmp_path, "pkg", split, crop=(32, 16), size=(16, 8), **kw)


# --------------------------------------------------------------------------- split files


def test_read_chunks_and_sequence_items(tmp_path):
    (tmp_path / "s.txt").write_text(SPLIT)
    chunks = read_chunks(tmp_path / "s.txt")
    assert chunks == [CHUNK_A, CHUNK_B]
    assert [[n for n, _ in c] for c in read_numbered_chunks(tmp_path / "s.txt")] == [
        [2, 3, 4, 5], [7, 9, 11]]
    assert sequence_items(chunks) == [("1001", "1000", "1002"), ("1002", "1001", "1003"),
                                      ("2001", "2000", "2002")]
    assert sequence_items(chunks, (0,)) == [(s,) for s in CHUNK_A + CHUNK_B]
    assert sequence_items(chunks, (0, 1)) == [("1000", "1001"), ("1001", "1002"),
                                              ("1002", "1003"), ("2000", "2001"),
                                              ("2001", "2002")]
    # a chunk shorter than the tuple is skipped
    assert sequence_items(chunks, (0, -2, -1, 1)) == [("1002", "1000", "1001", "1003")]
    # as STEPS, a leading separator closes an empty chunk
    (tmp_path / "lead.txt").write_text("-----\n1 1\n2 1\n")
    assert read_chunks(tmp_path / "lead.txt") == [[], ["1", "2"]]


def test_split_file_errors(tmp_path):
    _raises("none.txt: list file does not exist", read_chunks, tmp_path / "none.txt")
    (tmp_path / "empty.txt").write_text("# only a comment\n\n")
    _raises("empty.txt: list file is empty", read_chunks, tmp_path / "empty.txt")
    (tmp_path / "dashes.txt").write_text("-----\n-----\n")
    _raises("dashes.txt: split file names no frames", read_chunks, tmp_path / "dashes.txt")
    _raises("no such packaged split", packaged_split, "robotcar", "nope.txt")


def test_packaged_night_train_split():
    path = packaged_split("robotcar", NIGHT_PACKAGE, "train_split.txt")
    assert path == SPLIT_DIR / "robotcar" / NIGHT_PACKAGE / "train_split.txt"
    lines = path.read_text().splitlines()
    dashes = sum(ln.startswith("-----") for ln in lines)
    first = next(ln for ln in lines if ln.strip() and not ln.startswith("#")).split()[0]
    chunks = read_chunks(path)
    assert len(chunks) == dashes + 1
    assert chunks[0][0] == first
    for name in ("day_train_split.txt", "night_test_split.txt", "night_train_split_token.txt"):
        assert read_chunks(packaged_split("nuscenes", name))
    assert (SPLIT_DIR / "LICENSE").read_text().startswith("MIT License")


# --------------------------------------------------------------------------- RobotCar


def test_robotcar_train_items(tmp_path):
    _robotcar(tmp_path)
    ds = _tiny(tmp_path)
    assert len(ds) == 3 and ds.names == ["1001", "1002", "2001"]
    assert ds.items == [("1001", "1000", "1002"), ("1002", "1001", "1003"),
                        ("2001", "2000", "2002")]
    for item in ds.items:  # neighbours never cross the ----- line
        assert set(item) <= set(CHUNK_A) or set(item) <= set(CHUNK_B)
    item = ds[0]
    assert set(item) == {"frames", "K", "name"}
    assert item["frames"].dtype == np.uint8 and item["frames"].shape == (3, 8, 16, 3)
    assert item["name"] == "1001"
    assert [int(f[0, 0, 2]) for f in item["frames"]] == [_code(s) for s in ("1001", "1000", "1002")]
    expected = cv2.resize(_frame("1000")[4:20, 4:36], (16, 8), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(item["frames"][1], expected)
    # 40x24 -> centre 32x16 (cx 20 - 4, cy 12 - 4) -> 16x8 (halved)
    K = np.array([[10, 0, 8, 0], [0, 10, 4, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)
    assert item["K"].dtype == np.float32
    np.testing.assert_allclose(item["K"], K)
    assert ds[-1]["name"] == "2001"
    with pytest.raises(IndexError):
        ds[3]
    again = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(again[2]["frames"], ds[2]["frames"])
    assert "3 items" in repr(ds)


def test_robotcar_test_depth_and_uncropped(tmp_path):
    _robotcar(tmp_path)
    ds = _tiny(tmp_path, "test")
    assert ds.frame_ids == (0,) and ds.names == ["1001", "2001"]
    item = ds[1]
    assert item["frames"].shape == (1, 8, 16, 3)
    assert item["depth"].dtype == np.float32 and item["depth"].shape == (16, 32)
    np.testing.assert_array_equal(item["depth"], _depth("2001")[4:20, 4:36])
    raw = RobotCarSequences(tmp_path, "pkg", "test", crop=None, size=None)[0]
    assert raw["frames"].shape == (1, H, W, 3) and raw["depth"].shape == (H, W)
    np.testing.assert_allclose(raw["K"][:3, :3], K3)
    assert "depth" not in RobotCarSequences(tmp_path, "pkg", "test", crop=None, size=None,
                                            with_depth=False)[0]
    assert "depth" in _tiny(tmp_path, with_depth=True)[0]


def test_robotcar_pose(tmp_path):
    _robotcar(tmp_path, pose=True)
    item = _tiny(tmp_path)[1]
    assert item["pose"].dtype == np.float64 and item["pose"].shape == (3, 4, 4)
    np.testing.assert_array_equal(item["pose"], [_pose(s) for s in ("1002", "1001", "1003")])
    os.remove(tmp_path / "pkg" / "pose" / "1003.npy")
    _raises(f"line 5: {tmp_path / 'pkg' / 'pose' / '1003.npy'}", _tiny, tmp_path)


def test_robotcar_default_crop_larger_than_image(tmp_path):
    _robotcar(tmp_path)
    ds = RobotCarSequences(tmp_path, "pkg")
    assert (ds.crop, ds.size) == ((1152, 640), (576, 320))
    _raises("1001.png: a 40x24 image is smaller than the 1152x640 centre crop", ds.__getitem__, 0)


def test_robotcar_packaged_split_fallback(tmp_path):
    folder = tmp_path / NIGHT_PACKAGE
    (folder / "rgb").mkdir(parents=True)
    np.save(folder / "intrinsic.npy", K3)
    path = packaged_split("robotcar", NIGHT_PACKAGE, "train_split.txt")
    stamps = [ln for ln in path.read_text().splitlines()
              if ln.strip() and not ln.startswith(("#", "-----"))]
    message = _raises(f"{path}: {len(stamps)} of {len(stamps)} entries name a missing image",
                      RobotCarSequences, tmp_path, NIGHT_PACKAGE)
    assert f"line 2: {folder / 'rgb' / stamps[0].split()[0]}.png" in message
    assert message.endswith(f"... and {len(stamps) - 20} more")


def test_robotcar_read_errors(tmp_path):
    folder = _robotcar(tmp_path)
    ds = _tiny(tmp_path)
    test = _tiny(tmp_path, "test")
    os.remove(folder / "rgb" / "1000.png")  # a neighbour deleted after opening
    _raises(f"{folder / 'rgb' / '1000.png'}: image file does not exist", ds.__getitem__, 0)
    png = (folder / "rgb" / "1002.png").read_bytes()
    (folder / "rgb" / "1002.png").write_bytes(png[: len(png) // 2])
    _raises("1002.png: not a readable image", ds.__getitem__, 1)
    write_rgb(folder / "rgb" / "2002.png", _frame("2002", H, W + 2))
    _raises("2002.png: image is 42x24 but", ds.__getitem__, 2)
    depth = folder / "depth" / "1001.npy"
    depth.write_bytes(b"not an npy file")
    _raises(f"{depth}: not a readable .npy file", test.__getitem__, 0)
    d = _depth("1001")
    d[3, 3] = np.nan
    np.save(depth, d)
    _raises(f"{depth}: depth holds non-finite values", test.__getitem__, 0)
    np.save(depth, np.zeros(5))
    _raises(f"{depth}: depth must be (H, W), got shape (5,)", test.__getitem__, 0)
    np.save(depth, _depth("1001"))
    depth.write_bytes(depth.read_bytes()[:-100])  # truncated
    _raises(f"{depth}: not a readable .npy file", test.__getitem__, 0)


def test_robotcar_open_errors(tmp_path):
    folder = _robotcar(tmp_path)
    np.save(folder / "intrinsic.npy", np.zeros((2, 3)))
    _raises(f"{folder / 'intrinsic.npy'}: intrinsics must be 3x3 or 4x4, got shape (2, 3)",
            _tiny, tmp_path)
    (folder / "intrinsic.npy").write_bytes(b"garbage")
    _raises(f"{folder / 'intrinsic.npy'}: not a readable intrinsics file", _tiny, tmp_path)
    np.save(folder / "intrinsic.npy", K3)

    split = folder / "train_split.txt"
    split.write_text(SPLIT.replace("1002 1\n", "9999 1\n"))
    message = _raises(f"{split}: 1 of 7 entries name a missing image: line 4: "
                      f"{folder / 'rgb' / '9999.png'}", _tiny, tmp_path)
    split.write_text(SPLIT)

    os.remove(folder / "depth" / "2001.npy")
    message = _raises(f"{folder / 'test_split.txt'}: 1 of 2 entries name a missing depth file: "
                      f"line 2: {folder / 'depth' / '2001.npy'}", _tiny, tmp_path, "test")
    assert "1001" not in message
    _tiny(tmp_path)  # train reads no depth

    _raises(f"{folder / 'val_split.txt'}: list file does not exist", _tiny, tmp_path, "val")
    _raises("elsewhere.txt: list file does not exist", _tiny, tmp_path,
            split_file=tmp_path / "elsewhere.txt")
    _raises(f"{tmp_path / 'other'}: RobotCar package folder does not exist",
            RobotCarSequences, tmp_path, "other")
    split.write_text("1000\n-----\n1001\n")
    _raises(f"{split}: no chunk holds the 3 frames", _tiny, tmp_path)
    with pytest.raises(ValueError, match="include 0"):
        _tiny(tmp_path, frame_ids=(-1, 1))


# --------------------------------------------------------------------------- nuScenes

SCENES = {"scene-a": ["d.png", "b.png", "a.png", "c.png"],
          "scene-b": ["x2.png", "x1.png", "x3.png"]}
NS_K = np.array([[30.0, 0, 20, 0], [0, 30, 12, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _seed(name: str) -> str:
    return str(sum(ord(c) * 31 ** i for i, c in enumerate(name)) % 10_000_000)


def _nuscenes(root: Path) -> Path:
    (root / "splits").mkdir(parents=True)
    (root / "splits" / "night_train_split.txt").write_text("scene-a\n# skipped\nscene-b 1\n")
    for scene, files in SCENES.items():
        folder = root / "sequences" / scene
        for f in files:
            write_rgb(folder / f, _frame(_seed(f"{scene}/{f}")))
        (folder / "file_list.txt").write_text("".join(f"{f}\n" for f in files))
        np.save(folder / "intrinsic.npy", NS_K)
    (root / "splits" / "night_test_split.txt").write_text("tokB\ntokA\n")
    color, gt = root / "test" / "color", root / "test" / "gt"
    write_rgb(color / "tokB.png", _frame("7"))
    color.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(color / "tokA.jpg"), _frame("8"))
    gt.mkdir(parents=True)
    for t, s in (("tokA", "8"), ("tokB", "7")):
        np.save(gt / f"{t}.npy", _depth(s))
    return root


def test_nuscenes_train(tmp_path):
    root = _nuscenes(tmp_path)
    ds = NuScenesSequences(root)
    assert ds.names == ["scene-a/b", "scene-a/c", "scene-b/x2"]
    item = ds[1]
    assert item["name"] == "scene-a/c" and item["frames"].shape == (3, H, W, 3)
    codes = [int(f[0, 0, 2]) for f in item["frames"]]
    assert codes == [_code(_seed(f"scene-a/{f}")) for f in ("c.png", "b.png", "d.png")]
    np.testing.assert_allclose(item["K"], NS_K)
    small = NuScenesSequences(root, "night", "train", size=(20, 12))[2]
    assert small["frames"].shape == (3, 12, 20, 3)
    np.testing.assert_allclose(small["K"][:2], NS_K[:2] / 2)
    assert pickle.loads(pickle.dumps(ds))[0]["name"] == "scene-a/b"
    assert len(NuScenesSequences(root, frame_ids=(0,))) == 7


def test_nuscenes_test(tmp_path):
    root = _nuscenes(tmp_path)
    ds = open_sequences("nuscenes", root, "test", size=(20, 12))
    assert ds.names == ["tokA", "tokB"]  # sorted, as STEPS
    item = ds[1]
    assert set(item) == {"frames", "depth", "name"}
    assert item["frames"].shape == (1, 12, 20, 3) and item["depth"].shape == (H, W)
    np.testing.assert_array_equal(item["depth"], _depth("7"))
    assert ds[0]["frames"].dtype == np.uint8  # the .jpg one
    with pytest.raises(ValueError, match="single frames"):
        NuScenesSequences(root, split="test", frame_ids=(0, -1, 1))


def test_nuscenes_errors(tmp_path):
    root = _nuscenes(tmp_path / "ns")
    split = root / "splits" / "night_train_split.txt"
    fl = root / "sequences" / "scene-b" / "file_list.txt"
    os.remove(root / "sequences" / "scene-b" / "x1.png")
    _raises(f"{split}: 1 of 7 entries name a missing image: {fl} line 2: "
            f"{root / 'sequences' / 'scene-b' / 'x1.png'}", NuScenesSequences, root)
    write_rgb(root / "sequences" / "scene-b" / "x1.png", _frame("1"))
    ds = NuScenesSequences(root)
    os.remove(root / "sequences" / "scene-a" / "d.png")
    _raises("d.png: image file does not exist", ds.__getitem__, 1)
    split.write_text("scene-a\nscene-z\n")
    _raises(f"{split}: 1 of 2 entries name a missing scene file list: line 2: "
            f"{root / 'sequences' / 'scene-z' / 'file_list.txt'}", NuScenesSequences, root)
    np.save(root / "sequences" / "scene-a" / "intrinsic.npy", np.eye(2))
    split.write_text("scene-a\n")
    _raises("scene-a/intrinsic.npy: intrinsics must be 3x3 or 4x4", NuScenesSequences, root)

    test_split = root / "splits" / "night_test_split.txt"
    test = NuScenesSequences(root, split="test")
    (root / "test" / "gt" / "tokA.npy").write_bytes(b"corrupt")
    _raises("tokA.npy: not a readable .npy file", test.__getitem__, 0)
    os.remove(root / "test" / "gt" / "tokA.npy")
    _raises(f"{test_split}: 1 of 2 entries name a missing image or ground truth: line 2: "
            f"{root / 'test' / 'gt' / 'tokA.npy'}", NuScenesSequences, root, split="test")
    # no splits folder: STEPS's packaged split, whose scenes are not here
    empty = tmp_path / "empty"
    empty.mkdir()
    _raises(f"{SPLIT_DIR / 'nuscenes' / 'night_train_split.txt'}: 44 of 44 entries",
            NuScenesSequences, empty)
    _raises(f"{empty / 'splits' / 'rain_train_split.txt'}: list file does not exist",
            NuScenesSequences, empty, "rain")


# --------------------------------------------------------------------------- list files


def _listed(root: Path) -> Path:
    for i in range(4):
        write_rgb(root / "img" / f"f{i}.png", _frame(str(100 + i)))
    np.savetxt(root / "K.txt", K3)
    np.save(root / "K.npy", NS_K)
    np.save(root / "g1.npy", _depth("1"))
    write_depth(root / "g2.png", _depth("2"))
    lf = root / "train.txt"
    lf.write_text("# t-1 t t+1 K gt\n"
                  "img/f0.png img/f1.png img/f2.png K.txt g1.npy\n\n"
                  f"img/f1.png img/f2.png {root / 'img' / 'f3.png'} K.npy g2.png\n")
    return lf


def test_sequence_list(tmp_path):
    lf = _listed(tmp_path)
    ds = SequenceList(lf)
    assert ds.names == ["img/f1", "img/f2"]
    item = ds[0]
    assert [int(f[0, 0, 2]) for f in item["frames"]] == [_code(s) for s in ("101", "100", "102")]
    np.testing.assert_allclose(item["K"][:3, :3], K3)
    np.testing.assert_array_equal(item["depth"], _depth("1"))
    second = ds[1]
    np.testing.assert_allclose(second["K"], NS_K)
    np.testing.assert_allclose(second["depth"], np.round(_depth("2") * 256) / 256, atol=1e-6)
    assert second["depth"].shape == (H, W)
    small = SequenceList(lf, frame_ids=(-1, 0), size=(20, 12))[1]
    assert small["frames"].shape == (2, 12, 20, 3) and small["depth"].shape == (H, W)
    assert [int(f[0, 0, 2]) for f in small["frames"]] == [_code("101"), _code("102")]
    np.testing.assert_allclose(small["K"][:2], NS_K[:2] / 2)
    epe = carla_epe(lf, tmp_path)
    assert isinstance(epe, SequenceList) and len(pickle.loads(pickle.dumps(epe))) == 2
    assert open_sequences("list", tmp_path, "train").names == ds.names


def test_sequence_list_errors(tmp_path):
    lf = _listed(tmp_path)
    text = lf.read_text()
    lf.write_text(text + "img/f0.png img/f1.png K.txt\n")
    _raises(f"{lf}: 1 line(s) are not '<frame t-1> <frame t> <frame t+1> <K file> [<gt file>]': "
            "line 5: 3 fields", SequenceList, lf)
    lf.write_text(text + "img/f0.png img/f1.png img/f2.png K.txt\n")
    _raises(f"{lf}: line 5 has 4 fields but line 2 has ground-truth field", SequenceList, lf)
    lf.write_text(text.replace("g1.npy", "g9.npy"))
    _raises(f"{lf}: 1 of 2 entries name a missing file: line 2: {tmp_path / 'g9.npy'}",
            SequenceList, lf)
    lf.write_text(text.replace("g1.npy", "g1.exr"))
    _raises(f"{lf}: line 2: ground truth must be .npy or .png", SequenceList, lf)
    lf.write_text(text)
    (tmp_path / "K.txt").write_text("1 2\n3 4\n")
    _raises(f"{tmp_path / 'K.txt'}: intrinsics must be 3x3 or 4x4, got shape (2, 2)",
            SequenceList, lf)
    np.savetxt(tmp_path / "K.txt", K3)
    ds = SequenceList(lf)
    (tmp_path / "g2.png").write_bytes((tmp_path / "g2.png").read_bytes()[:40])
    _raises("g2.png: not a readable PNG", ds.__getitem__, 1)
    with pytest.raises(ValueError, match="-1, 0, 1"):
        SequenceList(lf, frame_ids=(0, 2))


# --------------------------------------------------------------------------- open_sequences


def test_open_sequences(tmp_path):
    folder = _robotcar(tmp_path)
    kw = {"crop": (32, 16), "size": (16, 8)}
    assert open_sequences("robotcar", tmp_path, "train", package="pkg", **kw).names == [
        "1001", "1002", "2001"]
    assert open_sequences("robotcar", folder, "test", **kw).names == ["1001", "2001"]
    with pytest.raises(ValueError, match="package="):
        open_sequences("robotcar", tmp_path, "train")
    with pytest.raises(ValueError, match="unknown video dataset"):
        open_sequences("kitti", tmp_path, "train")
