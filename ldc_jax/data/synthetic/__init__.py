"""Procedural night street scenes with exact depth: the project's built-in default dataset.

Every sample is a street seen from a car at night, rendered twice (night and
day) from one random layout, with a simulated 64-beam LiDAR scan and a
semi-dense ground truth, all from the same analytic geometry.

Coordinates are the camera's: x right, y down, z forward, metres; the camera
sits at the origin ``camera_height`` above the road (the road is the plane
y = camera_height) and looks along +z. Pixel (u, v) has its centre at integer
coordinates; its ray is ((u - cx) / f, (v - cy) / f, 1), so the ray parameter
is the depth z itself.

Geometry: analytic ray casting, vectorised in NumPy. The scene is a modest set
of primitives: axis-aligned boxes (road/ground, raised sidewalks with kerbs,
building blocks, car bodies, cabins and wheels, lamp arms and heads, clutter),
vertical cylinders (lamp poles, tree trunks) and spheres (tree crowns). A ray
bundle is *separable*: ray (r, c) is ``o + s * (dx[c], dy[r], dz[c])``, which
holds both for the pinhole camera (dz = 1, s = depth) and for a spinning LiDAR
(dx, dz = sin, cos of the azimuth, dy = -tan of the beam elevation, s = the
horizontal range). For a box the x and z slabs then depend on the column only
and the y slab on the row only, so the slab test is two outer max / min of 1-D
arrays computed for all boxes at once; a vertical cylinder is a per-column
quadratic plus a per-row height test. Each primitive is intersected only inside
its conservative screen window (its bounding box projected into the bundle), and
a z-buffer keeps the nearest hit, its primitive id and the face it entered by
(the normal). Nothing loops over pixels.

Night rendering: very low ambient light; point lights with inverse-square
falloff (reaching zero at a finite radius, so a light only costs its screen
window, further narrowed to the 16x16 tiles whose depth range can reach it)
and a Lambertian cosine term — street lamps (cut-off luminaires aimed down;
sodium orange / LED white, mixed per scene), the ego car's headlights (a cone),
oncoming cars' headlights (cones) and the taillights of cars ahead; emissive
lamp heads, head/taillight patches and lit windows (a hashed window grid in
the facade albedo); no shadows. Then additive glare halos around the visible
lights on screen, a partial auto-exposure towards a random dark target (more
exposure, more gain, more noise), vignetting, Poisson-Gaussian sensor noise
(the Poisson part in its Gaussian approximation, variance ``shot * x +
read**2``), clipping and gamma 1/2.2: so the images have under-exposed,
over-exposed and terminator (light-to-dark falloff) regions. The day rendering
of the same scene has a sun (Lambert, no shadows), a hemispherical sky ambient,
automatic exposure, a blue sky and mild noise: a full-reference target for
enhancement metrics. The sensor noise is drawn as a random window of one fixed
pool of standard normals (generated once per process from a fixed seed): an
order of magnitude cheaper than drawing 2 x 3 x H x W normals per sample, and
just as deterministic.

Speed: measured by ``benchmarks/synthetic_data.py``; its results are recorded in
``benchmarks/README.md`` (the synthetic scenes row). At other image sizes
``SyntheticNightConfig`` scales the focal length and the beams, keeping the
field of view and the densities.

LiDAR (``sparse``): a spinning pattern of ``beams`` elevations evenly spaced
from ``elevation_max_deg`` to ``elevation_min_deg`` (HDL-64-like +2..-24.8 deg)
and azimuths every ``azimuth_step_deg`` with a random start phase, covering the
camera's field of view. The rays leave a LiDAR origin ``lidar_offset`` from the
camera (default 0.1 m above it), hit the same scene, get Gaussian range noise
and a small random dropout (more on glass), are kept up to ``max_range`` and
projected into the camera with a z-buffer (the nearest point of a pixel wins).
Because of the parallax between the two origins a few points near silhouettes
see what the camera does not, as in real data. The defaults give about 4-7 % of
the pixels at 320x576.

Ground truth (``gt``, semi-dense, ~16 %): the exact depth image sampled along a
denser set of virtual beams (``gt_beams`` elevations over the same range,
``gt_azimuth_step_deg``) cast from the camera centre, shifted by a random
sub-pattern offset per sample, cut at ``max_range``. Rays from the camera centre
land on fixed pixels whatever the scene, so the pattern is a cached mask and
the values are exactly the visible surface's depth: no occluded points to
reject, which is what accumulating neighbouring scans needs a second z-buffer
(and KITTI a stereo check) for, and no cost per sample beyond one multiply. It
keeps the LiDAR's coverage (nothing above the top beam, nothing on the sky or
beyond the range), and it agrees with ``sparse`` up to the range noise and the
parallax near edges.

Samples are deterministic and random-access: sample ``index`` of ``seed`` and
``split`` draws everything from ``np.random.default_rng([seed, split_id,
index])``; the splits have different ids, so train and test never share a
sample. ``generate`` returns the common example format of
``ldc_jax.data.image_io.check_example`` plus ``day_rgb``;
``SyntheticNightSource`` is a picklable grain ``RandomAccessDataSource``.

    python -m ldc_jax.data.synthetic --out DIR --num N --split train --seed 0

writes the KITTI depth-completion layout (see ``main``).

Clips for self-supervised depth estimation (``clips``): consecutive views of one
street along a smooth ego trajectory (forward 0.3-1.5 m a frame, a slow turn, a bounce
of a few centimetres, a pitch of up to 1 degree, rendered level and resampled), with
moving cars in about half the clips, each view rendered by night and by day with
exact depth, the intrinsics and the camera-to-world pose of every frame.
``render_clip(clip, seed, split, frames)`` renders one; ``SyntheticClipSource`` serves
them to grain; ``write_clips`` writes them in the STEPS/RNW RobotCar layout, which
``ldc_jax.data.video.RobotCarSequences`` reads:

    python -m ldc_jax.data.synthetic --task estimation --out DIR --clips N --frames K --split train --seed S

Files: ``config`` (``SyntheticNightConfig``), ``scene`` (materials, ``_layout``),
``raycast`` (``_Rays``, ``_cast``), ``sensor`` (camera rays, vignette, noise, tone map;
LiDAR scan; ground-truth mask), ``lights`` (point-light irradiance, glare), ``shading``
(textures, ``_shade``), ``samples`` (``render``, ``generate``), ``preview``
(``colour_depth``, ``preview_grid``), ``dataset`` (``SyntheticNightSource``,
``write_dataset``), ``clips`` (``Trajectory``, ``render_clip``, ``relative_pose``),
``clip_dataset`` (``SyntheticClipSource``, ``write_clips``), ``cli`` (``main``) and
``__main__``; this module re-exports the public names.
"""

from __future__ import annotations

from ldc_jax.data.synthetic.cli import main
from ldc_jax.data.synthetic.clip_dataset import SyntheticClipSource, write_clips
from ldc_jax.data.synthetic.clips import SyntheticClip, Trajectory, relative_pose, render_clip
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.dataset import SyntheticNightSource, write_dataset
from ldc_jax.data.synthetic.preview import colour_depth, preview_grid
from ldc_jax.data.synthetic.raycast import FACE_CYLINDER, FACE_SPHERE
from ldc_jax.data.synthetic.samples import (
    SPLIT_IDS,
    SyntheticSample,
    generate,
    render,
    sample_name,
)
from ldc_jax.data.synthetic.scene import (
    CAR,
    CLUTTER,
    FACADE,
    FOLIAGE,
    GLASS,
    LAMP,
    METAL,
    ROAD,
    SIDEWALK,
    SKY,
    TRUNK,
    TYRE,
)

__all__ = [
    "CAR", "CLUTTER", "FACADE", "FACE_CYLINDER", "FACE_SPHERE", "FOLIAGE", "GLASS", "LAMP",
    "METAL", "ROAD", "SIDEWALK", "SKY", "SPLIT_IDS", "SyntheticClip", "SyntheticClipSource",
    "SyntheticNightConfig", "SyntheticNightSource", "SyntheticSample", "TRUNK", "TYRE",
    "Trajectory", "colour_depth", "generate", "main", "preview_grid", "relative_pose", "render",
    "render_clip", "sample_name", "write_clips", "write_dataset",
]
