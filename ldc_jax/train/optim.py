"""Optimiser presets (optax) for the paper's and the released training settings."""

from __future__ import annotations

from typing import Any

import jax
import optax


def step_schedule(base_lr: float, steps_per_epoch: int, milestones_epochs: list[int], gamma: float) -> optax.Schedule:
    """``base_lr`` multiplied by ``gamma`` at each milestone epoch (PyTorch's MultiStepLR, stepped per epoch)."""
    boundaries = {int(m * steps_per_epoch): gamma for m in milestones_epochs}
    return optax.piecewise_constant_schedule(base_lr, boundaries)


def _decay_mask(params: Any) -> Any:
    """True for parameters of rank >= 2: the released AdamW skips biases, BN and scalars."""
    return jax.tree.map(lambda p: getattr(p, "ndim", 0) >= 2, params)


def make_optimizer(cfg: Any, steps_per_epoch: int) -> tuple[optax.GradientTransformation, optax.Schedule]:
    """The optax transform and its learning-rate schedule for ``cfg`` (the config's ``optim`` group).

    Presets (``cfg.name``):
    - ``"paper"``: Adam (0.9, 0.999) with ``weight_decay`` added to the gradient
      (PyTorch ``Adam(weight_decay=1e-6)``), lr halved every ``halve_every`` epochs.
    - ``"released"``: AdamW, decoupled ``weight_decay`` (0.05) on parameters of
      rank >= 2 only, lr times ``gamma`` at the ``milestones`` epochs (5, 10, 15).
    - ``"sgd"``: plain SGD on the paper's schedule. Its update is linear in the
      gradient, so runs that sum gradients in different orders stay as close as
      their gradients (Adam's first steps are about ``lr * sign(g)``, which turns
      rounding noise on a zero gradient into a full step): the mode comparisons of
      the tests use it.
    """
    if cfg.name == "paper":
        schedule = optax.exponential_decay(
            cfg.lr, transition_steps=max(int(cfg.halve_every * steps_per_epoch), 1), decay_rate=0.5, staircase=True
        )
        tx = optax.chain(
            optax.add_decayed_weights(cfg.weight_decay),
            optax.scale_by_adam(b1=cfg.b1, b2=cfg.b2, eps=cfg.eps),
            optax.scale_by_learning_rate(schedule),
        )
    elif cfg.name == "sgd":
        schedule = optax.exponential_decay(
            cfg.lr, transition_steps=max(int(cfg.halve_every * steps_per_epoch), 1), decay_rate=0.5, staircase=True
        )
        tx = optax.sgd(schedule)
    elif cfg.name == "released":
        schedule = step_schedule(cfg.lr, steps_per_epoch, list(cfg.milestones), cfg.gamma)
        tx = optax.adamw(schedule, b1=cfg.b1, b2=cfg.b2, eps=cfg.eps, weight_decay=cfg.weight_decay, mask=_decay_mask)
    else:
        raise ValueError(f"optim.name must be 'paper', 'released' or 'sgd', got {cfg.name!r}")
    if cfg.clip_norm:
        tx = optax.chain(optax.clip_by_global_norm(cfg.clip_norm), tx)
    return tx, schedule
