"""Several devices and processes: the same training on 1 and 4 (fake CPU) devices, under jit,
shard_map and pmap (``train.parallel``), checkpoints moved between device counts and modes, and
two processes through jax.distributed.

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
from tests.reference_ops import tree_norm_errors


def _worker(*args: str) -> dict:
    out = run_python(["-m", "tests.distributed_worker", *args]).stdout.strip().splitlines()
    return json.loads(out[-1])


@pytest.fixture(scope="module")
def device_runs(tmp_path_factory):
    """Three steps of the same global batches on 1 device (jit, no remat) and on 4 devices
    with tied remat under jit (train.py's default; it also saves its final state); then the
    same on 4 devices with SGD under jit, shard_map and pmap, dumping their parameters (the
    pmap run saves its state too). Each run is a separate compilation, so there are no more
    than these."""
    d = tmp_path_factory.mktemp("device_runs")
    four = ("--devices", "4", "--steps", "3", "--remat", "tied")
    sgd = (*four, "--optim", "sgd", "--lr", "1e-5")  # gradients of ~1e3: steps of ~1e-2
    return {
        "one": _worker("--devices", "1", "--mode", "jit", "--steps", "3", "--save", str(d / "from1")),
        "four_tied": _worker(*four, "--mode", "jit", "--save", str(d / "from4")),
        "sgd_jit": _worker(*sgd, "--mode", "jit", "--dump", str(d / "jit.npz")),
        "sgd_shard_map": _worker(*sgd, "--mode", "shard_map", "--dump", str(d / "shard_map.npz")),
        "sgd_pmap": _worker(*sgd, "--mode", "pmap", "--save", str(d / "from_pmap"),
                            "--dump", str(d / "pmap.npz")),
        "dir": d,
    }


def test_four_devices_with_tied_remat_train_as_one_device_without(device_runs):
    # The first step's gradient is compared tightly; after it, loosely: Adam's first steps
    # are about sign(g) * lr, and parameters whose gradient is zero up to rounding (conv
    # biases ahead of BN) flip with any reordering of sums, which both the device count
    # and the recomputation change.
    one, four = device_runs["one"], device_runs["four_tied"]
    assert four["devices"] == 4 and one["devices"] == 1
    np.testing.assert_allclose(four["losses"][0], one["losses"][0], rtol=1e-5)
    np.testing.assert_allclose(four["grad_norms"][0], one["grad_norms"][0], rtol=1e-5)
    np.testing.assert_allclose(four["losses"], one["losses"], rtol=1e-4)
    np.testing.assert_allclose(four["grad_norms"], one["grad_norms"], rtol=2e-4)
    # Each such flip moves the parameters' sum (about 1.6e3) by up to 2 * lr (1e-3) a step.
    np.testing.assert_allclose(four["checksum"], one["checksum"], rtol=1e-3)


@pytest.mark.parametrize("mode", ["shard_map", "pmap"])
def test_per_device_step_trains_as_jit_over_a_sharded_batch(device_runs, mode):
    # The per-device step (explicit psum of gradients and loss terms, synchronised batch
    # norm) under shard_map and pmap, with the recomputing backward, against the global jit.
    # SGD: its update follows the gradient linearly, so the parameters can be compared too.
    jit, other = device_runs["sgd_jit"], device_runs[f"sgd_{mode}"]
    np.testing.assert_allclose(other["losses"], jit["losses"], rtol=1e-5)
    np.testing.assert_allclose(other["grad_norms"], jit["grad_norms"], rtol=1e-5)
    want = dict(np.load(device_runs["dir"] / "jit.npz"))
    got = dict(np.load(device_runs["dir"] / f"{mode}.npz"))
    assert set(got) == set(want)
    whole, per_leaf = tree_norm_errors({k: got[k] for k in sorted(got)},
                                       {k: want[k] for k in sorted(want)})
    assert whole < 1e-5 and max(per_leaf) < 1e-4, (whole, max(per_leaf))


def test_checkpoints_move_between_device_counts(device_runs):
    on1 = _worker("--devices", "1", "--steps", "0", "--restore", str(device_runs["dir"] / "from4"))
    assert on1["checksum"] == device_runs["four_tied"]["checksum"] and on1["devices"] == 1
    on2 = _worker("--devices", "2", "--steps", "0", "--restore", str(device_runs["dir"] / "from1"))
    assert on2["checksum"] == device_runs["one"]["checksum"] and on2["devices"] == 2
    # ... and between modes: pmap's checkpoint in a jit run, jit's in a pmap run.
    jit = _worker("--devices", "2", "--steps", "0", "--optim", "sgd", "--restore",
                  str(device_runs["dir"] / "from_pmap"))
    assert jit["checksum"] == device_runs["sgd_pmap"]["checksum"]
    pm = _worker("--devices", "4", "--mode", "pmap", "--steps", "1", "--restore",
                 str(device_runs["dir"] / "from4"))
    again = _worker("--devices", "4", "--mode", "jit", "--steps", "1", "--restore",
                    str(device_runs["dir"] / "from4"))
    np.testing.assert_allclose(pm["losses"], again["losses"], rtol=1e-5)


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
    # The first loss tightly; the later ones, and the evaluation, see Adam's updates, whose
    # steps on parameters with a gradient that is zero up to rounding depend on the summation
    # order (as in the pmap test below).
    np.testing.assert_allclose(losses_two[0], losses_one[0], rtol=1e-5)
    np.testing.assert_allclose(losses_two, losses_one, rtol=1e-4)
    np.testing.assert_allclose(rmse_two, rmse_one, rtol=1e-3)
    assert (two / "model" / "ldc_jax.json").exists() and (two / "best" / "ldc_jax.json").exists()


def test_train_py_with_pmap_matches_jit(tmp_path):
    """``train.py --config.train.parallel=pmap`` on two fake CPU devices logs the losses of
    the default jit run."""
    env = {**SUBPROCESS_ENV, "XLA_FLAGS": f"{SUBPROCESS_ENV.get('XLA_FLAGS', '')} "
                                          "--xla_force_host_platform_device_count=2".strip()}
    procs = {mode: subprocess.Popen(
        [sys.executable, "train.py", "--config", "configs/tiny.py", "--workdir", str(tmp_path / mode),
         f"--config.train.parallel={mode}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for mode in ("jit", "pmap")}
    for mode, p in procs.items():
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, f"{mode}: {err[-3000:]}"
    (losses_jit, rmse_jit), (losses_pmap, rmse_pmap) = (_metrics(tmp_path / m) for m in ("jit", "pmap"))
    assert len(losses_pmap) == len(losses_jit) == 3
    np.testing.assert_allclose(losses_pmap, losses_jit, rtol=1e-5)
    # The evaluation after the last step sees Adam's last update, in which parameters whose
    # gradient is zero up to rounding move by a full +-lr either way (test above): looser.
    np.testing.assert_allclose(rmse_pmap, rmse_jit, rtol=1e-3)
    assert json.loads((tmp_path / "pmap" / "config.json").read_text())["train"]["parallel"] == "pmap"
