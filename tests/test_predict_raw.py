"""``python -m ldc_jax.predict`` from raw sensors and over folders: a Velodyne sweep built with
known geometry lands at its pixels with its depths and predicts what its projected PNG
predicts; folders skip unusable frames with a warning each and a summary; every unusable
input is one line naming the file, with nothing written. In process: ``predict.main``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ldc_jax.data import image_io
from ldc_jax.data.lidar import sparse_from_velodyne
from ldc_jax.predict import main
from tests.conftest import save_tiny_ldcnet
from tests.kitti_calibration import (
    BEHIND,
    OCCLUDED,
    OUTSIDE,
    POINTS,
    H,
    W,
    random_pixels,
    write_calibration,
    write_rgb,
    write_sweep,
)

PROG = "python -m ldc_jax.predict"

@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """A tiny random LDCNet (bc=2), its output raised so that the depth is mostly positive."""
    return save_tiny_ldcnet(tmp_path_factory.mktemp("ckpt") / "model")


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """One frame: rgb.png, sweep.bin (hand-placed, occluded, outside and behind points and 150
    random ones) and the calibration files."""
    root = tmp_path_factory.mktemp("scene")
    write_rgb(root / "rgb.png", 0)
    write_sweep(root / "sweep.bin", [*POINTS, OCCLUDED, *OUTSIDE, *random_pixels(0, 150)], [BEHIND])
    write_calibration(root)
    return root


def raw_png(path: Path) -> np.ndarray:
    """The stored uint16 values of a depth PNG, (H, W)."""
    return np.round(image_io.read_depth(path)[..., 0] * image_io.KITTI_DEPTH_SCALE).astype(np.int64)


def test_each_point_lands_at_its_pixel_with_its_depth(scene):
    sparse = sparse_from_velodyne(scene / "sweep.bin", scene / "calib_cam_to_cam.txt", scene / "calib_velo_to_cam.txt",
                                  H, W)
    assert sparse.shape == (H, W, 1) and sparse.dtype == np.float32
    expected = np.zeros((H, W), np.float32)
    for u, v, d in [*random_pixels(0, 150), *POINTS]:  # the occluded point is behind (5, 30, 7.25)
        expected[v, u] = d
    assert sparse[0, 0, 0] == pytest.approx(2.0, rel=1e-5) and sparse[39, 69, 0] == pytest.approx(12.5, rel=1e-5)
    assert sparse[30, 5, 0] == pytest.approx(7.25, rel=1e-5) and sparse[10, 50, 0] == pytest.approx(80.0, rel=1e-5)
    np.testing.assert_array_equal(sparse[..., 0] > 0, expected > 0)  # outside and behind points are dropped
    np.testing.assert_allclose(sparse[..., 0], expected, rtol=2e-6)  # float32 coordinates in the .bin


def test_the_sweep_predicts_what_its_projected_png_predicts(ckpt, scene, tmp_path, capsys):
    common = ["--checkpoint", str(ckpt), "--image", str(scene / "rgb.png")]
    velo = ["--velodyne", str(scene / "sweep.bin"), "--calib-cam-to-cam", str(scene / "calib_cam_to_cam.txt"),
            "--calib-velo-to-cam", str(scene / "calib_velo_to_cam.txt")]
    assert main([*common, *velo, "--output", str(tmp_path / "from_sweep.png"),
                 "--save-sparse", str(tmp_path / "saved_sparse.png")]) == 0
    sparse = sparse_from_velodyne(scene / "sweep.bin", scene / "calib_cam_to_cam.txt", scene / "calib_velo_to_cam.txt",
                                  H, W)
    image_io.write_depth(tmp_path / "sparse.png", sparse)
    np.testing.assert_array_equal(raw_png(tmp_path / "saved_sparse.png"), raw_png(tmp_path / "sparse.png"))
    assert main([*common, "--sparse", str(tmp_path / "sparse.png"), "--output", str(tmp_path / "from_png.png")]) == 0
    a, b = raw_png(tmp_path / "from_sweep.png"), raw_png(tmp_path / "from_png.png")
    assert a.shape == (H, W) and float((a > 0).mean()) > 0.5  # most depths are not clamped away
    # The PNG holds the sweep's depths rounded to 1/256 m; the predictions differ by at most one step.
    assert np.abs(a - b).max() <= 1
    # ... where the sparse input matters: without it the prediction is another.
    image_io.write_depth(tmp_path / "empty.png", np.zeros((H, W)))
    assert main([*common, "--sparse", str(tmp_path / "empty.png"), "--output", str(tmp_path / "from_empty.png")]) == 0
    assert np.abs(raw_png(tmp_path / "from_empty.png") - a).max() > 256  # metres apart
    assert capsys.readouterr().err == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.png", "from_empty.png", "from_png.png",
                                                          "from_sweep.png", "saved_sparse.png", "sparse.png"]
    # (no temporary file is left)


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith(f"{PROG}: warning:")]


def test_a_folder_of_sweeps_skips_the_missing_and_the_truncated(ckpt, scene, tmp_path, capsys):
    images, velo = tmp_path / "image", tmp_path / "velodyne"
    images.mkdir()
    velo.mkdir()
    for i, stem in enumerate(["a", "b", "c"]):
        write_rgb(images / f"{stem}.png", i)
    (velo / "a.bin").write_bytes((scene / "sweep.bin").read_bytes())  # b.bin is missing
    (velo / "c.bin").write_bytes((scene / "sweep.bin").read_bytes()[:-6])  # truncated mid-point
    out = tmp_path / "out"
    status = main(["--checkpoint", str(ckpt), "--images", str(images), "--velodyne", str(velo),
                   "--calib-cam-to-cam", str(scene / "calib_cam_to_cam.txt"),
                   "--calib-velo-to-cam", str(scene / "calib_velo_to_cam.txt"), "--output", str(out),
                   "--color", str(tmp_path / "color"), "--save-sparse", str(tmp_path / "sparse"), "--batch-size", "2"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == ["a.png"]
    assert sorted(p.name for p in (tmp_path / "color").iterdir()) == ["a.png"]
    assert sorted(p.name for p in (tmp_path / "sparse").iterdir()) == ["a.png"]
    warnings = _warnings(captured.err)
    assert len(warnings) == 2 and len(captured.err.strip().splitlines()) == 2, captured.err
    assert str(velo / "b.bin") in warnings[0] and "does not exist" in warnings[0], warnings
    assert str(velo / "c.bin") in warnings[1] and "not a multiple of 4" in warnings[1], warnings
    assert captured.out.strip().splitlines()[-1].startswith(f"written 1, skipped 2 of 3 frames in {out}"), captured.out
    # Frame a is frame 0 of the single-frame test: batched (padded to 2) it predicts the same, to a 1/256 m step.
    assert main(["--checkpoint", str(ckpt), "--image", str(images / "a.png"), "--velodyne", str(velo / "a.bin"),
                 "--calib-cam-to-cam", str(scene / "calib_cam_to_cam.txt"),
                 "--calib-velo-to-cam", str(scene / "calib_velo_to_cam.txt"), "--output", str(tmp_path / "a.png")]) == 0
    assert np.abs(raw_png(out / "a.png") - raw_png(tmp_path / "a.png")).max() <= 1


def test_kitti_submission_names_each_prediction_as_its_image(ckpt, tmp_path, capsys):
    images, sparse_dir, out = tmp_path / "image", tmp_path / "velodyne_raw", tmp_path / "submission"
    images.mkdir()
    sparse_dir.mkdir()
    sizes = {"0000000000": (H, W), "0000000001": (H, W), "0000000002": (24, 36)}  # two sizes: two groups
    for i, (stem, (h, w)) in enumerate(sizes.items()):
        write_rgb(images / f"{stem}.png", i, h, w)
        sparse = np.zeros((h, w))
        for u, v, d in random_pixels(i, 60, h, w):
            sparse[v, u] = d
        image_io.write_depth(sparse_dir / f"{stem}.png", sparse)
    whole = (sparse_dir / "0000000001.png").read_bytes()
    (sparse_dir / "0000000001.png").write_bytes(whole[: len(whole) // 2])  # a truncated PNG
    status = main(["--checkpoint", str(ckpt), "--images", str(images), "--sparse", str(sparse_dir),
                   "--output", str(out), "--kitti-submission", "--batch-size", "2"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == ["0000000000.png", "0000000002.png"]  # the images' own names
    for stem, (h, w) in sizes.items():
        if stem != "0000000001":
            raw = image_io.read_depth(out / f"{stem}.png")
            assert raw.shape == (h, w, 1)
    warnings = _warnings(captured.err)
    assert len(warnings) == 2, captured.err
    assert str(sparse_dir / "0000000001.png") in warnings[0] and "truncated" in warnings[0], warnings
    assert "incomplete" in warnings[1] and "1 of 3" in warnings[1], warnings
    assert "written 2, skipped 1 of 3 frames" in captured.out, captured.out


def test_val_selection_cropped_names_pair_image_and_velodyne_raw(ckpt, tmp_path, capsys):
    images, sparse_dir, out = tmp_path / "image", tmp_path / "velodyne_raw", tmp_path / "pred"
    images.mkdir()
    sparse_dir.mkdir()
    stems = [f"2011_09_26_drive_0002_sync_image_000000000{f}_image_0{c}" for f, c in ((5, 2), (6, 3))]
    for i, stem in enumerate(stems):
        write_rgb(images / f"{stem}.png", i)
        sparse = np.zeros((H, W))
        for u, v, d in random_pixels(i, 60):
            sparse[v, u] = d
        image_io.write_depth(sparse_dir / f"{stem.replace('_image_', '_velodyne_raw_', 1)}.png", sparse)
    assert main(["--checkpoint", str(ckpt), "--images", str(images), "--sparse", str(sparse_dir),
                 "--output", str(out)]) == 0
    captured = capsys.readouterr()
    assert _warnings(captured.err) == [] and "written 2, skipped 0 of 2 frames" in captured.out, captured
    assert sorted(p.stem for p in out.iterdir()) == stems


def test_no_frame_written_is_exit_2(ckpt, tmp_path, capsys):
    images, sparse_dir = tmp_path / "image", tmp_path / "sparse"
    images.mkdir()
    sparse_dir.mkdir()
    write_rgb(images / "x.png", 0)  # x.png has no sparse map
    assert main(["--checkpoint", str(ckpt), "--images", str(images), "--sparse", str(sparse_dir),
                 "--output", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert str(sparse_dir / "x.png") in captured.err and "written 0, skipped 1 of 1" in captured.out
    assert captured.err.strip().splitlines()[-1] == f"{PROG}: error: no frame of {images} could be predicted"
    assert not list((tmp_path / "out").glob("*"))


BAD_INPUTS = ["truncated .bin", "no P_rect_02", "no R_rect_00", "no R", "no T", "no point in the image",
              "image and sparse of different sizes"]


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_is_one_line_naming_the_file_and_nothing_is_written(case, ckpt, scene, tmp_path, capsys):
    sweep, rgb = tmp_path / "sweep.bin", scene / "rgb.png"
    c2c, v2c = write_calibration(tmp_path, drop=case[3:] if case.startswith("no ") and "point" not in case else "")
    sweep.write_bytes((scene / "sweep.bin").read_bytes())
    named = {"no P_rect_02": c2c, "no R_rect_00": c2c, "no R": v2c, "no T": v2c}.get(case, sweep)
    if case == "truncated .bin":
        sweep.write_bytes(sweep.read_bytes()[:-4])
    elif case == "no point in the image":
        write_sweep(sweep, [(u + 200, v, d) for u, v, d in POINTS], [BEHIND])  # all right of the image or behind
    if case == "image and sparse of different sizes":
        named = tmp_path / "sparse.png"
        image_io.write_depth(named, np.ones((H, W + 1)))
        source = ["--sparse", str(named)]
    else:
        source = ["--velodyne", str(sweep), "--calib-cam-to-cam", str(c2c), "--calib-velo-to-cam", str(v2c)]
    out = tmp_path / "out" / "dense.png"
    status = main(["--checkpoint", str(ckpt), "--image", str(rgb), *source, "--output", str(out),
                   "--save-sparse" if "--velodyne" in source else "--color", str(tmp_path / "out" / "extra.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert err[0].startswith(f"{PROG}: error: {named}: "), err
    key = case[3:] if case.startswith("no ") and "point" not in case else None
    if key:
        assert f"no {key} entry" in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("extra", "message"), [
    ([], "give exactly one of --sparse and --velodyne"),
    (["--sparse", "s.png", "--velodyne", "v.bin"], "give exactly one of --sparse and --velodyne"),
    (["--velodyne", "v.bin"], "--velodyne needs --calib-cam-to-cam and --calib-velo-to-cam"),
    (["--sparse", "s.png", "--calib-velo-to-cam", "c.txt"], "--calib-velo-to-cam only goes with --velodyne"),
    (["--sparse", "s.png", "--save-sparse", "x.png"],
     "--save-sparse only goes with --velodyne (with --sparse the map is the input)"),
    (["--sparse", "s.png", "--kitti-submission"], "--kitti-submission goes with --images (a folder of frames)"),
])
def test_inconsistent_flags_are_one_line(extra, message, tmp_path, capsys):
    status = main(["--checkpoint", str(tmp_path), "--image", "rgb.png", *extra, "--output", str(tmp_path / "o.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and err == [f"{PROG}: error: {message}"], err


def test_the_output_folder_may_not_be_an_input_folder(ckpt, tmp_path, capsys):
    images = tmp_path / "image"
    images.mkdir()
    write_rgb(images / "x.png", 0)
    before = (images / "x.png").read_bytes()
    status = main(["--checkpoint", str(ckpt), "--images", str(images), "--sparse", str(images), "--output", str(images),
                   "--kitti-submission"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "would be overwritten" in err[0], err
    assert (images / "x.png").read_bytes() == before
