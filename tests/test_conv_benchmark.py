"""benchmarks/conv_weight_grad.py --torch: PyTorch's convolution kernels are timed on the
same values as ours, so their results must agree with ours."""

from __future__ import annotations

import jax.numpy as jnp
import pytest

from benchmarks import conv_weight_grad as cwg

pytest.importorskip("torch", reason="torch is not installed: the PyTorch comparison is untested here")


@pytest.mark.parametrize("spec", [(2, 12, 16, 3, 5, 3, 1), (1, 13, 10, 4, 6, 3, 2), (1, 9, 11, 2, 3, 5, 1), (1, 8, 8, 4, 4, 1, 2)])
def test_pytorch_kernel_gradient_of_the_same_convolution_matches_ours(spec):
    case = cwg.run_case("t", spec, jnp.float32, runs=1, with_torch=True)
    assert case["wgrad_max_rel_diff"] < 1e-5
    assert case["torch_wgrad_max_rel_diff"] < 1e-5
    assert max(case["torch_max_rel_diff"].values()) < 1e-5  # forward, input and kernel gradients
    for part in ("fwd", "dx", "wgrad", "step"):
        assert case[f"torch_{part}"]["median_ms"] > 0 and case[f"fast_{part}"]["median_ms"] > 0
        assert case["torch_over_fast"][part] == pytest.approx(
            case[f"torch_{part}"]["median_ms"] / case[f"fast_{part}"]["median_ms"])


def test_without_torch_only_our_four_functions_run():
    case = cwg.run_case("t", (1, 8, 8, 2, 2, 3, 1), jnp.float32, runs=1)
    assert "torch_fwd" not in case and "torch_over_fast" not in case
    assert all(key in case for key in cwg.FUNCTIONS)


def test_transposed_case_times_two_forms_of_the_same_kernel_gradient():
    case = cwg.run_transposed_case("t", (1, 4, 6, 3, 2), jnp.float32, runs=1)
    assert case["wgrad_max_rel_diff"] < 1e-5
    assert case["xla_ms"] > 0 and case["blocked_ms"] > 0
    assert case["speedup"] == pytest.approx(case["xla_ms"] / case["blocked_ms"])
    assert case["auto"] == "xla"  # 72 K multiply-adds: below the blocked form's threshold


def test_the_table_names_the_form_auto_picks():
    case = cwg.run_case("t", (1, 8, 8, 2, 2, 3, 1), jnp.float32, runs=1)
    assert case["auto"] == "xla" and case["macs"] == 8 * 8 * 9 * 2 * 2
    table = cwg.markdown({"dtype": "float32", "platform": "cpu", "device": "cpu", "jax": "x", "runs": 1,
                          "loadavg_start": (0, 0, 0), "loadavg_end": (0, 0, 0), "cases": [case]})
    assert table.splitlines()[-1].endswith("| xla |")
