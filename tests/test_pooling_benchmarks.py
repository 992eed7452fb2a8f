"""benchmarks/attention_pooling.py and benchmarks/pointwise_conv.py, end to end at tiny sizes.

What they time must compute what the released order / XLA's convolution does.
"""

from __future__ import annotations

import json

from benchmarks import attention_pooling, pointwise_conv


def test_attention_pooling_variants_agree(tmp_path, capsys):
    out = tmp_path / "att.json"
    attention_pooling.main(["--height", "16", "--width", "32", "--bc", "1", "--runs", "1", "--out", str(out)])
    results = json.loads(out.read_text())
    assert [r["level"] for r in results["rows"]] == [1, 2, 4, 8]
    assert results["rows"][0]["shape"] == [1, 16, 32, 4] and results["rows"][3]["shape"] == [1, 2, 4, 32]
    for row in results["rows"]:
        names = list(row["variants"])
        assert names == list(attention_pooling.VARIANTS)
        # Judged against the released order in float64, by the error's norm over the
        # whole gradient: float32 variants that sum in other orders differ from each
        # other most in the smallest entries, by an amount that depends on the CPU's
        # vector width. A wrong pooling axis or a missing term is an error of order 1.
        for name in names:
            v = row["variants"][name]
            assert v["norm_rel_err_value"] < 1e-6 and v["norm_rel_err_grad"] < 1e-6, (row["level"], name, v)
        assert all(v["fwd_median_ms"] > 0 and v["fwd_bwd_median_ms"] > 0 for v in row["variants"].values())
    table = capsys.readouterr().out
    assert "| all | | ldc_jax (pool, then conv, ops.pooling sums, 4-d softmax) |" in table


def test_pointwise_conv_forms_agree(tmp_path, capsys):
    out = tmp_path / "pw.json"
    pointwise_conv.main(["--scale", "20", "--runs", "1", "--out", str(out)])
    results = json.loads(out.read_text())
    assert len(results["rows"]) == len(pointwise_conv.CASES)
    for row, case in zip(results["rows"], pointwise_conv.CASES):
        assert row["input"] == [1, case[1] // 20, case[2] // 20, case[3]]
        assert row["max_rel_diff"] < 1e-5, row
    assert "ResLayer 2 shortcut, stride 2" in capsys.readouterr().out
