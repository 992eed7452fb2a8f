"""Several devices and processes: the same training on 1 and 4 (fake CPU) devices, under jit and
shard_map, checkpoints moved between device counts, and two processes through jax.distributed.

A device count is fixed when JAX starts, so every run is a subprocess
(``tests/distributed_worker.py``). A separate file from ``test_train.py`` so that
pytest-xdist runs the two on different workers.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, SUBPROCESS_ENV, run_python


def _worker(*args: str) -> dict:
    out = run_python(["-m", "tests.distributed_worker", *args]).stdout.strip().splitlines()
    return json.loads(out[-1])


@pytest.fixture(scope="module")
def device_runs(tmp_path_factory):
    """Three steps of the same global batches on 1 device (jit, no remat) and on 4 devices
    with tied remat, under jit (what train.py runs) and shard_map; the jit runs also save
    their final state. Each run is a separate compilation, so there are no more than these."""
    d = tmp_path_factory.mktemp("device_runs")
    return {
        "one": _worker("--devices", "1", "--mode", "jit", "--steps", "3", "--save", str(d / "from1")),
        "four_tied": _worker("--devices", "4", "--mode", "jit", "--steps", "3", "--remat", "tied", "--save", str(d / "from4")),
        "four_sm_tied": _worker("--devices", "4", "--mode", "shard_map", "--steps", "3", "--remat", "tied"),
        "dir": d,
    }


def test_four_devices_with_tied_remat_train_as_one_device_without(device_runs):
    # The first step's gradient is compared tightly; after it, loosely: Adam's first steps
    # are about sign(g) * lr, and parameters whose gradient is zero up to rounding (conv
    # biases ahead of BN) flip with any reordering of sums, which both the device count
    # and the recomputation change.
    one, four = device_runs["one"], device_runs["four_tied"]
    assert four["devices"] == 4 and one["devices"] == 1
    np.testing.assert_allclose(four["losses"], one["losses"], rtol=1e-5)
    np.testing.assert_allclose(four["grad_norms"][0], one["grad_norms"][0], rtol=1e-5)
    np.testing.assert_allclose(four["grad_norms"], one["grad_norms"], rtol=2e-4)
    np.testing.assert_allclose(four["checksum"], one["checksum"], rtol=2e-4)


def test_shard_map_trains_as_jit_over_a_sharded_batch(device_runs):
    # shard_map runs BN's synchronised custom VJP (axis_name) inside the recomputing backward.
    jit, sm = device_runs["four_tied"], device_runs["four_sm_tied"]
    np.testing.assert_allclose(sm["losses"], jit["losses"], rtol=1e-5)
    np.testing.assert_allclose(sm["grad_norms"][0], jit["grad_norms"][0], rtol=1e-5)
    np.testing.assert_allclose(sm["checksum"], jit["checksum"], rtol=2e-4)


def test_checkpoints_move_between_device_counts(device_runs):
    on1 = _worker("--devices", "1", "--steps", "0", "--restore", str(device_runs["dir"] / "from4"))
    assert on1["checksum"] == device_runs["four_tied"]["checksum"] and on1["devices"] == 1
    on2 = _worker("--devices", "2", "--steps", "0", "--restore", str(device_runs["dir"] / "from1"))
    assert on2["checksum"] == device_runs["one"]["checksum"] and on2["devices"] == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_end_with_identical_parameters(device_runs):
    port = str(_free_port())
    cmds = [
        [sys.executable, "-m", "tests.distributed_worker", "--process-id", str(i), "--num-processes", "2",
         "--port", port, "--steps", "2"]
        for i in range(2)
    ]
    procs = [subprocess.Popen(c, cwd=ROOT, env=SUBPROCESS_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    assert [r["process"] for r in results] == [0, 1] and results[0]["devices"] == 2
    assert results[0]["checksum"] == results[1]["checksum"]
    assert results[0]["losses"] == results[1]["losses"]
    np.testing.assert_allclose(results[0]["losses"], device_runs["one"]["losses"][:2], rtol=1e-5)


def _metrics(workdir) -> tuple[list[float], float]:
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    rmse = json.loads((workdir / "eval" / "metrics.json").read_text())["per_image_mean"]["rmse"]
    return [r["loss"] for r in rows if "loss" in r], rmse


def test_train_py_on_two_processes_matches_one_process(tmp_path):
    """``train.py`` itself (the CPU collectives it sets, its checkpoints, export and evaluation)
    on two jax.distributed processes of one CPU device each, against one process."""
    port = str(_free_port())
    two = tmp_path / "two"
    cmds = [[sys.executable, "train.py", "--config", "configs/tiny.py", "--workdir", str(two), "--coordinator",
             f"127.0.0.1:{port}", "--num_processes", "2", "--process_id", str(i)] for i in range(2)]
    procs = [subprocess.Popen(c, cwd=ROOT, env=SUBPROCESS_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    run_python(["train.py", "--config", "configs/tiny.py", "--workdir", str(tmp_path / "one")])
    losses_two, rmse_two = _metrics(two)
    losses_one, rmse_one = _metrics(tmp_path / "one")
    assert len(losses_two) == len(losses_one) == 3
    np.testing.assert_allclose(losses_two, losses_one, rtol=1e-5)
    np.testing.assert_allclose(rmse_two, rmse_one, rtol=1e-5)
    assert (two / "model" / "ldc_jax.json").exists() and (two / "best" / "ldc_jax.json").exists()
