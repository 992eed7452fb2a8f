"""Shared test set-up: the fixtures folder and a persistent compilation cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# Most of the suite's time was XLA compiling some forty train and gradient programs, each
# run for a step or two. JAX's own switch for that case (XLA's backend optimisation
# level 0, none of LLVM's expensive passes) cuts compile time by about 35-45 %
# (benchmarks/trace_time.py --xla-opt both); the programs compute the same function,
# only more slowly. JAX reads the variable when it is imported, so it is set first;
# subprocesses (SUBPROCESS_ENV) inherit it. JAX_DISABLE_MOST_OPTIMIZATIONS=0 tests the
# fully optimised programs instead.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import dataclasses  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from flax import nnx  # noqa: E402
from jax.experimental.compilation_cache import compilation_cache  # noqa: E402

from ldc_jax import step_cache  # noqa: E402
from ldc_jax.models import checkpoint  # noqa: E402
from ldc_jax.models.ldcnet import LDCNet, LDCNetConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("LDC_SHARED", ROOT.parent / "shared"))
FIXTURES = SHARED / "fixtures"

# scripts/test.sh sets these through the environment; plain `pytest` gets the same cache.
if not jax.config.jax_compilation_cache_dir:
    jax.config.update("jax_compilation_cache_dir", str(ROOT / ".cache" / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(scope="module")
def optimised_xla():
    """XLA's full optimisations for one test module: for programs whose running time, not
    their compilation, dominates (full-size images, float64)."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture
def own_jax_cache(tmp_path, monkeypatch):
    """JAX's persistent cache in an empty directory of this test's, and no record of earlier
    compiles: a program that JAX's cache supplied is never stored in the step cache, so a test
    of the step cache compiles its own. JAX reads its cache settings once, hence the resets."""
    keep = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "jax"))
    compilation_cache.reset_cache()
    jax.clear_caches()
    monkeypatch.setattr(step_cache._ORIGINS, "log", [])  # earlier tests' programs of the same names
    yield
    jax.config.update("jax_compilation_cache_dir", keep)
    compilation_cache.reset_cache()


# Subprocesses (train.py, tests/distributed_worker.py) import this checkout's packages.
SUBPROCESS_ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def run_python(args: list[str], *, timeout: int = 600, check: bool = True) -> subprocess.CompletedProcess:
    """``python ARGS`` in the repository root; with ``check``, a non-zero exit fails the test
    with the end of its stderr."""
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=SUBPROCESS_ENV, capture_output=True, text=True,
                          timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{args} exited {proc.returncode}:\n{proc.stderr[-3000:]}")
    return proc


def require_fixtures(*parts: str) -> Path:
    """The path under ../shared/fixtures, or skip the test saying what is missing."""
    path = FIXTURES.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"fixture {path} is absent (tests need ../shared beside the repository)")
    return path


def save_tiny_ldcnet(directory: Path) -> Path:
    """A tiny random LDCNet (bc=2) saved as ``train.run.export_model`` saves one, its output
    bias raised so that most of the depth is positive (predict's clamp at 0 hides little)
    and its running statistics moved off 0/1 (evaluation mode must use them)."""
    cfg = LDCNetConfig(bc=2)
    model = LDCNet(cfg, rngs=nnx.Rngs(0))
    model.out_conv.bias[...] = model.out_conv.bias[...] + 5.0
    rng = np.random.default_rng(1)
    stats = nnx.state(model, nnx.BatchStat)
    nnx.update(model, jax.tree.map(lambda x: x + 0.2 * rng.random(x.shape, np.float32), stats))
    checkpoint.save_model(directory, model, metadata={"model": "ldcnet", "model_config": dataclasses.asdict(cfg)})
    return directory


# The slowest files first (measured with --durations): under pytest-xdist's
# --dist loadfile, a long file started last would run alone at the end.
_SLOW_FILES_FIRST = (
    "test_train.py",
    "test_learning.py",
    "test_distributed.py",
    "test_seeds.py",
    "test_functional_notebook.py",
    "test_ldcnet_parity.py",
    "test_experiments.py",
    "test_eval.py",
    "test_enhance_train.py",
    "test_gpu_suite.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_SLOW_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within files kept
