"""Compiled programs (train steps, predict's forward) kept on disk, so that a rerun skips tracing and lowering too.

JAX's persistent compilation cache (``ldc_jax.compile_cache``) keys a program by its
lowered HLO, so every rerun still traces and lowers the step before it can look the
program up, which for LDCNet's step takes seconds. ``StepCache`` keys the compiled step
by what determines that program instead, and stores the serialised executable
(``jax.experimental.serialize_executable``):

- ``context``: the caller's description of the step (``run_context``: the run's whole
  config as JSON, and what the step takes from outside it);
- the source of the ``ldc_jax`` package (a digest of every ``.py`` file in it);
- the versions of jax, jaxlib, flax and optax; JAX's configuration flags (those about
  caching aside); ``XLA_FLAGS`` and the other ``JAX_`` / ``XLA_`` environment variables;
- the devices (platform, kind, count) and, on a CPU, the host CPU's model and
  instruction-set flags, since XLA:CPU compiles for the host;
- the shapes, dtypes, shardings and tree structure of the step's arguments.

Anything else that changed the traced program would make a stale entry; nothing else
in the package reads its environment. The files live in ``<JAX's cache directory>/
ldc_jax_steps``, so the cache is on exactly when JAX's is (each command's
``--nocompile_cache`` turns both off); the ``MAX_ENTRIES`` used last are kept. Only a
step XLA compiled in this process is stored: not one that JAX's persistent cache supplied,
nor one that JAX's in-memory cache answered unless every earlier executable of that name
was XLA's (``_CompileOrigins``). An entry that fails to load is compiled again and
replaced. Only single-process runs use it.

Loading a large step takes seconds too (XLA:CPU rebuilds its thunks from the
serialised form). ``preload`` starts it in a background thread before the arguments
exist, from a small file per config (``<family key>.last``, the family being the context
before the run's data adds to it) that names the entry the config used last; ``compile``
takes that load only when the whole key matches. ``preload_for(config)`` starts it as
soon as the config is known, and ``for_context`` hands the load to the run's own cache.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import io
import json
import os
import pickle
import platform
import tempfile
import threading
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import jax
from jax.experimental import serialize_executable

_PACKAGE_ROOT = Path(__file__).resolve().parent
_VERSIONED = ("jax", "jaxlib", "flax", "optax")
SUBDIRECTORY = "ldc_jax_steps"
MAX_ENTRIES = 16


@cache
def source_digest(root: Path = _PACKAGE_ROOT) -> str:
    """SHA-256 over the relative paths and contents of every ``.py`` file under ``root``."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _host_cpu() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    wanted = ("model name", "flags", "Features", "CPU part")
    return "\n".join(sorted({line.strip() for line in lines if line.split(":")[0].strip() in wanted}))


def environment() -> dict[str, Any]:
    """Everything outside the step's arguments and context that shapes its compiled program."""
    versions = {}
    for name in _VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    devices = jax.devices()
    flags = {k: repr(v) for k, v in sorted(jax.config.values.items()) if "cache" not in k}
    env = {k: v for k, v in sorted(os.environ.items())
           if k.startswith(("XLA_", "JAX_", "TF_CPP_", "LIBTPU", "NVIDIA_", "CUDA_"))
           and "CACHE" not in k}
    return {
        "versions": versions,
        "source": source_digest(),
        "jax_config": flags,
        "environ": env,
        "devices": [devices[0].platform, getattr(devices[0], "device_kind", ""), len(devices),
                    jax.process_count()],
        "host_cpu": _host_cpu() if devices[0].platform == "cpu" else "",
    }


def describe_arguments(args: tuple) -> str:
    """Tree structure, shapes, dtypes, weak types and shardings of ``args``, as text."""
    leaves, treedef = jax.tree.flatten(args)

    def one(x: Any) -> str:
        aval = jax.typeof(x) if isinstance(x, jax.Array) else type(x).__name__
        return f"{aval}|{getattr(x, 'sharding', None)}"

    return json.dumps({"tree": str(treedef), "leaves": [one(x) for x in leaves]})


def run_context(config: Any, **extra: Any) -> str:
    """A step's ``context``: the run's config (an ``ml_collections.ConfigDict``) and ``extra``,
    the JSON-able values the step depends on beyond it (the learning-rate schedule's step
    counts, which follow the size of the training set; a loaded model's metadata)."""
    return json.dumps({"config": json.loads(config.to_json()), **extra}, sort_keys=True)


_JAX_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"  # jax._src.dispatch.BACKEND_COMPILE_EVENT


class _CompileOrigins:
    """Where this process's executables came from, in order, by function name: ``"compiled"`` by
    XLA, or ``"jax cache"`` (JAX's persistent cache). JAX records a cache hit inside the
    backend-compile event it belongs to, so the hit seen last marks the next backend compile."""

    def __init__(self) -> None:
        self.log: list[tuple[str, str]] = []  # (function name, origin), one per backend compile
        self._hit = False

    def of(self, name: str) -> set[str]:
        """The origins of the executables of ``name``, which JAX names ``jit(name)`` and the like."""
        return {origin for fun, origin in self.log if fun == name or fun.endswith(f"({name})")}

    def on_event(self, event: str, **kwargs: Any) -> None:
        if event == _JAX_CACHE_HIT:
            self._hit = True

    def on_duration(self, event: str, duration: float, **kwargs: Any) -> None:
        if event == _BACKEND_COMPILE:
            self.log.append((kwargs.get("fun_name", ""), "jax cache" if self._hit else "compiled"))
            self._hit = False


_ORIGINS = _CompileOrigins()
jax.monitoring.register_event_listener(_ORIGINS.on_event)
jax.monitoring.register_event_duration_secs_listener(_ORIGINS.on_duration)


def _compile_noting_origin(step_fn: Callable[..., Any], name: str, args: tuple) -> tuple[Any, bool]:
    """``step_fn.lower(*args).compile()``, and whether XLA compiled it in this process.

    Not when JAX's persistent cache supplied the executable: a cache hit within the compile.
    JAX's in-memory cache answers a repeated compile with no event at all; that executable
    counts as compiled only if every earlier compile of a function of that name, since this
    module was imported, was XLA's."""
    before = len(_ORIGINS.log)
    compiled = step_fn.lower(*args).compile()
    if len(_ORIGINS.log) > before:
        return compiled, {origin for _, origin in _ORIGINS.log[before:]} == {"compiled"}
    return compiled, _ORIGINS.of(name) == {"compiled"}


def _context_digest(context: str) -> str:
    """SHA-256 of ``context`` with the ``environment()`` it compiles in."""
    blob = json.dumps({"context": context, "environment": environment()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


# The first half of ``serialize_executable.deserialize_and_load`` (private; ``_load`` falls back
# on the public function where a jax lacks it).
_UNPICKLER = getattr(serialize_executable, "_JaxPjrtUnpickler", None)


def _dump(compiled: Any) -> bytes:
    """An entry's bytes: the serialised executable, and apart from it the pickled pytree
    structures of its arguments and outputs."""
    payload, in_tree, out_tree = serialize_executable.serialize(compiled)
    return pickle.dumps((payload, pickle.dumps((in_tree, out_tree))))


def _load(path: Path) -> Callable[..., Any]:
    payload, trees = pickle.loads(path.read_bytes())
    # ``deserialize_and_load`` wants the trees first, and unpickling them imports their classes
    # (flax, optax, the train state's), which a caller's main thread is importing at the same
    # time, so a preload would wait for those imports before XLA starts. Its first part, XLA
    # rebuilding the executable, needs no trees and runs without the GIL: it goes first.
    if _UNPICKLER is None:  # a jax without it: the public function, in its own order
        return serialize_executable.deserialize_and_load(payload, *pickle.loads(trees))
    backend = jax.devices()[0].client
    unloaded, args_info_flat, no_kwargs = _UNPICKLER(io.BytesIO(payload), backend, backend.devices()).load()
    in_tree, out_tree = pickle.loads(trees)
    return jax.stages.Compiled(unloaded.load(), [], in_tree.unflatten(args_info_flat), out_tree, no_kwargs=no_kwargs)


class _PendingLoad:
    """``_load(path)`` in a thread; ``result()`` waits for it and returns or raises. Not a daemon
    thread: a process that stops early waits for the load to finish rather than tearing XLA
    down under it."""

    def __init__(self, path: Path):
        self.path = path
        self._thread = threading.Thread(target=self._run, name=f"load {path.name}")
        self._value: Callable[..., Any] | None = None
        self._error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            self._value = _load(self.path)
        except BaseException as e:  # handed to the caller of result()
            self._error = e

    def result(self) -> Callable[..., Any]:
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


class StepCache:
    """``compile(step_fn, *args)``: ``step_fn`` (a jitted function) compiled for ``args``, from
    disk when an earlier process compiled the same step. ``context`` names the step (the run's
    config as JSON); ``directory`` holds one file per key, the ``max_entries`` used last (each
    edit of the package's source makes new keys, and a full-size step's file is tens of MB)."""

    def __init__(self, directory: Path | str, context: str, max_entries: int = MAX_ENTRIES, *,
                 family: str | None = None):
        self.directory = Path(directory)
        self.context = context
        # What names the pointer to the entry used last: the part of the context known before
        # the run's data is (``for_context`` refines the rest in); the context itself by default.
        self.family = context if family is None else family
        self.max_entries = max_entries
        self.last_hit: bool | None = None  # whether the last ``compile`` loaded from disk
        self.last_path: Path | None = None  # and the file it read or wrote
        self.last_preloaded = False  # whether that load was ``preload``'s, in the background
        self._pending: dict[Path, _PendingLoad] = {}

    @classmethod
    def for_jax_cache(cls, context: str) -> StepCache | None:
        """A cache beside JAX's persistent compilation cache, or None when that is off or the run
        spans several processes."""
        directory = jax.config.jax_compilation_cache_dir
        if not directory or not jax.config.jax_enable_compilation_cache or jax.process_count() > 1:
            return None
        return cls(Path(directory) / SUBDIRECTORY, context)

    def for_context(self, context: str) -> StepCache:
        """This cache for a step whose ``context`` refines this one's (the same config, plus what
        its data adds, such as the schedule's step counts): the same directory and pointer, and
        the loads that ``preload`` started here are taken by its ``compile``."""
        refined = StepCache(self.directory, context, self.max_entries, family=self.family)
        refined._pending = self._pending
        return refined

    def context_key(self) -> str:
        """The part of every key here that is not the step's name and arguments: the context and
        the environment."""
        return _context_digest(self.context)

    def key(self, name: str, args: tuple) -> str:
        blob = json.dumps({"context_key": self.context_key(), "name": name, "arguments": describe_arguments(args)})
        return hashlib.sha256(blob.encode()).hexdigest()

    def _pointer(self) -> Path:
        """The file that names the entry this config (``family``) used last."""
        return self.directory / f"{_context_digest(self.family)}.last"

    def preload(self) -> None:
        """Start loading, in a background thread, the entry this config (``family``) used last,
        before the caller has the arguments that ``compile`` needs for the whole key.

        Deserialising a step takes seconds on a CPU and mostly releases the GIL, so it overlaps
        what the caller does meanwhile (building the model, drawing the initial state).
        ``compile`` takes the loaded step only if its whole key names the same entry."""
        try:
            entry = self.directory / self._pointer().read_text().strip()
        except OSError:
            return
        if entry.suffix != ".pkl" or entry.parent != self.directory or not entry.exists() or entry in self._pending:
            return
        pending = _PendingLoad(entry)
        self._pending[entry] = pending
        pending.start()

    def compile(self, step_fn: Callable[..., Any], *args: Any) -> Callable[..., Any]:
        name = getattr(step_fn, "__name__", type(step_fn).__name__)
        path = self.last_path = self.directory / f"{name}-{self.key(name, args)}.pkl"
        pending = self._pending.pop(path, None)
        self.last_preloaded = False
        if pending is not None or path.exists():
            try:
                compiled = pending.result() if pending is not None else _load(path)
            except Exception as e:  # a truncated or incompatible entry: compile it again
                print(f"ldc_jax: the cached step {path} did not load ({type(e).__name__}: {e}); compiling it",
                      flush=True)
            else:
                self.last_hit, self.last_preloaded = True, pending is not None
                try:
                    os.utime(path)  # last used now: what the pruning keeps
                except OSError:  # another process pruned it since: this run has its step all the same
                    pass
                self._note_last_used(path)
                return compiled
        compiled, fresh = _compile_noting_origin(step_fn, name, args)
        self.last_hit = False
        if not fresh:
            # An executable that JAX loaded from its own cache serialises without some of its
            # kernels (jaxlib 0.10.2 on XLA:CPU: "Function ... not found" when the copy runs),
            # so only a step XLA compiled here is stored.
            return compiled
        try:
            self._write(path, _dump(compiled))
            self._note_last_used(path)
            self._prune()
        except OSError as e:  # a full or read-only disk costs the next run its head start, not this run
            print(f"ldc_jax: the compiled step was not cached in {self.directory} ({e})", flush=True)
        return compiled

    def _note_last_used(self, path: Path) -> None:
        try:
            self._write(self._pointer(), path.name.encode())
        except OSError:  # costs the next run only the overlap of its load
            pass

    def _prune(self) -> None:
        """Delete all but the ``max_entries`` entries used last."""
        def last_used(entry: Path) -> float:
            try:
                return entry.stat().st_mtime
            except FileNotFoundError:  # another process pruned it first
                return float("-inf")

        entries = sorted(self.directory.glob("*.pkl"), key=last_used, reverse=True)
        for old in entries[self.max_entries:]:
            old.unlink(missing_ok=True)
        for pointer in self.directory.glob("*.last"):
            try:
                if not (self.directory / pointer.read_text().strip()).exists():
                    pointer.unlink(missing_ok=True)
            except OSError:
                pass

    def _write(self, path: Path, data: bytes) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        # Not "*.pkl": another process's pruning must not see a file still being written.
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".tmp-", suffix=".part")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)  # atomic: a concurrent reader sees the old file or the whole new one
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def preload_for(config: Any) -> StepCache | None:
    """The step cache of a run of ``config`` (None when JAX's cache is off), already loading, in
    the background, the step that a run of the same config compiled last. Called as early as
    the config is known (``train.py`` calls it before importing the trainer), so that the load
    overlaps the imports and the model's construction; ``for_context`` then adds what the
    run's data determines."""
    cache = StepCache.for_jax_cache(run_context(config))
    if cache is not None:
        cache.preload()
    return cache


class CompiledPerSignature:
    """``fn`` (a jitted function) called through ``cache`` (None: called as it is): one compiled
    program per signature of the arguments (``describe_arguments``), each from disk when an
    earlier process compiled it."""

    def __init__(self, fn: Callable[..., Any], cache: StepCache | None):
        self.fn, self.cache = fn, cache
        self._compiled: dict[str, Callable[..., Any]] = {}

    def __call__(self, *args: Any) -> Any:
        if self.cache is None:
            return self.fn(*args)
        signature = describe_arguments(args)
        if signature not in self._compiled:
            self._compiled[signature] = self.cache.compile(self.fn, *args)
        return self._compiled[signature](*args)


__all__ = ["CompiledPerSignature", "StepCache", "describe_arguments", "environment", "preload_for",
           "run_context", "source_digest"]
