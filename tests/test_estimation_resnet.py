"""The ResNet encoder (ldc_jax.estimation.networks.resnet) and its torchvision loader
against a plain-torch reference that reproduces torchvision's ResNet module names (so
its state dict has torchvision's keys) and STEPS's variants (no max-pool, LeakyReLU
blocks, stacked input frames). torchvision itself, when importable, is compared too.

``fc.*`` and ``*.num_batches_tracked`` are ignored by the loader: in neither list of
its report (test_report_*).
"""

from __future__ import annotations

import copy
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax.estimation.networks import torchvision_weights as tw
from ldc_jax.estimation.networks.resnet import ResNetEncoder
from ldc_jax.models.layers import BatchNorm
from tests.conftest import run_python

try:
    import torch
    from torch import nn
except ImportError:  # the torch tests skip through the `torch_module` fixture
    torch = None
    nn = None

N, H, W = 2, 64, 96


def _flat(model: ResNetEncoder) -> dict[str, np.ndarray]:
    """Every Param and BatchStat by its dotted path."""
    state = nnx.state(model, (nnx.Param, nnx.BatchStat))
    return {".".join(map(str, p)): np.asarray(v[...]) for p, v in nnx.to_flat_state(state)}


@nnx.jit
def _forward(model: ResNetEncoder, x: jax.Array) -> list[jax.Array]:
    return model(x)


def _features(model: ResNetEncoder, x: np.ndarray, *, train: bool) -> list[np.ndarray]:
    model.set_attributes(use_running_average=not train)
    return [np.asarray(f) for f in _forward(model, jnp.asarray(x))]


def _images(channels: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 1.0, (N, H, W, channels)).astype(np.float32)


# --------------------------------------------------------------------------- without torch


@pytest.mark.parametrize("num_layers", [18, 34, 50])
@pytest.mark.parametrize("maxpool", [False, True])
def test_output_shapes_and_channels(num_layers, maxpool):
    model = ResNetEncoder(num_layers, maxpool=maxpool, rngs=nnx.Rngs(0))
    e = 4 if num_layers == 50 else 1
    assert model.num_ch_enc == (64, 64 * e, 128 * e, 256 * e, 512 * e)
    graphdef, state = nnx.split(model)

    def f(state, x):
        return nnx.merge(graphdef, state)(x)

    out = jax.eval_shape(f, state, jax.ShapeDtypeStruct((N, H, W, 3), jnp.float32))
    sizes = [(H // 2, W // 2), (H // 4, W // 4), (H // 8, W // 8), (H // 16, W // 16), (H // 32, W // 32)]
    assert [o.shape for o in out] == [(N, h, w, c) for (h, w), c in zip(sizes, model.num_ch_enc)]
    assert all(o.dtype == jnp.float32 for o in out)
    # Only ResNet-18/34's layer1.0 depends on the form: a downsample without the max-pool.
    assert (model.layer1[0].downsample_conv is None) == (maxpool and num_layers != 50)

    keys = tw.torchvision_keys(model)  # the loader's map covers every variable
    assert set(keys) == set(_flat(model))
    assert keys["layer1.0.conv1.kernel"] == "layer1.0.conv1.weight"
    assert keys["layer2.0.downsample_conv.kernel"] == "layer2.0.downsample.0.weight"
    assert keys["layer2.0.downsample_bn.var"] == "layer2.0.downsample.1.running_var"


def test_rejects_other_depths():
    with pytest.raises(ValueError, match=r"\[18, 34, 50\]"):
        ResNetEncoder(101, rngs=nnx.Rngs(0))


def test_init_is_kaiming_fan_out_and_deterministic():
    model = ResNetEncoder(50, num_input_images=2, rngs=nnx.Rngs(0))
    # Kernels whose fan_in and fan_out differ, so fan_in (or the project's truncated
    # released init) would give another std.
    for kernel in (model.conv1.kernel, model.layer1[0].conv3.kernel, model.layer4[0].conv1.kernel):
        k = np.asarray(kernel[...])
        kh, kw, cin, cout = k.shape
        assert cin != cout
        std = np.sqrt(2.0 / (kh * kw * cout))
        assert abs(k.std() / std - 1) < 0.03, (k.shape, k.std(), std)
        assert abs(k.mean()) < 0.05 * std
        assert np.abs(k).max() > 3 * std  # a normal, not truncated at 2 std
    for bn in (model.bn1, model.layer2[1].bn3, model.layer4[0].downsample_bn):
        np.testing.assert_array_equal(np.asarray(bn.scale[...]), 1.0)
        np.testing.assert_array_equal(np.asarray(bn.bias[...]), 0.0)
        np.testing.assert_array_equal(np.asarray(bn.mean[...]), 0.0)
        np.testing.assert_array_equal(np.asarray(bn.var[...]), 1.0)

    a, b = ResNetEncoder(18, rngs=nnx.Rngs(3)), ResNetEncoder(18, rngs=nnx.Rngs(3))
    c = ResNetEncoder(18, rngs=nnx.Rngs(4))
    fa, fb, fc = _flat(a), _flat(b), _flat(c)
    assert all(np.array_equal(fa[k], fb[k]) for k in fa)
    assert not np.array_equal(fa["layer2.0.conv1.kernel"], fc["layer2.0.conv1.kernel"])


def test_set_attributes_switches_every_batch_norm():
    model = ResNetEncoder(18, rngs=nnx.Rngs(0))
    bns = [m for _, m in nnx.iter_modules(model) if isinstance(m, BatchNorm)]
    assert len(bns) == 21 and not any(bn.use_running_average for bn in bns)
    model.set_attributes(use_running_average=True)
    assert all(bn.use_running_average for bn in bns)


def test_pth_without_torch_says_to_convert(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    path = tmp_path / "resnet18.pth"
    path.write_bytes(b"")
    with pytest.raises(ValueError) as info:
        tw.load_torchvision_resnet(ResNetEncoder(18, rngs=nnx.Rngs(0)), path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and ".npz" in msg and "torch" in msg


# --------------------------------------------------------------------------- torch reference


@pytest.fixture(scope="module")
def torch_module():
    torch = pytest.importorskip("torch")
    # One thread: beside XLA's pool, torch's two OpenMP threads ran these small
    # convolutions up to 40x slower on a 2-core machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield torch
    torch.set_num_threads(threads)


if nn is not None:

    def _act(leaky: bool) -> nn.Module:
        return nn.LeakyReLU() if leaky else nn.ReLU()

    class TorchBasicBlock(nn.Module):
        """torchvision.models.resnet.BasicBlock (STEPS's LeakyReluBasicBlock when leaky)."""

        expansion = 1

        def __init__(self, inplanes, planes, stride=1, downsample=None, leaky=False):
            super().__init__()
            self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.relu = _act(leaky)
            self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.downsample = downsample

        def forward(self, x):
            identity = x if self.downsample is None else self.downsample(x)
            out = self.relu(self.bn1(self.conv1(x)))
            out = self.bn2(self.conv2(out))
            return self.relu(out + identity)

    class TorchBottleneck(nn.Module):
        """torchvision.models.resnet.Bottleneck (v1.5: stride on conv2)."""

        expansion = 4

        def __init__(self, inplanes, planes, stride=1, downsample=None, leaky=False):
            super().__init__()
            self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
            self.bn3 = nn.BatchNorm2d(planes * 4)
            self.relu = _act(leaky)
            self.downsample = downsample

        def forward(self, x):
            identity = x if self.downsample is None else self.downsample(x)
            out = self.relu(self.bn1(self.conv1(x)))
            out = self.relu(self.bn2(self.conv2(out)))
            out = self.bn3(self.conv3(out))
            return self.relu(out + identity)

    class TorchResNet(nn.Module):
        """torchvision's ResNet (``maxpool=True``) or STEPS's ResNetWithoutPool; forward
        returns [stem, layer1, ..., layer4] of (x - 0.45) / 0.225 as STEPS's encoders."""

        def __init__(self, num_layers, *, num_input_images=1, maxpool=True, leaky=False):
            super().__init__()
            block = TorchBottleneck if num_layers == 50 else TorchBasicBlock
            blocks = {18: [2, 2, 2, 2], 34: [3, 4, 6, 3], 50: [3, 4, 6, 3]}[num_layers]
            self.use_maxpool = maxpool
            self.leaky = leaky
            self.inplanes = 64
            self.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.relu = nn.ReLU()
            self.maxpool = nn.MaxPool2d(3, 2, 1)
            self.layer1 = self._make_layer(block, 64, blocks[0], 1 if maxpool else 2)
            self.layer2 = self._make_layer(block, 128, blocks[1], 2)
            self.layer3 = self._make_layer(block, 256, blocks[2], 2)
            self.layer4 = self._make_layer(block, 512, blocks[3], 2)
            self.avgpool = nn.AdaptiveAvgPool2d(1)
            self.fc = nn.Linear(512 * block.expansion, 1000)

        def _make_layer(self, block, planes, blocks, stride):
            downsample = None
            if stride != 1 or self.inplanes != planes * block.expansion:
                downsample = nn.Sequential(
                    nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                    nn.BatchNorm2d(planes * block.expansion),
                )
            layers = [block(self.inplanes, planes, stride, downsample, self.leaky)]
            self.inplanes = planes * block.expansion
            layers += [block(self.inplanes, planes, leaky=self.leaky) for _ in range(1, blocks)]
            return nn.Sequential(*layers)

        def forward(self, x):
            x = self.relu(self.bn1(self.conv1((x - 0.45) / 0.225)))
            features = [x]
            if self.use_maxpool:
                x = self.maxpool(x)
            for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
                x = layer(x)
                features.append(x)
            return features


def _randomise(model, seed: int) -> None:
    """Random kernels (torchvision's kaiming fan_out), BN affine and running statistics."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.Conv2d):
                fan_out = m.weight.shape[0] * m.weight.shape[2] * m.weight.shape[3]
                m.weight.copy_(torch.randn(m.weight.shape, generator=g) * (2.0 / fan_out) ** 0.5)
            elif isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.weight.copy_(0.5 + torch.rand(c, generator=g))
                m.bias.copy_(0.2 * torch.randn(c, generator=g))
                m.running_mean.copy_(0.2 * torch.randn(c, generator=g))
                m.running_var.copy_(0.5 + torch.rand(c, generator=g))


def _state(model) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}


def _torch_features(model, x: np.ndarray, *, train: bool) -> list[np.ndarray]:
    model.train(train)
    dtype = next(model.parameters()).dtype
    with torch.no_grad():
        out = model(torch.from_numpy(x).to(dtype).permute(0, 3, 1, 2))
    return [f.permute(0, 2, 3, 1).numpy() for f in out]


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _assert_close(ours: list[np.ndarray], exact: list[np.ndarray], torch32: list[np.ndarray], what: str) -> None:
    """Our float32 features within 1e-5 (relative, in norm) of torch's float64 ones, or no
    further than 3x torch's own float32 forward is (training-mode BN over a handful of
    values, ResNet-50's layer3/4 at 64 x 96, loses digits in any float32 implementation)."""
    assert len(ours) == len(exact) == len(torch32) == 5
    for i, (a, b, c) in enumerate(zip(ours, exact, torch32)):
        assert a.shape == b.shape, (what, i, a.shape, b.shape)
        err, floor = _rel(a, b), _rel(c, b)
        worst = np.abs(a - b).max() / np.abs(b).max()
        tol = max(1e-5, 3 * floor)
        assert err <= tol and worst <= 10 * tol, (
            f"{what} feature {i}: relative error {err:.1e} (max {worst:.1e}), torch float32's {floor:.1e}"
        )


PARITY_CASES = [
    # num_layers, maxpool, leaky, num_input_images
    pytest.param(18, True, False, 1, id="resnet18-torchvision"),
    pytest.param(18, False, True, 1, id="resnet18-steps-depth"),
    pytest.param(18, False, False, 2, id="resnet18-steps-pose"),
    pytest.param(50, True, False, 1, id="resnet50-torchvision"),
    pytest.param(50, False, True, 1, id="resnet50-steps-depth"),
]


@pytest.mark.parametrize("num_layers,maxpool,leaky,n", PARITY_CASES)
def test_parity_with_torch_eval_and_train(torch_module, num_layers, maxpool, leaky, n):
    seed = num_layers + 2 * maxpool + 4 * leaky + 8 * n
    ref = TorchResNet(num_layers, num_input_images=n, maxpool=maxpool, leaky=leaky)
    _randomise(ref, seed)
    state = _state(ref)
    if n > 1:
        # A pretrained 3-channel conv1; the torch model gets Monodepth2's repeat / n of it.
        w3 = torch.randn((64, 3, 7, 7), generator=torch.Generator().manual_seed(seed)) * 0.05
        with torch.no_grad():
            ref.conv1.weight.copy_(torch.cat([w3] * n, dim=1) / n)
        state["conv1.weight"] = w3.numpy()

    model = ResNetEncoder(num_layers, num_input_images=n, maxpool=maxpool, leaky_blocks=leaky, rngs=nnx.Rngs(1))
    report = tw.load_torchvision_resnet(model, state)
    assert report == {"missing": [], "unused": []}
    if n > 1:
        np.testing.assert_array_equal(
            np.asarray(model.conv1.kernel[...]), ref.conv1.weight.detach().numpy().transpose(2, 3, 1, 0)
        )

    x = _images(3 * n, seed)
    ref64 = copy.deepcopy(ref).double()
    for train in (False, True):
        what = "train" if train else "eval"
        exact = _torch_features(ref64, x, train=train)
        _assert_close(_features(model, x, train=train), exact, _torch_features(ref, x, train=train), what)

    # The training-mode forward moved the running statistics alike (momentum 0.1, unbiased var).
    after, after64, ours = _state(ref), _state(ref64), _flat(model)
    for path, key in tw.torchvision_keys(model).items():
        if key.endswith(("running_mean", "running_var")):
            assert not np.array_equal(after[key], state[key]), key
            err, floor = _rel(ours[path], after64[key]), _rel(after[key], after64[key])
            assert err <= max(1e-6, 3 * floor), f"{key}: relative error {err:.1e}, torch float32's {floor:.1e}"


def test_reference_has_torchvision_state_dict_layout(torch_module):
    # torchvision's resnet18 / resnet50 state dicts: 122 and 320 entries, fc 1000-way.
    for num_layers, count in ((18, 122), (50, 320)):
        state = TorchResNet(num_layers).state_dict()
        assert len(state) == count
        assert state["fc.weight"].shape == (1000, 512 if num_layers == 18 else 2048)
        assert "layer1.0.downsample.0.weight" not in state or num_layers == 50
        assert "layer2.0.downsample.1.running_var" in state


# --------------------------------------------------------------------------- report, sources


def test_report_resnet18_without_pool_from_torchvision(torch_module):
    ref = TorchResNet(18, maxpool=True)  # torchvision's resnet18: layer1.0 has no downsample
    _randomise(ref, 0)
    state = _state(ref)
    model = ResNetEncoder(18, maxpool=False, rngs=nnx.Rngs(5))
    init = _flat(model)
    report = tw.load_torchvision_resnet(model, state)
    prefix = "layer1.0.downsample_"
    assert report["missing"] == [f"{prefix}conv.kernel", f"{prefix}bn.scale", f"{prefix}bn.bias",
                                 f"{prefix}bn.mean", f"{prefix}bn.var"]
    assert report["unused"] == []  # fc.* and num_batches_tracked are ignored, not "unused"
    loaded = _flat(model)
    for path, key in tw.torchvision_keys(model).items():
        if path.startswith(prefix):
            np.testing.assert_array_equal(loaded[path], init[path])
        else:
            want = state[key].transpose(2, 3, 1, 0) if path.endswith("kernel") else state[key]
            np.testing.assert_array_equal(loaded[path], want, err_msg=path)


def test_report_lists_unused_keys(torch_module):
    ref = TorchResNet(18, maxpool=False)  # a STEPS checkpoint into torchvision's form
    state = _state(ref)
    report = tw.load_torchvision_resnet(ResNetEncoder(18, maxpool=True, rngs=nnx.Rngs(0)), state)
    assert report["missing"] == []
    assert report["unused"] == [f"layer1.0.downsample.{k}" for k in
                                ("0.weight", "1.weight", "1.bias", "1.running_mean", "1.running_var")]


def test_npz_pth_and_mapping_give_the_same_model(torch_module, tmp_path):
    ref = TorchResNet(18, maxpool=False)
    _randomise(ref, 7)
    state = _state(ref)
    torch.save(ref.state_dict(), tmp_path / "plain.pth")
    torch.save({"state_dict": ref.state_dict(), "epoch": 3}, tmp_path / "wrapped.pth")
    np.savez(tmp_path / "direct.npz", **state)
    tw.main([str(tmp_path / "plain.pth"), str(tmp_path / "cli.npz")])

    want_model = ResNetEncoder(18, rngs=nnx.Rngs(0))
    tw.load_torchvision_resnet(want_model, state)
    want = _flat(want_model)
    model = ResNetEncoder(18, rngs=nnx.Rngs(1))
    shifted = {k: v + 1 for k, v in state.items()}
    for source in ("plain.pth", "wrapped.pth", "direct.npz", "cli.npz"):
        for source_arg in (tmp_path / source, str(tmp_path / source)):
            tw.load_torchvision_resnet(model, shifted)  # each load has to overwrite every variable
            report = tw.load_torchvision_resnet(model, source_arg)
            assert report == {"missing": [], "unused": []}, source
        got = _flat(model)
        for k in want:
            np.testing.assert_array_equal(got[k], want[k], err_msg=f"{source}: {k}")

    broken = tmp_path / "broken.pth"
    broken.write_bytes((tmp_path / "plain.pth").read_bytes()[:1000])
    with pytest.raises(ValueError) as info:
        tw.load_torchvision_resnet(model, broken)
    assert "\n" not in str(info.value) and str(broken) in str(info.value)


# --------------------------------------------------------------------------- errors


@pytest.fixture(scope="module")
def resnet18() -> ResNetEncoder:
    return ResNetEncoder(18, maxpool=True, rngs=nnx.Rngs(0))


def _state_of(model: ResNetEncoder) -> dict[str, np.ndarray]:
    """A torchvision-keyed state dict built from the model itself (no torch needed)."""
    flat = _flat(model)
    return {key: flat[path].transpose(3, 2, 0, 1) if path.endswith("kernel") else flat[path]
            for path, key in tw.torchvision_keys(model).items()}


def test_shape_mismatch_names_the_key_and_writes_nothing(resnet18):
    state = _state_of(resnet18)
    state = {k: v + 1.0 for k, v in state.items()}
    state["layer2.0.conv1.weight"] = np.zeros((128, 32, 3, 3), np.float32)
    before = _flat(resnet18)
    with pytest.raises(ValueError) as info:
        tw.load_torchvision_resnet(resnet18, state)
    msg = str(info.value)
    assert "\n" not in msg and "<mapping>" in msg and "layer2.0.conv1.weight" in msg
    after = _flat(resnet18)
    assert all(np.array_equal(before[k], after[k]) for k in before)


def test_refuses_other_file_types(resnet18, tmp_path):
    path = tmp_path / "weights.txt"
    path.write_text("conv1.weight 0\n")
    with pytest.raises(ValueError) as info:
        tw.load_torchvision_resnet(resnet18, path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_truncated_or_absent_npz_names_the_file(resnet18, tmp_path):
    path = tmp_path / "resnet18.npz"
    np.savez(path, **_state_of(resnet18))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    for source in (path, tmp_path / "absent.npz"):
        with pytest.raises(ValueError) as info:
            tw.load_torchvision_resnet(resnet18, source)
        assert "\n" not in str(info.value) and str(source) in str(info.value)


# --------------------------------------------------------------------------- torchvision itself


@pytest.mark.parametrize("num_layers", [18, 50])
def test_against_torchvision(torch_module, num_layers):
    torchvision = pytest.importorskip("torchvision")
    tv = getattr(torchvision.models, f"resnet{num_layers}")(weights=None)
    _randomise(tv, num_layers)
    ref = TorchResNet(num_layers)
    assert {k: tuple(v.shape) for k, v in ref.state_dict().items()} == {
        k: tuple(v.shape) for k, v in tv.state_dict().items()
    }
    model = ResNetEncoder(num_layers, maxpool=True, rngs=nnx.Rngs(0))
    assert tw.load_torchvision_resnet(model, tv.state_dict()) == {"missing": [], "unused": []}

    x = _images(3)
    tv.eval()
    with torch.no_grad():
        h = tv.relu(tv.bn1(tv.conv1((torch.from_numpy(x).permute(0, 3, 1, 2) - 0.45) / 0.225)))
        want = [h]
        h = tv.maxpool(h)
        for layer in (tv.layer1, tv.layer2, tv.layer3, tv.layer4):
            h = layer(h)
            want.append(h)
    ours = _features(model, x, train=False)
    assert all(_rel(a, f.permute(0, 2, 3, 1).numpy()) <= 1e-5 for a, f in zip(ours, want))


def test_save_npz_and_the_command_line(torch_module, tmp_path):
    ref = TorchResNet(18)
    torch.save(ref.state_dict(), tmp_path / "r.pth")
    out = tw.save_npz(tmp_path / "r.pth", tmp_path / "sub" / "r.npz")
    assert out == tmp_path / "sub" / "r.npz"
    with np.load(out) as data:
        assert set(data.files) == set(ref.state_dict())
    with pytest.raises(ValueError, match="must end in .npz"):
        tw.save_npz(tmp_path / "r.pth", tmp_path / "r.bin")

    run_python(["-m", "ldc_jax.estimation.networks.torchvision_weights", str(tmp_path / "r.pth"),
                str(tmp_path / "cli.npz")], timeout=120)
    with np.load(tmp_path / "cli.npz") as data:
        assert set(data.files) == set(ref.state_dict())
    with pytest.raises(SystemExit) as info:  # a refused input: exit status 1, the one-line reason
        tw.main([str(tmp_path / "r.txt"), str(tmp_path / "x.npz")])
    assert info.value.code == 1
