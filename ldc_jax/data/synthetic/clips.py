"""Clips for self-supervised depth estimation: consecutive views of one street along a
smooth ego trajectory, each rendered by night and by day, with exact depth, the
intrinsics and every frame's pose.

The trajectory (``Trajectory``) moves the camera forward 0.3-1.5 m a frame, turning
slowly (a yaw of up to 2 degrees, changing by up to 0.4 degrees a frame), bouncing
vertically by up to 2 cm and pitching by up to 1 degree (a tilt of up to 0.5 degrees and
an oscillation of up to 0.5 degrees over 8-20 frames), with no roll. The ray caster needs
a separable ray bundle, which a pitch breaks, so a pitched frame is rendered level on a
larger canvas and resampled through the rotation (``pitch.PitchWarp``).
Cars move along their lanes in about half the clips (traffic); cars in the ego
car's corridor always keep up with it, so the camera never drives into one.

Poses are camera-to-world 4x4 matrices in the camera convention of the package (x
right, y down, z forward, metres); the world is the layout's frame, in which frame 0's
camera sits at the origin (up to the bounce). ``relative_pose(poses, i, j)`` maps points
of camera i into camera j. The exposure of a clip is locked to its first frame's, so
that the brightness of a surface stays the same along the clip (auto-exposure would
scale every frame differently).

Deterministic per (seed, split, clip, frame): the layout, the trajectory and the
traffic come from ``np.random.default_rng([seed, split_id, clip, 7])``, the pitch from
``[seed, split_id, clip, 7, 0]``, frame f's sensor noise from
``[seed, split_id, clip, 7, 1 + f]``; the 4-element seeds never meet the 3-element ones of
the depth-completion samples. A clip rendered with more frames starts
with the same frames.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.pitch import PitchWarp, pitch_rotation
from ldc_jax.data.synthetic.raycast import _cast
from ldc_jax.data.synthetic.samples import _split_id
from ldc_jax.data.synthetic.scene import _layout, _Scene
from ldc_jax.data.synthetic.sensor import _posed_camera_rays
from ldc_jax.data.synthetic.shading import _shade

_CLIP_STREAM = 7
_CORRIDOR = 2.0  # m: cars whose centre is this close to the ego path keep up with it


@dataclass(frozen=True)
class Trajectory:
    """A smooth ego path: ``speed`` m per frame along the heading ``yaw0 + yaw_rate * t``
    (radians; positive turns +z towards +x), a vertical bounce of ``bob`` m with period
    ``bob_period`` frames, and the pitch ``pitch0 + pitch_amp * sin(2 pi t / pitch_period
    + pitch_phase)`` (radians; positive lifts +z towards -y)."""

    speed: float
    yaw0: float
    yaw_rate: float
    bob: float
    bob_period: float
    bob_phase: float
    pitch0: float = 0.0
    pitch_amp: float = 0.0
    pitch_period: float = 1.0
    pitch_phase: float = 0.0

    @classmethod
    def draw(cls, rng: np.random.Generator, pitch_rng: np.random.Generator | None = None) -> "Trajectory":
        """A path from ``rng``, its pitch from ``pitch_rng`` (none without it)."""
        pitch = {}
        if pitch_rng is not None:
            pitch = dict(pitch0=math.radians(pitch_rng.uniform(-0.5, 0.5)),
                         pitch_amp=math.radians(pitch_rng.uniform(0.0, 0.5)),
                         pitch_period=float(pitch_rng.uniform(8, 20)),
                         pitch_phase=float(pitch_rng.uniform(0, 2 * math.pi)))
        return cls(speed=float(rng.uniform(0.3, 1.5)), yaw0=math.radians(rng.uniform(-2, 2)),
                   yaw_rate=math.radians(rng.uniform(-0.4, 0.4)), bob=float(rng.uniform(0, 0.02)),
                   bob_period=float(rng.uniform(4, 9)), bob_phase=float(rng.uniform(0, 2 * math.pi)), **pitch)

    def yaw(self, t: int) -> float:
        return self.yaw0 + self.yaw_rate * t

    def pitch(self, t: int) -> float:
        return self.pitch0 + self.pitch_amp * math.sin(2 * math.pi * t / self.pitch_period + self.pitch_phase)

    def origin(self, t: int) -> np.ndarray:
        """The camera centre at frame t (world, m)."""
        steps = np.arange(t)
        headings = self.yaw0 + self.yaw_rate * steps
        x = self.speed * float(np.sin(headings).sum())
        z = self.speed * float(np.cos(headings).sum())
        y = self.bob * (math.sin(2 * math.pi * t / self.bob_period + self.bob_phase)
                        - math.sin(self.bob_phase))
        return np.array([x, y, z])

    def pose(self, t: int) -> np.ndarray:
        """Camera-to-world 4x4 of frame t: the heading's turn, then the pitch."""
        c, s = math.cos(self.yaw(t)), math.sin(self.yaw(t))
        m = np.eye(4)
        m[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ pitch_rotation(self.pitch(t))
        m[:3, 3] = self.origin(t)
        return m


def relative_pose(poses: np.ndarray, i: int, j: int) -> np.ndarray:
    """The 4x4 mapping points of camera i into camera j: ``inv(poses[j]) @ poses[i]``."""
    return np.linalg.inv(poses[j]) @ poses[i]


def _car_speeds(rng: np.random.Generator, sc: _Scene, ego_speed: float) -> tuple[np.ndarray, bool]:
    """Each car group's speed along +z (m per frame) and whether the clip has traffic."""
    n = len(sc.group_lane)
    traffic = bool(rng.random() < 0.5)
    draws = rng.uniform(0.0, 1.0, (n, 2))  # drawn for every group, used or not: stable streams
    speed = np.zeros(n)
    for g in range(1, n):
        xs = sc.boxes[sc.box_group == g][:, [0, 3]]
        centre = float(xs.mean()) if xs.size else math.inf
        lane = sc.group_lane[g]
        if lane == 1 and abs(centre) < _CORRIDOR:
            speed[g] = ego_speed * (0.95 + 0.3 * draws[g, 0])
        elif traffic and lane == 1:
            speed[g] = ego_speed * (0.6 + 0.7 * draws[g, 0])
        elif traffic and lane == -1:
            speed[g] = -(0.4 + 1.1 * draws[g, 1])
    return speed, traffic


def _scene_at(sc: _Scene, shift: np.ndarray, pose: np.ndarray, ego_local: np.ndarray | None,
              ego_axis: np.ndarray | None) -> _Scene:
    """The layout at one frame: cars shifted along z by ``shift`` (per group, m), the ego
    headlight carried by the camera ``pose``."""
    out = copy.copy(sc)
    out.boxes = sc.boxes.copy()
    out.boxes[:, 2] += shift[sc.box_group]
    out.boxes[:, 5] += shift[sc.box_group]
    out.light_pos = sc.light_pos.copy()
    out.light_pos[:, 2] += shift[sc.light_group]
    out.glare_pos = sc.glare_pos.copy()
    out.glare_pos[:, 2] += shift[sc.glare_group]
    if ego_local is not None:
        out.light_axis = sc.light_axis.copy()
        out.light_pos[sc.ego_light] = pose[:3, :3] @ ego_local + pose[:3, 3]
        out.light_axis[sc.ego_light] = pose[:3, :3] @ ego_axis
    return out


@dataclass
class SyntheticClip:
    """One clip of F frames."""

    night: np.ndarray   # uint8 (F, H, W, 3)
    day: np.ndarray     # uint8 (F, H, W, 3)
    depth: np.ndarray   # float32 (F, H, W) metres, capped at the far plane (sky included)
    K: np.ndarray       # float64 (3, 3)
    poses: np.ndarray   # float64 (F, 4, 4) camera-to-world
    material: np.ndarray  # uint8 (F, H, W) material per pixel (SKY, ROAD, ...)
    traffic: bool       # the clip's cars move
    name: str


def clip_name(clip: int, seed: int, split: str) -> str:
    return f"clip_s{seed}_{split}_{clip:05d}"


def render_clip(clip: int, seed: int = 0, split: str = "train", frames: int = 3,
                config: SyntheticNightConfig | None = None) -> SyntheticClip:
    """Render frames 0..frames-1 of clip ``clip`` of (``seed``, ``split``)."""
    cfg = config or SyntheticNightConfig()
    clip, seed, frames = int(clip), int(seed), int(frames)
    if clip < 0 or seed < 0:
        raise ValueError(f"clip and seed must be non-negative, got {clip}, {seed}")
    if frames < 1:
        raise ValueError(f"a clip needs at least one frame, got {frames}")
    key = [seed, _split_id(split), clip, _CLIP_STREAM]
    rng = np.random.default_rng(key)
    sc = _layout(rng, cfg)
    traj = Trajectory.draw(rng, np.random.default_rng(key + [0]))
    speeds, traffic = _car_speeds(rng, sc, traj.speed)
    ego_local = ego_axis = None
    if sc.ego_light >= 0:
        ego_local = sc.light_pos[sc.ego_light].copy()
        ego_axis = sc.light_axis[sc.ego_light].copy()
    H, W = cfg.height, cfg.width
    night = np.empty((frames, H, W, 3), np.uint8)
    day = np.empty_like(night)
    depth = np.empty((frames, H, W), np.float32)
    material = np.empty((frames, H, W), np.uint8)
    poses = np.stack([traj.pose(t) for t in range(frames)])
    exposure = None
    for t in range(frames):
        frng = np.random.default_rng(key + [1 + t])
        scene = _scene_at(sc, speeds * t, poses[t], ego_local, ego_axis)
        warp = PitchWarp(cfg, traj.pitch(t))
        cam = _posed_camera_rays(warp.canvas, poses[t][:3, 3], traj.yaw(t))
        s, pid, face = _cast(cam, scene)
        night[t], day[t], material[t], _, used = _shade(frng, warp.canvas, scene, cam, s, pid, face,
                                                         exposure, warp=warp)
        exposure = exposure or used
        depth[t] = np.minimum(warp.depth(s, pid, face), np.float32(cfg.max_range))
    return SyntheticClip(night=night, day=day, depth=depth, K=cfg.intrinsics(), poses=poses,
                         material=material, traffic=traffic, name=clip_name(clip, seed, split))
