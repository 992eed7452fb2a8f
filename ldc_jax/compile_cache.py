"""JAX's persistent compilation cache for the commands, so that a rerun skips XLA compilation.

``train.py``, ``eval.py``, ``python -m ldc_jax.predict`` and the notebooks call
``enable_compilation_cache`` before they compile anything. The cache is per user, not
per workdir, so a new workdir with the same config starts warm:
``$XDG_CACHE_HOME/ldc_jax/jax`` (default ``~/.cache/ldc_jax/jax``). JAX's own
``JAX_COMPILATION_CACHE_DIR``, when set, wins; each command's ``--nocompile_cache``
(``--nocompile-cache`` for predict) turns it off.
"""

from __future__ import annotations

from pathlib import Path

import jax

from ldc_jax.paths import user_cache_dir

# Programs that compile faster than this are not worth a disk entry.
MIN_COMPILE_SECONDS = 0.5


def default_cache_dir() -> Path:
    """The per-user cache directory (``$XDG_CACHE_HOME`` or ``~/.cache``, then ``ldc_jax/jax``)."""
    return user_cache_dir("jax")


def enable_compilation_cache(enabled: bool = True) -> Path | None:
    """Point JAX's persistent compilation cache at ``default_cache_dir()`` unless JAX already
    has a directory (``JAX_COMPILATION_CACHE_DIR``); returns the directory in use, or None
    when ``enabled`` is False (nothing is changed then)."""
    if not enabled:
        return None
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    directory = default_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return directory
