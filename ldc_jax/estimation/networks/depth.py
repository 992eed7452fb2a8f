"""DispNet: STEPS's disparity network (ResNet encoder, five-scale sigmoid decoder), with
LDCNet's IAICD on the decoder's skip connections.

The decoder is STEPS's ``DispDecoder`` (its own, not Monodepth2's ELU decoder): for
level i = 4 .. 0, with ``f_i`` the encoder's features (``f_0`` at H/2 .. ``f_4`` at H/32):

- ``x_4 = up(leaky(conv_4(reduce_4(f_4))))``;
- ``x_i = up(leaky(concat(conv_i(x_{i+1}), reduce_i(f_i))))`` for i < 4, where
  ``reduce_i`` is a 1x1 convolution without bias, ``conv_i`` a reflection-padded 3x3
  and ``up`` nearest upsampling by 2 followed by a reflection-padded 3x3 and a leaky ReLU
  (slope 0.01);
- ``disp_i = sigmoid(dispconv_i(x_i))``, so disp_0 is at H and disp_4 at H/16.

**Where IAICD goes** (``fusion="iaicd"``; the paper does not say). The illumination-
affinitive differencing replaces ``reduce_i`` for the levels in ``fusion_levels``
(default 0-3): ``s_i = iaicd(f_i, W_i, gates_i(illumination), theta_i)`` with the
paper's form (centre on the input, per-pixel affinities). The argument:

1. The skip connections are where image content enters the depth decoder unprocessed.
   Local lights (lamps, headlights, their glare) are image structure, not geometry; the
   deep path has pooled them away, the skips carry them into every scale of the
   disparity. This mirrors depth completion, where IAICD acts on the image features that
   are fused into the depth branch.
2. Centring each encoder feature on its illumination-weighted neighbourhood lets the
   illumination decide, per pixel, how much of the local mean is differenced out: in
   evenly lit regions the centre is the plain neighbourhood, next to a light it leans
   away from the bright side.
3. ``reduce_i`` is 1x1, so IAICD there costs one weighted 3x3 neighbour sum per skip
   and no new convolution; ``theta`` starts at 0, so at initialisation the network is
   STEPS's, and training moves it.
4. Level 4 has no skip (its features open the decoder) and its H/32 grid is too coarse
   for the light structure the gates see.

``fusion="none"`` is the ablation: STEPS's decoder as released.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax import ops
from ldc_jax.estimation.networks.layers import ReflectConv, torch_conv, upsample_nearest
from ldc_jax.estimation.networks.resnet import ResNetEncoder
from ldc_jax.models.fusion import IlluminationGates

Fusion = Literal["none", "iaicd"]
DECODER_CHANNELS = (64, 64, 128, 256, 512)  # reduce_i / conv_i widths, levels 0..4


def _leaky(x: jax.Array) -> jax.Array:
    return jax.nn.leaky_relu(x, 0.01)


class IAICDSkip(nnx.Module):
    """A 1x1 skip reduction with illumination-affinitive differencing:
    ``W f - theta W c(f)``, ``c`` the neighbour centre weighted by per-pixel gates
    computed from the illumination (``models.fusion.IlluminationGates``, the paper's form)."""

    def __init__(self, in_features: int, out_features: int, level: int, *, rngs: nnx.Rngs):
        self.conv = torch_conv(in_features, out_features, 1, use_bias=False, rngs=rngs)
        self.gates = IlluminationGates(level, pool=False, rngs=rngs)
        self.theta = nnx.Param(jnp.zeros((1,), jnp.float32))

    def __call__(self, f: jax.Array, illumination: jax.Array) -> jax.Array:
        gates = self.gates(illumination.astype(f.dtype))
        return ops.iaicd(f, self.conv.kernel[...], gates, self.theta[...], centre_on="input",
                         conv=self.conv.conv_op)


class DispDecoder(nnx.Module):
    """STEPS's five-scale disparity decoder (module docstring), optionally with IAICD skips.

    ``__call__(features, illumination=None)``: ``features`` the encoder's five maps;
    ``illumination`` (N, H, W, 1) at the input resolution, needed with IAICD. Returns the
    disparities ``[disp_0 (N, H, W, 1), ..., disp_4 (N, H/16, W/16, 1)]`` in (0, 1).
    """

    def __init__(self, num_ch_enc: Sequence[int], *, fusion: Fusion = "none",
                 fusion_levels: Sequence[int] = (0, 1, 2, 3), rngs: nnx.Rngs):
        if fusion not in ("none", "iaicd"):
            raise ValueError(f"fusion must be 'none' or 'iaicd', got {fusion!r}")
        bad = [lv for lv in fusion_levels if lv not in (0, 1, 2, 3)]
        if bad:
            raise ValueError(f"fusion_levels must be among 0-3 (the levels with a skip), got {bad}")
        ch = DECODER_CHANNELS
        reduce, conv, up, disp = [], [], [], []
        for i in range(5):
            iaicd = fusion == "iaicd" and i in fusion_levels
            reduce.append(IAICDSkip(num_ch_enc[i], ch[i], 2 ** (i + 1), rngs=rngs) if iaicd
                          else torch_conv(num_ch_enc[i], ch[i], 1, use_bias=False, rngs=rngs))
            conv_in = ch[i] if i == 4 else ch[i + 1]
            conv.append(ReflectConv(conv_in, ch[i], rngs=rngs))
            up.append(ReflectConv(ch[i] if i == 4 else 2 * ch[i], ch[i], rngs=rngs))
            disp.append(ReflectConv(ch[i], 1, rngs=rngs))
        self.reduce, self.conv = nnx.List(reduce), nnx.List(conv)
        self.up, self.disp = nnx.List(up), nnx.List(disp)
        self.fusion = fusion

    def _skip(self, i: int, f: jax.Array, illumination: jax.Array | None) -> jax.Array:
        layer = self.reduce[i]
        if isinstance(layer, IAICDSkip):
            if illumination is None:
                raise ValueError("fusion='iaicd' needs the illumination")
            return layer(f, illumination)
        return layer(f)

    def __call__(self, features: Sequence[jax.Array], illumination: jax.Array | None = None
                 ) -> list[jax.Array]:
        if len(features) != 5:
            raise ValueError(f"the decoder takes 5 encoder features, got {len(features)}")
        disps: list[jax.Array] = [None] * 5  # type: ignore[list-item]
        x = self.conv[4](self._skip(4, features[4], illumination))
        for i in range(4, -1, -1):
            if i < 4:
                x = jnp.concatenate([self.conv[i](x), self._skip(i, features[i], illumination)], axis=-1)
            x = _leaky(self.up[i](upsample_nearest(_leaky(x))))
            disps[i] = jax.nn.sigmoid(self.disp[i](x))
        return disps


class DispNet(nnx.Module):
    """ResNet encoder + :class:`DispDecoder`: an image (N, H, W, 3) in [0, 1], H and W
    multiples of 32, -> five sigmoid disparities (scale 0 at H x W, scale s at H/2^s).

    STEPS's depth encoder: the max-pool-free ResNet with leaky ReLUs inside its blocks
    (``ResNetEncoder(leaky_blocks=True)``), 50 layers in its configs.
    """

    def __init__(self, num_layers: int = 50, *, fusion: Fusion = "none",
                 fusion_levels: Sequence[int] = (0, 1, 2, 3), rngs: nnx.Rngs):
        self.encoder = ResNetEncoder(num_layers, leaky_blocks=True, rngs=rngs)
        self.decoder = DispDecoder(self.encoder.num_ch_enc, fusion=fusion, fusion_levels=fusion_levels,
                                   rngs=rngs)

    def __call__(self, image: jax.Array, illumination: jax.Array | None = None) -> list[jax.Array]:
        h, w = image.shape[1:3]
        if h % 32 or w % 32:
            raise ValueError(f"DispNet needs an image whose sides are multiples of 32, got {h}x{w}")
        return self.decoder(self.encoder(image), illumination)
