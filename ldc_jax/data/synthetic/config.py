"""Settings of the synthetic night scenes: ``SyntheticNightConfig`` holds the camera,
LiDAR, ground-truth and sensor parameters and derives the fields left ``None`` from the
image size (scaled from the 320x576 reference), so every size keeps the field of view
and the point densities.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SyntheticNightConfig:
    """Camera, LiDAR, ground truth and sensor settings of the synthetic scenes.

    The fields left ``None`` are derived from the image size, scaled from the
    320x576 reference (focal 440 px, 64 beams every 0.32 deg, ground truth 128
    virtual beams every 0.22 deg), so any size keeps that field of view and
    about the same sparse (~5.5 %) and ground-truth (~16 %) densities; they
    are resolved at construction. ``cx`` / ``cy`` default to ``width / 2`` /
    ``height / 2``. ``lidar_offset`` is the LiDAR origin in camera coordinates
    (x right, y down, z forward, m). ``empty`` renders the bare road (no
    sidewalks, buildings, cars, poles or trees): the analytic-depth check of
    the tests. ``darkness`` dims every light of the night rendering (lamps, headlights,
    windows, sky glow, ambient) by ``2 ** -darkness`` before the camera's partial
    auto-exposure, which wins back 70 % of it (in log): with exposure time up to the
    renderer's unit exposure, beyond it with gain, so a night dark enough to need gain is
    also a noisier one. 0 gives the default nights, 1-3 darker ones (CARLA-Night-DC is darker
    than RobotCar-Night-DC). The random draws are the same at every darkness, so the layouts
    and depths are too. ``shadow_dropout`` drops that share of the LiDAR returns whose pixel
    lies in shadow in the night image (its luma, box-blurred over 5 x 5 pixels, below
    ``shadow_luma``), so that there the depth cues are in the image alone, dim until it is
    enhanced (the hard split; 0: none). It is a test of the image branch, not a LiDAR model: a
    real LiDAR sees as well in the dark. Its draws come from a stream of their own, so the
    image and the other returns stay as they are.
    """

    height: int = 320
    width: int = 576
    focal: float | None = None
    cx: float | None = None
    cy: float | None = None
    camera_height: float = 1.6
    lidar_offset: tuple[float, float, float] = (0.0, -0.1, 0.0)
    beams: int | None = None
    elevation_max_deg: float = 2.0
    elevation_min_deg: float = -24.8
    azimuth_step_deg: float | None = None
    range_noise: float = 0.02
    lidar_dropout: float = 0.02
    glass_dropout: float = 0.5
    gt_beams: int | None = None
    gt_azimuth_step_deg: float | None = None
    max_range: float = 80.0
    min_range: float = 0.5
    shot_noise: float = 0.003
    read_noise: float = 0.004
    day_noise: float = 0.001
    empty: bool = False
    darkness: float = 0.0
    shadow_dropout: float = 0.0
    shadow_luma: float = 0.1

    def __post_init__(self):
        if self.height < 8 or self.width < 8:
            raise ValueError(f"image size {self.width}x{self.height} is too small (at least 8x8)")
        if not -2.0 <= self.darkness <= 6.0:
            raise ValueError(f"darkness must be within [-2, 6] (light divided by 2**darkness), got {self.darkness}")
        if not 0.0 <= self.shadow_dropout <= 1.0:
            raise ValueError(f"shadow_dropout must be within [0, 1], got {self.shadow_dropout}")
        if not 0.0 < self.shadow_luma <= 1.0:
            raise ValueError(f"shadow_luma must be within (0, 1], got {self.shadow_luma}")
        sw, sh = self.width / 576.0, self.height / 320.0
        derived = {"focal": 440.0 * sw, "beams": max(4, round(64 * sh)),
                   "azimuth_step_deg": 0.32 / sw, "gt_beams": max(8, round(128 * sh)),
                   "gt_azimuth_step_deg": 0.22 / sw}
        for key, value in derived.items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)
        if self.focal <= 0 or self.camera_height <= 0 or self.max_range <= 0:
            raise ValueError("focal, camera_height and max_range must be positive")
        if self.beams < 1 or self.gt_beams < 1:
            raise ValueError("beams and gt_beams must be at least 1")
        if not self.elevation_max_deg > self.elevation_min_deg:
            raise ValueError("elevation_max_deg must exceed elevation_min_deg")
        if self.azimuth_step_deg <= 0 or self.gt_azimuth_step_deg <= 0:
            raise ValueError("azimuth steps must be positive")

    @classmethod
    def for_size(cls, height: int, width: int, **overrides) -> "SyntheticNightConfig":
        """The default camera and LiDAR at another image size (the same as the constructor)."""
        return cls(height=height, width=width, **overrides)

    @classmethod
    def night(cls, height: int, width: int, *, darkness: float = 0.0, noise_scale: float = 1.0,
              **overrides) -> "SyntheticNightConfig":
        """The default camera at ``height`` x ``width`` with the two night knobs of the configs
        (``data.darkness``, ``data.noise_scale``): ``noise_scale`` multiplies the night
        camera's shot and read noise (1: the renderer's own)."""
        if not noise_scale >= 0.0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        return cls(height=height, width=width, darkness=float(darkness),
                   shot_noise=cls.shot_noise * noise_scale, read_noise=cls.read_noise * noise_scale, **overrides)

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = self.width / 2.0 if self.cx is None else float(self.cx)
        cy = self.height / 2.0 if self.cy is None else float(self.cy)
        return cx, cy

    def intrinsics(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        cx, cy = self.principal_point
        return np.array([[self.focal, 0, cx], [0, self.focal, cy], [0, 0, 1]], np.float64)
