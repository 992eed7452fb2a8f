"""ResNet encoders for self-supervised monocular depth (Monodepth2 / STEPS), Flax NNX.

Two forms of the same network, both with torchvision's blocks:

- ``maxpool=True``, torchvision's (and Monodepth2's) ResNet: 7x7 stem, 3x3 max-pool,
  ``layer1`` with stride 1.
- ``maxpool=False`` (the default), STEPS's ``ResNetWithoutPool``: no max-pool, ``layer1``
  with stride 2 instead. The output sizes are the same; ResNet-18/34's ``layer1.0`` then
  has a downsample shortcut that torchvision's network lacks.

STEPS's depth encoder also replaces the ReLUs inside every block by LeakyReLU
(``leaky_blocks=True``); its pose encoder keeps ReLU and stacks ``num_input_images``
frames along the channels.

Activations are NHWC, kernels HWIO. Attribute names follow torchvision's modules
(``ldc_jax.estimation.networks.torchvision_weights`` loads its state dicts)::

    conv1, bn1                              <- conv1, bn1
    layerL[B].conv1 / bn1 / conv2 / bn2     <- layerL.B.conv1 / bn1 / conv2 / bn2
    layerL[B].conv3 / bn3 (Bottleneck)      <- layerL.B.conv3 / bn3
    layerL[B].downsample_conv               <- layerL.B.downsample.0
    layerL[B].downsample_bn                 <- layerL.B.downsample.1

with ``Conv.kernel`` <- ``weight`` (OIHW -> HWIO) and ``BatchNorm.scale / bias / mean /
var`` <- ``weight / bias / running_mean / running_var``.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.models.layers import BatchNorm, Conv, _host_rng

Dtype = Any

RESNET_BLOCKS: dict[int, tuple[int, int, int, int]] = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3), 50: (3, 4, 6, 3)}
LEAKY_SLOPE = 0.01  # torch.nn.LeakyReLU's default, as STEPS uses it
INPUT_MEAN, INPUT_STD = 0.45, 0.225  # Monodepth2's input normalisation of [0, 1] images


def kaiming_fan_out_init(key: jax.Array, shape: tuple[int, ...], dtype: Dtype = jnp.float32) -> jax.Array:
    """torchvision's conv init, ``kaiming_normal_(mode="fan_out", nonlinearity="relu")``.

    Normal with std = sqrt(2 / (kh * kw * C_out)) for an HWIO ``shape``; drawn on the
    host from a concrete ``key`` (see ``ldc_jax.models.layers._host_rng``).
    """
    kh, kw, _, cout = shape
    std = math.sqrt(2.0 / (kh * kw * cout))
    rng = _host_rng(key)
    if rng is None:
        return (jax.random.normal(key, shape, jnp.float32) * std).astype(dtype)
    return jnp.asarray((rng.standard_normal(shape) * std).astype(np.float32), dtype)


def _conv(
    in_features: int,
    out_features: int,
    kernel_size: int,
    *,
    stride: int = 1,
    param_dtype: Dtype,
    rngs: nnx.Rngs,
) -> Conv:
    """A bias-free ``Conv`` with PyTorch padding ``k // 2`` and torchvision's kaiming init."""
    conv = Conv(
        in_features,
        out_features,
        kernel_size,
        stride=stride,
        padding=kernel_size // 2,
        use_bias=False,
        param_dtype=param_dtype,
        rngs=rngs,
    )
    shape = (kernel_size, kernel_size, in_features, out_features)
    conv.kernel.set_value(kaiming_fan_out_init(rngs.params(), shape, param_dtype))
    return conv


def _act(x: jax.Array, leaky: bool) -> jax.Array:
    return jax.nn.leaky_relu(x, LEAKY_SLOPE) if leaky else jax.nn.relu(x)


class BasicBlock(nnx.Module):
    """torchvision's BasicBlock: conv3x3(stride) bn act conv3x3 bn, + shortcut, act.

    (N, H, W, inplanes) -> (N, H / stride, W / stride, planes). The shortcut is
    ``downsample_conv`` (1x1, stride, no bias) + ``downsample_bn`` when ``downsample``.
    """

    expansion = 1

    def __init__(
        self,
        inplanes: int,
        planes: int,
        *,
        stride: int = 1,
        downsample: bool = False,
        leaky: bool = False,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        kw: dict[str, Any] = dict(param_dtype=param_dtype, rngs=rngs)
        self.conv1 = _conv(inplanes, planes, 3, stride=stride, **kw)
        self.bn1 = BatchNorm(planes, **kw)
        self.conv2 = _conv(planes, planes, 3, **kw)
        self.bn2 = BatchNorm(planes, **kw)
        self.downsample_conv = _conv(inplanes, planes, 1, stride=stride, **kw) if downsample else None
        self.downsample_bn = BatchNorm(planes, **kw) if downsample else None
        self.leaky = leaky

    def __call__(self, x: jax.Array) -> jax.Array:
        y = _act(self.bn1(self.conv1(x)), self.leaky)
        y = self.bn2(self.conv2(y))
        shortcut = x if self.downsample_conv is None else self.downsample_bn(self.downsample_conv(x))
        return _act(y + shortcut, self.leaky)


class Bottleneck(nnx.Module):
    """torchvision's Bottleneck (v1.5, the stride on the 3x3 conv):
    conv1x1 bn act conv3x3(stride) bn act conv1x1 bn, + shortcut, act.

    (N, H, W, inplanes) -> (N, H / stride, W / stride, 4 * planes).
    """

    expansion = 4

    def __init__(
        self,
        inplanes: int,
        planes: int,
        *,
        stride: int = 1,
        downsample: bool = False,
        leaky: bool = False,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        kw: dict[str, Any] = dict(param_dtype=param_dtype, rngs=rngs)
        out = planes * self.expansion
        self.conv1 = _conv(inplanes, planes, 1, **kw)
        self.bn1 = BatchNorm(planes, **kw)
        self.conv2 = _conv(planes, planes, 3, stride=stride, **kw)
        self.bn2 = BatchNorm(planes, **kw)
        self.conv3 = _conv(planes, out, 1, **kw)
        self.bn3 = BatchNorm(out, **kw)
        self.downsample_conv = _conv(inplanes, out, 1, stride=stride, **kw) if downsample else None
        self.downsample_bn = BatchNorm(out, **kw) if downsample else None
        self.leaky = leaky

    def __call__(self, x: jax.Array) -> jax.Array:
        y = _act(self.bn1(self.conv1(x)), self.leaky)
        y = _act(self.bn2(self.conv2(y)), self.leaky)
        y = self.bn3(self.conv3(y))
        shortcut = x if self.downsample_conv is None else self.downsample_bn(self.downsample_conv(x))
        return _act(y + shortcut, self.leaky)


def max_pool_3x3_s2(x: jax.Array) -> jax.Array:
    """``nn.MaxPool2d(3, stride=2, padding=1)`` on NHWC: the padding never wins (-inf)."""
    pad = ((0, 0), (1, 1), (1, 1), (0, 0))
    return jax.lax.reduce_window(x, -jnp.inf, jax.lax.max, (1, 3, 3, 1), (1, 2, 2, 1), pad)


class ResNetEncoder(nnx.Module):
    """ResNet-18/34/50 encoder returning the stem's and the four stages' features.

    Args:
      num_layers: 18, 34 (BasicBlock) or 50 (Bottleneck).
      num_input_images: frames stacked along the channels (the pose encoder: 2).
      maxpool: True for torchvision's / Monodepth2's network (max-pool, ``layer1``
        stride 1); False (default) for STEPS's ``ResNetWithoutPool`` (no max-pool,
        ``layer1`` stride 2).
      leaky_blocks: LeakyReLU (slope 0.01) instead of ReLU inside the blocks, as
        STEPS's depth encoder; the stem keeps ReLU.
      param_dtype: dtype of the kernels and BN affine parameters.
      rngs: the kernels are drawn from ``rngs.params()``.

    ``num_ch_enc`` is the channel count of each returned feature: (64, 64, 128, 256,
    512), the last four times 4 for ResNet-50. BatchNorm runs on batch statistics
    (training) until ``model.set_attributes(use_running_average=True)``.
    """

    def __init__(
        self,
        num_layers: int,
        *,
        num_input_images: int = 1,
        maxpool: bool = False,
        leaky_blocks: bool = False,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        if num_layers not in RESNET_BLOCKS:
            raise ValueError(f"num_layers must be one of {sorted(RESNET_BLOCKS)}, got {num_layers}")
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be >= 1, got {num_input_images}")
        block_type = Bottleneck if num_layers == 50 else BasicBlock
        kw: dict[str, Any] = dict(param_dtype=param_dtype, rngs=rngs)
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.maxpool = maxpool
        self.leaky_blocks = leaky_blocks
        e = block_type.expansion
        self.num_ch_enc: tuple[int, ...] = (64, 64 * e, 128 * e, 256 * e, 512 * e)

        self.conv1 = _conv(3 * num_input_images, 64, 7, stride=2, **kw)
        self.bn1 = BatchNorm(64, **kw)
        inplanes = 64
        layers = []
        for i, (planes, blocks) in enumerate(zip((64, 128, 256, 512), RESNET_BLOCKS[num_layers])):
            stride = 1 if (i == 0 and maxpool) else 2
            layer = []
            for b in range(blocks):
                s = stride if b == 0 else 1
                downsample = b == 0 and (s != 1 or inplanes != planes * e)
                layer.append(block_type(inplanes, planes, stride=s, downsample=downsample, leaky=leaky_blocks, **kw))
                inplanes = planes * e
            layers.append(nnx.List(layer))
        self.layer1, self.layer2, self.layer3, self.layer4 = layers

    def __call__(self, x: jax.Array) -> list[jax.Array]:
        """x: (N, H, W, 3 * num_input_images) images in [0, 1] (frames stacked on channels).

        Returns five NHWC features with ``num_ch_enc`` channels: the stem's at H/2 x W/2
        (after its ReLU, before the max-pool) and ``layer1``..``layer4``'s at H/4, H/8,
        H/16, H/32 (PyTorch's rounding: each stride-2 step maps H to ceil(H / 2)).
        """
        x = (x.astype(jnp.float32) - INPUT_MEAN) / INPUT_STD
        x = jax.nn.relu(self.bn1(self.conv1(x)))
        features = [x]
        if self.maxpool:
            x = max_pool_3x3_s2(x)
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            for block in layer:
                x = block(x)
            features.append(x)
        return features
