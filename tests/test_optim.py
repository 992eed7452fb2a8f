"""The optimiser presets (``ldc_jax.train.optim``) against PyTorch's own optimisers and schedulers.

The expected values come from torch (``MultiStepLR``, ``StepLR``, ``Adam(weight_decay=)``,
``AdamW`` with a no-decay parameter group), run on the same toy problems in float64.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from configs import default
from ldc_jax.train.optim import make_optimizer

torch = pytest.importorskip("torch", reason="torch is not installed: the PyTorch references are untested here")

STEPS_PER_EPOCH = 3


def _optim_cfg(**fields):
    cfg = default.get_config().optim
    for k, v in fields.items():
        setattr(cfg, k, v)
    return cfg


def _torch_lrs(make_scheduler, epochs: int, base_lr: float) -> list[float]:
    """The learning rate of every epoch, stepping the scheduler once per epoch as the released code does."""
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=base_lr)
    sched = make_scheduler(opt)
    lrs = []
    for _ in range(epochs):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return lrs


def _ours_per_epoch(schedule, epochs: int) -> list[list[float]]:
    return [[float(schedule(e * STEPS_PER_EPOCH + k)) for k in range(STEPS_PER_EPOCH)] for e in range(epochs)]


def test_released_schedule_is_multistep_lr():
    cfg = _optim_cfg(name="released", lr=1e-3, milestones=(5, 10, 15), gamma=0.5, weight_decay=0.05)
    _, schedule = make_optimizer(cfg, STEPS_PER_EPOCH)
    want = _torch_lrs(lambda o: torch.optim.lr_scheduler.MultiStepLR(o, milestones=[5, 10, 15], gamma=0.5), 20, 1e-3)
    for epoch, (ours, lr) in enumerate(zip(_ours_per_epoch(schedule, 20), want)):
        assert ours == pytest.approx([lr] * STEPS_PER_EPOCH, rel=1e-6), epoch


def test_paper_schedule_is_step_lr():
    cfg = _optim_cfg(name="paper", lr=1e-3, halve_every=5)
    _, schedule = make_optimizer(cfg, STEPS_PER_EPOCH)
    want = _torch_lrs(lambda o: torch.optim.lr_scheduler.StepLR(o, step_size=5, gamma=0.5), 17, 1e-3)
    for epoch, (ours, lr) in enumerate(zip(_ours_per_epoch(schedule, 17), want)):
        assert ours == pytest.approx([lr] * STEPS_PER_EPOCH, rel=1e-6), epoch


def _toy_run(tx: optax.GradientTransformation, torch_opt_factory, steps: int = 10):
    """Minimise ``sum((A w - b)^2) + sum((v - c)^2)`` from the same start in both libraries (float64):
    ``w`` is a matrix (rank 2), ``v`` a vector (rank 1). Returns the final (ours, torch) parameters."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(6, 4)), rng.normal(size=(6, 3))
    w0, v0, c = rng.normal(size=(4, 3)), rng.normal(size=(3,)), rng.normal(size=(3,))

    def loss(p):
        return jnp.sum((jnp.asarray(a) @ p["w"] - jnp.asarray(b)) ** 2) + jnp.sum((p["v"] - jnp.asarray(c)) ** 2)

    with jax.enable_x64(True):
        params = {"w": jnp.asarray(w0), "v": jnp.asarray(v0)}
        state = tx.init(params)
        for _ in range(steps):
            updates, state = tx.update(jax.grad(loss)(params), state, params)
            params = optax.apply_updates(params, updates)
        ours = {k: np.asarray(v) for k, v in params.items()}

    tw = torch.nn.Parameter(torch.tensor(w0))
    tv = torch.nn.Parameter(torch.tensor(v0))
    opt = torch_opt_factory(tw, tv)
    ta, tb, tc = torch.tensor(a), torch.tensor(b), torch.tensor(c)
    for _ in range(steps):
        opt.zero_grad()
        (((ta @ tw - tb) ** 2).sum() + ((tv - tc) ** 2).sum()).backward()
        opt.step()
    return ours, {"w": tw.detach().numpy(), "v": tv.detach().numpy()}, {"w": w0, "v": v0}


def test_paper_adam_adds_l2_to_the_gradient_like_torch_adam():
    cfg = _optim_cfg(name="paper", lr=0.05, weight_decay=0.3, halve_every=1000)
    tx, _ = make_optimizer(cfg, STEPS_PER_EPOCH)
    ours, theirs, start = _toy_run(tx, lambda w, v: torch.optim.Adam([w, v], lr=0.05, weight_decay=0.3, eps=1e-8))
    for k in ours:
        np.testing.assert_allclose(ours[k], theirs[k], rtol=0, atol=1e-6, err_msg=k)
        assert np.abs(ours[k] - start[k]).max() > 0.1, k  # the parameters did move


def test_released_adamw_decays_only_parameters_of_rank_two_or_more():
    cfg = _optim_cfg(name="released", lr=0.05, weight_decay=0.5, milestones=(1000,), gamma=0.5)
    tx, _ = make_optimizer(cfg, STEPS_PER_EPOCH)
    ours, theirs, _ = _toy_run(tx, lambda w, v: torch.optim.AdamW(
        [{"params": [w], "weight_decay": 0.5}, {"params": [v], "weight_decay": 0.0}], lr=0.05, eps=1e-8))
    for k in ours:
        np.testing.assert_allclose(ours[k], theirs[k], rtol=0, atol=1e-6, err_msg=k)
    # and the decay is there at all: AdamW decaying v too ends elsewhere
    _, decayed_v, _ = _toy_run(tx, lambda w, v: torch.optim.AdamW([w, v], lr=0.05, weight_decay=0.5, eps=1e-8))
    assert np.abs(decayed_v["v"] - ours["v"]).max() > 1e-3
