"""Convolutions of the depth-estimation networks, initialised as PyTorch initialises them.

STEPS leaves its decoders, its pose head and its discriminator at PyTorch's ``Conv2d``
defaults (``kaiming_uniform(a=sqrt(5))``): weights and biases uniform in
``+-1 / sqrt(fan_in)``, ``fan_in = kh * kw * C_in``. Its disparity decoder pads with
reflection. NHWC activations, HWIO kernels.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.models.layers import Conv, _host_rng


def torch_conv2d_init(
    key: jax.Array, shape: tuple[int, int, int, int], use_bias: bool, dtype: jnp.dtype = jnp.float32
) -> tuple[jax.Array, jax.Array | None]:
    """PyTorch's default ``Conv2d`` parameters for an HWIO kernel shape.

    ``kaiming_uniform_(a=sqrt(5))`` gives the weight U(-b, b) with
    ``b = 1 / sqrt(fan_in)``, ``fan_in = kh * kw * C_in``; the bias is drawn from the
    same U(-b, b). With a concrete key both come from one NumPy generator seeded by it
    (weight first); under tracing the key is split for ``jax.random``.

    Returns:
      (kernel (kh, kw, C_in, C_out), bias (C_out,) or None).
    """
    kh, kw, cin, cout = shape
    bound = 1.0 / math.sqrt(kh * kw * cin)
    rng = _host_rng(key)
    if rng is None:
        k_w, k_b = jax.random.split(key)
        kernel = jax.random.uniform(k_w, shape, jnp.float32, -bound, bound).astype(dtype)
        bias = jax.random.uniform(k_b, (cout,), jnp.float32, -bound, bound).astype(dtype) if use_bias else None
        return kernel, bias
    kernel = jnp.asarray(rng.uniform(-bound, bound, shape).astype(np.float32), dtype)
    bias = jnp.asarray(rng.uniform(-bound, bound, (cout,)).astype(np.float32), dtype) if use_bias else None
    return kernel, bias


def torch_conv(in_features: int, out_features: int, kernel_size: int, *, stride: int = 1,
               padding: int | None = None, use_bias: bool = True, rngs: nnx.Rngs) -> Conv:
    """A zero-padded :class:`~ldc_jax.models.layers.Conv` with PyTorch's default ``Conv2d`` init."""
    conv = Conv(in_features, out_features, kernel_size, stride=stride, padding=padding,
                use_bias=use_bias, rngs=rngs)
    kernel, bias = torch_conv2d_init(rngs.params(), conv.kernel.shape, use_bias)
    conv.kernel.set_value(kernel)
    if use_bias:
        conv.bias.set_value(bias)
    return conv


class ReflectConv(nnx.Module):
    """3x3 convolution, stride 1, over a one-pixel reflection pad (``padding_mode="reflect"``)."""

    def __init__(self, in_features: int, out_features: int, *, use_bias: bool = True, rngs: nnx.Rngs):
        self.conv = torch_conv(in_features, out_features, 3, padding=0, use_bias=use_bias, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.conv(jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect"))


def upsample_nearest(x: jax.Array, factor: int = 2) -> jax.Array:
    """(N, H, W, C) -> (N, factor H, factor W, C), each pixel repeated (``mode="nearest"``)."""
    return jnp.repeat(jnp.repeat(x, factor, axis=1), factor, axis=2)
