"""STEPS's disparity and pose networks (ldc_jax.estimation.networks.depth / pose / layers).

The decoders are checked against plain-torch restatements of STEPS's ``DispDecoder`` and
``PoseDecoder`` carrying the same weights; the IAICD skips against a NumPy float64
restatement of the illumination-gated differencing; PoseNet's frame order, DispNet's size
check and the PyTorch-default initialisation of ``torch_conv`` directly.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from types import ModuleType
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax import ops
from ldc_jax.estimation.networks.depth import DECODER_CHANNELS, DispDecoder, DispNet, IAICDSkip
from ldc_jax.estimation.networks.layers import ReflectConv, torch_conv, torch_conv2d_init
from ldc_jax.estimation.networks.pose import PoseDecoder, PoseNet
from ldc_jax.models.layers import Conv

N, H, W = 2, 64, 96
NUM_CH_ENC = (64, 64, 128, 256, 512)
FEATURE_SIZES = [(H // 2 ** (i + 1), W // 2 ** (i + 1)) for i in range(5)]  # 32x48 .. 2x3


def _rel(a: Any, b: Any) -> float:
    """Norm-relative error ||a - b|| / ||b||."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _features(seed: int = 0) -> list[jax.Array]:
    """Random post-ReLU-like encoder features (N, h_i, w_i, C_i) for a 64x96 input."""
    rng = np.random.default_rng(seed)
    return [jnp.asarray(rng.uniform(0.0, 2.0, (N, h, w, c)).astype(np.float32))
            for (h, w), c in zip(FEATURE_SIZES, NUM_CH_ENC)]


def _illumination(h: int, w: int, seed: int = 1) -> jax.Array:
    """A smooth illumination map (N, h, w, 1) in [0, 1] with a bright spot, plus noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    spot = np.exp(-((yy - 0.3) ** 2 + (xx - 0.6) ** 2) / 0.02)
    img = 0.2 + 0.7 * spot[None, ..., None] + 0.1 * rng.uniform(size=(N, h, w, 1))
    return jnp.asarray(img.astype(np.float32))


@pytest.fixture(scope="module")
def torch_module() -> Iterator[ModuleType]:
    """torch, run on one thread (beside XLA's pool on a 2-core machine), restored after."""
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield torch
    torch.set_num_threads(threads)


def _copy_conv(torch: ModuleType, dst: Any, src: Conv) -> None:
    """Our HWIO kernel (and bias) into a torch ``Conv2d`` (OIHW)."""
    with torch.no_grad():
        dst.weight.copy_(torch.from_numpy(np.asarray(src.kernel[...]).transpose(3, 2, 0, 1).copy()))
        if src.bias is None:
            assert dst.bias is None
        else:
            dst.bias.copy_(torch.from_numpy(np.asarray(src.bias[...]).copy()))


def _nchw(torch: ModuleType, x: jax.Array) -> Any:
    return torch.from_numpy(np.asarray(x).transpose(0, 3, 1, 2).copy())


# --------------------------------------------------------------------------- DispDecoder


def _torch_disp_decoder(torch: ModuleType, num_ch_enc: Sequence[int]) -> Any:
    """STEPS's DispDecoder restated in plain torch (NCHW): per level i = 4 .. 0,
    ``reduce_i`` 1x1 without bias, ``conv_i`` a reflect-padded 3x3, then LeakyReLU,
    nearest x2, reflect 3x3, LeakyReLU (its UpConv3x3) and a sigmoid of a reflect 3x3."""
    nn, F = torch.nn, torch.nn.functional
    ch = (64, 64, 128, 256, 512)

    def conv3x3(cin: int, cout: int) -> Any:
        return nn.Conv2d(cin, cout, 3, padding=1, padding_mode="reflect")

    class TorchDispDecoder(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.reduce = nn.ModuleList(nn.Conv2d(num_ch_enc[i], ch[i], 1, bias=False) for i in range(5))
            self.conv = nn.ModuleList(conv3x3(ch[i] if i == 4 else ch[i + 1], ch[i]) for i in range(5))
            self.up = nn.ModuleList(conv3x3(ch[i] if i == 4 else 2 * ch[i], ch[i]) for i in range(5))
            self.disp = nn.ModuleList(conv3x3(ch[i], 1) for i in range(5))
            self.leaky = nn.LeakyReLU()

        def forward(self, feats: list) -> list:
            disps = [None] * 5
            x = None
            for i in range(4, -1, -1):
                if i == 4:
                    x = self.conv[4](self.reduce[4](feats[4]))
                else:
                    x = torch.cat([self.conv[i](x), self.reduce[i](feats[i])], dim=1)
                x = self.leaky(x)
                x = self.leaky(self.up[i](F.interpolate(x, scale_factor=2.0, mode="nearest")))
                disps[i] = torch.sigmoid(self.disp[i](x))
            return disps

    return TorchDispDecoder()


def _copy_decoder_to_torch(torch: ModuleType, ref: Any, dec: DispDecoder) -> None:
    for i in range(5):
        _copy_conv(torch, ref.reduce[i], dec.reduce[i])
        _copy_conv(torch, ref.conv[i], dec.conv[i].conv)
        _copy_conv(torch, ref.up[i], dec.up[i].conv)
        _copy_conv(torch, ref.disp[i], dec.disp[i].conv)


def test_disp_decoder_matches_torch_steps(torch_module: ModuleType) -> None:
    """All five disparities of ``fusion="none"`` equal STEPS's decoder with the same weights."""
    torch = torch_module
    dec = DispDecoder(NUM_CH_ENC, rngs=nnx.Rngs(0))
    assert isinstance(dec.conv[0], ReflectConv) and not any(isinstance(r, IAICDSkip) for r in dec.reduce)
    ref = _torch_disp_decoder(torch, NUM_CH_ENC)
    _copy_decoder_to_torch(torch, ref, dec)

    feats = _features()
    ours = [np.asarray(d) for d in dec(feats)]
    with torch.no_grad():
        theirs = [d.numpy().transpose(0, 2, 3, 1) for d in ref([_nchw(torch, f) for f in feats])]

    expected = [(N, H // 2 ** s, W // 2 ** s, 1) for s in range(5)]  # disp_0 at 64x96 .. disp_4 at 4x6
    assert [d.shape for d in ours] == expected
    assert [d.shape for d in theirs] == expected
    for s, (a, b) in enumerate(zip(ours, theirs)):
        assert np.all((a > 0) & (a < 1))
        assert _rel(a, b) <= 1e-5, (s, _rel(a, b))
        # The informative part, the deviation from sigmoid(0) = 0.5, agrees too (the
        # disparities of an untrained decoder sit close to 0.5).
        assert np.std(b) > 1e-3, (s, np.std(b))
        assert _rel(a - 0.5, b - 0.5) <= 1e-3, (s, _rel(a - 0.5, b - 0.5))


# --------------------------------------------------------------------------- PoseDecoder / PoseNet


def _torch_pose_decoder(torch: ModuleType, in_features: int) -> Any:
    """STEPS's PoseDecoder restated: 1x1 reduce to 256, two zero-padded 3x3, ReLUs, two
    1x1 heads of 3 channels averaged over H, W and scaled by 0.01."""
    nn = torch.nn

    class TorchPoseDecoder(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.reduce = nn.Conv2d(in_features, 256, 1)
            self.conv1 = nn.Conv2d(256, 256, 3, 1, 1)
            self.conv2 = nn.Conv2d(256, 256, 3, 1, 1)
            self.axis_conv = nn.Conv2d(256, 3, 1)
            self.trans_conv = nn.Conv2d(256, 3, 1)
            self.relu = nn.ReLU()

        def forward(self, f: Any) -> tuple:
            x = self.relu(self.reduce(f))
            x = self.relu(self.conv1(x))
            x = self.relu(self.conv2(x))
            return (self.axis_conv(x).mean(3).mean(2) * 0.01, self.trans_conv(x).mean(3).mean(2) * 0.01)

    return TorchPoseDecoder()


def test_pose_decoder_matches_torch_steps(torch_module: ModuleType) -> None:
    """Axis-angle and translation (B, 3) equal STEPS's pose decoder with the same weights."""
    torch = torch_module
    dec = PoseDecoder(512, rngs=nnx.Rngs(1))
    ref = _torch_pose_decoder(torch, 512)
    for dst, src in ((ref.reduce, dec.reduce), (ref.conv1, dec.conv1), (ref.conv2, dec.conv2),
                     (ref.axis_conv, dec.axis), (ref.trans_conv, dec.translation)):
        _copy_conv(torch, dst, src)

    # 4x6 rather than PoseNet's 2x3 at 64x96, so the 3x3s' zero padding is not everything.
    f = jnp.asarray(np.random.default_rng(2).uniform(0.0, 2.0, (N, 4, 6, 512)).astype(np.float32))
    axis, trans = (np.asarray(o) for o in dec(f))
    with torch.no_grad():
        ref_axis, ref_trans = (o.numpy() for o in ref(_nchw(torch, f)))
    assert axis.shape == trans.shape == ref_axis.shape == (N, 3)
    assert np.abs(ref_axis).max() > 1e-5 and np.abs(ref_trans).max() > 1e-5
    assert _rel(axis, ref_axis) <= 1e-5, _rel(axis, ref_axis)
    assert _rel(trans, ref_trans) <= 1e-5, _rel(trans, ref_trans)


def test_posenet_shapes_and_frame_order() -> None:
    """(B, 3), (B, 3) outputs; the encoder sees the 6 channels [first, second]."""
    model = PoseNet(18, rngs=nnx.Rngs(0))
    model.set_attributes(use_running_average=True)  # per-sample outputs
    assert model.encoder.conv1.kernel.shape[2] == 6
    rng = np.random.default_rng(3)
    first, second = (jnp.asarray(rng.uniform(0.0, 1.0, (N, H, W, 3)).astype(np.float32)) for _ in range(2))

    forward = nnx.jit(lambda m, a, b: m(a, b))
    axis, trans = forward(model, first, second)
    assert axis.shape == trans.shape == (N, 3)
    assert axis.dtype == trans.dtype == jnp.float32
    assert np.all(np.isfinite(axis)) and np.all(np.isfinite(trans))

    manual = nnx.jit(lambda m, x: m.decoder(m.encoder(x)[-1]))
    m_axis, m_trans = manual(model, jnp.concatenate([first, second], axis=-1))
    np.testing.assert_allclose(axis, m_axis, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(trans, m_trans, rtol=1e-6, atol=1e-9)

    s_axis, s_trans = forward(model, second, first)
    assert _rel(s_axis, axis) > 1e-3 and _rel(s_trans, trans) > 1e-3


# --------------------------------------------------------------------------- IAICD skips


def _reflect(idx: np.ndarray, n: int) -> np.ndarray:
    """Reflection without repeating the edge: -1 -> 1, n -> n - 2."""
    idx = np.where(idx < 0, -idx, idx)
    return np.where(idx > n - 1, 2 * (n - 1) - idx, idx)


def _centre_numpy(f: np.ndarray, affinity: np.ndarray) -> np.ndarray:
    """``c[n, y, x] = sum_k a[n, y, x, k] f[n, y + dy_k, x + dx_k]``, k = 3 (dy + 1) + (dx + 1),
    reflected at the borders, float64."""
    _, h, w, _ = f.shape
    c = np.zeros_like(f)
    k = 0
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            rows, cols = _reflect(np.arange(h) + dy, h), _reflect(np.arange(w) + dx, w)
            c += affinity[..., k:k + 1] * f[:, rows][:, :, cols]
            k += 1
    return c


def test_iaicd_skip_theta_zero_and_by_hand() -> None:
    """theta = 0: the plain 1x1 conv; theta = 0.7: ``W f - 0.7 W c`` with c the gated centre."""
    cin, cout, level, h, w = 8, 5, 2, 12, 16
    skip = IAICDSkip(cin, cout, level, rngs=nnx.Rngs(4))
    np.testing.assert_array_equal(np.asarray(skip.theta[...]), 0.0)
    f = jnp.asarray(np.random.default_rng(5).normal(size=(N, h, w, cin)).astype(np.float32))
    illumination = _illumination(level * h, level * w)

    plain = np.asarray(ops.conv2d(f, skip.conv.kernel[...]))
    np.testing.assert_allclose(np.asarray(skip(f, illumination)), plain, rtol=1e-6, atol=1e-7)

    gates = np.asarray(skip.gates(illumination), np.float64)
    assert gates.shape == (N, h, w, 9)
    assert np.count_nonzero(gates) > gates.size // 4  # not a degenerate (all-zero) affinity
    skip.theta.set_value(jnp.full((1,), 0.7, jnp.float32))
    ours = np.asarray(skip(f, illumination))

    f64, kernel = np.asarray(f, np.float64), np.asarray(skip.conv.kernel[...], np.float64)[0, 0]
    centre = _centre_numpy(f64, gates)
    expected = np.einsum("nhwi,io->nhwo", f64, kernel) - 0.7 * np.einsum("nhwi,io->nhwo", centre, kernel)
    assert _rel(ours, expected) <= 1e-5, _rel(ours, expected)
    assert _rel(plain, expected) > 1e-2  # the differencing term matters


def _copy_param(dst: nnx.Param, src: nnx.Param) -> None:
    dst.set_value(jnp.asarray(src[...]))


def test_disp_decoder_iaicd_levels_and_theta_zero() -> None:
    """IAICD skips exactly at ``fusion_levels``; with theta 0 the disparities of fusion="none"."""
    default = DispDecoder(NUM_CH_ENC, fusion="iaicd", rngs=nnx.Rngs(6))
    assert [isinstance(r, IAICDSkip) for r in default.reduce] == [True] * 4 + [False]

    fused = DispDecoder(NUM_CH_ENC, fusion="iaicd", fusion_levels=(0, 2), rngs=nnx.Rngs(7))
    assert [isinstance(r, IAICDSkip) for r in fused.reduce] == [True, False, True, False, False]
    assert all(isinstance(fused.reduce[i], Conv) for i in (1, 3, 4))
    for i in (0, 2):
        np.testing.assert_array_equal(np.asarray(fused.reduce[i].theta[...]), 0.0)
        assert fused.reduce[i].conv.kernel.shape == (1, 1, NUM_CH_ENC[i], DECODER_CHANNELS[i])

    plain = DispDecoder(NUM_CH_ENC, rngs=nnx.Rngs(8))
    for i in range(5):
        src = fused.reduce[i].conv if isinstance(fused.reduce[i], IAICDSkip) else fused.reduce[i]
        _copy_param(plain.reduce[i].kernel, src.kernel)
        for name in ("conv", "up", "disp"):
            _copy_param(getattr(plain, name)[i].conv.kernel, getattr(fused, name)[i].conv.kernel)
            _copy_param(getattr(plain, name)[i].conv.bias, getattr(fused, name)[i].conv.bias)

    feats, illumination = _features(), _illumination(H, W)
    want = [np.asarray(d) for d in plain(feats)]
    got = [np.asarray(d) for d in fused(feats, illumination)]
    for s, (a, b) in enumerate(zip(got, want)):
        assert a.shape == b.shape == (N, H // 2 ** s, W // 2 ** s, 1)
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, err_msg=f"disp_{s}")

    fused.reduce[0].theta.set_value(jnp.full((1,), 0.7, jnp.float32))  # the illumination now counts
    moved = np.asarray(fused(feats, illumination)[0])
    assert np.abs(moved - want[0]).max() > 1e-4

    with pytest.raises(ValueError, match="illumination"):
        fused(feats)
    with pytest.raises(ValueError, match="fusion_levels"):
        DispDecoder(NUM_CH_ENC, fusion="iaicd", fusion_levels=(4,), rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="bogus"):
        DispDecoder(NUM_CH_ENC, fusion="bogus", rngs=nnx.Rngs(0))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- DispNet, init


def test_dispnet_rejects_sides_not_multiple_of_32() -> None:
    model = DispNet(18, rngs=nnx.Rngs(0))
    for h, w in ((48, 64), (64, 80)):
        with pytest.raises(ValueError, match=f"{h}x{w}"):
            model(jnp.zeros((1, h, w, 3), jnp.float32))


def test_torch_conv_init_is_pytorch_default() -> None:
    """Weights and bias uniform in +-1/sqrt(fan_in), fan_in = kh kw C_in, covering the range."""
    conv = torch_conv(16, 8, 3, rngs=nnx.Rngs(9))
    kernel, bias = np.asarray(conv.kernel[...]), np.asarray(conv.bias[...])
    assert kernel.shape == (3, 3, 16, 8) and bias.shape == (8,)
    bound = 1.0 / np.sqrt(3 * 3 * 16)
    assert np.abs(kernel).max() <= bound and np.abs(bias).max() <= bound
    assert kernel.max() > 0.9 * bound and kernel.min() < -0.9 * bound
    assert abs(kernel.std() / (bound / np.sqrt(3.0)) - 1) < 0.1  # the std of U(-b, b)
    assert np.abs(bias).max() > 0.3 * bound and len(np.unique(bias)) == 8
    assert torch_conv(16, 8, 3, use_bias=False, rngs=nnx.Rngs(9)).bias is None

    # The bias covers its range too (8 draws are too few to ask that of the conv above),
    # drawn on the host from a concrete key and with jax.random under tracing.
    shape = (3, 3, 16, 512)
    host = torch_conv2d_init(jax.random.key(10), shape, True)
    traced = jax.jit(lambda key: torch_conv2d_init(key, shape, True))(jax.random.key(11))
    for k, b in (host, traced):
        k, b = np.asarray(k), np.asarray(b)
        assert np.abs(k).max() <= bound and np.abs(b).max() <= bound
        assert k.max() > 0.9 * bound and k.min() < -0.9 * bound
        assert b.max() > 0.9 * bound and b.min() < -0.9 * bound
