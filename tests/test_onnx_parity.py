"""The depth completion converted to ONNX by jax2onnx and run by onnxruntime gives the JAX
program's depth, and the softmax reroute that the conversion needs computes the model's
softmax (``benchmarks/onnx_parity.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest

_REASON = ("installed by hand in a separate venv (jax2onnx pins orbax-checkpoint<0.11.37, ldc_jax needs >=0.12); "
           "see benchmarks/onnx_parity.py")
pytest.importorskip("jax2onnx", reason=_REASON)
pytest.importorskip("onnxruntime", reason=_REASON)

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.onnx_parity import onnx_parity, softmax_one_axis, with_gates  # noqa: E402
from ldc_jax.models import fusion  # noqa: E402
from tests.conftest import save_tiny_ldcnet  # noqa: E402

# Metres, onnxruntime's depth against jax.jit's of the same function (weights baked in) on
# the tiny model below, depths up to 144 m: measured 4.6e-5 m at both 32x64 and 48x80 (float32
# rounding of two kernel libraries); the bound leaves about 2x. A wrong axis, layout or weight
# is off by metres.
TOL_M = 1e-4
# Metres, JAX's depth with the softmax rerouted against without: XLA sums the h*w terms in
# another order; measured 0 at 32x64 and 1.5e-5 m (1 ulp at 144 m) at 48x80.
REROUTE_TOL_M = 3e-5


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """The tiny LDCNet (bc=2) of ``save_tiny_ldcnet`` with its attention gammas and IAICD
    thetas set to 0.5: at their initial 0 the position attention, and so the softmax that the
    conversion reroutes, would add nothing to the depth."""
    tmp = tmp_path_factory.mktemp("onnx")
    return with_gates(save_tiny_ldcnet(tmp / "model"), tmp / "gated", 0.5)


def test_one_axis_softmax_is_the_two_axis_softmax() -> None:
    x = np.random.default_rng(0).normal(0.0, 3.0, (2, 12, 20, 8)).astype(np.float32)
    got = jax.jit(lambda v: softmax_one_axis(v, axis=(1, 2)))(x)
    # rtol: measured up to 7.3e-7 (float32 sums in another order)
    np.testing.assert_allclose(got, jax.nn.softmax(x, axis=(1, 2)), rtol=2e-6, atol=0)


@pytest.mark.parametrize("height, width", [(32, 64), (48, 80)])
def test_onnxruntime_depth_matches_jax(ckpt: Path, height: int, width: int) -> None:
    result = onnx_parity(ckpt, height, width)
    assert fusion.jax is jax  # the reroute is undone
    depth = result["depth"]
    assert depth["onnx"].shape == depth["jax"].shape == (1, height, width, 1)
    assert result["max_depth_m"] > 1.0  # depths, not a clamped-to-zero map
    print(f"{height}x{width}: max |onnx - jax| {result['max_abs_diff_m']:.2e} m, rerouted "
          f"{result['rerouted_max_abs_diff_m']:.2e} m, max depth {result['max_depth_m']:.2f} m")
    np.testing.assert_allclose(depth["jax_rerouted"], depth["jax"], rtol=0, atol=REROUTE_TOL_M)
    np.testing.assert_allclose(depth["onnx"], depth["jax"], rtol=0, atol=TOL_M)
