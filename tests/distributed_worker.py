"""A subprocess for the multi-device and multi-process tests (device count is fixed at start-up).

    python -m tests.distributed_worker --devices 4 --mode jit|shard_map --steps 3 [--save DIR | --restore DIR] [--remat tied]
    python -m tests.distributed_worker --process-id I --num-processes 2 --port P --steps 2

Trains the tiny config on fixed global batches and prints one JSON line:
per-step losses and a checksum of the final parameters.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--devices", type=int, default=1)
    p.add_argument("--mode", default="jit", choices=("jit", "shard_map"))
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--save", default="")
    p.add_argument("--restore", default="")
    p.add_argument("--process-id", type=int, default=-1)
    p.add_argument("--num-processes", type=int, default=1)
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--remat", default="", choices=("", "tied", "checkpoint"), help="train.remat_impl; empty: no remat")
    a = p.parse_args()
    # kept: flags already given (e.g. --xla_cpu_max_isa for a run at another vector width)
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={a.devices}".strip()
    import jax

    if a.process_id >= 0:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(
            coordinator_address=f"127.0.0.1:{a.port}", num_processes=a.num_processes, process_id=a.process_id
        )
    import numpy as np
    from jax.sharding import PartitionSpec as P

    sys.path.insert(0, os.getcwd())
    from configs import tiny
    from ldc_jax import sharding
    from ldc_jax.data.pipeline import TrainAugment, train_dataset
    from ldc_jax.models import functional
    from ldc_jax.train import step as ts
    from ldc_jax.train.checkpoint import TrainCheckpointer
    from ldc_jax.train.run import build, initial_state

    config = tiny.get_config()
    config.train.batch_size = 4
    config.train.remat = bool(a.remat)
    config.train.remat_impl = a.remat or "tied"
    run = build(config)
    mesh = run.mesh
    state = initial_state(config, run)
    if a.restore:
        _, state = TrainCheckpointer(a.restore).restore(state, None)
    if a.mode == "shard_map":
        graphdef, _, _ = functional.split_model(functional.abstract_model(run.model_config), train=True, axis_name=sharding.DATA_AXIS)
        per_device = ts.make_train_step(
            graphdef, run.tx, config.loss, schedule=run.schedule, axis_name=sharding.DATA_AXIS,
            remat=config.train.remat, remat_impl=config.train.remat_impl,
        )
        step = jax.jit(jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P(sharding.DATA_AXIS), P()), out_specs=(P(), P())))
    else:
        step = run.step
    # The same global batches whatever the device or process count: each process takes its rows.
    ds = train_dataset(run.train_source, batch_size=4, augment=TrainAugment(32, 64), seed=0, shard_index=0, shard_count=1)
    losses, grad_norms = [], []
    for i in range(a.steps):
        full = ds[i]
        n = 4 // jax.process_count()
        local = {k: v[jax.process_index() * n : (jax.process_index() + 1) * n] for k, v in full.items()}
        state, metrics = step(state, sharding.global_batch(mesh, local), jax.random.key(i))
        losses.append(float(jax.device_get(metrics["loss"])))
        grad_norms.append(float(jax.device_get(metrics["grad_norm"])))
    if a.save:
        ckpt = TrainCheckpointer(a.save)
        ckpt.save(a.steps, state, None)
        ckpt.close()
    leaves = jax.tree.leaves(jax.device_get(state.params))
    checksum = float(sum(np.asarray(x, np.float64).sum() for x in leaves))
    print(json.dumps({"losses": losses, "grad_norms": grad_norms, "checksum": checksum, "devices": jax.device_count(),
                      "process": jax.process_index()}), flush=True)


if __name__ == "__main__":
    main()
