"""Releasing the compiler's freed memory (``host_memory``) and the ahead-of-time step compile."""

import ctypes
import ctypes.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldc_jax.train.host_memory import _libc, trim_host_heap
from ldc_jax.train.loop import compile_step


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0]) / 1024


@pytest.mark.skipif(_libc() is None, reason="no malloc_trim in this C library")
def test_trim_releases_freed_heap_memory():
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    # 64 MiB in 64 KiB blocks: below glibc's mmap threshold, so they come from the heap;
    # one block allocated after them and kept pins the heap's top, so free() cannot
    # shrink it and the freed pages stay resident until trimmed.
    blocks = [libc.malloc(64 << 10) for _ in range(1024)]
    for b in blocks:
        ctypes.memset(b, 1, 64 << 10)
    pin = libc.malloc(64 << 10)
    try:
        for b in blocks:
            libc.free(b)
        before = _rss_mib()
        assert trim_host_heap() is True
        assert before - _rss_mib() > 32  # most of the 64 MiB left the resident set
    finally:
        libc.free(pin)


def test_compile_step_gives_the_jitted_results_and_keeps_donation():
    def step(state, batch):
        return state + batch.sum(), {"mean": batch.mean()}

    jitted = jax.jit(step, donate_argnums=0)
    state, batch = jnp.arange(4.0), jnp.ones((2, 3))
    compiled = compile_step(jitted, state, batch)
    assert compiled is not jitted and not hasattr(compiled, "lower")
    want = jitted(jnp.arange(4.0), batch)
    got = compiled(state, batch)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1]["mean"], want[1]["mean"])
    assert state.is_deleted()  # donated, as with the jitted step
    with pytest.raises(TypeError):  # other shapes are refused, not silently recompiled
        compiled(jnp.arange(5.0), batch)


def test_compile_step_returns_plain_functions_as_they_are():
    def step(state, batch):
        return state, {}

    assert compile_step(step, 0, 0) is step
