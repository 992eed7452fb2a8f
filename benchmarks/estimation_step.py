"""Images/s of depth estimation's train step (STEPS with RICD and IAICD, ``ldc_jax/estimation/``).

    python benchmarks/estimation_step.py [--height 320 --width 576] [--batch 4] [--depth-layers 50]
        [--runs 3] [--variants ldcnet,steps,mono2] [--no-prior] [--timeout S] [--json PATH] [--dry-run]

Examples::

    # smoke check, seconds to a minute on the 2-core CPU: 64 x 96, batch 2, ResNet-18 depth, 1 run
    python benchmarks/estimation_step.py --dry-run --json /tmp/estimation_step_dry.json
    # the paper's setting (STEPS's RobotCar crop), LDCNet only
    python benchmarks/estimation_step.py --runs 2 --variants ldcnet

Variants (``EstimationConfig`` of ``ldc_jax.estimation.model``; the depth net a DispNet on a
ResNet-``--depth-layers`` encoder, PoseNet on ResNet-18):

- ``ldcnet``: ``enhancer="sci_ricd"``, ``fusion="iaicd"``, the ``"night"`` step;
- ``steps``: ``enhancer="sci"``, ``fusion="none"``, the ``"night"`` step;
- ``mono2``: ``enhancer="none"``, ``fusion="none"``, the ``"mono"`` step (Monodepth2; never a prior).

What is measured, for each variant in its own child process (so that each peak memory is its
own): the step of ``estimation.train_step.make_train_step`` with the optimisers of
``make_optimizers`` (``configs/estimation_default.py``'s ``optim``, the objective of
``objective.loss_config()``, frames ``(0, -1, 1)``), under ``jax.jit(..., donate_argnums=0)``
as the training loop runs it, on a state whose leaves each have their own buffer. With the
prior (the default for night variants; ``--no-prior`` turns it off) the state also holds a
PatchGAN discriminator and its Adam state, the 50-image pool and a frozen day model
(``enhancer="none"``, ``fusion="none"``, same depth encoder, evaluation mode), and the batch a
``day`` view. The batch is random (frames uniform in [0, 1], the pyramid ``night_1 .. night_4``
their area averages, a pinhole ``K`` with fx = fy = 0.6 W at the image centre, per level),
placed on the device once: host-to-device copies are not timed.

- compile: ``lower`` and ``lower`` + ``compile`` (s), then the compiler's freed memory handed
  back to the OS, as ``train.loop.compile_step`` does;
- step: one warm-up call, then ``--runs`` timed calls (``common.time_calls``), each ended by
  ``block_until_ready`` on the metrics, threading the donated state; mean and min (s);
  images/s = batch / mean step time;
- memory: the child's peak RSS (``ru_maxrss``; also after building the state and after
  compiling) and, on an accelerator, ``memory_stats()["peak_bytes_in_use"]``;
- XLA's FLOP count of the compiled step, in the JSON.

Prints a markdown table; writes JSON (default ``benchmarks/results/estimation_step.json``, with
``--dry-run`` ``benchmarks/results/estimation_step_dry_run.json``) with the CPU model, the
commit, the jax version and the settings. The machine may be shared: ``CPU cores busy`` (process
CPU time over wall time of the timed steps) and the load average say how much of it the step
got. The exit status is non-zero if any variant failed. On a GPU: ``benchmarks/gpu.sh``.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.common import cpu_words, peak_rss_gib, time_calls, write_results  # noqa: E402
from benchmarks.train_step import compile_timed, cost_of, device_peak_gib, environment, memory_of  # noqa: E402

# name: (enhancer, fusion, stage)
VARIANTS: dict[str, tuple[str, str, str]] = {
    "ldcnet": ("sci_ricd", "iaicd", "night"),
    "steps": ("sci", "none", "night"),
    "mono2": ("none", "none", "mono"),
}
DEFAULTS = {"height": 320, "width": 576, "batch": 4, "depth_layers": 50, "runs": 3}
DRY_RUN = {"height": 64, "width": 96, "batch": 2, "depth_layers": 18, "runs": 1}
POSE_LAYERS = 18
NUM_SCALES = 5  # night, night_1 .. night_4 (DispNet's five disparity scales)
STEPS_PER_EPOCH = 1000  # only places the schedule's milestone, far past the steps timed
RESULTS = ROOT / "benchmarks" / "results"


def log(msg: str) -> None:
    """Progress on stderr (stdout stays the table)."""
    print(f"[estimation_step.py {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def git_commit() -> dict[str, Any]:
    """``{"commit": short hash or None, "worktree_dirty": bool or None}`` of the checkout."""
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "--short", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "worktree_dirty": None if status is None else bool(status)}


# --------------------------------------------------------------------------- inputs


def synthetic_batch(batch: int, height: int, width: int, frames: int, *, day: bool, seed: int = 0
                    ) -> dict[str, np.ndarray]:
    """Random float32 frames ``night`` (B, F, H, W, 3) in [0, 1] with their pyramid
    ``night_1 .. night_4`` (area averages; strided where a size does not halve), ``K``/``inv_K``
    (B, 5, 4, 4) of a pinhole camera per level, and with ``day`` a ``day`` view (its pyramid is
    not read by the step)."""
    from ldc_jax.data.video.intrinsics import inverse, scale_intrinsics

    rng = np.random.default_rng(seed)

    def frames_of() -> np.ndarray:
        return rng.random((batch, frames, height, width, 3), dtype=np.float32)

    night = frames_of()
    out = {"night": night}
    for s in range(1, NUM_SCALES):
        f = 2 ** s
        h, w = height // f, width // f
        if h * f == height and w * f == width:
            level = night.reshape(batch, frames, h, f, w, f, 3).mean(axis=(3, 5))
        else:
            level = night[:, :, ::f, ::f][:, :, :h, :w]
        out[f"night_{s}"] = np.ascontiguousarray(level, dtype=np.float32)
    k = np.eye(4, dtype=np.float32)
    k[0, 0] = k[1, 1] = 0.6 * width
    k[0, 2], k[1, 2] = 0.5 * width, 0.5 * height
    ks = np.stack([scale_intrinsics(k, height, width, s) for s in range(NUM_SCALES)]).astype(np.float32)
    out["K"] = np.broadcast_to(ks, (batch, *ks.shape)).copy()
    out["inv_K"] = np.broadcast_to(np.stack([inverse(x) for x in ks]), (batch, *ks.shape)).copy()
    if day:
        out["day"] = frames_of()
    return out


def build(variant: str, opts: argparse.Namespace) -> tuple[Any, Any, dict[str, Any]]:
    """``(jitted step, state, facts)`` of ``variant``: the step donates the state."""
    from flax import nnx

    from configs.estimation_default import get_config
    from ldc_jax.estimation import gan
    from ldc_jax.estimation.model import EstimationConfig, EstimationNet, set_mode
    from ldc_jax.estimation.networks.discriminator import PatchDiscriminator
    from ldc_jax.estimation.objective import loss_config
    from ldc_jax.estimation.train_step import EstimationState, make_optimizers, make_train_step

    enhancer, fusion, stage = VARIANTS[variant]
    prior = stage == "night" and opts.prior
    cfg = get_config()
    frame_ids = tuple(cfg.data.frame_ids)
    mcfg = EstimationConfig(depth_layers=opts.depth_layers, pose_layers=POSE_LAYERS, enhancer=enhancer, fusion=fusion)
    model = EstimationNet(mcfg, seed=0)
    graphdef, params, batch_stats = nnx.split(model, nnx.Param, nnx.BatchStat)
    tx, disc_tx, schedule = make_optimizers(cfg.optim, STEPS_PER_EPOCH)
    disc_graphdef = day_graphdef = None
    disc_params = disc_opt = pool = day_params = day_stats = None
    if prior:
        disc = PatchDiscriminator(3, rngs=nnx.Rngs(1))
        disc_graphdef, disc_params = nnx.split(disc, nnx.Param)
        disc_opt = disc_tx.init(disc_params)
        pool = gan.pool_init(int(cfg.train.pool_size), (opts.height, opts.width, 3))
        day = EstimationNet(EstimationConfig(depth_layers=opts.depth_layers, pose_layers=POSE_LAYERS,
                                             enhancer="none", fusion="none"))
        set_mode(day, train=False)
        day_graphdef, day_params, day_stats = nnx.split(day, nnx.Param, nnx.BatchStat)
    step_fn = make_train_step(graphdef, tx, loss_config(), frame_ids, stage=stage,
                              disc_graphdef=disc_graphdef, disc_tx=disc_tx if prior else None,
                              day_graphdef=day_graphdef, schedule=schedule)
    zero = jnp.zeros((), jnp.int32)
    state = EstimationState(step=zero, params=params, batch_stats=batch_stats, opt_state=tx.init(params),
                            disc_params=disc_params, disc_opt_state=disc_opt, pool=pool,
                            day_params=day_params, day_batch_stats=day_stats, skipped=zero, skipped_total=zero)
    # One buffer per leaf (counters and optimiser moments would otherwise share some): the step donates it.
    state = jax.tree.map(lambda x: jnp.array(x, copy=True), state)
    count = lambda tree: int(sum(x.size for x in jax.tree.leaves(tree)))  # noqa: E731
    facts = {
        "variant": variant, "enhancer": enhancer, "fusion": fusion, "stage": stage, "prior": prior,
        "frame_ids": list(frame_ids), "depth_layers": opts.depth_layers, "pose_layers": POSE_LAYERS,
        "params": count(params), "disc_params": count(disc_params), "day_params": count(day_params),
    }
    return jax.jit(step_fn, donate_argnums=0), state, facts


# --------------------------------------------------------------------------- one variant (a child)


def measure(variant: str, opts: argparse.Namespace) -> dict[str, Any]:
    """Build, compile and time ``variant``'s step in this process; see the module docstring."""
    step, state, result = build(variant, opts)
    frames = len(result["frame_ids"])
    batch = jax.device_put(synthetic_batch(opts.batch, opts.height, opts.width, frames, day=result["prior"]))
    rng = jax.random.key(0)
    jax.block_until_ready((state, batch))
    rss_built = peak_rss_gib()
    log(f"{variant}: compiling the step for batch {opts.batch} x {opts.height} x {opts.width}")
    lowered, compiled, times = compile_timed(step, (state, batch, rng))
    rss_compiled = peak_rss_gib()
    from ldc_jax.train.host_memory import trim_host_heap

    result["host_heap_trimmed"] = trim_host_heap()  # as train.loop.compile_step does
    log(f"{variant}: lowered in {times['lower_s']:.1f} s, compiled in {times['compile_s']:.1f} s; "
        f"warm-up and {opts.runs} timed steps")
    carry = {"state": state, "metrics": None}
    del state  # donated to the first call
    step_times: list[float] = []

    def one_step() -> None:
        t0 = time.perf_counter()
        carry["state"], carry["metrics"] = compiled(carry["state"], batch, rng)
        jax.block_until_ready(carry["metrics"])
        step_times.append(time.perf_counter() - t0)

    timing = time_calls(one_step, opts.runs)
    timed = step_times[1:]  # the first is time_calls's warm-up
    mean_s = sum(timed) / len(timed)
    metrics = jax.device_get(carry["metrics"])
    cost = cost_of(lowered, compiled, 1)
    flops = cost.get("flops")
    result.update(
        lower_s=times["lower_s"],
        compile_s=times["compile_s"],  # lower + compile
        backend_compile_s=times["compile_s"] - times["lower_s"],
        first_step_s=timing["first_call_s"],
        step_s_mean=mean_s,
        step_s_min=min(timed),
        step_s_max=max(timed),
        step_s_all=timed,
        runs=len(timed),
        images_per_s=opts.batch / mean_s,
        images_per_s_at_min=opts.batch / min(timed),
        cpu_cores_used=timing["cpu_cores_used"],
        **cost,
        gflop_per_image=None if flops is None else flops / 1e9 / opts.batch,
        achieved_gflops=None if flops is None else flops / 1e9 / mean_s,
        xla_memory=memory_of(compiled),
        peak_rss_gib_after_build=rss_built,
        peak_rss_gib_after_compile=rss_compiled,
        peak_rss_gib=peak_rss_gib(),
        device_peak_gib=device_peak_gib(),
        platform=jax.default_backend(),
        device=jax.devices()[0].device_kind,
        last_metrics={k: float(v) for k, v in metrics.items()},
        skipped_total=int(jax.device_get(carry["state"].skipped_total)),
    )
    log(f"{variant}: mean {mean_s:.2f} s a step, {result['images_per_s']:.3f} images/s, "
        f"peak RSS {result['peak_rss_gib']:.2f} GiB")
    return result


def settings(opts: argparse.Namespace) -> dict[str, Any]:
    return {"height": opts.height, "width": opts.width, "batch": opts.batch, "depth_layers": opts.depth_layers,
            "pose_layers": POSE_LAYERS, "runs": opts.runs, "prior": opts.prior, "dry_run": opts.dry_run,
            "variants": opts.variants, "steps_per_epoch": STEPS_PER_EPOCH, "num_scales": NUM_SCALES}


def child_argv(opts: argparse.Namespace, variant: str, out: Path) -> list[str]:
    argv = [sys.executable, str(Path(__file__).resolve()), "--height", str(opts.height), "--width", str(opts.width),
            "--batch", str(opts.batch), "--depth-layers", str(opts.depth_layers), "--runs", str(opts.runs),
            "--variants", variant, "--child-out", str(out)]
    return argv + ([] if opts.prior else ["--no-prior"])


def spawn(variant: str, opts: argparse.Namespace, timeout: float | None) -> dict[str, Any]:
    """``variant`` measured in a child process (its stderr streams through); its result, or
    ``{"variant", "error"}`` when it failed or ran past ``timeout`` seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(child_argv(opts, variant, out), timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            return {"variant": variant, "error": f"timed out after {timeout:.0f} s"}
        wall = time.perf_counter() - t0
        result = json.loads(out.read_text()) if out.exists() else {}
    if proc.returncode != 0 or not result or "error" in result:
        reason = result.get("error", "no result written")
        return {"variant": variant, "error": f"child exited with status {proc.returncode}: {reason}", "wall_s": wall}
    result["wall_s"] = wall
    return result


# --------------------------------------------------------------------------- output


def markdown(results: dict[str, Any]) -> str:
    s, env = results["settings"], results["env"]
    ok = [r for r in results["variants"] if "error" not in r]
    where = f"{ok[0]['platform']} ({ok[0]['device']})" if ok else "no successful variant"
    prior = "prior on (night variants)" if s["prior"] else "no prior"
    lines = [
        f"Depth estimation train step, batch {s['batch']} x {s['height']} x {s['width']}, depth ResNet-"
        f"{s['depth_layers']}, pose ResNet-{s['pose_layers']}, {prior}; {where}, {cpu_words(env)}, "
        f"jax {env['jax']}, commit {results['commit'] or '-'}{' (dirty)' if results['worktree_dirty'] else ''}, "
        f"load {env['loadavg'][0]:.1f}",
        "",
        "| variant | enhancer, fusion, stage | compile s (lower + compile) | step s mean | step s min | images/s "
        "| CPU cores busy | peak RSS GiB |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results["variants"]:
        if "error" in r:
            lines.append(f"| {r['variant']} | failed: {r['error']} |||||||")
            continue
        what = f"{r['enhancer']}, {r['fusion']}, {r['stage']}{' + prior' if r['prior'] else ''}"
        memory = f"{r['peak_rss_gib']:.2f}"
        if r.get("device_peak_gib") is not None:
            memory += f" (device {r['device_peak_gib']:.2f})"
        lines.append(
            f"| {r['variant']} | {what} | {r['compile_s']:.1f} ({r['lower_s']:.1f} + {r['backend_compile_s']:.1f}) "
            f"| {r['step_s_mean']:.3f} | {r['step_s_min']:.3f} | {r['images_per_s']:.3f} | {r['cpu_cores_used']:.2f} "
            f"| {memory} |")
    skipped = [r["variant"] for r in ok if r.get("skipped_total")]
    if skipped:
        lines += ["", f"Non-finite steps were skipped in: {', '.join(skipped)} (the timing still holds)."]
    return "\n".join(lines)


# --------------------------------------------------------------------------- command line


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--height", type=int, default=None, help=f"image height (px; default {DEFAULTS['height']})")
    p.add_argument("--width", type=int, default=None, help=f"image width (px; default {DEFAULTS['width']})")
    p.add_argument("--batch", type=int, default=None, help=f"batch (default {DEFAULTS['batch']})")
    p.add_argument("--depth-layers", type=int, default=None, choices=[18, 34, 50, 101, 152],
                   help=f"ResNet depth of DispNet's encoder (default {DEFAULTS['depth_layers']})")
    p.add_argument("--runs", type=int, default=None, help=f"timed steps after the warm-up (default {DEFAULTS['runs']})")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--no-prior", dest="prior", action="store_false",
                   help="night variants without the day-disparity prior (discriminator, pool, day model)")
    p.add_argument("--dry-run", action="store_true",
                   help="tiny preset: " + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in DRY_RUN.items())
                        + " (flags given explicitly win)")
    p.add_argument("--timeout", type=float, default=None, help="seconds for all variants together")
    p.add_argument("--json", type=Path, default=None,
                   help="where to write the results (default under benchmarks/results/)")
    p.add_argument("--child-out", type=Path, default=None, help=argparse.SUPPRESS)
    return p


def resolve(args: argparse.Namespace) -> argparse.Namespace:
    preset = DRY_RUN if args.dry_run else DEFAULTS
    for key, value in preset.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown or not args.variants:
        raise SystemExit(f"--variants: unknown {unknown} (known: {', '.join(VARIANTS)})")
    if args.runs < 1:
        raise SystemExit("--runs must be at least 1")
    if args.json is None:
        args.json = RESULTS / ("estimation_step_dry_run.json" if args.dry_run else "estimation_step.json")
    return args


def main(argv: list[str] | None = None) -> int:
    args = resolve(parser().parse_args(argv))
    if args.child_out is not None:  # measure one variant here, write, done
        def write(result: dict[str, Any]) -> None:
            args.child_out.write_text(json.dumps(result, indent=2, default=str) + "\n")

        try:
            write(measure(args.variants[0], args))
        except Exception as e:  # the parent reports why (e.g. out of memory), then re-raised
            write({"variant": args.variants[0], "error": f"{type(e).__name__}: {str(e)[:500]}"})
            raise
        return 0
    # A SIGTERM (gpu.sh's timeout) raises here, so that subprocess.run kills the running child.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    results: dict[str, Any] = {"settings": settings(args), **git_commit(), "env": environment(), "variants": []}
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    for variant in args.variants:
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            results["variants"].append({"variant": variant, "error": "no time left"})
            continue
        results["variants"].append(spawn(variant, args, left))
    results["env_end"] = environment()
    results["failed"] = [r["variant"] for r in results["variants"] if "error" in r]
    print(markdown(results))
    write_results(args.json, results)
    return 1 if results["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
