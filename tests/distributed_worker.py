"""A subprocess for the multi-device and multi-process tests (device count is fixed at start-up).

    python -m tests.distributed_worker --devices 4 --mode jit|shard_map|pmap --steps 3 [--save DIR | --restore DIR] [--remat tied]
    python -m tests.distributed_worker --process-id I --num-processes 2 --port P --steps 2

Trains the tiny config on fixed global batches, the step run as ``--mode`` says
(``train.parallel``), and prints one JSON line: per-step losses and a checksum of the
final parameters (``--dump`` also writes them).
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--devices", type=int, default=1)
    p.add_argument("--mode", default="jit", choices=("jit", "shard_map", "pmap"), help="train.parallel")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--save", default="")
    p.add_argument("--restore", default="")
    p.add_argument("--optim", default="paper", help="optim.name")
    p.add_argument("--lr", type=float, default=0.0, help="optim.lr (0: the config's)")
    p.add_argument("--dump", default="", help="write the final parameters here (.npz, by pytree path)")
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

    sys.path.insert(0, os.getcwd())
    from configs import tiny
    from ldc_jax import sharding
    from ldc_jax.data.pipeline import TrainAugment, train_dataset
    from ldc_jax.train.checkpoint import TrainCheckpointer
    from ldc_jax.train.run import build, initial_state

    config = tiny.get_config()
    config.train.batch_size = 4
    config.train.remat = bool(a.remat)
    config.train.remat_impl = a.remat or "tied"
    config.train.parallel = a.mode
    config.optim.name = a.optim
    config.optim.lr = a.lr or config.optim.lr
    run = build(config)
    mesh = run.mesh
    state = initial_state(config, run)
    if a.restore:
        _, state = TrainCheckpointer(a.restore).restore(state, None)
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
    if a.dump:
        flat = jax.tree_util.tree_flatten_with_path(jax.device_get(state.params))[0]
        np.savez(a.dump, **{jax.tree_util.keystr(k): np.asarray(v) for k, v in flat})
    leaves = jax.tree.leaves(jax.device_get(state.params))
    checksum = float(sum(np.asarray(x, np.float64).sum() for x in leaves))
    print(json.dumps({"losses": losses, "grad_norms": grad_norms, "checksum": checksum, "devices": jax.device_count(),
                      "process": jax.process_index()}), flush=True)


if __name__ == "__main__":
    main()
