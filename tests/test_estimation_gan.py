"""The STEPS / RNW adversarial pieces: the PatchGAN discriminator against a torch.nn one built
as STEPS builds it, instance norm against float64 NumPy, the discriminator input and the LSGAN
loss by hand, and the functional image pool against a list-based pix2pix pool driven by the
same random draws."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax.estimation import gan
from ldc_jax.estimation.networks.discriminator import PatchDiscriminator, instance_norm

# --------------------------------------------------------------------------- instance norm


def test_instance_norm_matches_float64():
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(2, 5, 6, 3)) * np.array([1.0, 3.0, 0.2]) + np.array([0.0, 2.0, -1.0])).astype(np.float32)
    scale = rng.uniform(0.5, 1.5, 3).astype(np.float32)
    bias = rng.normal(size=3).astype(np.float32)
    x64 = x.astype(np.float64)
    mean = x64.mean(axis=(1, 2), keepdims=True)
    var = ((x64 - mean) ** 2).sum(axis=(1, 2), keepdims=True) / (5 * 6)  # biased: divided by H * W
    want = (x64 - mean) / np.sqrt(var + 1e-5) * scale + bias
    got = np.asarray(instance_norm(jnp.asarray(x), jnp.asarray(scale), jnp.asarray(bias)))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------- discriminator


def _torch_patch_discriminator(torch, in_channels: int, ndf: int, n_layers: int):
    """STEPS's NLayerDiscriminator(norm_layer='instance_norm'), written out with torch.nn."""
    nn = torch.nn
    layers = [nn.Conv2d(in_channels, ndf, 4, stride=2, padding=1), nn.LeakyReLU(0.2)]
    mult = 1
    for n in range(1, n_layers):
        prev, mult = mult, min(2 ** n, 8)
        layers += [nn.Conv2d(ndf * prev, ndf * mult, 4, stride=2, padding=1, bias=False),
                   nn.InstanceNorm2d(ndf * mult, affine=True), nn.LeakyReLU(0.2)]
    prev, mult = mult, min(2 ** n_layers, 8)
    layers += [nn.Conv2d(ndf * prev, ndf * mult, 4, stride=1, padding=1, bias=False),
               nn.InstanceNorm2d(ndf * mult, affine=True), nn.LeakyReLU(0.2)]
    layers += [nn.Conv2d(ndf * mult, 1, 4, stride=1, padding=1)]
    return nn.Sequential(*layers)


def test_discriminator_matches_torch():
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    ref = _torch_patch_discriminator(torch, 3, 64, 3)
    convs = [m for m in ref if isinstance(m, torch.nn.Conv2d)]
    norms = [m for m in ref if isinstance(m, torch.nn.InstanceNorm2d)]
    with torch.no_grad():
        for m in norms:  # away from the identity init, so that scale and bias are exercised
            m.weight.uniform_(0.5, 1.5)
            m.bias.normal_(0.0, 0.5)

    model = PatchDiscriminator(3, ndf=64, n_layers=3, rngs=nnx.Rngs(1))
    assert len(model.convs) == len(convs) == 5 and len(model.norms) == len(norms) == 3
    for ours, theirs in zip(model.convs, convs):
        ours.kernel[...] = jnp.asarray(theirs.weight.detach().numpy().transpose(2, 3, 1, 0))  # OIHW -> HWIO
        assert (ours.bias is None) == (theirs.bias is None)
        if theirs.bias is not None:
            ours.bias[...] = jnp.asarray(theirs.bias.detach().numpy())
    for ours, theirs in zip(model.norms, norms):
        ours.scale[...] = jnp.asarray(theirs.weight.detach().numpy())
        ours.bias[...] = jnp.asarray(theirs.bias.detach().numpy())

    x = np.random.default_rng(2).normal(size=(2, 64, 96, 3)).astype(np.float32)
    with torch.no_grad():
        want = ref(torch.from_numpy(x.transpose(0, 3, 1, 2))).numpy().transpose(0, 2, 3, 1)
    got = np.asarray(model(jnp.asarray(x)))
    # 64 x 96 -> /2 32 x 48 -> /2 16 x 24 -> /2 8 x 12 -> (k4 s1 p1) 7 x 11 -> 6 x 10
    assert got.shape == want.shape == (2, 6, 10, 1)
    assert np.linalg.norm(got - want) <= 1e-5 * np.linalg.norm(want)


def test_discriminator_output_shape_full_size():
    model = PatchDiscriminator(3, ndf=8, rngs=nnx.Rngs(0))
    out = jax.eval_shape(model, jax.ShapeDtypeStruct((2, 320, 576, 3), jnp.float32))
    # Stride 2, k4, p1: s -> floor((s + 2 - 4) / 2) + 1.  H: 320 -> 160 -> 80 -> 40; W: 576 -> 288 -> 144 -> 72.
    # Then twice stride 1, k4, p1: s -> s + 2 - 4 + 1 = s - 1.  H: 40 -> 39 -> 38; W: 72 -> 71 -> 70.
    assert out.shape == (2, 38, 70, 1)
    assert out.dtype == jnp.float32


def test_discriminator_init_is_torch_default():
    model = PatchDiscriminator(3, rngs=nnx.Rngs(0))
    shapes = [(4, 4, 3, 64), (4, 4, 64, 128), (4, 4, 128, 256), (4, 4, 256, 512), (4, 4, 512, 1)]
    has_bias = [True, False, False, False, True]
    for conv, shape, bias in zip(model.convs, shapes, has_bias):
        w = np.asarray(conv.kernel[...])
        assert w.shape == shape
        bound = 1.0 / math.sqrt(shape[0] * shape[1] * shape[2])  # fan_in = kh * kw * C_in
        assert np.abs(w).max() <= bound and np.abs(w).max() > 0.9 * bound
        assert abs(w.std() - bound / math.sqrt(3.0)) < 0.1 * bound  # the std of U(-b, b)
        assert (conv.bias is not None) == bias
        if bias:
            b = np.asarray(conv.bias[...])
            assert b.shape == (shape[3],) and np.abs(b).max() <= bound
    for norm, c in zip(model.norms, (128, 256, 512)):
        np.testing.assert_array_equal(np.asarray(norm.scale[...]), np.ones(c, np.float32))
        np.testing.assert_array_equal(np.asarray(norm.bias[...]), np.zeros(c, np.float32))
    # Same key, same draws; another key, others.
    again = PatchDiscriminator(3, rngs=nnx.Rngs(0))
    other = PatchDiscriminator(3, rngs=nnx.Rngs(1))
    np.testing.assert_array_equal(np.asarray(again.convs[2].kernel[...]), np.asarray(model.convs[2].kernel[...]))
    assert not np.array_equal(np.asarray(other.convs[2].kernel[...]), np.asarray(model.convs[2].kernel[...]))
    # Under tracing (abstract keys) the jax.random fallback gives the same shapes.
    abstract = nnx.eval_shape(lambda: PatchDiscriminator(1, ndf=8, n_layers=2, rngs=nnx.Rngs(0)))
    assert abstract.convs[0].kernel.shape == (4, 4, 1, 8)
    assert abstract.convs[2].kernel.shape == (4, 4, 16, 32)


# --------------------------------------------------------------------------- inputs and loss


def test_position_maps_hand_values():
    maps = np.asarray(gan.position_maps(2, 5, 7))
    assert maps.shape == (2, 5, 7, 2)
    for b in range(2):
        np.testing.assert_array_equal(maps[b, 0, 0], [0.0, 0.0])
        np.testing.assert_array_equal(maps[b, 0, 6], [0.0, 1.0])
        np.testing.assert_array_equal(maps[b, 4, 0], [1.0, 0.0])
        np.testing.assert_array_equal(maps[b, 4, 6], [1.0, 1.0])
        np.testing.assert_allclose(maps[b, 2, 3], [0.5, 0.5])
        np.testing.assert_allclose(maps[b, 1, 2], [0.25, 2.0 / 6.0])
    with pytest.raises(ValueError):
        gan.position_maps(1, 1, 7)


def test_discriminator_input_order_and_normalisation():
    rng = np.random.default_rng(3)
    disp = rng.uniform(0.01, 0.3, size=(2, 5, 7, 1)).astype(np.float32)
    disp[1] *= 10.0  # another scale: removed by the normalisation
    maps = gan.position_maps(2, 5, 7)
    out = np.asarray(gan.discriminator_input(jnp.asarray(disp), maps))
    assert out.shape == (2, 5, 7, 3)
    np.testing.assert_array_equal(out[..., :2], np.asarray(maps))  # [height, width, disp]
    np.testing.assert_allclose(out[..., 2].mean(axis=(1, 2)), [1.0, 1.0], rtol=1e-6)
    want = disp[..., 0] / disp[..., 0].astype(np.float64).mean(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(out[..., 2], want, rtol=1e-6)
    # A single (1, H, W, 2) map is shared by the batch.
    shared = np.asarray(gan.discriminator_input(jnp.asarray(disp), gan.position_maps(1, 5, 7)))
    np.testing.assert_array_equal(shared, out)


def test_lsgan_loss_hand_values():
    scores = jnp.asarray([[0.5, 2.0], [-1.0, 1.0]]).reshape(1, 2, 2, 1)
    # real (target 1): (0.25 + 1 + 4 + 0) / 4;  fake (target 0): (0.25 + 4 + 1 + 1) / 4
    assert float(gan.lsgan_loss(scores, True)) == pytest.approx(1.3125)
    assert float(gan.lsgan_loss(scores, False)) == pytest.approx(1.5625)
    assert gan.lsgan_loss(scores, True).shape == ()


# --------------------------------------------------------------------------- image pool


def _draws(key, batch: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The draws pool_query documents."""
    k1, k2 = jax.random.split(key)
    return np.asarray(jax.random.uniform(k1, (batch,))), np.asarray(jax.random.randint(k2, (batch,), 0, size))


class _ListPool:
    """pix2pix's ImagePool.query, with its random numbers supplied instead of drawn."""

    def __init__(self, size: int):
        self.size = size
        self.images: list[np.ndarray] = []
        self.branches = {"fill": 0, "swap": 0, "pass": 0}

    def query(self, images: np.ndarray, u: np.ndarray, r: np.ndarray) -> np.ndarray:
        out = []
        for i, image in enumerate(images):
            if len(self.images) < self.size:
                self.images.append(image.copy())
                out.append(image.copy())
                self.branches["fill"] += 1
            elif u[i] > 0.5:
                out.append(self.images[r[i]].copy())
                self.images[r[i]] = image.copy()
                self.branches["swap"] += 1
            else:
                out.append(image.copy())
                self.branches["pass"] += 1
        return np.stack(out)


def test_pool_matches_list_reference():
    size, batch, shape = 6, 4, (3, 5, 2)
    rng = np.random.default_rng(4)
    pool = gan.pool_init(size, shape)
    ref = _ListPool(size)
    keys = jax.random.split(jax.random.key(5), 6)
    for step, key in enumerate(keys):
        images = rng.normal(size=(batch, *shape)).astype(np.float32)
        u, r = _draws(key, batch, size)
        want = ref.query(images, u, r)
        pool, out = gan.pool_query(pool, jnp.asarray(images), key)
        np.testing.assert_array_equal(np.asarray(out), want, err_msg=f"query {step}")
        assert int(pool.count) == len(ref.images)
        np.testing.assert_array_equal(np.asarray(pool.images)[: len(ref.images)], np.stack(ref.images))
    assert int(pool.count) == size
    assert all(n >= 1 for n in ref.branches.values()), ref.branches


def test_pool_size_zero_passes_through():
    pool = gan.pool_init(0, (3, 5, 2))
    images = jnp.asarray(np.random.default_rng(6).normal(size=(4, 3, 5, 2)), jnp.float32)
    new_pool, out = gan.pool_query(pool, images, jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(images))
    assert new_pool.images.shape == (0, 3, 5, 2) and int(new_pool.count) == 0


def test_pool_jit_equals_eager_and_stops_gradients():
    size, shape = 6, (3, 5, 2)
    rng = np.random.default_rng(7)
    batches = [jnp.asarray(rng.normal(size=(4, *shape)), jnp.float32) for _ in range(3)]
    keys = jax.random.split(jax.random.key(8), 3)
    query = jax.jit(gan.pool_query)
    eager = jitted = gan.pool_init(size, shape)
    for images, key in zip(batches, keys):
        eager, out_e = gan.pool_query(eager, images, key)
        jitted, out_j = query(jitted, images, key)
        np.testing.assert_array_equal(np.asarray(out_j), np.asarray(out_e))
        np.testing.assert_array_equal(np.asarray(jitted.images), np.asarray(eager.images))
        assert int(jitted.count) == int(eager.count)

    # Images passed through unchanged are the input itself, but the pool detaches them:
    # no gradient anywhere, for an empty, a filling and a full pool, and for size 0.
    for pool in (gan.pool_init(size, shape), eager, gan.pool_init(0, shape)):
        grad = jax.grad(lambda im, p=pool: jnp.sum(gan.pool_query(p, im, keys[0])[1]))(batches[0])
        np.testing.assert_array_equal(np.asarray(grad), np.zeros_like(np.asarray(grad)))
