"""PoseNet: the relative camera motion between two frames (STEPS's pose encoder and decoder).

A ResNet (18 layers in STEPS's configs, max-pool free, plain ReLUs) on the two frames
stacked on the channels, then STEPS's ``PoseDecoder``: a 1x1 reduction to 256 channels,
two 3x3 convolutions, each followed by a ReLU, and two 1x1 heads of 3 channels, averaged
over the image and scaled by 0.01 (Monodepth2's scaling): the axis-angle (radians) and
the translation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax.estimation.networks.layers import torch_conv
from ldc_jax.estimation.networks.resnet import ResNetEncoder


class PoseDecoder(nnx.Module):
    """The deepest encoder feature (N, h, w, C) -> (axis-angle (N, 3), translation (N, 3))."""

    def __init__(self, in_features: int, *, rngs: nnx.Rngs):
        self.reduce = torch_conv(in_features, 256, 1, rngs=rngs)
        self.conv1 = torch_conv(256, 256, 3, rngs=rngs)
        self.conv2 = torch_conv(256, 256, 3, rngs=rngs)
        self.axis = torch_conv(256, 3, 1, rngs=rngs)
        self.translation = torch_conv(256, 3, 1, rngs=rngs)

    def __call__(self, f: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = jax.nn.relu(self.reduce(f))
        x = jax.nn.relu(self.conv1(x))
        x = jax.nn.relu(self.conv2(x))
        return (0.01 * jnp.mean(self.axis(x), axis=(1, 2)),
                0.01 * jnp.mean(self.translation(x), axis=(1, 2)))


class PoseNet(nnx.Module):
    """Two frames (N, H, W, 3) each in [0, 1], earlier frame first, -> (axis-angle (N, 3),
    translation (N, 3)) of the motion between them (``estimation.geometry.pose_from_network``
    turns it into ``cam_T_cam``)."""

    def __init__(self, num_layers: int = 18, *, rngs: nnx.Rngs):
        self.encoder = ResNetEncoder(num_layers, num_input_images=2, rngs=rngs)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[-1], rngs=rngs)

    def __call__(self, first: jax.Array, second: jax.Array) -> tuple[jax.Array, jax.Array]:
        return self.decoder(self.encoder(jnp.concatenate([first, second], axis=-1))[-1])
