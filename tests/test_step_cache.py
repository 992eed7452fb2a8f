"""Compiled train steps kept on disk (``ldc_jax.step_cache``)."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import threading
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import tiny
from ldc_jax import step_cache
from ldc_jax.step_cache import SUBDIRECTORY, CompiledPerSignature, StepCache, run_context, source_digest
from tests.conftest import ROOT, SUBPROCESS_ENV


@partial(jax.jit, donate_argnums=0)
def toy_step(state: dict, batch: jax.Array, rng: jax.Array) -> tuple[dict, jax.Array]:
    noise = jax.random.normal(rng, batch.shape)
    new = {"w": state["w"] * 0.5 + batch.sum(0), "n": state["n"] + 1}
    return new, jnp.sum((batch + noise) ** 2)


def toy_args(rows: int = 4, dtype=jnp.float32) -> tuple:
    state = {"w": jnp.arange(3, dtype=dtype), "n": jnp.zeros((), jnp.int32)}
    batch = jnp.linspace(0, 1, rows * 3, dtype=dtype).reshape(rows, 3)
    return state, batch, jax.random.key(7)


def run_once(compiled, rows: int = 4, dtype=jnp.float32):
    state, metric = compiled(*toy_args(rows, dtype))
    return jax.device_get((state, metric))


def _entries(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.glob("*.pkl"))


def test_a_new_cache_object_loads_what_the_first_compiled_and_gets_the_same_numbers(tmp_path):
    first = StepCache(tmp_path, "ctx")
    got_fresh = run_once(first.compile(toy_step, *toy_args()))
    assert first.last_hit is False and first.last_path.exists()
    second = StepCache(tmp_path, "ctx")  # a new object keeps nothing in memory
    got_loaded = run_once(second.compile(toy_step, *toy_args()))
    assert second.last_hit is True and second.last_path == first.last_path
    # Hand-computed: w = 0.5 * [0, 1, 2] + the column sums of linspace(0, 1, 12) reshaped (4, 3).
    column_sums = np.linspace(0, 1, 12).reshape(4, 3).sum(0)
    np.testing.assert_allclose(got_loaded[0]["w"], 0.5 * np.arange(3) + column_sums, rtol=1e-6)
    assert got_loaded[0]["n"] == 1
    jax.tree.map(np.testing.assert_array_equal, got_loaded, got_fresh)


def test_the_key_follows_context_shapes_dtypes_and_the_environment(tmp_path, monkeypatch):
    cache = StepCache(tmp_path, "ctx")
    base = cache.key("step", toy_args())
    assert cache.key("step", toy_args()) == base
    assert StepCache(tmp_path, "other ctx").key("step", toy_args()) != base
    assert cache.key("step", toy_args(rows=5)) != base
    assert cache.key("step", toy_args(dtype=jnp.bfloat16)) != base
    assert cache.key("other_step", toy_args()) != base
    env = step_cache.environment()
    monkeypatch.setattr(step_cache, "environment", lambda: {**env, "source": "edited"})
    assert cache.key("step", toy_args()) != base
    monkeypatch.setattr(step_cache, "environment", lambda: {**env, "environ": {"XLA_FLAGS": "--xla_foo"}})
    assert cache.key("step", toy_args()) != base


def test_the_environment_sees_xla_flags_and_jax_options(monkeypatch):
    before = step_cache.environment()
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert step_cache.environment()["environ"] != before["environ"]
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere")  # where the cache lives is not the program
    monkeypatch.delenv("XLA_FLAGS")
    assert step_cache.environment()["environ"] == before["environ"]
    with jax.default_matmul_precision("highest"):
        assert step_cache.environment()["jax_config"] != before["jax_config"]


def test_the_source_digest_changes_with_any_python_file(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    digest = source_digest.__wrapped__
    base = digest(tmp_path / "pkg")
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 3\n")
    assert digest(tmp_path / "pkg") != base
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    assert digest(tmp_path / "pkg") == base
    (tmp_path / "pkg" / "notes.txt").write_text("not code")
    assert digest(tmp_path / "pkg") == base
    assert len(source_digest()) == 64


def test_a_corrupt_entry_is_compiled_again_and_replaced(tmp_path, capsys):
    cache = StepCache(tmp_path, "ctx")
    expected = run_once(cache.compile(toy_step, *toy_args()))
    cache.last_path.write_bytes(b"truncated")
    got = run_once(cache.compile(toy_step, *toy_args()))
    assert cache.last_hit is False
    assert "did not load" in capsys.readouterr().out
    jax.tree.map(np.testing.assert_array_equal, got, expected)
    StepCache(tmp_path, "ctx").compile(toy_step, *toy_args())
    # No temporary files left: the entry and the context's pointer to it.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([cache.last_path.name, f"{cache.context_key()}.last"])


def test_only_the_entries_used_last_are_kept(tmp_path):
    cache = StepCache(tmp_path, "ctx", max_entries=2)
    names = {}
    for rows in (1, 2, 3):
        cache.compile(toy_step, *toy_args(rows))
        names[rows] = cache.last_path.name
        os.utime(cache.last_path, (rows, rows))  # distinct times, oldest first
    assert _entries(tmp_path) == sorted([names[2], names[3]])
    cache.compile(toy_step, *toy_args(2))  # a hit makes rows=2 the newest
    assert cache.last_hit
    cache.compile(toy_step, *toy_args(4))
    assert _entries(tmp_path) == sorted([names[2], cache.last_path.name])
    # One pointer per context, naming an entry that is still there.
    (pointer,) = tmp_path.glob("*.last")
    assert pointer.read_text() == cache.last_path.name


class CountingCache(StepCache):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.compiles = 0

    def compile(self, step_fn, *args):
        self.compiles += 1
        return super().compile(step_fn, *args)


def test_one_program_per_signature_through_the_cache(tmp_path):
    cache = CountingCache(tmp_path, "ctx")
    call = CompiledPerSignature(toy_step, cache)
    expected = {rows: run_once(toy_step.lower(*toy_args(rows)).compile(), rows) for rows in (2, 3)}
    for rows in (2, 3, 2, 3):
        jax.tree.map(np.testing.assert_array_equal, jax.device_get(call(*toy_args(rows))), expected[rows])
    assert cache.compiles == 2 and len(_entries(tmp_path)) == 2
    again = CountingCache(tmp_path, "ctx")
    CompiledPerSignature(toy_step, again)(*toy_args(3))
    assert again.last_hit and again.compiles == 1
    jax.tree.map(np.testing.assert_array_equal, jax.device_get(CompiledPerSignature(toy_step, None)(*toy_args(2))),
                 expected[2])


def test_the_run_context_holds_the_config_and_the_extras():
    config = tiny.get_config()
    base = run_context(config, steps_per_epoch=8)
    assert json.loads(base)["steps_per_epoch"] == 8
    assert run_context(config, steps_per_epoch=9) != base
    config.optim.lr = 0.5
    assert run_context(config, steps_per_epoch=8) != base


def record_a_jax_cache_hit(name: str = "jit(toy_step)") -> None:
    """The events JAX records when its persistent cache supplies an executable: a cache hit,
    inside the backend compile it answers."""
    jax.monitoring.record_event("/jax/compilation_cache/cache_hits")
    jax.monitoring.record_event_duration_secs("/jax/core/compile/backend_compile_duration", 0.01, fun_name=name)


class FromJaxCache:
    """``toy_step`` as if JAX's persistent cache had supplied its executable."""

    __name__ = "toy_step"

    def lower(self, *args):
        lowered = toy_step.lower(*args)

        class Lowered:
            def compile(self):
                record_a_jax_cache_hit()
                return lowered.compile()

        return Lowered()


@pytest.fixture
def origins(monkeypatch):
    """``step_cache``'s record of where executables came from, restored after the test."""
    monkeypatch.setattr(step_cache._ORIGINS, "log", list(step_cache._ORIGINS.log))
    return step_cache._ORIGINS


def _loads_by_thread(monkeypatch) -> list[str]:
    """The names of the threads that ``step_cache._load`` runs in, from now on."""
    threads, load = [], step_cache._load

    def counted(path):
        threads.append(threading.current_thread().name)
        return load(path)

    monkeypatch.setattr(step_cache, "_load", counted)
    return threads


def test_preload_loads_the_context_last_entry_in_a_thread_and_compile_takes_it(tmp_path, monkeypatch):
    StepCache(tmp_path, "ctx").compile(toy_step, *toy_args(rows=3))
    expected = run_once(StepCache(tmp_path, "ctx").compile(toy_step, *toy_args(rows=2)), rows=2)
    threads = _loads_by_thread(monkeypatch)
    cache = StepCache(tmp_path, "ctx")
    cache.preload()  # rows=2 was used last: that entry loads before any arguments exist
    got = run_once(cache.compile(toy_step, *toy_args(rows=2)), rows=2)
    # Loaded once, in the preload's thread, and taken from it.
    assert cache.last_hit and len(threads) == 1 and threads[0].startswith("load toy_step-")
    jax.tree.map(np.testing.assert_array_equal, got, expected)
    # rows=3 is a hit too, loaded in the caller's thread, and becomes the context's last entry.
    cache.compile(toy_step, *toy_args(rows=3))
    assert cache.last_hit and threads[1] == "MainThread"
    assert (tmp_path / f"{cache.context_key()}.last").read_text() == cache.last_path.name
    again = StepCache(tmp_path, "ctx")
    again.preload()
    again.compile(toy_step, *toy_args(rows=3))
    assert again.last_hit and len(threads) == 3 and threads[2].startswith("load toy_step-")


def test_a_preload_that_misses_leaves_compile_as_it_was(tmp_path, monkeypatch):
    first = StepCache(tmp_path, "ctx")
    first.compile(toy_step, *toy_args(rows=2))
    threads = _loads_by_thread(monkeypatch)
    other = StepCache(tmp_path, "other ctx")
    other.preload()  # nothing was used in this context
    assert threads == []
    cache = StepCache(tmp_path, "ctx")
    cache.preload()
    got = run_once(cache.compile(toy_step, *toy_args(rows=4)), rows=4)  # another shape than the preloaded one
    assert cache.last_hit is False
    jax.tree.map(np.testing.assert_array_equal, got, run_once(toy_step.lower(*toy_args(4)).compile(), rows=4))
    # A pointer to a deleted entry, or to a file outside the directory, loads nothing.
    pointer = tmp_path / f"{first.context_key()}.last"
    assert pointer.read_text() == cache.last_path.name  # the rows=4 step, stored just now
    cache.last_path.unlink()
    for thread in threading.enumerate():  # the unused preload of rows=2 ends before the count restarts
        if thread.name.startswith("load "):
            thread.join()
    threads.clear()
    StepCache(tmp_path, "ctx").preload()
    pointer.write_text("../outside.pkl")
    (tmp_path.parent / "outside.pkl").write_bytes(b"x")
    StepCache(tmp_path, "ctx").preload()
    assert threads == []


def test_a_load_started_from_the_config_alone_is_taken_by_the_run_context(tmp_path, monkeypatch):
    """``train.py`` starts the load before the data sets the schedule's step counts."""
    config = tiny.get_config()
    keep = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", str(tmp_path))
        assert step_cache.preload_for(config).directory == tmp_path / SUBDIRECTORY
        step_cache.preload_for(config).for_context(run_context(config, total_steps=5)).compile(
            toy_step, *toy_args(rows=2))
        threads = _loads_by_thread(monkeypatch)
        early = step_cache.preload_for(config)  # no step counts yet
        cache = early.for_context(run_context(config, total_steps=5))
        cache.preload()  # the same entry: not loaded twice
        got = run_once(cache.compile(toy_step, *toy_args(rows=2)), rows=2)
        assert cache.last_hit and cache.last_preloaded and len(threads) == 1 and threads[0].startswith("load ")
        jax.tree.map(np.testing.assert_array_equal, got, run_once(toy_step.lower(*toy_args(2)).compile(), rows=2))
        # Other step counts: another program, which the config's next run loads first.
        other = step_cache.preload_for(config).for_context(run_context(config, total_steps=6))
        other.compile(toy_step, *toy_args(rows=2))
        assert other.last_hit is False and other.last_path != cache.last_path
        late = step_cache.preload_for(config).for_context(run_context(config, total_steps=6))
        late.compile(toy_step, *toy_args(rows=2))
        assert late.last_preloaded and late.last_path == other.last_path
    finally:
        jax.config.update("jax_compilation_cache_dir", keep)


def test_the_executable_is_rebuilt_before_the_trees_are_unpickled(tmp_path, monkeypatch):
    """Unpickling the trees imports their classes; XLA's part of the load must not wait for that."""
    cache = StepCache(tmp_path, "ctx")
    expected = run_once(cache.compile(toy_step, *toy_args()))
    order, loads, base = [], pickle.loads, step_cache._UNPICKLER

    class Recorded(base):
        def load(self):
            order.append("executable")
            return super().load()

    def recorded_loads(data, *args, **kwargs):
        value = loads(data, *args, **kwargs)
        order.append("trees" if isinstance(value, tuple) and isinstance(value[0], jax.tree_util.PyTreeDef)
                     else "entry")
        return value

    monkeypatch.setattr(step_cache, "_UNPICKLER", Recorded)
    monkeypatch.setattr(step_cache.pickle, "loads", recorded_loads)
    got = run_once(StepCache(tmp_path, "ctx").compile(toy_step, *toy_args()))
    assert order == ["entry", "executable", "trees"]
    jax.tree.map(np.testing.assert_array_equal, got, expected)
    # A jax without the unpickler loads through its public function, to the same numbers.
    monkeypatch.setattr(step_cache, "_UNPICKLER", None)
    again = StepCache(tmp_path, "ctx")
    jax.tree.map(np.testing.assert_array_equal, run_once(again.compile(toy_step, *toy_args())), expected)
    assert again.last_hit


def test_a_preloaded_entry_that_fails_to_load_is_compiled_again(tmp_path, capsys):
    cache = StepCache(tmp_path, "ctx")
    expected = run_once(cache.compile(toy_step, *toy_args()))
    cache.last_path.write_bytes(b"truncated")
    again = StepCache(tmp_path, "ctx")
    again.preload()
    got = run_once(again.compile(toy_step, *toy_args()))
    assert again.last_hit is False and "did not load" in capsys.readouterr().out
    jax.tree.map(np.testing.assert_array_equal, got, expected)


def test_pruning_drops_pointers_to_deleted_entries(tmp_path):
    a, b = StepCache(tmp_path, "a", max_entries=1), StepCache(tmp_path, "b", max_entries=1)
    a.compile(toy_step, *toy_args())
    os.utime(a.last_path, (1, 1))
    b.compile(toy_step, *toy_args())  # prunes a's entry, then a's pointer
    assert [p.name for p in tmp_path.glob("*.last")] == [f"{b.context_key()}.last"]


def test_a_step_that_jax_cache_supplied_is_not_stored(tmp_path, origins):
    cache = StepCache(tmp_path, "ctx")
    got = run_once(cache.compile(FromJaxCache(), *toy_args()))
    assert cache.last_hit is False and not list(tmp_path.iterdir())
    jax.tree.map(np.testing.assert_array_equal, got, run_once(toy_step.lower(*toy_args()).compile()))
    # JAX's in-memory cache now answers toy_step with no event, and toy_step has come from
    # JAX's persistent cache in this process: that answer is not stored either.
    cache.compile(toy_step, *toy_args())
    assert cache.last_hit is False and not list(tmp_path.iterdir())
    # A step XLA compiled is stored, under the same key.
    origins.log.clear()
    jax.clear_caches()
    cache.compile(toy_step, *toy_args())
    assert _entries(tmp_path) == [cache.last_path.name] and origins.of("toy_step") == {"compiled"}
    # And once compiled by XLA, a repeat from the in-memory cache is stored too.
    cache.last_path.unlink()
    cache.compile(toy_step, *toy_args())
    assert _entries(tmp_path) == [cache.last_path.name]


def test_an_in_memory_repeat_of_an_unknown_origin_is_not_stored(tmp_path, origins):
    run_once(toy_step.lower(*toy_args(rows=6)).compile(), rows=6)
    origins.log.clear()  # as if compiled before step_cache was imported
    cache = StepCache(tmp_path, "ctx")
    cache.compile(toy_step, *toy_args(rows=6))
    assert cache.last_hit is False and not list(tmp_path.iterdir())


def test_a_directory_that_cannot_be_written_costs_only_the_cache(tmp_path, capsys):
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    cache = StepCache(blocked / "steps", "ctx")
    expected = run_once(toy_step.lower(*toy_args()).compile())
    jax.tree.map(np.testing.assert_array_equal, run_once(cache.compile(toy_step, *toy_args())), expected)
    assert cache.last_hit is False and "was not cached" in capsys.readouterr().out


def test_it_lives_beside_jax_cache_and_is_off_with_it(tmp_path):
    keep = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert StepCache.for_jax_cache("ctx") is None
        jax.config.update("jax_compilation_cache_dir", str(tmp_path))
        assert StepCache.for_jax_cache("ctx").directory == tmp_path / SUBDIRECTORY
    finally:
        jax.config.update("jax_compilation_cache_dir", keep)


def _train(work: Path, xdg: Path, *extra: str) -> str:
    env = {k: v for k, v in SUBPROCESS_ENV.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(xdg)
    proc = subprocess.run([sys.executable, "train.py", "--config", "configs/tiny.py", "--workdir", str(work),
                           "--config.train.num_steps=2", "--config.eval.num_panels=0", *extra],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def _losses(work: Path) -> list[float]:
    return [json.loads(line)["loss"] for line in (work / "metrics.jsonl").read_text().splitlines()]


def test_train_py_reuses_its_step_in_a_new_workdir_with_the_same_losses(tmp_path):
    xdg = tmp_path / "xdg"
    out = _train(tmp_path / "a", xdg)
    steps = xdg / "ldc_jax" / "jax" / SUBDIRECTORY
    assert [name.split("-")[0] for name in _entries(steps)] == ["predict", "train_step"]  # eval's program too
    assert "train step loaded" not in out
    out = _train(tmp_path / "b", xdg)
    assert "train step loaded from" in out and "(in the background)" in out
    assert _losses(tmp_path / "b") == _losses(tmp_path / "a")
    # The same weights through the loaded evaluation program: the same scores.
    eval_a, eval_b = ((tmp_path / run / "eval" / "metrics.json").read_text() for run in "ab")
    assert eval_b == eval_a
    assert len(_entries(steps)) == 2
    out = _train(tmp_path / "c", xdg, "--config.optim.lr=0.003")  # another config: another train step
    assert "train step loaded" not in out
    assert len(_entries(steps)) == 3  # and the same evaluation program
    assert _losses(tmp_path / "c")[0] == _losses(tmp_path / "a")[0]  # same start, other update
    assert _losses(tmp_path / "c")[1] != _losses(tmp_path / "a")[1]
    # Without its entry, the step comes from JAX's cache, and that copy must not be stored:
    # it would load without some kernels and fail when it runs.
    for entry in (xdg / "ldc_jax" / "jax" / SUBDIRECTORY).iterdir():
        entry.unlink()
    out = _train(tmp_path / "d", xdg)
    assert "train step loaded" not in out
    assert _losses(tmp_path / "d") == _losses(tmp_path / "a")
    assert not list((xdg / "ldc_jax" / "jax" / SUBDIRECTORY).iterdir())
