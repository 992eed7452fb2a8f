"""Camera geometry of self-supervised monocular depth (Monodepth2, as STEPS uses it).

Everything here is a pure ``jax.numpy`` function (jit-, grad- and vmap-able), float32,
images NHWC. The conventions are Monodepth2's:

* Pixel coordinates ``(u, v)``: ``u`` along the width (column), ``v`` along the height
  (row), pixel centres at integer coordinates, ``(0, 0)`` the centre of the top-left pixel.
* Camera coordinates: x right, y down, z forward (metres).
* ``K`` and ``inv_K`` are 4x4 (the 3x3 intrinsics padded with an identity row/column).
* ``T`` (4x4) maps homogeneous points in the target camera's coordinates (frame 0) into
  the source camera's (frame ``f``): a target pixel is looked up in the source image at
  ``K T X``. Monodepth2 names it ``cam_T_cam[0, f]``.

The small matrix products run at full float32 precision (``Precision.HIGHEST``) so that
an accelerator does not drop to a reduced-precision format for them.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

_HIGHEST = jax.lax.Precision.HIGHEST
_matmul = functools.partial(jnp.matmul, precision=_HIGHEST)

# Below this squared angle (rad^2) the rotation uses its Taylor series; sin(t)/t and
# (1 - cos t)/t^2 are then exact to float32 precision with two terms.
_SMALL_ANGLE_SQ = 1e-6


def disp_to_depth(disp: jax.Array, min_depth: float = 0.1, max_depth: float = 100.0
                  ) -> tuple[jax.Array, jax.Array]:
    """The network's sigmoid output (any shape, in [0, 1]) as (scaled disparity, depth).

    ``scaled = 1/max_depth + (1/min_depth - 1/max_depth) * disp`` (1/metres) and
    ``depth = 1 / scaled`` (metres), so depth runs from ``max_depth`` (disp 0) to
    ``min_depth`` (disp 1).
    """
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled = min_disp + (max_disp - min_disp) * disp
    return scaled, 1.0 / scaled


def _skew(v: jax.Array) -> jax.Array:
    """(..., 3) -> (..., 3, 3): the matrix of ``w -> v x w``."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack([
        jnp.stack([zero, -z, y], -1),
        jnp.stack([z, zero, -x], -1),
        jnp.stack([-y, x, zero], -1),
    ], -2)


def rotation_from_axis_angle(aa: jax.Array) -> jax.Array:
    """Rodrigues' formula: axis-angle vectors (..., 3) (direction = axis, norm = angle in
    radians) -> rotation matrices (..., 3, 3).

    Written as ``R = I + a(t) [v]x + b(t) [v]x^2`` with ``t = |v|``, ``a = sin t / t`` and
    ``b = (1 - cos t) / t^2 = (sin(t/2) / (t/2))^2 / 2``. Below ``t^2 = 1e-6`` both
    coefficients come from their Taylor series (``1 - t^2/6``, ``1/2 - t^2/24``), and the
    square root only ever sees a safe argument, so neither the value nor the gradient is
    NaN at ``aa = 0``. This is the exact rotation; Monodepth2 instead divides by
    ``t + 1e-7`` for the axis, which shrinks the axis slightly and differs from this by
    at most about 1e-7 per entry.
    """
    theta_sq = jnp.sum(aa * aa, axis=-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    theta = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    half = 0.5 * theta
    a = jnp.where(small, 1.0 - theta_sq / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta_sq / 24.0, 0.5 * jnp.square(jnp.sin(half) / half))
    k = _skew(aa)
    eye = jnp.eye(3, dtype=aa.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * _matmul(k, k)


def _homogeneous(rotation: jax.Array, translation: jax.Array) -> jax.Array:
    """R (..., 3, 3) and t (..., 3) -> the 4x4 ``[[R, t], [0, 1]]`` (..., 4, 4)."""
    top = jnp.concatenate([rotation, translation[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], rotation.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def transformation_from_parameters(axisangle: jax.Array, translation: jax.Array,
                                   invert: bool = False) -> jax.Array:
    """PoseNet's (axis-angle (..., 3) in radians, translation (..., 3) in metres) -> 4x4 (..., 4, 4).

    ``M = T(t) @ R`` (rotate, then translate); with ``invert``, ``M = R^T @ T(-t)``, the
    inverse of the former (Monodepth2's ``transformation_from_parameters``). The leading
    dimensions of the two inputs broadcast.
    """
    rotation = rotation_from_axis_angle(axisangle)
    shape = jnp.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    rotation = jnp.broadcast_to(rotation, shape + (3, 3))
    translation = jnp.broadcast_to(translation, shape + (3,))
    eye = jnp.broadcast_to(jnp.eye(3, dtype=rotation.dtype), rotation.shape)
    zeros = jnp.zeros_like(translation)
    if invert:
        return _matmul(_homogeneous(jnp.swapaxes(rotation, -1, -2), zeros), _homogeneous(eye, -translation))
    return _matmul(_homogeneous(eye, translation), _homogeneous(rotation, zeros))


def pose_input_order(frame_id: int) -> tuple[int, int]:
    """The frame ids PoseNet sees, in channel order, when estimating ``cam_T_cam[0, frame_id]``.

    Monodepth2 (and STEPS) always feed the two frames in temporal order: ``(frame_id, 0)``
    for a source frame before the target (``frame_id < 0``), ``(0, frame_id)`` after it.
    """
    return (frame_id, 0) if frame_id < 0 else (0, frame_id)


def pose_from_network(axisangle: jax.Array, translation: jax.Array, frame_id: int) -> jax.Array:
    """``cam_T_cam[0, frame_id]`` (..., 4, 4) from PoseNet's output for the pair
    ``pose_input_order(frame_id)``.

    PoseNet, fed ``[earlier, later]`` frames, predicts the transform ``M`` that takes points
    from the earlier camera's coordinates into the later camera's. For ``frame_id > 0`` the
    earlier frame is the target 0, so ``M`` is used as it is; for ``frame_id < 0`` the pair
    is ``[frame_id, 0]`` and the inverse ``R^T T(-t)`` is used (``invert = frame_id < 0``).
    Either way the result maps target-camera points into the source camera ``frame_id``, as
    :func:`project` expects. ``frame_id`` is a Python int (0 is not a source frame).
    """
    if frame_id == 0:
        raise ValueError("frame 0 is the target; a pose needs a source frame id other than 0")
    return transformation_from_parameters(axisangle, translation, invert=frame_id < 0)


def pixel_grid(height: int, width: int, dtype=jnp.float32) -> jax.Array:
    """(H, W, 2) pixel coordinates ``(u, v)`` of the pixel centres: ``u = column``, ``v = row``."""
    v, u = jnp.meshgrid(jnp.arange(height, dtype=dtype), jnp.arange(width, dtype=dtype), indexing="ij")
    return jnp.stack([u, v], axis=-1)


def backproject(depth: jax.Array, inv_K: jax.Array) -> jax.Array:
    """Depth (B, H, W, 1) in metres and ``inv_K`` (B, 4, 4) -> homogeneous camera points (B, H, W, 4).

    Each pixel centre ``(u, v, 1)`` (integer coordinates, Monodepth2's meshgrid of
    ``range(W)`` x ``range(H)``) becomes ``depth * inv_K[:3, :3] @ (u, v, 1)`` with a
    fourth coordinate 1. As in Monodepth2 only the 3x3 block of ``inv_K`` is used.
    """
    _, height, width, _ = depth.shape
    grid = pixel_grid(height, width, depth.dtype)
    pix = jnp.concatenate([grid, jnp.ones((height, width, 1), depth.dtype)], axis=-1)
    rays = jnp.einsum("bij,hwj->bhwi", inv_K[:, :3, :3], pix, precision=_HIGHEST)
    points = depth * rays
    return jnp.concatenate([points, jnp.ones_like(depth)], axis=-1)


def project(points: jax.Array, K: jax.Array, T: jax.Array, eps: float = 1e-7) -> jax.Array:
    """Homogeneous points (B, H, W, 4) in the target camera -> pixel coordinates (B, H, W, 2)
    in the camera ``K`` (B, 4, 4) at ``T`` (B, 4, 4).

    ``c = (K @ T)[:3] @ X`` and ``(u, v) = c[:2] / (c[2] + eps)``, in pixels with
    Monodepth2's convention (pixel centres at integers). Points behind the camera are not
    masked, as in Monodepth2.
    """
    P = _matmul(K, T)[:, :3, :]
    cam = jnp.einsum("bij,bhwj->bhwi", P, points, precision=_HIGHEST)
    return cam[..., :2] / (cam[..., 2:3] + eps)


def sampling_location(coords: jax.Array, height: int, width: int, align_corners: bool = False) -> jax.Array:
    """Where in the source image (pixel units, centres at integers) STEPS's sampler reads
    for pixel coordinates ``coords`` (..., 2) from :func:`project`.

    Monodepth2 and STEPS normalise ``g = 2 u / (W - 1) - 1`` and call ``grid_sample``. With
    ``align_corners=False`` (what STEPS passes) ``grid_sample`` maps -1 and 1 to the outer
    pixel *edges*, so it reads at ``u W / (W - 1) - 1/2`` (and likewise ``v``): a stretch
    by ``W / (W - 1)`` about the image centre, not at ``u``. With ``align_corners=True``
    -1 and 1 are the outer pixel centres and it reads at ``u`` itself.
    """
    if align_corners:
        return coords
    scale = jnp.array([width / (width - 1), height / (height - 1)], coords.dtype)
    return coords * scale - 0.5


def bilinear_sample(image: jax.Array, coords: jax.Array, align_corners: bool = False) -> jax.Array:
    """Sample ``image`` (B, H, W, C) bilinearly at pixel coordinates ``coords`` (B, h, w, 2)
    (``(u, v)``, centres at integers, as :func:`project` returns) -> (B, h, w, C).

    The same as STEPS's ``grid_sample(image, normalised coords, padding_mode="border",
    align_corners=align_corners)`` after its ``(W - 1)`` normalisation: the location is
    :func:`sampling_location` (default ``align_corners=False``, STEPS's choice), clamped to
    ``[0, W-1] x [0, H-1]`` (border padding, which is the clamp that ``grid_sample`` applies to
    the unnormalised location whatever ``align_corners`` is), then interpolated between the
    four nearest pixels. Differentiable with respect to both ``image`` and ``coords``
    (the gradient with respect to a clamped coordinate is 0).
    """
    _, height, width, _ = image.shape
    loc = sampling_location(coords, height, width, align_corners)
    x = jnp.clip(loc[..., 0], 0.0, width - 1.0)
    y = jnp.clip(loc[..., 1], 0.0, height - 1.0)
    x0f = jnp.floor(x)
    y0f = jnp.floor(y)
    wx = (x - x0f)[..., None]
    wy = (y - y0f)[..., None]
    x0 = x0f.astype(jnp.int32)
    y0 = y0f.astype(jnp.int32)
    x1 = jnp.minimum(x0 + 1, width - 1)
    y1 = jnp.minimum(y0 + 1, height - 1)

    def gather(img, yy, xx):
        return img[yy, xx]

    g = jax.vmap(gather)
    top = g(image, y0, x0) * (1.0 - wx) + g(image, y0, x1) * wx
    bottom = g(image, y1, x0) * (1.0 - wx) + g(image, y1, x1) * wx
    return top * (1.0 - wy) + bottom * wy


def warp(source_image: jax.Array, depth: jax.Array, T: jax.Array, K: jax.Array, inv_K: jax.Array,
         align_corners: bool = False) -> tuple[jax.Array, jax.Array]:
    """Synthesise the target view from a source image.

    ``source_image`` (B, H, W, C), the target's ``depth`` (B, H, W, 1) in metres,
    ``T = cam_T_cam[0, f]`` (B, 4, 4) and the intrinsics ``K``, ``inv_K`` (B, 4, 4) at this
    resolution. Returns the warped image (B, H, W, C), the source sampled where each target
    pixel lands, and those pixel coordinates (B, H, W, 2) (before the ``align_corners``
    mapping and the border clamp of :func:`bilinear_sample`).
    """
    coords = project(backproject(depth, inv_K), K, T)
    return bilinear_sample(source_image, coords, align_corners), coords


__all__ = ["backproject", "bilinear_sample", "disp_to_depth", "pixel_grid", "pose_from_network",
           "pose_input_order", "project", "rotation_from_axis_angle", "sampling_location",
           "transformation_from_parameters", "warp"]
