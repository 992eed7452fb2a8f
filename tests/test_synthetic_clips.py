"""Synthetic clips for depth estimation: depth, intrinsics and poses agree (reprojection),
the trajectory and the traffic are as documented, clips are deterministic, and the
RobotCar-layout writer round-trips through the sequence reader."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from ldc_jax.data.synthetic import CAR, GLASS, SKY, TYRE, SyntheticNightConfig, main
from ldc_jax.data.synthetic.clip_dataset import (
    DAY_PACKAGE,
    NIGHT_PACKAGE,
    SyntheticClipSource,
    write_clips,
)
from ldc_jax.data.synthetic.clips import relative_pose, render_clip
from ldc_jax.data.synthetic.pitch import PitchWarp

CFG = SyntheticNightConfig(height=96, width=176)
MOVING = [CAR, GLASS, TYRE]


def _reproject(clip, i: int, j: int, pose: np.ndarray | None = None):
    """Warp frame j's day image and depth into frame i with i's depth and the pose i -> j,
    written out point by point (back-project, transform, project), and cv2.remap."""
    K = clip.K
    H, W = clip.depth.shape[1:]
    T = relative_pose(clip.poses, i, j) if pose is None else pose
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = clip.depth[i].astype(np.float64)
    X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    Y = X @ T[:3, :3].T + T[:3, 3]
    up = (K[0, 0] * Y[..., 0] / Y[..., 2] + K[0, 2]).astype(np.float32)
    vp = (K[1, 1] * Y[..., 1] / Y[..., 2] + K[1, 2]).astype(np.float32)
    day_j = cv2.remap(clip.day[j].astype(np.float32) / 255, up, vp, cv2.INTER_LINEAR)
    depth_j = cv2.remap(clip.depth[j], up, vp, cv2.INTER_LINEAR)
    inside = (z < CFG.max_range) & (up > 1) & (up < W - 2) & (vp > 1) & (vp < H - 2)
    inside &= clip.material[i] != SKY
    photo = np.abs(day_j - clip.day[i].astype(np.float32) / 255).mean(-1)
    rel = np.abs(depth_j - Y[..., 2]) / Y[..., 2]
    return photo, rel, inside


@pytest.mark.parametrize("clip_index", [0, 1, 2])
def test_reprojection_with_true_depth_and_pose(clip_index):
    clip = render_clip(clip_index, seed=4, split="train", frames=3, config=CFG)
    static = ~np.isin(clip.material, MOVING)
    for i, j in ((1, 2), (1, 0), (0, 2)):
        photo, rel, inside = _reproject(clip, i, j)
        m = inside & static[i]
        assert m.mean() > 0.3
        # Geometry: frame i's depth, moved by the pose, is frame j's depth where it lands.
        assert np.median(rel[m]) < 1e-3
        visible = m & (rel < 0.01)  # not occluded in frame j
        # Photometry of the day render (Lambert, world-anchored textures, locked exposure):
        # the median is at the 8-bit quantisation step; point sampling aliases textures at
        # their edges, which the mean sees.
        assert np.median(photo[visible]) < 1.5 / 255
        assert np.mean(photo[visible]) < 0.025


def test_trajectory_forward_smooth_with_small_pitch_and_no_roll():
    pitches = []
    for c in range(12):
        clip = render_clip(c, seed=2, split="test", frames=4, config=SyntheticNightConfig(
            height=16, width=24))
        steps = np.linalg.norm(np.diff(clip.poses[:, :3, 3], axis=0), axis=1)
        assert np.all((steps > 0.3 - 1e-3) & (steps < 1.5 + 0.05)), steps
        R = clip.poses[:, :3, :3]
        np.testing.assert_allclose(R[:, 1, 0], 0.0, atol=1e-12)  # the camera's x axis stays level: no roll
        yaw = np.degrees(np.arctan2(R[:, 0, 2], R[:, 2, 2]))
        assert np.all(np.abs(yaw) < 2 + 3 * 0.4 + 1e-6)
        assert np.all(np.abs(np.diff(yaw)) <= 0.4 + 1e-6)
        pitch = np.degrees(np.arcsin(-R[:, 1, 2]))  # positive: the forward axis lifted (y points down)
        assert np.all(np.abs(pitch) <= 1.0 + 1e-9)
        assert np.all(np.abs(np.diff(pitch)) <= 0.5 * 2 * np.pi / 8 + 1e-9)
        pitches.append(pitch)
        assert np.abs(clip.poses[:, 1, 3]).max() < 0.04  # the bounce: centimetres
        np.testing.assert_allclose(clip.poses[:, 3], [[0, 0, 0, 1]] * 4)
    pitches = np.concatenate(pitches)
    assert np.abs(pitches).max() > 0.4 and np.abs(np.diff(pitches)).max() > 0.05  # pitched, and it changes


def test_a_pitched_frame_sees_the_road_plane_where_its_pose_says():
    cfg = SyntheticNightConfig(height=48, width=88, empty=True)  # the bare road: depth is analytic
    clip = render_clip(0, seed=2, split="test", frames=3, config=cfg)
    K = clip.K
    v, u = np.mgrid[0:cfg.height, 0:cfg.width].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    for t in range(3):
        down = rays @ clip.poses[t, :3, :3].T  # world directions of the pixels' rays
        with np.errstate(divide="ignore"):
            z = (cfg.camera_height - clip.poses[t, 1, 3]) / down[..., 1]  # ray parameter = camera depth
        road = (z > 0) & (z < 0.9 * cfg.max_range)
        assert road.mean() > 0.3
        np.testing.assert_allclose(clip.depth[t][road], z[road], rtol=2e-5)
        assert np.all(clip.material[t][z < 0] == SKY)


def test_a_level_warp_is_a_crop():
    cfg = SyntheticNightConfig(height=24, width=40)
    warp = PitchWarp(cfg, 0.0)
    rng = np.random.default_rng(0)
    x = rng.random((3, warp.canvas.height, warp.canvas.width), dtype=np.float32)
    top, left = round(warp.canvas.cy - cfg.principal_point[1]), round(warp.canvas.cx - cfg.principal_point[0])
    crop = (slice(top, top + cfg.height), slice(left, left + cfg.width))
    np.testing.assert_array_equal(warp.linear(x), x[(slice(None), *crop)])
    np.testing.assert_array_equal(warp.nearest(x[0]), x[0][crop])
    ids = np.ones(x.shape[1:], np.int32)
    np.testing.assert_allclose(warp.depth(x[0] + 1, ids, ids), x[0][crop] + 1, rtol=1e-6)


def test_some_clips_have_moving_cars_that_break_the_static_warp():
    moved = 0
    for c in range(8):
        clip = render_clip(c, seed=5, split="train", frames=2, config=CFG)
        if not clip.traffic:
            continue
        _, rel, inside = _reproject(clip, 0, 1)
        cars = inside & np.isin(clip.material[0], MOVING)
        if cars.sum() > 20 and np.median(rel[cars]) > 0.01:
            moved += 1
    assert moved >= 1


def test_clips_are_deterministic_per_frame():
    a = render_clip(3, seed=1, split="train", frames=2, config=CFG)
    b = render_clip(3, seed=1, split="train", frames=4, config=CFG)
    for key in ("night", "day", "depth", "poses"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key)[:2])
    c = render_clip(4, seed=1, split="train", frames=2, config=CFG)
    d = render_clip(3, seed=1, split="test", frames=2, config=CFG)
    assert not np.array_equal(a.night, c.night) and not np.array_equal(a.night, d.night)
    assert a.depth.dtype == np.float32 and a.depth.max() <= CFG.max_range
    assert np.all(a.depth[a.material == SKY] == CFG.max_range)  # capped at the far plane


def test_source_items_follow_frame_ids():
    src = SyntheticClipSource(3, seed=0, split="val", frame_ids=(0, -1, 1), config=CFG)
    item = src[1]
    clip = render_clip(1, seed=0, split="val", frames=3, config=CFG)
    assert item["frames"].shape == (3, 96, 176, 3) and item["pose"].shape == (3, 4, 4)
    np.testing.assert_array_equal(item["frames"], clip.night[[1, 0, 2]])
    np.testing.assert_array_equal(item["pose"], clip.poses[[1, 0, 2]])
    np.testing.assert_array_equal(item["depth"], clip.depth[1])
    np.testing.assert_allclose(item["K"][:3, :3], CFG.intrinsics(), rtol=1e-6)
    day = SyntheticClipSource(3, seed=0, split="val", frame_ids=(0, 1), view="day", config=CFG)
    np.testing.assert_array_equal(day[1]["frames"], clip.day[[0, 1]])
    assert src[-1]["name"] == src[2]["name"] != item["name"]
    with pytest.raises(IndexError):
        src[3]
    with pytest.raises(ValueError, match="frame_ids"):
        SyntheticClipSource(3, frame_ids=(-1, 1))


def test_cli_writes_the_robotcar_layout(tmp_path, capsys):
    assert main(["--task", "estimation", "--out", str(tmp_path), "--clips", "2", "--frames", "3",
                 "--split", "test", "--seed", "3", "--height", "32", "--width", "48"]) == 0
    night, day = tmp_path / NIGHT_PACKAGE, tmp_path / DAY_PACKAGE
    lines = (night / "test_split.txt").read_text().splitlines()
    body = [ln for ln in lines if not ln.startswith("#")]
    assert len(body) == 2 * 3 + 1 and body[3].startswith("-----")
    assert (day / "test_split.txt").read_text() == (night / "test_split.txt").read_text()
    clip = render_clip(1, seed=3, split="test", frames=3,
                       config=SyntheticNightConfig(height=32, width=48))
    stamp = body[4 + 2]
    assert stamp.endswith("_002")
    np.testing.assert_array_equal(cv2.imread(str(night / "rgb" / f"{stamp}.png"))[..., ::-1],
                                  clip.night[2])
    np.testing.assert_array_equal(cv2.imread(str(day / "rgb" / f"{stamp}.png"))[..., ::-1],
                                  clip.day[2])
    np.testing.assert_array_equal(np.load(night / "depth" / f"{stamp}.npy"), clip.depth[2])
    np.testing.assert_array_equal(np.load(day / "pose" / f"{stamp}.npy"), clip.poses[2])
    np.testing.assert_array_equal(np.load(night / "intrinsic.npy"), clip.K)
    assert json.loads((tmp_path / "synthetic-test.json").read_text())["frames"] == 3
    assert (tmp_path / "preview-test.png").is_file()
    assert not list(tmp_path.rglob("*.tmp*"))


def test_cli_task_flags(tmp_path, capsys):
    assert main(["--task", "estimation", "--out", str(tmp_path), "--num", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--clips" in err
    assert main(["--out", str(tmp_path), "--clips", "2"]) == 2
    assert "--num" in capsys.readouterr().err


def test_write_clips_rejects_bad_counts(tmp_path):
    with pytest.raises(ValueError, match="frames"):
        write_clips(tmp_path, 1, 0, config=CFG)
