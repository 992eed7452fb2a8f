"""Train LDCNet: ``python train.py --config configs/demo.py --workdir runs/demo [--config.train.batch_size=8]``.

Configs with ``task = "estimation"`` (``configs/estimation_*.py``) train night depth
estimation instead (``ldc_jax.estimation.run``).

Rerunning the same command resumes from the latest checkpoint in the workdir.
Multi-host: pass ``--coordinator host:port --num_processes N --process_id I``
(or set JAX's cluster environment) to call ``jax.distributed.initialize``.
"""

from __future__ import annotations

from absl import app, flags, logging

from ldc_jax.cli import define_config_file, input_errors_in_one_line, parse_flags

_CONFIG = define_config_file("config", "configs/demo.py", "experiment config file", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "where checkpoints, logs and the report go", required=True)
_COORD = flags.DEFINE_string("coordinator", None, "host:port of process 0 for jax.distributed")
_NPROC = flags.DEFINE_integer("num_processes", None, "number of processes for jax.distributed")
_PID = flags.DEFINE_integer("process_id", None, "this process's index for jax.distributed")
_DIST = flags.DEFINE_bool("distributed", False, "call jax.distributed.initialize() from the environment")
_CACHE = flags.DEFINE_bool("compile_cache", True, "JAX's persistent compilation cache (ldc_jax.compile_cache)")


def main(argv: list[str]) -> None:
    del argv
    import jax

    logging.set_verbosity(logging.WARNING)  # orbax logs every save at INFO
    if _COORD.value or _DIST.value:
        # Cross-process collectives on the CPU need an implementation (gloo); accelerator
        # backends bring their own, and for them this setting changes nothing.
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(
            coordinator_address=_COORD.value, num_processes=_NPROC.value, process_id=_PID.value
        )
    # Imported after flag parsing, so that --help and a bad flag answer before JAX starts up.
    from ldc_jax.compile_cache import enable_compilation_cache  # noqa: PLC0415
    from ldc_jax.step_cache import preload_for  # noqa: PLC0415

    enable_compilation_cache(_CACHE.value)
    # The step this config compiled last loads in the background while the trainer is imported.
    step_cache = preload_for(_CONFIG.value)
    if _CONFIG.value.get("task", "completion") == "estimation":
        from ldc_jax.estimation.run import train_and_evaluate  # noqa: PLC0415
    else:
        from ldc_jax.train.run import train_and_evaluate  # noqa: PLC0415

    with input_errors_in_one_line("train.py"):
        train_and_evaluate(_CONFIG.value, _WORKDIR.value, step_cache=step_cache)


if __name__ == "__main__":
    app.run(main, flags_parser=parse_flags)
