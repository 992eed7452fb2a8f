"""The commands' persistent compilation cache (``ldc_jax.compile_cache``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from ldc_jax.compile_cache import default_cache_dir, enable_compilation_cache
from tests.conftest import ROOT, SUBPROCESS_ENV


@pytest.fixture
def no_cache_dir():
    """JAX without a cache directory for the test's duration (the suite's own is put back)."""
    keep = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    jax.config.update("jax_compilation_cache_dir", None)
    yield
    jax.config.update("jax_compilation_cache_dir", keep[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", keep[1])


def test_the_default_directory_is_per_user(tmp_path, monkeypatch, no_cache_dir):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "ldc_jax" / "jax"
    assert enable_compilation_cache(False) is None and not jax.config.jax_compilation_cache_dir
    assert enable_compilation_cache() == tmp_path / "xdg" / "ldc_jax" / "jax"
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xdg" / "ldc_jax" / "jax")
    assert (tmp_path / "xdg" / "ldc_jax" / "jax").is_dir()


def test_a_directory_jax_already_has_wins(tmp_path, monkeypatch, no_cache_dir):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "mine"))
    assert enable_compilation_cache() == tmp_path / "mine"
    assert not (tmp_path / "xdg").exists()


def _run(args: list[str], xdg: Path) -> None:
    env = {k: v for k, v in SUBPROCESS_ENV.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(xdg)
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_train_py_fills_the_user_cache_and_eval_py_can_leave_it_alone(tmp_path):
    work = tmp_path / "w"
    _run(["train.py", "--config", "configs/tiny.py", "--workdir", str(work), "--config.train.num_steps=1"],
         tmp_path / "a")
    entries = os.listdir(tmp_path / "a" / "ldc_jax" / "jax")
    assert entries, "train.py wrote nothing to the per-user cache"
    _run(["eval.py", "--config", "configs/tiny.py", "--workdir", str(work), "--no_baseline", "--nocompile_cache"],
         tmp_path / "b")
    assert not (tmp_path / "b").exists()
