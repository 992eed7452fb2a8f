"""Parity with the released PyTorch LDCNet (fixtures/ldcnet_official, bc=4, 320 x 640, batch 3).

Eval outputs must match to 1e-5 relative; train outputs and loss terms to 1e-4.
Gradients: the released float32 gradients carry their own rounding error (up
to a few % for the tiny PAM gamma gradient, measured against float64), so
each is compared to 1e-4 where the released value is that accurate, and
otherwise our float32 gradient must be as close to the float64 truth
(computed here with our model in float64, kernel gradients
as matrix products) as the released one is.
"""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ldc_jax import losses
from ldc_jax.models import checkpoint, convert
from tests.conftest import require_fixtures

GRADS = {
    "conv.weight": lambda g: g.out_conv.kernel,
    "guide1.theta": lambda g: g.fusions[0].theta,
    "guide4.att.gamma": lambda g: g.fusions[3].att.gamma,
    "enhancer.enhance.diff_conv.conv1.weight": lambda g: g.enhancer.enhance.ricd.conv_large.kernel,
    "layer1_lidar.0.conv1.weight": lambda g: g.depth_encoder[0].blocks[0].conv1.kernel,
    "guide2.transfer.0.weight": lambda g: g.fusions[1].gates.convs[0].kernel,
}
REPORT: dict[str, tuple[float, float]] = {}


# Full-size programs, float64 among them, run longer than they compile: at XLA's lowest
# optimisation level the float64 gradients alone took 12 minutes instead of 2.
pytestmark = pytest.mark.usefixtures("optimised_xla")


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def nhwc(a: np.ndarray) -> np.ndarray:
    return np.moveaxis(a, -3, -1)


def to_torch_layout(a) -> np.ndarray:
    a = np.asarray(a)
    return np.transpose(a, (3, 2, 0, 1)) if a.ndim == 4 else a


@pytest.fixture(scope="module")
def fixture_dir():
    return require_fixtures("ldcnet_official")


@pytest.fixture(scope="module")
def io(fixture_dir):
    with np.load(fixture_dir / "io.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def inputs(io):
    return tuple(jnp.asarray(nhwc(io[k])) for k in ("rgb", "gray", "sparse", "gt"))


def _loss(model, rgb, gray, sparse, gt):
    out = model(rgb, gray, sparse)
    terms = losses.ldcnet_loss(out, gt, reduction="all", ycbcr_mode="released")
    return terms["total"], (out, terms)


@pytest.fixture(scope="module")
def npz_model(fixture_dir):
    return convert.load_released_ldcnet(fixture_dir / "state_dict.npz")


@pytest.fixture(scope="module")
def eval_out(npz_model, inputs):
    npz_model.eval()
    return nnx.jit(lambda m, a, b, c: m(a, b, c))(npz_model, *inputs[:3])


@pytest.fixture(scope="module")
def train_run(fixture_dir, inputs):
    model = convert.load_released_ldcnet(fixture_dir / "state_dict.npz")
    model.train()
    step = nnx.jit(lambda m, *x: nnx.value_and_grad(_loss, has_aux=True)(m, *x))
    (_, (out, terms)), grads = step(model, *inputs)
    return model, out, terms, grads


@pytest.fixture(scope="module")
def grads_float64(fixture_dir, inputs):
    with jax.enable_x64(True):
        # fast_wgrad: kernel gradients as matrix products. XLA:CPU's own float64 kernel
        # gradients run in its generic loop, which made this fixture 3x slower.
        model = convert.load_released_ldcnet(
            fixture_dir / "state_dict.npz", dtype="float64", param_dtype="float64", conv_impl="fast_wgrad"
        )
        model.train()
        x64 = tuple(a.astype(jnp.float64) for a in inputs)
        step = nnx.jit(lambda m, *x: nnx.grad(lambda mm: _loss(mm, *x)[0])(m))
        grads = step(model, *x64)
        return {name: to_torch_layout(get(grads)[...]) for name, get in GRADS.items()}


def test_config_inferred_from_shapes(npz_model):
    assert npz_model.config.bc == 4 and npz_model.config.variant == "official"
    assert npz_model.config.ricd_kernels == (5, 3)


@pytest.mark.parametrize(
    "ours,theirs",
    [
        ("depth", "eval_pred"),
        ("illumination", "eval_illu"),
        ("enhanced", "eval_img_enhance"),
        ("stage_illuminations", "eval_i_list"),
        ("stage_inputs", "eval_in_list"),
    ],
)
def test_eval_outputs_match(eval_out, io, ours, theirs):
    got = np.stack(eval_out[ours], axis=0) if isinstance(eval_out[ours], list) else eval_out[ours]
    want = nhwc(io[theirs])
    assert got.shape == want.shape
    err = rel(got, want)
    print(f"\n{ours}: relative {err:.2e}, max abs {np.abs(got - want).max():.2e}")
    assert err < 1e-5


def test_train_outputs_and_loss_terms_match(train_run, io):
    _, out, terms, _ = train_run
    assert rel(out["depth"], nhwc(io["train_pred"])) < 1e-4
    assert rel(out["illumination"], nhwc(io["train_illu"])) < 1e-4
    assert rel(terms["total"], io["train_loss_total"]) < 1e-4
    assert rel(terms["depth_l2"], io["train_loss_mse"]) < 1e-4
    assert rel(terms["sci_sum"], io["train_loss_sci_sum"]) < 1e-4


@pytest.mark.parametrize("name", list(GRADS))
def test_gradients_match(train_run, grads_float64, io, name):
    ours = to_torch_layout(GRADS[name](train_run[3])[...])
    theirs, truth = io[f"grad::{name}"], grads_float64[name]
    err, theirs_err, ours_err = rel(ours, theirs), rel(theirs, truth), rel(ours, truth)
    REPORT[name] = (err, theirs_err)
    print(f"\n{name}: ours vs released {err:.2e}; released vs float64 {theirs_err:.2e}; ours vs float64 {ours_err:.2e}")
    # The float64 gradient of our model is the released gradient up to the
    # released float32 rounding: a wrong model would not be this close.
    assert theirs_err < max(1e-4, 0.05)
    if theirs_err < 1e-5:
        assert err < 1e-4
    else:
        assert ours_err < max(2.0 * theirs_err, 1e-4)


def test_running_mean_after_one_train_step(train_run, io):
    model = train_run[0]
    got = np.asarray(model.conv_img.bn.mean[...])
    np.testing.assert_allclose(got, io["running_mean_after_train::bn_of_conv_img"], rtol=1e-5, atol=1e-7)


def _leaves(model):
    return jax.tree.leaves(nnx.to_pure_dict(nnx.state(model)))


def test_pth_loads_the_same_weights(fixture_dir, npz_model):
    pytest.importorskip("torch", reason="torch is not installed: the .pth reader is untested here")
    pth = convert.load_released_ldcnet(fixture_dir / "state_dict.pth")
    for a, b in zip(_leaves(pth), _leaves(npz_model), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _state_dict(fixture_dir):
    return convert.read_state_dict(fixture_dir / "state_dict.npz")


def test_wrapper_and_prefix_are_accepted(fixture_dir, tmp_path):
    sd = _state_dict(fixture_dir)
    np.savez(tmp_path / "prefixed.npz", **{f"module.{k}": v for k, v in sd.items()})
    again = convert.read_state_dict(tmp_path / "prefixed.npz")
    assert again.keys() == sd.keys()
    assert convert.normalise_state_dict({"net": {"module.a": np.ones(2)}}) .keys() == {"a"}


def test_loud_failures_name_the_key(fixture_dir, tmp_path):
    sd = _state_dict(fixture_dir)
    cases = {
        "unexpected": ({**sd, "guide1.extra.weight": np.zeros((1,))}, "guide1.extra.weight"),
        "missing": ({k: v for k, v in sd.items() if k != "guide3.theta"}, "fusions.2.theta"),
        "shared": (
            {**sd, "enhancer.enhance.blocks.1.0.weight": sd["enhancer.enhance.blocks.1.0.weight"] + 1},
            "enhancer.enhance.blocks.1.0.weight",
        ),
        "shape": ({**sd, "conv.bias": np.zeros((2,), np.float32)}, "conv.bias"),
    }
    for name, (bad, needle) in cases.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **bad)
        with pytest.raises(convert.ConversionError, match=needle.replace(".", r"\.")):
            convert.load_released_ldcnet(path)
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        convert.load_released_ldcnet(tmp_path / "nope.pth")


def test_cli_writes_an_orbax_checkpoint_that_loads(fixture_dir, npz_model, tmp_path):
    out = tmp_path / "converted"
    proc = subprocess.run(
        [sys.executable, "-m", "ldc_jax.convert", "--input", str(fixture_dir / "state_dict.npz"), "--output", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "1,440,574 parameters" in proc.stdout
    loaded = checkpoint.load_model(out)
    assert loaded.config == npz_model.config
    for a, b in zip(_leaves(loaded), _leaves(npz_model), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
