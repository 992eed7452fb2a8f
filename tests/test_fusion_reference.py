"""Value references for the fusions that the parity fixtures do not cover.

- ``GuideFusion`` against a float64 loop of GuideNet's guided convolution, written from
  GuideNet's own definitions (``kakaxi314/GuideNet``: ``Guide.forward`` and the CUDA
  kernel ``conv2d_kernel_lf``: kernel channel ``c * 9 + (i + 1) * 3 + (j + 1)`` weighs
  neighbour ``(r + i, col + j)`` of channel ``c``, zero outside the image; the C x C mix
  ``bmm(view(B, C_out, C_in), local)``).
- ``IAICDFusion(form="paper")`` (``variant="paper"``) against a float64 loop of Eq. 8 with
  per-pixel gates from the illumination.
Both in eval mode with non-trivial batch-norm statistics.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.models.fusion import GuideFusion, IAICDFusion
from ldc_jax.models.layers import BatchNorm, Conv
from tests.reference_ops import OFFSETS, conv2d_loops, iaicd_input_loops


def _randomise(module: nnx.Module, seed: int) -> None:
    """Every parameter and batch statistic drawn at random (variances positive), eval mode."""
    rng = np.random.default_rng(seed)
    for _, m in nnx.iter_modules(module):
        if isinstance(m, BatchNorm):
            c = m.scale[...].shape[0]
            m.scale[...] = jnp.asarray(rng.uniform(0.5, 1.5, c), jnp.float32)
            m.bias[...] = jnp.asarray(rng.normal(0, 0.2, c), jnp.float32)
            m.mean[...] = jnp.asarray(rng.normal(0, 0.3, c), jnp.float32)
            m.var[...] = jnp.asarray(rng.uniform(0.5, 2.0, c), jnp.float32)
        elif isinstance(m, Conv):
            m.kernel[...] = jnp.asarray(rng.normal(0, 0.3, m.kernel[...].shape), jnp.float32)
            if m.bias is not None:
                m.bias[...] = jnp.asarray(rng.normal(0, 0.1, m.bias[...].shape), jnp.float32)
    module.eval()


def _f64(a) -> np.ndarray:
    return np.asarray(a, np.float64)


def _conv(x, conv: Conv, stride: int = 1) -> np.ndarray:
    y = conv2d_loops(x, _f64(conv.kernel[...]), stride)
    return y + _f64(conv.bias[...]) if conv.bias is not None else y


def _bn(x, bn: BatchNorm) -> np.ndarray:
    return (x - _f64(bn.mean[...])) / np.sqrt(_f64(bn.var[...]) + bn.epsilon) * _f64(bn.scale[...]) + _f64(bn.bias[...])


def _relu(x):
    return np.maximum(x, 0.0)


def guide_reference(m: GuideFusion, depth, image) -> np.ndarray:
    depth, image = _f64(depth), _f64(image)
    n, h, w, c = depth.shape
    both = np.concatenate([depth, image], axis=-1)
    kernels = _conv(_relu(_conv(both, m.conv11)), m.conv12)  # (n, h, w, 9c), channel c * 9 + tap
    local = np.zeros_like(depth)
    for r in range(h):
        for col in range(w):
            for ch in range(c):
                for i in (-1, 0, 1):
                    for j in (-1, 0, 1):
                        if 0 <= r + i < h and 0 <= col + j < w:
                            local[:, r, col, ch] += (depth[:, r + i, col + j, ch]
                                                     * kernels[:, r, col, ch * 9 + (i + 1) * 3 + (j + 1)])
    local = _relu(_bn(local, m.local_bn))
    pooled = _relu(_conv(both, m.conv21)).mean(axis=(1, 2), keepdims=True)
    mix = _conv(pooled, m.conv22).reshape(n, c, c)  # [n, out, in]
    mixed = np.zeros_like(local)
    for b in range(n):
        for o in range(c):
            for i in range(c):
                mixed[b, ..., o] += mix[b, o, i] * local[b, ..., i]
    out = _relu(_bn(mixed, m.br))
    return _relu(_bn(_conv(out, m.conv3.conv), m.conv3.bn))


def test_guide_fusion_matches_guidenets_guided_convolution():
    c = 3
    m = GuideFusion(c, kernel_size=1, rngs=nnx.Rngs(0))
    _randomise(m, 1)
    rng = np.random.default_rng(2)
    depth, image = rng.normal(size=(2, 5, 6, c)), rng.normal(size=(2, 5, 6, c))
    got = m(jnp.asarray(depth, jnp.float32), jnp.asarray(image, jnp.float32), jnp.zeros((2, 5, 6, 1)))
    want = guide_reference(m, depth, image)
    assert np.abs(want).max() > 0.1  # not a sea of ReLU zeros
    np.testing.assert_allclose(np.asarray(got, np.float64), want, rtol=1e-4, atol=1e-5)


def paper_iaicd_reference(m: IAICDFusion, depth, image, illumination) -> np.ndarray:
    """Eq. 8 with per-pixel gates: ``n'[p0] = sum_n w[pn] (x[p0 + pn] - theta * c[p0])``,
    ``c[p0] = sum_k M_k[p0] x[p0 + p_k]``, M the gates normalised by ``sum_k |g_k|``."""
    g = _f64(illumination)
    for k, conv in enumerate(m.gates.convs):
        g = _conv(g, conv, stride=1 if (k == 0 and m.level == 1) else 2)
    g = _relu(_bn(g, m.gates.bn))
    gates = g / (np.abs(g).sum(axis=-1, keepdims=True) + 1e-8)
    assert gates.shape[:3] == image.shape[:3] and len(OFFSETS) == gates.shape[-1]
    fused = iaicd_input_loops(_f64(image), _f64(m.conv.kernel[...]), gates, float(m.theta[...][0]), pad="reflect")
    both = np.concatenate([fused, _f64(depth)], axis=-1)
    return _relu(_bn(_conv(both, m.conv_rgbd.conv), m.conv_rgbd.bn))


def test_paper_iaicd_fusion_matches_eq8_with_per_pixel_gates():
    c, level = 3, 2
    m = IAICDFusion(c, level, form="paper", attention=False, rngs=nnx.Rngs(0))
    _randomise(m, 3)
    m.theta[...] = jnp.asarray([0.7], jnp.float32)
    rng = np.random.default_rng(4)
    depth, image = rng.normal(size=(2, 4, 6, c)), rng.normal(size=(2, 4, 6, c))
    illumination = rng.uniform(0.1, 1.0, size=(2, 8, 12, 1))  # full resolution, 2x the level
    got = m(jnp.asarray(depth, jnp.float32), jnp.asarray(image, jnp.float32),
            jnp.asarray(illumination, jnp.float32))
    want = paper_iaicd_reference(m, depth, image, illumination)
    assert np.abs(want).max() > 0.1
    np.testing.assert_allclose(np.asarray(got, np.float64), want, rtol=1e-4, atol=1e-5)
