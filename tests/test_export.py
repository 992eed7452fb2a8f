"""``python -m ldc_jax.export``: the serialised depth completion, called back without ldc_jax,
gives what ``predict`` gives (weights baked in or as arguments, fixed or dynamic batch),
its JSON describes it, and unusable requests are refused in one line with nothing written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from ldc_jax import export
from ldc_jax.data.pipeline import to_model_inputs
from ldc_jax.models import checkpoint, functional
from ldc_jax.predict import predict_depth
from tests.conftest import save_tiny_ldcnet

H, W = 32, 64
# Metres. With the weights as arguments the program is predict's, to the bit. Baked in, the
# weights are constants that XLA folds at compile time (batch norm's rsqrt of the variance,
# ...) with an evaluator whose last bits differ from the compiled kernels'; this random-init
# network, whose batch statistics do not normalise its activations, turns that into a few
# 1e-5 m (up to 7e-5 m measured). A wrong input order or model mode is off by metres.
TOL_M = {"args": 1e-5, "baked": 1e-4}


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """A tiny LDCNet (bc=2) checkpoint, saved as ``train.run.export_model`` saves one. The
    output bias is raised so that most of the depth is positive (predict's clamp at 0 hides
    little) and the running statistics are moved off 0/1 (evaluation mode must use them)."""
    return save_tiny_ldcnet(tmp_path_factory.mktemp("ckpt") / "model")


def example(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """uint8 RGB (H, W, 3) and sparse metres (H, W, 1), 0 where there is no return."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    sparse = np.where(rng.random((H, W, 1)) < 0.1, rng.uniform(1.0, 80.0, (H, W, 1)), 0.0).astype(np.float32)
    return rgb, sparse


def model_inputs(seeds: list[int]) -> dict[str, np.ndarray]:
    """The batched float32 inputs predict builds: rgb (N, H, W, 3), gray and sparse (N, H, W, 1)."""
    examples = [to_model_inputs({"rgb": rgb, "sparse": sparse, "gt": sparse}) for rgb, sparse in map(example, seeds)]
    return {k: np.stack([e[k] for e in examples]) for k in export.INPUT_NAMES}


@pytest.fixture(scope="module")
def jitted_depth(ckpt):
    """The checkpoint's eval-mode forward under jax.jit, clamped at 0 as predict: (N, H, W, 1) metres."""
    graphdef, params, batch_stats = functional.split_model(checkpoint.load_model(ckpt, size_policy="pad"), train=False)
    forward = jax.jit(functional.make_eval_forward(graphdef))
    return lambda batch: np.maximum(np.asarray(forward(params, batch_stats, batch)["depth"]), 0.0)


@pytest.fixture(scope="module")
def exports(ckpt, tmp_path_factory):
    """``exports(name, *flags)``: the path of ``--out`` after ``export.main`` (each name once)."""
    root, done = tmp_path_factory.mktemp("exports"), {}

    def make(name: str, *flags: str) -> Path:
        if name not in done:
            out = root / name / "model.jaxexport"
            argv = ["--checkpoint", str(ckpt), "--out", str(out), "--height", str(H), "--width", str(W), *flags]
            assert export.main(argv) == 0
            done[name] = out
        return done[name]

    return make


# Run in a fresh interpreter whose path does not reach the repository. The editable install
# of ldc_jax would still be found through site-packages, so a finder refuses it first:
# the exported program must be callable where ldc_jax is not installed at all.
FRESH_CALL = textwrap.dedent("""
    import importlib.abc, json, sys

    class NoLdcJax(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in ("ldc_jax", "tests"):
                raise ModuleNotFoundError(f"No module named {name!r}")
            return None

    sys.meta_path.insert(0, NoLdcJax())
    try:
        import ldc_jax  # noqa: F401
    except ModuleNotFoundError:
        pass
    else:
        sys.exit("ldc_jax is importable")

    import jax
    import numpy as np

    path = sys.argv[1]
    meta = json.load(open(path + ".json"))
    exp = jax.export.deserialize(bytearray(open(path, "rb").read()))
    args = [np.load(name + ".npy") for name in ("rgb", "gray", "sparse")]
    if meta["weights_as_args"]:
        w = np.load(path + ".weights.npz")
        params = [w[f"params_{i:04d}"] for i in range(meta["weights"]["params"]["count"])]
        stats = [w[f"batch_stats_{i:04d}"] for i in range(meta["weights"]["batch_stats"]["count"])]
        args = [params, stats, *args]
    np.save("depth.npy", np.asarray(exp.call(*args)))
    assert not any(m.partition(".")[0] == "ldc_jax" for m in sys.modules)
""")


@pytest.mark.parametrize("flags", [["--platforms", "cpu,cuda"], ["--weights-as-args"]],
                         ids=["weights baked in, cpu+cuda", "weights as arguments"])
def test_a_fresh_process_without_ldc_jax_gets_what_predict_gets(ckpt, exports, tmp_path, flags):
    out = exports("weights_as_args" if "--weights-as-args" in flags else "baked_cpu_cuda", *flags)
    rgb, sparse = example(0)
    expected = predict_depth(ckpt, rgb, sparse)  # (H, W, 1) metres
    for name, value in model_inputs([0]).items():
        np.save(tmp_path / f"{name}.npy", value)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", FRESH_CALL, str(out)], check=False, cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    depth = np.load(tmp_path / "depth.npy")
    assert depth.shape == (1, H, W, 1) and depth.dtype == np.float32
    assert float((expected > 0).mean()) > 0.5  # the depths compared are not clamped away
    tol = TOL_M["args" if "--weights-as-args" in flags else "baked"]
    assert float(np.abs(depth[0] - expected).max()) <= tol
    if "--weights-as-args" in flags:
        meta = json.loads(export.metadata_path(out).read_text())
        assert meta["call"] == "exported.call(params, batch_stats, rgb, gray, sparse)"
        assert meta["arguments"] == ["params", "batch_stats", "rgb", "gray", "sparse"]
        assert meta["weights"]["file"] == export.weights_path(out).name
        with np.load(export.weights_path(out)) as w:
            assert len(w.files) == meta["weights"]["params"]["count"] + meta["weights"]["batch_stats"]["count"]
            assert [list(w[f"params_{i:04d}"].shape) for i in range(3)] == meta["weights"]["params"]["shapes"][:3]


def test_a_dynamic_batch_takes_any_batch_size(exports, jitted_depth):
    out = exports("dynamic", "--batch", "dynamic")
    exp = jax.export.deserialize(bytearray(out.read_bytes()))
    assert str(exp.in_avals[0].shape[0]) == "b"
    for seeds in ([3], [4, 5, 6]):
        batch = model_inputs(seeds)
        depth = np.asarray(exp.call(batch["rgb"], batch["gray"], batch["sparse"]))
        assert depth.shape == (len(seeds), H, W, 1)
        assert float(np.abs(depth - jitted_depth(batch)).max()) <= TOL_M["baked"]
    meta = json.loads(export.metadata_path(out).read_text())
    assert meta["batch"] == "dynamic" and meta["inputs"][0]["shape"] == ["b", H, W, 3]
    assert meta["platforms"] == ["cpu"] and meta["weights_as_args"] is False and meta["weights"] is None


def test_the_metadata_describes_inputs_units_config_and_versions(exports, ckpt):
    out = exports("baked_cpu_cuda", "--platforms", "cpu,cuda")
    meta = json.loads(export.metadata_path(out).read_text())
    assert meta["file"] == out.name and meta["format"] == "jax.export"
    assert meta["call"] == "exported.call(rgb, gray, sparse)" and meta["arguments"] == ["rgb", "gray", "sparse"]
    assert [i["name"] for i in meta["inputs"]] == ["rgb", "gray", "sparse"]
    assert [i["shape"] for i in meta["inputs"]] == [[1, H, W, 3], [1, H, W, 1], [1, H, W, 1]]
    assert {i["layout"] for i in meta["inputs"] + meta["outputs"]} == {"NHWC"}
    assert {i["dtype"] for i in meta["inputs"] + meta["outputs"]} == {"float32"}
    units = {i["name"]: i["units"] for i in meta["inputs"] + meta["outputs"]}
    assert "[0, 1]" in units["rgb"] and "[0, 1]" in units["gray"]
    assert "metres" in units["sparse"] and "0 = no LiDAR return" in units["sparse"] and "metres" in units["depth"]
    assert meta["outputs"][0]["shape"] == [1, H, W, 1] and meta["png_depth_scale"] == 256
    assert meta["model"] == "ldcnet" and meta["model_config"] == checkpoint.read_metadata(ckpt)["model_config"]
    assert meta["platforms"] == ["cpu", "cuda"] and meta["weights_as_args"] is False
    assert meta["jax_version"] == jax.__version__ and meta["size_multiple"] == 16
    assert "git_commit" in meta and (meta["git_commit"] is None or isinstance(meta["git_commit"], str))


@pytest.mark.parametrize("change, named", [
    (["--height", "50"], ["50x64", "16"]),
    (["--width", "40"], ["32x40", "16"]),
    (["--checkpoint", "{tmp}/no_such_model"], ["{tmp}/no_such_model"]),
    (["--batch", "0"], ["--batch=0"]),
    (["--platforms", "cpu,gpu"], ["gpu"]),
], ids=["height 50", "width 40", "missing checkpoint", "batch 0", "unknown platform"])
def test_unusable_requests_are_one_line_and_write_nothing(ckpt, tmp_path, capsys, change, named):
    out = tmp_path / "out" / "model.jaxexport"
    flags = {"--checkpoint": str(ckpt), "--out": str(out), "--height": str(H), "--width": str(W)}
    flags.update(zip(change[::2], [v.format(tmp=tmp_path) for v in change[1::2]]))
    capsys.readouterr()
    assert export.main([part for item in flags.items() for part in item]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("python -m ldc_jax.export: error: "), lines
    for text in named:
        assert text.format(tmp=tmp_path) in lines[0], lines[0]
    assert not out.parent.exists()  # nothing written, not even the folder
