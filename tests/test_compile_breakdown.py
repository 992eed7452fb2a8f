"""benchmarks/compile_breakdown.py's readers of XLA:CPU's compiler log and dump."""

from __future__ import annotations

import pytest

from benchmarks.compile_breakdown import compile_phases, kernel_breakdown

LOG = """\
I1222 23:59:50.000000   1 cpu_compiler.cc:1269] Running HLO passes on [jit_stage] for CPU time: 2.35 ms (2355 us)
I1222 23:59:55.500000   1 cpu_compiler.cc:1269] Running HLO passes on [jit_train_step] for CPU time: 5.14 s (5136353 us)
I1222 23:59:55.600000   1 cpu_compiler.cc:1215] CpuCompiler - Running LLVM verifier time: 98 us (98 us)
I1223 00:00:06.500000   1 cpu_compiler.cc:1910] Compile LLVM module with 0 kernels and 0 comparators
I1223 00:00:30.000000   1 cpu_compiler.cc:2154] Compilation finished
I1223 00:00:30.100000   1 cpu_compiler.cc:2094] Compiling [jit_train_step] for CPU using JIT time: 34.6 s (34600000 us)
"""


def test_compile_phases_by_hand_across_midnight():
    got = compile_phases(LOG)
    assert got["hlo_passes_s"] == pytest.approx(5.136353)
    assert got["backend_s"] == pytest.approx(34.6)
    assert got["kernel_ir_emission_s"] == pytest.approx(11.0)  # 23:59:55.5 -> 00:00:06.5
    assert got["llvm_codegen_and_link_s"] == pytest.approx(23.6)  # 00:00:06.5 -> 00:00:30.1


def test_compile_phases_leave_out_what_the_log_lacks():
    assert compile_phases(LOG.splitlines()[0]) == {}
    assert set(compile_phases("\n".join(LOG.splitlines()[:2]))) == {"hlo_passes_s"}


def test_kernel_breakdown_by_part(tmp_path):
    prefix = "module_0030.jit_train_step"
    (tmp_path / f"{prefix}.cpu_after_optimizations.txt").write_text(
        "HloModule jit_train_step\n\n%fused_computation.1 (p: f32[8]) -> f32[8] {\n  %a.1 = f32[8] add(%p, %p)\n}\n\n"
        "ENTRY %main {\n"
        '  %multiply_fusion = f32[8] fusion(%x), kind=kLoop, metadata={op_name="jit(train_step)/jvp()/mul"}\n'
        '  %add_fusion.2 = f32[8] fusion(%y), kind=kLoop, metadata={op_name="jit(train_step)/transpose(jvp())/add"}\n'
        '  %adam_fusion = f32[8] fusion(%state_opt_state_1__mu_, %g), kind=kLoop, '
        'metadata={op_name="jit(train_step)/add"}\n'
        '  ROOT %add_sqrt_fusion = f32[] fusion(%r), kind=kLoop, metadata={op_name="jit(train_step)/sqrt"}\n'
        "}\n")
    sizes = {"multiply_fusion": 100, "add_fusion.2": 300, "adam_fusion": 50, "add_sqrt_fusion": 25, "a.1": 5}
    for k, (kernel, size) in enumerate(sizes.items()):  # both of the dump's file name forms
        stem = f"__compute_module_{kernel}" if k % 2 else f"{kernel}_kernel_module"
        name = f"{prefix}.{stem}.ir-with-opt.ll"
        (tmp_path / name).write_text("x" * size)
        (tmp_path / name.replace("with-opt", "no-opt")).write_text("y" * 999)  # not counted
    got = kernel_breakdown(tmp_path)
    assert got["kernels"] == 5 and got["ir_bytes"] == 480
    parts = {p["part"]: (p["kernels"], p["ir_bytes"]) for p in got["parts"]}
    assert parts == {"backward": (1, 300), "forward": (1, 100), "optimiser": (1, 50), "sqrt": (1, 25),
                     "not in the entry computation": (1, 5)}
    assert [p["part"] for p in got["parts"]][:2] == ["backward", "forward"]


def test_kernel_breakdown_without_a_dump(tmp_path):
    assert kernel_breakdown(tmp_path) == {}
