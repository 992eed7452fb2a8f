"""Speed, FLOPs and peak memory of the real train step and of inference (issue #10).

    python benchmarks/train_step.py [--config configs/default.py] [--set key=value ...]
        [--preset official] [--height 320 --width 640] [--batch 1] [--bc 16]
        [--dtype float32|bfloat16] [--devices 1] [--runs 3] [--infer-runs 5]
        [--mode all|train|infer|ceiling] [--no-compile-cache] [--peak-tflops T]
        [--timeout S] [--released-repo PATH [--released-glibc tuned|inherit]] [--out results.json]

Examples (2-core CPU)::

    # tiny, ~1.5 min cold (the train step compiles in ~1 min): the demo model
    # (bc=4, 64x128 crops), batch 4
    python benchmarks/train_step.py --config configs/demo.py --batch 4 --runs 5
    # the issue's full size: ~3 min on the 2-core machine with
    # --set model.conv_impl=fast_wgrad (a step ~17-20 s, inference ~4 s; the
    # step took ~4.5 min before the transposed-conv fix, benchmarks/README.md)
    python benchmarks/train_step.py --height 320 --width 640 --bc 16 --batch 1 --runs 2 \\
        --infer-runs 3 --out benchmarks/results/cpu_320x640_b1.json
    # the allocator setting the issue suggests comparing with
    GLIBC_TUNABLES=glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=68719476736 \\
        python benchmarks/train_step.py ...
    # XLA:CPU's memory-optimised scheduler for the train step (benchmarks/README.md: -15 % peak RSS at full size)
    python benchmarks/train_step.py ... \\
        --set train.compiler_options=xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED

What is measured:

- ``train``: the jitted step ``run.step`` of ``ldc_jax.train.run.build`` (loss,
  gradients, optax update, non-finite guard; state donated) on the state of
  ``train_lib.initial_state`` and a synthetic batch (``rgb`` (N, H, W, 3) and
  ``gray`` (N, H, W, 1) in [0, 1], ``sparse`` and ``gt`` (N, H, W, 1) metres)
  placed with ``sharding.global_batch``. Compile time is ``lower`` plus
  ``compile``; step times (median, min) are of ``--runs`` calls after one
  warm-up, each ended by ``block_until_ready``, threading the donated state.
- ``infer``: ``run.predict`` (eval-mode forward, the eval loop's function)
  under ``jax.jit``, the same way, on freshly initialised variables.
- ``ceiling``: the best GFLOP/s of a square ``jnp.dot`` (``--ceiling-size``;
  4096 on CPU, 8192 on GPU), float32 (and bfloat16 on GPU), as the attainable
  peak of this machine right now; ``% ceiling`` is the step's achieved GFLOP/s
  over the ceiling of its compute dtype.
- FLOPs: XLA's ``compiled.cost_analysis()["flops"]`` of the whole compiled step
  (with several devices: of the per-device program, times the device count),
  or of the lowered program where the compiled count misses library calls;
  XLA counts a loop body once, so with ``model.conv_impl=fast_wgrad`` the
  count is that of the same step with ``conv_impl=xla`` (lowered only; same
  numbers computed), and with ``model.use_scan`` it is an undercount (see
  ``cost_of``).
- Peak memory: on CPU the process's peak RSS (``ru_maxrss``; snapshots after
  building the state and after compiling show how much is compilation); on
  GPU ``memory_stats()["peak_bytes_in_use"]`` (max over local devices). With
  ``--mode all`` (the default) train, inference and the ceiling each run in
  their own child process, so each peak is its own; the parent never touches
  an accelerator.

With ``--released-repo PATH`` (a checkout, or bare git directory, of
yanzq95/LDCNet) the released PyTorch code is timed in the same run, right after
each of our modes, at the same size and batch and in its own process
(``benchmarks/released_pytorch.py``; under the issue's tuned ``GLIBC_TUNABLES``
unless ``--released-glibc inherit``), and the ratios are of those measurements
(``source: this run``).

Reference figures (from the issue: the released PyTorch code on this 2-core
machine, 320x640, bc=16, float32) are printed beside ours as ratios
``reference / ours`` (> 1: we are faster or smaller) only when the setting
matches (CPU, official model, 320x640, bc=16, float32; per-batch references
for batch 1-3); FLOP references (630 GFLOP forward, 1.89 TFLOP per training
image) are scaled by pixel count and shown for the official model at bc=16.
Reference RSS figures are the issue's "GB", read as 10^9 bytes; ours are
shown in GiB and converted to GB for the ratio (the reading least in our favour).
Before stepping, the train measurement hands the compiler's freed memory back
to the OS, as ``train.py`` does (``train_loop.compile_step``; ``--no-trim-heap``
to leave it).

``GLIBC_TUNABLES``, ``XLA_FLAGS``, the load average before and after, and the
compilation-cache directory are recorded in the JSON: the machine may be
shared (``CPU cores busy``, the process's CPU time over wall time while timed,
shows how much of the machine the step got), and with
``JAX_COMPILATION_CACHE_DIR`` set a rerun's "compile" is a cache load
(``--no-compile-cache`` turns the cache off; a cold compile also raises the
peak RSS). ``--mode train`` (or ``infer``, ``ceiling``) runs only that part,
still in a child; ``--timeout`` bounds all children together. On a GPU see
``benchmarks/gpu.sh``; for 1, 2, 4 devices ``benchmarks/scaling.py``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.common import GIB, cpu_description, cpu_words, peak_rss_gib, time_calls  # noqa: E402
from benchmarks.model_forward import make_batch  # noqa: E402
from ldc_jax.models import functional
from ldc_jax.models.ldcnet import PRESETS, LDCNetConfig  # noqa: E402
from ldc_jax.train.host_memory import trim_host_heap  # noqa: E402

DEFAULT_CONFIG = ROOT / "configs" / "default.py"
MODES = ("train", "infer", "ceiling")

# The issue's figures for the released PyTorch code, this 2-core machine, float32.
REFERENCE: dict[str, Any] = {
    "source": "issue #10: released PyTorch LDCNet on the 2-core CPU machine, 320x640, bc=16, float32",
    "height": 320,
    "width": 640,
    "bc": 16,
    "infer_s_per_image": {1: (3.5, 5.4)},
    "train_s_per_image": {1: (11.2, 13.9), 2: (12.0, 21.4), 3: (21.5, 24.6)},
    "train_peak_rss_gb": {1: (7.5, 7.5), 2: (12.6, 14.8), 3: (17.3, 17.3)},
    "forward_gflop_per_image": 630.0,
    "train_gflop_per_image": 1890.0,
}
# The glibc setting under which the issue's lower PyTorch figures were measured.
GLIBC_TUNED = "glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=68719476736"


# --------------------------------------------------------------------------- options and config


@dataclasses.dataclass
class Options:
    """One benchmark setting. ``None`` fields keep the config file's value."""

    config: str = str(DEFAULT_CONFIG)
    sets: list[str] = dataclasses.field(default_factory=list)
    preset: str | None = None
    height: int | None = None
    width: int | None = None
    batch: int | None = None
    bc: int | None = None
    dtype: str | None = None
    devices: int = 1
    runs: int = 3
    infer_runs: int = 5
    seed: int = 0
    ceiling_size: int = 0  # 0: 4096 on CPU, 8192 on accelerators
    compile_cache: bool = True
    trim_heap: bool = True  # release the compiler's freed memory before stepping (as train.py does)
    released_repo: str | None = None  # the released PyTorch code: measure it beside ours (released_pytorch.py)
    released_glibc: str = "tuned"  # its allocator: "tuned" (GLIBC_TUNED, the issue's faster setting) or "inherit"


def load_config(path: str | Path) -> Any:
    """``get_config()`` of a config file such as ``configs/demo.py`` (an ml_collections ConfigDict)."""
    path = Path(path)
    spec = importlib.util.spec_from_file_location(f"_bench_config_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise FileNotFoundError(f"cannot load config {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.get_config()


def set_value(config: Any, assignment: str) -> None:
    """Apply ``"a.b.c=value"`` (value parsed as a Python literal, else kept as a string)."""
    key, sep, raw = assignment.partition("=")
    if not sep:
        raise ValueError(f"--set expects key=value, got {assignment!r}")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    *parents, leaf = key.strip().split(".")
    node = config
    for name in parents:
        node = node[name]
    if leaf not in node:
        raise KeyError(f"unknown config key {key!r}")
    node[leaf] = value


def resolve_config(opts: Options) -> Any:
    """The config file with the shortcut flags, then ``--set`` overrides, applied.

    ``--height/--width`` set the training crop (what the step sees) and the
    synthetic render size; ``--batch`` is the global batch; ``--preset`` puts a
    ``PRESETS`` entry's fields into ``model``; the benchmark never trains for
    real, so ``train.init_from`` is cleared.
    """
    config = load_config(opts.config)
    if opts.preset is not None:
        for key, value in PRESETS[opts.preset].items():
            config.model[key] = value
    if opts.height is not None:
        config.data.crop_height = config.data.height = opts.height
    if opts.width is not None:
        config.data.crop_width = config.data.width = opts.width
    if opts.batch is not None:
        config.train.batch_size = opts.batch
    if opts.bc is not None:
        config.model.bc = opts.bc
    if opts.dtype is not None:
        config.model.dtype = opts.dtype
    config.train.num_devices = opts.devices
    config.train.init_from = ""
    for assignment in opts.sets:
        set_value(config, assignment)
    return config


# --------------------------------------------------------------------------- measurements (children)


def log(msg: str) -> None:
    """Progress of a child, on stderr (the parent's stdout stays the table)."""
    print(f"[train_step.py {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def device_peak_gib() -> float | None:
    """Peak bytes in use on the local devices (max over them), GiB; ``None`` where unsupported (CPU)."""
    peaks = []
    for device in jax.local_devices():
        stats = device.memory_stats() if hasattr(device, "memory_stats") else None
        if stats and "peak_bytes_in_use" in stats:
            peaks.append(stats["peak_bytes_in_use"])
    return max(peaks) / GIB if peaks else None


def _analysis(stage: Any) -> dict[str, float]:
    try:
        analysis = stage.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        return {}
    if isinstance(analysis, (list, tuple)):  # older JAX: one dict per program
        analysis = analysis[0] if analysis else {}
    return dict(analysis or {})


def cost_of(lowered: Any, compiled: Any, num_devices: int, *, nominal: float | None = None) -> dict[str, Any]:
    """FLOPs and bytes accessed of one call (XLA's estimates, whole mesh).

    ``flops`` is of the optimised program (``compiled.cost_analysis()``), times
    the device count for a partitioned program; ``flops_hlo`` of the program as
    lowered (one global program). Where the optimised count is missing or under
    half the lowered one (a backend whose library calls, e.g. cuDNN
    convolutions, the analysis does not count) ``flops`` falls back to
    ``flops_hlo``. XLA counts a loop body once, so for a model with loops
    ``nominal`` (the lowered count of a loop-free equivalent, see
    ``plain_equivalent``) replaces both. ``flops_source`` says which it is.
    """
    opt, hlo = _analysis(compiled), _analysis(lowered)
    flops = opt.get("flops")
    flops = None if flops is None else float(flops) * num_devices
    flops_hlo = hlo.get("flops")
    flops_hlo = None if flops_hlo is None else float(flops_hlo)
    source = "compiled"
    if flops_hlo and (not flops or flops < 0.5 * flops_hlo):
        flops, source = flops_hlo, "lowered"
    if nominal:
        flops, source = float(nominal), "lowered, conv_impl=xla equivalent"
    accessed = opt.get("bytes accessed")
    return {
        "flops": flops,
        "flops_compiled": None if opt.get("flops") is None else float(opt["flops"]) * num_devices,
        "flops_hlo": flops_hlo,
        "flops_source": source,
        "bytes_accessed": None if accessed is None else float(accessed) * num_devices,
    }


def plain_equivalent(config: Any) -> Any | None:
    """A copy of ``config`` whose model computes the same numbers without the loops that
    XLA's cost analysis counts once (``conv_impl="fast_wgrad"``'s ``lax.scan`` over row
    blocks), or ``None`` when there are none to remove. (``use_scan`` also loops, but
    changes the parameters' layout; its FLOPs stay undercounted.)"""
    if config.model.conv_impl == "xla":
        return None
    plain = config.copy_and_resolve_references()
    plain.model.conv_impl = "xla"
    return plain


def nominal_flops(config: Any, lower: Callable[[dict[str, Any]], Any]) -> float | None:
    """FLOPs of ``lower(run)`` (a lowered program) for ``plain_equivalent(config)``; ``None``
    when the config needs none."""
    from ldc_jax.train import run as train_lib

    plain = plain_equivalent(config)
    if plain is None:
        return None
    return _analysis(lower(train_lib.build(plain))).get("flops")


def memory_of(compiled: Any) -> dict[str, float]:
    """XLA's buffer assignment of ``compiled`` (per device), GiB."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        return {}
    if m is None:
        return {}
    names = ("argument", "output", "temp", "alias", "generated_code")
    return {f"{n}_gib": getattr(m, f"{n}_size_in_bytes") / GIB for n in names if hasattr(m, f"{n}_size_in_bytes")}


def compile_timed(fn: Any, args: Sequence[Any]) -> tuple[Any, Any, dict[str, float]]:
    """``(lowered, compiled, times)``: ``fn.lower(*args)``, its ``compile()``, and how long
    lowering and lowering plus compiling took (s)."""
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return lowered, compiled, {"lower_s": t1 - t0, "compile_s": t2 - t0}


def synthetic_batch(mesh: Any, n: int, h: int, w: int, seed: int, *, with_gt: bool = True) -> dict[str, jax.Array]:
    """``rgb`` (n, h, w, 3), ``gray`` (n, h, w, 1), ``sparse`` (n, h, w, 1) metres (5 % of
    pixels) and ``gt`` (n, h, w, 1) metres (30 %), sharded on the batch axis of ``mesh``."""
    from ldc_jax import sharding

    arrays = [np.asarray(a) for a in make_batch(n, h, w, seed)]
    keys = ("rgb", "gray", "sparse", "gt") if with_gt else ("rgb", "gray", "sparse")
    return sharding.global_batch(mesh, dict(zip(keys, arrays)))


def _setting(config: Any) -> dict[str, Any]:
    return {
        "height": int(config.data.crop_height),
        "width": int(config.data.crop_width),
        "batch": int(config.train.batch_size),
        "model": config.model.to_dict(),
    }


def measure_train(config: Any, runs: int, trim: bool = True) -> dict[str, Any]:
    """Compile and time the real train step; see the module docstring."""
    from ldc_jax import sharding
    from ldc_jax.train import run as train_lib

    run = train_lib.build(config)
    mesh = run.mesh
    s = _setting(config)
    state = train_lib.initial_state(config, run)
    batch = synthetic_batch(mesh, s["batch"], s["height"], s["width"], config.seed)
    rng = jax.device_put(jax.random.key(config.seed), sharding.replicated(mesh))
    jax.block_until_ready((state, batch))
    rss_built = peak_rss_gib()

    log(f"train: compiling the step for batch {s['batch']} x {s['height']} x {s['width']}")
    lowered, compiled, result = compile_timed(run.step, (state, batch, rng))
    rss_compiled = peak_rss_gib()
    log(f"train: compiled in {result['compile_s']:.1f} s; warm-up and {runs} timed steps")
    nominal = nominal_flops(config, lambda plain: plain.step.lower(state, batch, rng))
    if trim:
        # As train_loop.compile_step does: the compiler's freed scratch back to the OS.
        result["host_heap_trimmed"] = trim_host_heap()
    carry = {"state": state, "metrics": None}
    del state  # donated to the first call

    def one_step() -> None:
        carry["state"], carry["metrics"] = compiled(carry["state"], batch, rng)
        jax.block_until_ready(carry)

    result.update(time_calls(one_step, runs))
    log(f"train: median {result['median_ms']:.1f} ms a step")
    state, metrics = carry["state"], carry["metrics"]
    m = jax.device_get(metrics)
    result.update(cost_of(lowered, compiled, mesh.size, nominal=nominal))
    result.update(
        setting=s,
        devices=int(mesh.size),
        params=int(sum(x.size for x in jax.tree.leaves(state.params))),
        xla_memory=memory_of(compiled),
        peak_rss_gib_after_build=rss_built,
        peak_rss_gib_after_compile=rss_compiled,
        peak_rss_gib=peak_rss_gib(),
        device_peak_gib=device_peak_gib(),
        last_loss=float(m["loss"]),
        skipped_total=int(jax.device_get(state.skipped_total)),
    )
    return result


def measure_infer(config: Any, runs: int) -> dict[str, Any]:
    """Compile and time the jitted eval forward (``run.predict``) on fresh variables."""
    from ldc_jax import sharding
    from ldc_jax.train import run as train_lib

    run = train_lib.build(config)
    mesh = run.mesh
    rep, bat = sharding.replicated(mesh), sharding.batch_sharding(mesh)
    s = _setting(config)
    params, batch_stats = functional.init_variables(run.model_config, config.seed, out_shardings=rep)
    batch = synthetic_batch(mesh, s["batch"], s["height"], s["width"], config.seed, with_gt=False)
    jax.block_until_ready((params, batch_stats, batch))
    rss_built = peak_rss_gib()

    predict = jax.jit(run.predict, in_shardings=(rep, rep, bat))
    args = (params, batch_stats, batch)
    log(f"infer: compiling the forward for batch {s['batch']} x {s['height']} x {s['width']}")
    lowered, compiled, result = compile_timed(predict, args)
    rss_compiled = peak_rss_gib()
    log(f"infer: compiled in {result['compile_s']:.1f} s; warm-up and {runs} timed calls")
    nominal = nominal_flops(config, lambda plain: jax.jit(plain.predict, in_shardings=(rep, rep, bat)).lower(*args))
    result.update(time_calls(lambda: jax.block_until_ready(compiled(*args)), runs))
    log(f"infer: median {result['median_ms']:.1f} ms a call")
    result.update(cost_of(lowered, compiled, mesh.size, nominal=nominal))
    result.update(
        setting=s,
        devices=int(mesh.size),
        xla_memory=memory_of(compiled),
        peak_rss_gib_after_build=rss_built,
        peak_rss_gib_after_compile=rss_compiled,
        peak_rss_gib=peak_rss_gib(),
        device_peak_gib=device_peak_gib(),
    )
    return result


def matmul_gflops(n: int, dtype: Any, *, trials: int = 3, reps: int = 1) -> float:
    """Best GFLOP/s (2 n^3 per product) of an (n, n) x (n, n) ``jnp.dot`` in ``dtype``.

    Each trial times ``reps`` back-to-back products ended by one
    ``block_until_ready`` (on GPU one product is too short to time alone).
    """
    ka, kb = jax.random.split(jax.random.key(0))
    a = jax.random.normal(ka, (n, n), dtype)
    b = jax.random.normal(kb, (n, n), dtype)
    dot = jax.jit(jnp.dot)
    jax.block_until_ready(dot(a, b))
    best = float("inf")
    for _ in range(trials):
        t0 = time.perf_counter()
        out = None
        for _ in range(reps):
            out = dot(a, b)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t0) / reps)
    return 2.0 * n**3 / best / 1e9


def measure_ceiling(size: int = 0) -> dict[str, Any]:
    """Matmul ceiling(s) in GFLOP/s: float32 always, bfloat16 too on accelerators."""
    on_cpu = jax.default_backend() == "cpu"
    n = size or (4096 if on_cpu else 8192)
    reps = 1 if on_cpu else 20
    result: dict[str, Any] = {"size": n, "reps": reps, "matmul_precision": str(jax.config.jax_default_matmul_precision)}
    result["float32_gflops"] = matmul_gflops(n, jnp.float32, reps=reps)
    if not on_cpu:
        result["bfloat16_gflops"] = matmul_gflops(n, jnp.bfloat16, reps=reps)
    return result


def probe_backend() -> tuple[str, str, int]:
    """``(platform, device kind, device count)`` of the default JAX backend, asked in a
    throw-away process, so that the caller never initialises (or holds memory on) an
    accelerator while its measuring children run."""
    code = "import jax; d = jax.devices(); print(jax.default_backend(), d[0].device_kind.replace(' ', '_'), len(d))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    name, kind, count = out.split()[-3:]
    return name, kind.replace("_", " "), int(count)


def environment() -> dict[str, Any]:
    """Where and how the numbers were taken (no accelerator is touched)."""
    return {
        "host": platform.node(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        **cpu_description(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "loadavg": list(os.getloadavg()),
        "GLIBC_TUNABLES": os.environ.get("GLIBC_TUNABLES"),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
        # True makes every program slower to run (the test suite's setting, tests/conftest.py).
        "jax_disable_most_optimizations": bool(jax.config.read("jax_disable_most_optimizations")),
        "jax_default_matmul_precision": jax.config.jax_default_matmul_precision,
        "JAX_COMPILATION_CACHE_DIR": os.environ.get("JAX_COMPILATION_CACHE_DIR"),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def run_child(mode: str, opts: Options) -> dict[str, Any]:
    """Measure one ``mode`` in this process; returns its result with device and environment."""
    if not opts.compile_cache:
        jax.config.update("jax_enable_compilation_cache", False)
    result: dict[str, Any] = {"mode": mode, "env_start": environment()}
    if mode == "ceiling":
        log("ceiling: timing a large jnp.dot")
        result.update(measure_ceiling(opts.ceiling_size))
    else:
        config = resolve_config(opts)
        if mode == "train":
            result.update(measure_train(config, opts.runs, trim=opts.trim_heap))
        else:
            result.update(measure_infer(config, opts.infer_runs))
    result.update(
        platform=jax.default_backend(),
        device=str(jax.devices()[0].device_kind),
        device_count=jax.device_count(),
        compile_cache=bool(jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir),
        loadavg_end=list(os.getloadavg()),
    )
    return result


# --------------------------------------------------------------------------- the parent


def child_argv(opts: Options, mode: str, out: Path) -> list[str]:
    """The command line that runs ``mode`` of ``opts`` in a fresh Python process."""
    argv = [sys.executable, str(Path(__file__).resolve()), "--mode", mode, "--child-out", str(out)]
    argv += ["--config", str(Path(opts.config).resolve()), "--devices", str(opts.devices), "--runs", str(opts.runs)]
    argv += ["--infer-runs", str(opts.infer_runs), "--seed", str(opts.seed), "--ceiling-size", str(opts.ceiling_size)]
    for flag in ("preset", "height", "width", "batch", "bc", "dtype"):
        value = getattr(opts, flag)
        if value is not None:
            argv += [f"--{flag}", str(value)]
    for assignment in opts.sets:
        argv += ["--set", assignment]
    if not opts.compile_cache:
        argv.append("--no-compile-cache")
    if not opts.trim_heap:
        argv.append("--no-trim-heap")
    return argv


def spawn(mode: str, opts: Options, *, env: dict[str, str] | None = None, timeout: float | None = None) -> dict[str, Any]:
    """Run ``mode`` in a child process (its output streams through); its result, or
    ``{"error": ...}`` when it failed or ran past ``timeout`` seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        argv = child_argv(opts, mode, out)
        t0 = time.perf_counter()
        try:
            if not opts.compile_cache:
                # Read at JAX's import, before anything can compile and consult the cache.
                env = {**(env if env is not None else os.environ), "JAX_ENABLE_COMPILATION_CACHE": "false"}
            proc = subprocess.run(argv, env=env, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            return {"mode": mode, "error": f"timed out after {timeout:.0f} s"}
        wall = time.perf_counter() - t0
        result = json.loads(out.read_text()) if out.exists() else {}
        if proc.returncode != 0 or not result or "error" in result:
            reason = result.get("error", "no result written")
            return {"mode": mode, "error": f"child exited with status {proc.returncode}: {reason}", "wall_s": wall}
    result["wall_s"] = wall
    return result


def spawn_released(mode: str, opts: Options, ours: dict[str, Any], *, timeout: float | None = None) -> dict[str, Any]:
    """Time the released PyTorch code's ``mode`` ("train" / "infer") in a child process
    (``benchmarks/released_pytorch.py``) at the batch, size and base width of ``ours`` (our
    result of that mode; where it failed, those of ``opts``, else the reference's); its
    result, or ``{"error": ...}``."""
    script = Path(__file__).resolve().parent / "released_pytorch.py"
    s = ours.get("setting")
    if s is not None:
        batch, height, width, bc = s["batch"], s["height"], s["width"], s["model"]["bc"]
    else:
        batch = opts.batch or 1
        height = opts.height if opts.height is not None else REFERENCE["height"]
        width = opts.width if opts.width is not None else REFERENCE["width"]
        bc = opts.bc if opts.bc is not None else REFERENCE["bc"]
    runs = opts.runs if mode == "train" else opts.infer_runs
    env = dict(os.environ)
    if opts.released_glibc == "tuned":
        env["GLIBC_TUNABLES"] = GLIBC_TUNED
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "released.json"
        argv = [sys.executable, str(script), "--repo", str(opts.released_repo), "--mode", mode, "--batch", str(batch),
                "--height", str(height), "--width", str(width), "--bc", str(bc), "--runs", str(runs),
                "--seed", str(opts.seed), "--out", str(out)]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(argv, env=env, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            return {"mode": mode, "error": f"timed out after {timeout:.0f} s"}
        result = json.loads(out.read_text()) if out.exists() else {}
        if proc.returncode != 0 or not result or "error" in result:
            reason = result.get("error", "no result written")
            return {"mode": mode, "error": f"released code exited with status {proc.returncode}: {reason}"}
    result["wall_s"] = time.perf_counter() - t0
    return result


def _ceiling_for(dtype: str, ceiling: dict[str, Any] | None) -> float | None:
    if not ceiling or "error" in ceiling:
        return None
    if dtype in ("bfloat16", "float16") and "bfloat16_gflops" in ceiling:
        return ceiling["bfloat16_gflops"]
    return ceiling.get("float32_gflops")


def derive(part: dict[str, Any], ceiling: dict[str, Any] | None, peak_tflops: float | None) -> None:
    """Add images/s, s/image, GFLOP per image, achieved GFLOP/s and fractions to a train/infer result."""
    if "error" in part:
        return
    n = part["setting"]["batch"]
    step_s = part["median_ms"] / 1e3
    part["images_per_s"] = n / step_s
    part["s_per_image"] = step_s / n
    part["images_per_s_best"] = n / (part["min_ms"] / 1e3)
    if part.get("flops"):
        part["gflop_per_image"] = part["flops"] / n / 1e9
        part["achieved_gflops"] = part["flops"] / step_s / 1e9
        top = _ceiling_for(part["setting"]["model"]["dtype"], ceiling)
        part["fraction_of_ceiling"] = part["achieved_gflops"] / top if top else None
        part["fraction_of_peak"] = part["achieved_gflops"] / (1e3 * peak_tflops) if peak_tflops else None


def _official(model: dict[str, Any]) -> bool:
    """The released network (what the reference FLOPs and times are of), any dtype, bc or
    implementation (``use_scan``, ``conv_impl``: the same numbers)."""
    fields = {k: v for k, v in model.items() if k in LDCNetConfig.__dataclass_fields__}
    fields.update(bc=16, dtype="float32", param_dtype="float32", use_scan=False, size_policy="error")
    if "conv_impl" in fields:
        fields["conv_impl"] = LDCNetConfig().conv_impl
    fields["ricd_kernels"] = tuple(fields.get("ricd_kernels", (5, 3)))
    return LDCNetConfig.from_mapping(fields) == LDCNetConfig()


def _rss_row(batch: int, ours_gib: float) -> dict[str, Any]:
    """The peak-RSS comparison in one unit: ours GiB converted to the reference's GB (10^9 B)."""
    ours_gb = ours_gib * GIB / 1e9
    ref = REFERENCE["train_peak_rss_gb"][batch]
    return dict(quantity=f"train peak RSS GB (batch {batch}; ours {ours_gib:.2f} GiB)", ours=ours_gb,
                reference=ref, ratio=(ref[0] / ours_gb, ref[1] / ours_gb), source="issue")


def _measured_row(quantity: str, ours: float, theirs: float) -> dict[str, Any]:
    return dict(quantity=quantity, ours=ours, reference=(theirs, theirs), ratio=(theirs / ours, theirs / ours),
                source="this run")


def reference_rows(results: dict[str, Any]) -> list[dict[str, Any]]:
    """``[{quantity, ours, reference (lo, hi), ratio (lo, hi)}]``: reference / ours, like for like only."""
    rows: list[dict[str, Any]] = []
    for key in ("train", "infer"):
        part = results.get(key)
        if not part or "error" in part:
            continue
        s, model = part["setting"], part["setting"]["model"]
        official = _official(model) and model["bc"] == REFERENCE["bc"]
        same_size = (s["height"], s["width"]) == (REFERENCE["height"], REFERENCE["width"])
        like = official and same_size and model["dtype"] == "float32" and part["platform"] == "cpu"
        n = s["batch"]

        def add(quantity: str, ours: float, ref: tuple[float, float], source: str = "issue") -> None:
            rows.append(dict(quantity=quantity, ours=ours, reference=ref, ratio=(ref[0] / ours, ref[1] / ours),
                             source=source))

        released = results.get(f"released_{key}")
        if released and "error" not in released and part["platform"] == "cpu" and _official(model) \
                and model["dtype"] == "float32" and released["setting"]["bc"] == model["bc"] \
                and (released["setting"]["height"], released["setting"]["width"]) == (s["height"], s["width"]):
            theirs_n = released["setting"]["batch"]
            label = "train step" if key == "train" else "inference"
            rows.append(_measured_row(f"{label} s/image (batch {n}; released batch {theirs_n})",
                                      part["s_per_image"], released["s_per_image"]))
            rows.append(_measured_row(f"{label} peak RSS GiB", part["peak_rss_gib"], released["peak_rss_gib"]))
        if like and key == "train" and n in REFERENCE["train_s_per_image"]:
            add(f"train s/image (batch {n})", part["s_per_image"], REFERENCE["train_s_per_image"][n])
            rows.append(_rss_row(n, part["peak_rss_gib"]))
        if like and key == "infer":
            add(f"inference s/image (ours batch {n}, ref batch 1)", part["s_per_image"], REFERENCE["infer_s_per_image"][1])
        if official and part.get("gflop_per_image"):
            scale = s["height"] * s["width"] / (REFERENCE["height"] * REFERENCE["width"])
            ref = REFERENCE["train_gflop_per_image" if key == "train" else "forward_gflop_per_image"] * scale
            add(f"{'train' if key == 'train' else 'forward'} GFLOP/image ({s['height']}x{s['width']})", part["gflop_per_image"], (ref, ref))
    return rows


def benchmark(
    opts: Options,
    *,
    modes: Sequence[str] = MODES,
    ceiling: dict[str, Any] | None = None,
    peak_tflops: float | None = None,
    timeout: float | None = None,
    env: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Each of ``modes`` in its own child process, plus derived figures and references.

    ``ceiling``: a result of ``measure_ceiling`` to reuse instead of measuring
    again. ``timeout``: seconds for all children together.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    results: dict[str, Any] = {"options": dataclasses.asdict(opts), "env": environment(), "reference": REFERENCE}
    if ceiling is not None:
        results["ceiling"] = ceiling
    for mode in modes:
        if mode == "ceiling" and ceiling is not None:
            continue
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            results[mode] = {"mode": mode, "error": "no time left"}
            continue
        results[mode] = spawn(mode, opts, env=env, timeout=left)
        if opts.released_repo and mode in ("train", "infer"):
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                results[f"released_{mode}"] = {"mode": mode, "error": "no time left"}
                continue
            results[f"released_{mode}"] = spawn_released(mode, opts, results[mode], timeout=left)
    for key in ("train", "infer"):
        if key in results:
            derive(results[key], results.get("ceiling"), peak_tflops)
    results["reference_rows"] = reference_rows(results)
    results["failed"] = [m for m in modes if "error" in results.get(m, {})]
    results["failed"] += [f"released_{m}" for m in modes if "error" in results.get(f"released_{m}", {})]
    return results


# --------------------------------------------------------------------------- output


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _memory(part: dict[str, Any]) -> str:
    if part.get("device_peak_gib") is not None:
        return f"{part['device_peak_gib']:.2f} (device)"
    return f"{part['peak_rss_gib']:.2f} (RSS; {part['peak_rss_gib_after_compile']:.2f} after compile)"


def headline(results: dict[str, Any]) -> str:
    part = next((results[k] for k in ("train", "infer") if "setting" in results.get(k, {})), None)
    if part is None:
        return "LDCNet benchmark (no successful run)"
    s, m = part["setting"], part["setting"]["model"]
    return (
        f"LDCNet {m['variant']} bc={m['bc']} {s['batch']}x{s['height']}x{s['width']} {m['dtype']}, "
        f"{part['devices']} device(s), {part['platform']} ({part['device']}), {cpu_words(results['env'])}, "
        f"jax {results['env']['jax']}, "
        f"GLIBC_TUNABLES={results['env']['GLIBC_TUNABLES'] or '-'}, load {results['env']['loadavg'][0]:.1f}"
    )


def markdown(results: dict[str, Any]) -> str:
    """The results as markdown: the measurements, the ceiling, then the references."""
    lines = [headline(results), ""]
    lines += [
        "| mode | compile (s) | median (ms) | min (ms) | images/s | s/image | GFLOP/image | GFLOP/s | % ceiling | CPU cores busy | peak memory (GiB) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    rows = (("train", "train step"), ("infer", "inference"),
            ("released_train", "released PyTorch train step"), ("released_infer", "released PyTorch inference"))
    for key, label in rows:
        part = results.get(key)
        if part is None:
            continue
        if "error" in part:
            lines.append(f"| {label} | failed: {part['error']} ||||||||||")
            continue
        if key.startswith("released_"):  # no compile, FLOP count or ceiling of theirs
            label += f" (torch {part['torch']}, {part['threads']} threads, GLIBC_TUNABLES={part['GLIBC_TUNABLES'] or '-'})"
            images_per_s = part["setting"]["batch"] / (part["median_ms"] / 1e3)
            compile_s, flops, memory = "-", "- | - | -", f"{part['peak_rss_gib']:.2f} (RSS)"
        else:
            images_per_s = part["images_per_s"]
            compile_s = f"{part['compile_s']:.1f}"
            flops = (f"{_fmt(part.get('gflop_per_image'), '.1f')} | {_fmt(part.get('achieved_gflops'), '.1f')} | "
                     f"{_pct(part.get('fraction_of_ceiling'))}")
            memory = _memory(part)
        lines.append(
            f"| {label} | {compile_s} | {part['median_ms']:.1f} | {part['min_ms']:.1f} | {images_per_s:.3f} | "
            f"{part['s_per_image']:.3f} | {flops} | {_fmt(part.get('cpu_cores_used'))} | {memory} |"
        )
    ceiling = results.get("ceiling")
    if ceiling and "error" not in ceiling:
        extra = f", bfloat16 {ceiling['bfloat16_gflops']:.0f} GFLOP/s" if "bfloat16_gflops" in ceiling else ""
        lines += ["", f"Matmul ceiling ({ceiling['size']}^2 jnp.dot): float32 {ceiling['float32_gflops']:.0f} GFLOP/s{extra}."]
    elif ceiling:
        lines += ["", f"Matmul ceiling failed: {ceiling['error']}"]
    rows = results.get("reference_rows") or []
    if rows:
        lines += [
            "",
            "Against the released PyTorch code (ratio = reference / ours, > 1: ours faster or smaller; "
            "source: measured in this run, or the figures of issue #10)",
            "",
            "| quantity | ours | PyTorch reference | ratio | source |",
            "|---|---:|---:|---:|---|",
        ]
        for r in rows:
            lo, hi = r["reference"]
            ref = f"{lo:.3g}" if lo == hi else f"{lo:.3g}-{hi:.3g}"
            rlo, rhi = r["ratio"]
            ratio = f"{rlo:.2f}" if lo == hi else f"{rlo:.2f}-{rhi:.2f}"
            lines.append(f"| {r['quantity']} | {r['ours']:.3g} | {ref} | {ratio} | {r.get('source', 'issue')} |")
    else:
        lines += ["", "(No like-for-like PyTorch reference: those are CPU, official model, 320x640, bc=16, float32.)"]
    return "\n".join(lines)


def write_json(path: Path, results: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, default=str) + "\n")


# --------------------------------------------------------------------------- command line


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="a config file with get_config()")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set model.first_stride=2 (repeatable; applied last)")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS))
    p.add_argument("--height", type=int, default=None, help="crop height (px)")
    p.add_argument("--width", type=int, default=None, help="crop width (px)")
    p.add_argument("--batch", type=int, default=None, help="global batch")
    p.add_argument("--bc", type=int, default=None)
    p.add_argument("--dtype", default=None, choices=["float32", "bfloat16", "float16"], help="compute dtype")
    p.add_argument("--devices", type=int, default=1, help="mesh size (0: all devices)")
    p.add_argument("--runs", type=int, default=3, help="timed train steps after the warm-up")
    p.add_argument("--infer-runs", type=int, default=5, help="timed inference calls after the warm-up")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ceiling-size", type=int, default=0, help="matmul size (0: 4096 CPU, 8192 GPU)")
    p.add_argument("--no-compile-cache", dest="compile_cache", action="store_false")
    p.add_argument("--no-trim-heap", dest="trim_heap", action="store_false",
                   help="train: keep the compiler's freed memory in the process (no malloc_trim after compiling)")
    p.add_argument("--released-repo", default=None, metavar="PATH",
                   help="the released PyTorch code (a checkout or bare git dir of yanzq95/LDCNet): time it beside "
                        "ours, same size and batch, each mode in its own process (benchmarks/released_pytorch.py)")
    p.add_argument("--released-glibc", default="tuned", choices=["tuned", "inherit"],
                   help="the released code's allocator: the issue's tuned GLIBC_TUNABLES (default) or this environment's")
    p.add_argument("--mode", default="all", choices=["all", *MODES])
    p.add_argument("--peak-tflops", type=float, default=None, help="a stated peak to report a fraction of")
    p.add_argument("--timeout", type=float, default=None, help="seconds for all child processes together")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    p.add_argument("--child-out", type=Path, default=None, help=argparse.SUPPRESS)
    return p


def options_from(args: argparse.Namespace) -> Options:
    names = {f.name for f in dataclasses.fields(Options)}
    return Options(**{k: v for k, v in vars(args).items() if k in names})


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    opts = options_from(args)
    if args.child_out is not None:  # a child of benchmark(): measure one mode, write, done
        try:
            write_json(args.child_out, run_child(args.mode, opts))
        except Exception as e:  # the parent reports why (e.g. out of memory), then re-raised
            write_json(args.child_out, {"mode": args.mode, "error": f"{type(e).__name__}: {str(e)[:500]}"})
            raise
        return 0
    modes = MODES if args.mode == "all" else (args.mode,)
    results = benchmark(opts, modes=modes, peak_tflops=args.peak_tflops, timeout=args.timeout)
    print(markdown(results))
    if args.out is not None:
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 1 if results["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
