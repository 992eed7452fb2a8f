"""Estimation geometry against independent references: SciPy's rotations, NumPy matrix
inverses, views of an analytic textured plane rendered in float64, and (when installed)
torch's ``grid_sample``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ldc_jax.estimation import geometry as geo

H, W, F = 36, 48, 40.0


def _intrinsics(batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
    k = np.eye(4)
    k[0, 0] = k[1, 1] = F
    k[0, 2], k[1, 2] = (W - 1) / 2 + 0.3, (H - 1) / 2 - 0.2
    return np.repeat(k[None], batch, 0), np.repeat(np.linalg.inv(k)[None], batch, 0)


# --------------------------------------------------------------------------- disparity


def test_disp_to_depth_end_points_and_formula():
    disp = jnp.array([0.0, 0.5, 1.0])
    scaled, depth = geo.disp_to_depth(disp, 0.1, 100.0)
    np.testing.assert_allclose(np.asarray(scaled), [0.01, 0.01 + 9.99 * 0.5, 10.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(depth), [100.0, 1 / 5.005, 0.1], rtol=1e-6)


# --------------------------------------------------------------------------- rotations and poses


@pytest.mark.parametrize("aa", [[0.3, -0.2, 0.5], [1e-5, 2e-5, -1e-5], [0.0, 0.0, 0.0], [0.0, 3.0, 0.0],
                                [2e-3, -1e-3, 4e-4]])
def test_rodrigues_matches_scipy(aa):
    got = np.asarray(geo.rotation_from_axis_angle(jnp.asarray(aa, jnp.float32)))
    np.testing.assert_allclose(got, Rotation.from_rotvec(aa).as_matrix(), atol=2e-6)


def test_rodrigues_batched_and_gradient_finite_at_zero():
    rng = np.random.default_rng(0)
    aa = rng.normal(size=(2, 3, 3)) * 0.4
    got = np.asarray(geo.rotation_from_axis_angle(jnp.asarray(aa, jnp.float32)))
    want = Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(2, 3, 3, 3)
    np.testing.assert_allclose(got, want, atol=2e-6)

    weights = jnp.asarray(rng.normal(size=(3, 3)), jnp.float32)

    def f(v):
        return jnp.sum(geo.rotation_from_axis_angle(v) * weights)

    g = np.asarray(jax.grad(f)(jnp.zeros(3)))
    assert np.all(np.isfinite(g))
    # At 0, R = I + [v]x + O(|v|^2): the gradient is the skew part of the weights.
    w = np.asarray(weights)
    np.testing.assert_allclose(g, [w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]], atol=1e-6)


def test_transformation_and_its_inverse():
    rng = np.random.default_rng(1)
    aa = rng.normal(size=(4, 3)) * 0.3
    t = rng.normal(size=(4, 3))
    m = np.asarray(geo.transformation_from_parameters(jnp.asarray(aa, jnp.float32), jnp.asarray(t, jnp.float32)))
    m_inv = np.asarray(geo.transformation_from_parameters(jnp.asarray(aa, jnp.float32),
                                                          jnp.asarray(t, jnp.float32), invert=True))
    want = np.zeros((4, 4, 4))
    want[:, :3, :3] = Rotation.from_rotvec(aa).as_matrix()
    want[:, :3, 3] = t
    want[:, 3, 3] = 1
    np.testing.assert_allclose(m, want, atol=2e-6)  # T(t) @ R: rotate, then translate
    np.testing.assert_allclose(m_inv, np.linalg.inv(want), atol=1e-5)


def test_transformation_broadcasts_monodepth2_shapes():
    aa = jnp.zeros((2, 1, 3))
    t = jnp.ones((2, 1, 3))
    assert geo.transformation_from_parameters(aa, t).shape == (2, 1, 4, 4)


def test_pose_from_network_negative_frame_inverts():
    aa = jnp.array([[0.05, -0.02, 0.01]])
    t = jnp.array([[0.1, 0.0, 0.9]])
    forward = np.asarray(geo.pose_from_network(aa, t, 1))
    backward = np.asarray(geo.pose_from_network(aa, t, -1))
    np.testing.assert_allclose(forward, np.asarray(geo.transformation_from_parameters(aa, t)), atol=1e-7)
    np.testing.assert_allclose(backward, np.linalg.inv(forward), atol=1e-6)
    assert geo.pose_input_order(-1) == (-1, 0)
    assert geo.pose_input_order(1) == (0, 1)
    with pytest.raises(ValueError, match="frame 0"):
        geo.pose_from_network(aa, t, 0)


def test_pose_from_network_recovers_the_true_motion_of_an_earlier_frame():
    # True motion 0 -> -1 (target points into the earlier camera); PoseNet, fed [-1, 0],
    # predicts the earlier -> later motion, its inverse.
    rot = Rotation.from_rotvec([0.02, 0.1, -0.03])
    t_true = np.array([0.2, -0.1, -1.0])
    true = np.eye(4)
    true[:3, :3], true[:3, 3] = rot.as_matrix(), t_true
    net = np.linalg.inv(true)
    aa_net = Rotation.from_matrix(net[:3, :3]).as_rotvec()
    got = geo.pose_from_network(jnp.asarray(aa_net[None], jnp.float32), jnp.asarray(net[None, :3, 3], jnp.float32),
                                -1)
    np.testing.assert_allclose(np.asarray(got)[0], true, atol=1e-6)


# --------------------------------------------------------------------------- back-projection and projection


def test_backproject_project_round_trip_and_pixel_centres():
    k, inv_k = _intrinsics(2)
    depth = np.random.default_rng(2).uniform(1.0, 20.0, size=(2, H, W, 1)).astype(np.float32)
    pts = np.asarray(geo.backproject(jnp.asarray(depth), jnp.asarray(inv_k, jnp.float32)))
    assert pts.shape == (2, H, W, 4)
    # Pixel (row 3, column 5) is (u, v) = (5, 3): X = z (u - cx) / f, Y = z (v - cy) / f.
    z = depth[1, 3, 5, 0]
    np.testing.assert_allclose(pts[1, 3, 5], [z * (5 - k[0, 0, 2]) / F, z * (3 - k[0, 1, 2]) / F, z, 1.0],
                               rtol=1e-5)
    coords = np.asarray(geo.project(jnp.asarray(pts), jnp.asarray(k, jnp.float32), jnp.eye(4)[None].repeat(2, 0)))
    v, u = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(coords[..., 0], np.broadcast_to(u, (2, H, W)), atol=2e-4)
    np.testing.assert_allclose(coords[..., 1], np.broadcast_to(v, (2, H, W)), atol=2e-4)


# --------------------------------------------------------------------------- warping an analytic scene

# A plane n . X = d in the target camera, painted with a smooth texture of the 3-D point
# (the texture lives on the plane, so every view sees the same colours).
_N = np.array([0.0, -0.08, 1.0])
_D = 6.0


def _texture(p: np.ndarray) -> np.ndarray:
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return np.stack([0.5 + 0.3 * np.sin(1.3 * x + 0.4) * np.cos(0.9 * y),
                     0.5 + 0.25 * np.cos(0.8 * x - 1.1 * y + 0.2 * z)], -1)


def _rays() -> np.ndarray:
    """(H, W, 3) float64 rays ``inv_K (u, v, 1)`` of the pixel centres (z = 1)."""
    _, inv_k = _intrinsics()
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return np.stack([u, v, np.ones_like(u)], -1) @ inv_k[0, :3, :3].T


def _render(pose: np.ndarray) -> np.ndarray:
    """The view (H, W, 2) of the plane from the camera at ``pose`` (target -> that camera)."""
    rays = _rays()
    r, t = pose[:3, :3], pose[:3, 3]
    # Camera point s * ray, target point X = R^T (s ray - t), on the plane: n . X = d.
    n_cam = r @ _N
    s = (_D + n_cam @ t) / (rays @ n_cam)
    x_target = (s[..., None] * rays - t) @ r
    return _texture(x_target)


def _target_depth() -> np.ndarray:
    """(H, W, 1) depth (z, metres) of the plane in the target camera."""
    return (_D / (_rays() @ _N))[..., None]


def _pose(aa, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(aa).as_matrix()
    m[:3, 3] = t
    return m


@pytest.mark.parametrize("aa, t", [([0.0, 0.0, 0.0], [0.25, -0.1, 0.4]),
                                   ([0.01, -0.03, 0.02], [0.15, 0.05, -0.3])])
def test_warp_reproduces_the_analytic_target_view(aa, t):
    k, inv_k = _intrinsics()
    target, depth = _render(np.eye(4)), _target_depth()
    pose = _pose(aa, t)
    source = _render(pose)
    warped, coords = geo.warp(jnp.asarray(source[None], jnp.float32), jnp.asarray(depth[None], jnp.float32),
                              jnp.asarray(pose[None], jnp.float32), jnp.asarray(k, jnp.float32),
                              jnp.asarray(inv_k, jnp.float32), align_corners=True)
    warped, coords = np.asarray(warped)[0], np.asarray(coords)[0]
    inside = ((coords[..., 0] > 1) & (coords[..., 0] < W - 2) & (coords[..., 1] > 1) & (coords[..., 1] < H - 2))
    assert inside.mean() > 0.6
    assert np.abs(warped - target)[inside].max() < 6e-3  # bilinear interpolation error of the texture
    # The motion really moves things: the unwarped source is far off.
    assert np.abs(source - target)[inside].max() > 0.05


def test_identity_pose_returns_the_image():
    k, inv_k = _intrinsics(2)
    rng = np.random.default_rng(3)
    image = rng.uniform(size=(2, H, W, 3)).astype(np.float32)
    depth = rng.uniform(1.0, 30.0, size=(2, H, W, 1)).astype(np.float32)
    warped, _ = geo.warp(jnp.asarray(image), jnp.asarray(depth), jnp.eye(4)[None].repeat(2, 0),
                         jnp.asarray(k, jnp.float32), jnp.asarray(inv_k, jnp.float32), align_corners=True)
    np.testing.assert_allclose(np.asarray(warped), image, atol=1e-4)


def _bilinear_loop(image: np.ndarray, x: float, y: float) -> np.ndarray:
    """Plain float64 bilinear interpolation at (x, y), the location clamped into the image."""
    h, w = image.shape[:2]
    x = min(max(x, 0.0), w - 1.0)
    y = min(max(y, 0.0), h - 1.0)
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    ax, ay = x - x0, y - y0
    return ((1 - ay) * ((1 - ax) * image[y0, x0] + ax * image[y0, x1])
            + ay * ((1 - ax) * image[y1, x0] + ax * image[y1, x1]))


def test_steps_sampling_is_stretched_about_the_centre():
    # STEPS: grid = 2 u / (W - 1) - 1 read by grid_sample(align_corners=False), which
    # lands on u W / (W - 1) - 1/2.
    rng = np.random.default_rng(4)
    image = rng.uniform(size=(1, 5, 7, 2))
    coords = np.stack(np.meshgrid(np.arange(7.0), np.arange(5.0)), -1)[None]
    got = np.asarray(geo.bilinear_sample(jnp.asarray(image, jnp.float32), jnp.asarray(coords, jnp.float32)))
    want = np.zeros_like(image)
    for v in range(5):
        for u in range(7):
            want[0, v, u] = _bilinear_loop(image[0], u * 7 / 6 - 0.5, v * 5 / 4 - 0.5)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert not np.allclose(got, image, atol=1e-3)


def test_border_padding_clamps_to_the_edge():
    rng = np.random.default_rng(5)
    image = rng.uniform(size=(1, 4, 6, 3)).astype(np.float32)
    coords = np.array([[[[-5.0, 2.0], [9.0, 1.0], [2.5, -3.0], [40.0, 17.0], [-1.0, -1.0], [2.25, 1.5]]]],
                      np.float32)
    got = np.asarray(geo.bilinear_sample(jnp.asarray(image), jnp.asarray(coords), True))[0, 0]
    np.testing.assert_allclose(got[0], image[0, 2, 0], atol=1e-6)  # left of the image, on row 2
    np.testing.assert_allclose(got[1], image[0, 1, 5], atol=1e-6)  # right of it, on row 1
    np.testing.assert_allclose(got[2], 0.5 * (image[0, 0, 2] + image[0, 0, 3]), atol=1e-6)  # above
    np.testing.assert_allclose(got[3], image[0, 3, 5], atol=1e-6)  # beyond the bottom-right corner
    np.testing.assert_allclose(got[4], image[0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(got[5], _bilinear_loop(image[0].astype(np.float64), 2.25, 1.5), atol=1e-6)
    # STEPS's mapping: the stretched location, then the same clamp.
    got = np.asarray(geo.bilinear_sample(jnp.asarray(image), jnp.asarray(coords), False))[0, 0]
    np.testing.assert_allclose(got[3], image[0, 3, 5], atol=1e-6)
    np.testing.assert_allclose(got[4], image[0, 0, 0], atol=1e-6)
    for (u, v), value in zip(coords[0, 0], got):
        want = _bilinear_loop(image[0].astype(np.float64), u * 6 / 5 - 0.5, v * 4 / 3 - 0.5)
        np.testing.assert_allclose(value, want, atol=1e-6)


def test_bilinear_sample_matches_torch_grid_sample():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(6)
    image = rng.uniform(size=(2, 9, 11, 3)).astype(np.float32)
    coords = rng.uniform(-3.0, 14.0, size=(2, 7, 8, 2)).astype(np.float32)
    for align in (False, True):
        grid = coords.copy()
        grid[..., 0] /= 11 - 1
        grid[..., 1] /= 9 - 1
        grid = (grid - 0.5) * 2  # Monodepth2's normalisation
        want = torch.nn.functional.grid_sample(torch.from_numpy(image).permute(0, 3, 1, 2), torch.from_numpy(grid),
                                               padding_mode="border", align_corners=align)
        got = geo.bilinear_sample(jnp.asarray(image), jnp.asarray(coords), align)
        np.testing.assert_allclose(np.asarray(got), want.permute(0, 2, 3, 1).numpy(), atol=2e-5)


def test_gradients_through_warp_are_finite_and_match_finite_differences():
    k, inv_k = _intrinsics()
    target, depth = _render(np.eye(4)), _target_depth()
    source = _render(_pose([0.0, 0.02, 0.0], [0.2, 0.0, 0.3]))
    src = jnp.asarray(source[None], jnp.float32)
    tgt = jnp.asarray(target[None], jnp.float32)
    kk, ik = jnp.asarray(k, jnp.float32), jnp.asarray(inv_k, jnp.float32)

    def loss(d, aa, t):
        pose = geo.transformation_from_parameters(aa, t)
        warped, _ = geo.warp(src, d, pose, kk, ik)
        return jnp.mean(jnp.abs(warped - tgt))

    d0 = jnp.asarray(depth[None], jnp.float32)
    aa0 = jnp.zeros((1, 3))  # zero rotation: the Rodrigues gradient must still be finite
    t0 = jnp.array([[0.1, 0.0, 0.2]])
    gd, gaa, gt = jax.grad(loss, argnums=(0, 1, 2))(d0, aa0, t0)
    for g in (gd, gaa, gt):
        assert np.all(np.isfinite(np.asarray(g)))
    assert np.abs(np.asarray(gt)).max() > 0
    h = 1e-3
    e = jnp.array([[h, 0.0, 0.0]])
    numeric = (loss(d0, aa0, t0 + e) - loss(d0, aa0, t0 - e)) / (2 * h)
    np.testing.assert_allclose(float(gt[0, 0]), float(numeric), rtol=0.1, atol=1e-4)


def test_warp_under_jit_matches_eager():
    k, inv_k = _intrinsics()
    source = jnp.asarray(_render(_pose([0.0, 0.01, 0.0], [0.1, 0.0, 0.2]))[None], jnp.float32)
    depth = jnp.asarray(_target_depth()[None], jnp.float32)
    pose = geo.pose_from_network(jnp.array([[0.0, 0.01, 0.0]]), jnp.array([[0.1, 0.0, 0.2]]), 1)
    args = (source, depth, pose, jnp.asarray(k, jnp.float32), jnp.asarray(inv_k, jnp.float32))
    eager, _ = geo.warp(*args)
    jitted, _ = jax.jit(geo.warp, static_argnames="align_corners")(*args)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), atol=1e-6)
