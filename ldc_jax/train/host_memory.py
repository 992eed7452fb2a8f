"""Handing freed host memory back to the operating system (glibc only).

XLA compiles on the host and frees its scratch when done, but glibc's
allocator keeps much of that freed heap resident, and the compiled step then
allocates its own buffers on top of it. ``trim_host_heap()`` after compiling
returns those pages (LDCNet's full-size CPU step: 0.5-1.3 GiB less peak RSS,
``benchmarks/results/host_trim/``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name)
        lib.malloc_trim.argtypes = [ctypes.c_size_t]
        lib.malloc_trim.restype = ctypes.c_int
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to trim
        return None
    return lib


def trim_host_heap() -> bool:
    """``malloc_trim(0)``: release free heap memory to the OS. Returns whether any was
    released; ``False`` also where the C library has no ``malloc_trim``."""
    lib = _libc()
    return bool(lib is not None and lib.malloc_trim(0))
