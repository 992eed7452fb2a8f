"""The adversarial pieces of RNW / STEPS training, as pure functions on NHWC arrays.

STEPS (``models/rnw.py``) makes night disparities look like a day network's by a
PatchGAN discriminator (``ldc_jax.estimation.networks.discriminator``) trained with
the least-squares GAN loss. Its input is three channels: the pixel's normalised row,
its normalised column, and the disparity divided by the image's mean disparity
(``position_maps``, ``discriminator_input``). The discriminator sees generated (night)
samples through the pix2pix image pool of 50 (``ImagePool``, ``pool_init``,
``pool_query``), a functional version of ``components/util.py``'s ``ImagePool``.

In STEPS the generator loss is ``lsgan_loss(D(fake), True)`` and the discriminator
loss ``lsgan_loss(D(real), True) + lsgan_loss(D(pool(fake)), False)``, the fake one
detached.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

Dtype = Any


def position_maps(n: int, height: int, width: int, dtype: Dtype = jnp.float32) -> jax.Array:
    """STEPS's ``height_map`` and ``width_map`` for a batch: (n, H, W, 2).

    Channel 0 at pixel (i, j) is ``i / (H - 1)`` and channel 1 is ``j / (W - 1)``, so
    both run from 0 at the top-left corner to 1 at the bottom-right one.
    """
    if height < 2 or width < 2:
        raise ValueError(f"position maps need height and width of at least 2, got {height} x {width}")
    rows = jnp.arange(height, dtype=jnp.float32) / (height - 1)
    cols = jnp.arange(width, dtype=jnp.float32) / (width - 1)
    hmap = jnp.broadcast_to(rows[:, None], (height, width))
    wmap = jnp.broadcast_to(cols[None, :], (height, width))
    maps = jnp.stack([hmap, wmap], axis=-1).astype(dtype)
    return jnp.broadcast_to(maps[None], (n, height, width, 2))


def discriminator_input(disp: jax.Array, maps: jax.Array) -> jax.Array:
    """The discriminator's input: [height map, width map, disp / mean(disp)], (N, H, W, 3).

    Args:
      disp: (N, H, W, 1) disparities. Each image is divided by its own mean over H, W
        ("remove scale" in STEPS), so that the discriminator judges the structure of
        the disparity, not its scale. As in STEPS there is no epsilon: an image whose
        disparities average to 0 gives inf or nan.
      maps: (N, H, W, 2) or (1, H, W, 2) from ``position_maps``.

    Returns:
      (N, H, W, 3) in ``disp``'s dtype, the channels in STEPS's concatenation order.
    """
    if disp.ndim != 4 or disp.shape[-1] != 1:
        raise ValueError(f"disp must be (N, H, W, 1), got shape {tuple(disp.shape)}")
    n, h, w, _ = disp.shape
    if maps.ndim != 4 or maps.shape[1:] != (h, w, 2):
        raise ValueError(f"maps must be (N, {h}, {w}, 2), got shape {tuple(maps.shape)}")
    scaled = disp / jnp.mean(disp, axis=(1, 2), keepdims=True)
    maps = jnp.broadcast_to(maps, (n, h, w, 2)).astype(disp.dtype)
    return jnp.concatenate([maps, scaled], axis=-1)


def lsgan_loss(scores: jax.Array, target_is_real: bool) -> jax.Array:
    """Least-squares GAN loss (STEPS ``GANLoss('lsgan')``): ``mean((scores - t)^2)``.

    Args:
      scores: discriminator outputs of any shape, e.g. (N, H', W', 1).
      target_is_real: a Python bool; the target ``t`` is 1.0 if True, else 0.0.

    Returns:
      A float32 scalar, the mean over every element (torch ``MSELoss``).
    """
    target = 1.0 if target_is_real else 0.0
    diff = scores.astype(jnp.float32) - target
    return jnp.mean(jnp.square(diff))


@flax.struct.dataclass
class ImagePool:
    """A buffer of past generated images (pix2pix ``ImagePool``), as a pytree.

    Attributes:
      images: (size, H, W, C) storage; slots at and after ``count`` are unused.
      count: int32 scalar, how many slots are filled (at most ``size``).

    The size is the static leading dimension of ``images``.
    """

    images: jax.Array
    count: jax.Array

    @property
    def size(self) -> int:
        return self.images.shape[0]


def pool_init(size: int, shape_hwc: tuple[int, int, int], dtype: Dtype = jnp.float32) -> ImagePool:
    """An empty pool of ``size`` images of shape ``shape_hwc`` (size 0: no buffer)."""
    if size < 0:
        raise ValueError(f"pool size must be non-negative, got {size}")
    return ImagePool(images=jnp.zeros((size, *shape_hwc), dtype), count=jnp.zeros((), jnp.int32))


def pool_query(pool: ImagePool, images: jax.Array, key: jax.Array) -> tuple[ImagePool, jax.Array]:
    """Pass a batch through the pool: (new pool, images for the discriminator).

    The images of the batch are taken in order. While the pool is not full (``count <
    size``) an image is stored at slot ``count``, ``count`` grows by one, and the image
    itself is returned. Once full, with ``p = u[i]``: if ``p > 0.5`` the image stored at
    slot ``r[i]`` is returned and that slot takes the new image; otherwise the new image
    is returned and the pool stays as it was.

    The random draws, all made up front for the whole batch (the ones of an image that
    arrives while the pool is filling go unused)::

        k1, k2 = jax.random.split(key)
        u = jax.random.uniform(k1, (B,))              # float32 in [0, 1)
        r = jax.random.randint(k2, (B,), 0, size)     # int32 in [0, size)

    The output, and what the pool stores, is ``stop_gradient``-ed: the pool holds
    detached images, so no gradient reaches ``images`` through it. With ``size == 0``
    the images are returned unchanged in value (also without gradient; STEPS detaches
    them before the query anyway) and ``key`` is not used.

    Args:
      pool: from ``pool_init`` or an earlier query.
      images: (B, H, W, C) with the pool's H, W, C; cast to the pool's dtype.
      key: a JAX PRNG key.

    Returns:
      (new_pool, out) with ``out`` (B, H, W, C) in the pool's dtype.
    """
    if images.ndim != 4 or images.shape[1:] != pool.images.shape[1:]:
        raise ValueError(
            f"images must be (B, {', '.join(map(str, pool.images.shape[1:]))}), got shape {tuple(images.shape)}"
        )
    images = jax.lax.stop_gradient(images.astype(pool.images.dtype))
    size = pool.size
    if size == 0:
        return pool, images
    batch = images.shape[0]
    k1, k2 = jax.random.split(key)
    u = jax.random.uniform(k1, (batch,))
    r = jax.random.randint(k2, (batch,), 0, size)

    def step(carry, inputs):
        stored, count = carry
        image, p, slot = inputs
        filling = count < size
        swap = jnp.logical_and(jnp.logical_not(filling), p > 0.5)
        index = jnp.where(filling, count, slot)
        previous = stored[index]
        out = jnp.where(swap, previous, image)
        written = jnp.where(jnp.logical_or(filling, swap), image, previous)
        stored = jax.lax.dynamic_update_index_in_dim(stored, written, index, axis=0)
        count = count + filling.astype(count.dtype)
        return (stored, count), out

    init = (jax.lax.stop_gradient(pool.images), pool.count)
    (stored, count), out = jax.lax.scan(step, init, (images, u, r))
    return ImagePool(images=stored, count=count), out
