"""The pure train steps of depth estimation: ``step(state, batch, rng) -> (state, metrics)``.

Two stages, as RNW and STEPS train:

- ``"mono"``: Monodepth2's objective on the batch's primary view (``batch["night"]``, which
  for RNW's day stage holds day frames): one Adam update of DispNet and PoseNet. It trains
  the day model of the prior, and the Monodepth2 row of the table on night frames.
- ``"night"``: STEPS's night step. One forward of S (enhancer) and G (DispNet, PoseNet)
  gives the generator objective (``objective.night_objective``); one Adam update of G and
  S together (S with L2 weight decay 3e-4 and its gradient clipped to norm 5). With the
  prior (``prior=True``) the frozen day model's disparity of the day view is the real
  sample and the night disparity, through the image pool, the fake one: one Adam update
  of the discriminator D on ``d_weight * (LSGAN(D(real), 1) + LSGAN(D(fake), 0))``, with D
  as it was before the generator's update saw it.

A step whose loss or gradients are not finite leaves the whole state but the counters
unchanged (``skipped``), as depth completion's does. The state is one pytree
(``EstimationState``), so the training checkpoints of ``train.checkpoint`` hold it all:
optimisers, the discriminator, the image pool and the frozen day model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from ldc_jax.estimation import gan
from ldc_jax.estimation.objective import frame_index, mono_objective, night_objective
from ldc_jax.train.step import norm_and_finite

Batch = dict[str, jax.Array]


@struct.dataclass
class EstimationState:
    step: jax.Array
    params: Any  # S and G
    batch_stats: Any
    opt_state: Any
    disc_params: Any  # None without the prior
    disc_opt_state: Any
    pool: Any  # gan.ImagePool, or None
    day_params: Any  # the frozen day model (None without the prior)
    day_batch_stats: Any
    skipped: jax.Array
    skipped_total: jax.Array


def enhancer_labels(params: Any) -> Any:
    """``"S"`` for the enhancer's parameters, ``"G"`` for the rest (optax.multi_transform)."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: "S" if getattr(path[0], "key", None) == "enhancer" else "G", params)


def make_optimizers(optim_cfg: Any, steps_per_epoch: int
                    ) -> tuple[optax.GradientTransformation, optax.GradientTransformation, optax.Schedule]:
    """``(tx for S and G, tx for D, schedule)``: Adam at ``optim.lr`` (STEPS: 1e-4 for G, S
    and D), times ``optim.gamma`` at each epoch of ``optim.milestones`` (STEPS: 0.5 at 15).
    S adds ``optim.enhancer_weight_decay`` times its weights to its gradient (PyTorch
    ``Adam(weight_decay=3e-4)``), after clipping that gradient to ``optim.enhancer_clip``.

    STEPS calls ``clip_grad_norm_(S, 5)`` while it enhances the frames, before the backward
    pass of the step, so there it clips no gradient of the step; the clip here acts on the
    gradient it was meant for (``optim.enhancer_clip=0`` turns it off)."""
    boundaries = {int(m * steps_per_epoch): optim_cfg.gamma for m in optim_cfg.milestones}
    schedule = optax.piecewise_constant_schedule(optim_cfg.lr, boundaries)
    s_parts = []
    if optim_cfg.enhancer_clip > 0:
        s_parts.append(optax.clip_by_global_norm(optim_cfg.enhancer_clip))
    if optim_cfg.enhancer_weight_decay > 0:
        s_parts.append(optax.add_decayed_weights(optim_cfg.enhancer_weight_decay))
    s_parts.append(optax.adam(schedule))
    tx = optax.multi_transform({"G": optax.adam(schedule), "S": optax.chain(*s_parts)}, enhancer_labels)
    return tx, optax.adam(schedule), schedule


def make_train_step(
    graphdef: nnx.GraphDef,
    tx: optax.GradientTransformation,
    loss_cfg: Any,
    frame_ids: tuple[int, ...],
    *,
    stage: str,
    disc_graphdef: nnx.GraphDef | None = None,
    disc_tx: optax.GradientTransformation | None = None,
    day_graphdef: nnx.GraphDef | None = None,
    schedule: optax.Schedule | None = None,
) -> Callable[[EstimationState, Batch, jax.Array], tuple[EstimationState, dict[str, jax.Array]]]:
    """The step of ``stage`` ("mono" or "night"); the prior is on when ``disc_graphdef`` is
    given (then ``disc_tx`` and ``day_graphdef``, the day model in evaluation mode, too)."""
    if stage not in ("mono", "night"):
        raise ValueError(f"train.stage must be 'mono', 'night' or 'day', got {stage!r}")
    prior = disc_graphdef is not None
    if prior and (stage != "night" or disc_tx is None or day_graphdef is None):
        raise ValueError("the prior needs stage 'night', the discriminator's optimiser and the day model")
    i0 = frame_index(frame_ids, 0)

    def step(state: EstimationState, batch: Batch, rng: jax.Array):
        noise_key, pool_key = jax.random.split(rng)
        n, h, w = batch["night"].shape[0], batch["night"].shape[2], batch["night"].shape[3]
        maps = gan.position_maps(n, h, w) if prior else None

        def g_loss(params, batch_stats):
            model = nnx.merge(graphdef, params, jax.tree.map(jnp.asarray, batch_stats))
            if stage == "mono":
                terms, aux = mono_objective(model, batch, loss_cfg, frame_ids, noise_key), {}
            else:
                disc = nnx.merge(disc_graphdef, state.disc_params) if prior else None
                terms, aux = night_objective(model, batch, loss_cfg, frame_ids, noise_key, disc, maps)
            return terms["total"], (terms, aux, nnx.state(model, nnx.BatchStat))

        (loss, (terms, aux, new_stats)), grads = jax.value_and_grad(g_loss, has_aux=True)(
            state.params, state.batch_stats)
        grad_norm, grads_finite = norm_and_finite(grads)
        finite = jnp.isfinite(loss) & grads_finite
        updates, new_opt = tx.update(grads, state.opt_state, state.params)
        new_params = optax.apply_updates(state.params, updates)
        metrics = {"loss": loss, **{k: v for k, v in terms.items() if k != "total"},
                   "grad_norm": grad_norm}
        new_disc, new_disc_opt, new_pool = state.disc_params, state.disc_opt_state, state.pool
        if prior:
            day = nnx.merge(day_graphdef, state.day_params, state.day_batch_stats)
            day_disp = jax.lax.stop_gradient(day.depth(batch["day"][:, i0])[0])
            if day_disp.shape[1:3] != (h, w):
                day_disp = jax.image.resize(day_disp, (n, h, w, 1), "bilinear")
            real = gan.discriminator_input(day_disp, maps)
            new_pool, fake = gan.pool_query(
                state.pool, gan.discriminator_input(jax.lax.stop_gradient(aux["disp"]), maps), pool_key)

            def d_loss(disc_params):
                disc = nnx.merge(disc_graphdef, disc_params)
                return gan.lsgan_loss(disc(real), True) + gan.lsgan_loss(disc(fake), False)

            d_value, d_grads = jax.value_and_grad(lambda p: loss_cfg.d_weight * d_loss(p))(state.disc_params)
            finite = finite & jnp.isfinite(d_value) & norm_and_finite(d_grads)[1]
            d_updates, new_disc_opt = disc_tx.update(d_grads, state.disc_opt_state, state.disc_params)
            new_disc = optax.apply_updates(state.disc_params, d_updates)
            metrics["d_loss"] = d_value / loss_cfg.d_weight
        kept = (state.params, state.batch_stats, state.opt_state, state.disc_params, state.disc_opt_state,
                state.pool)
        moved = (new_params, new_stats, new_opt, new_disc, new_disc_opt, new_pool)
        params, batch_stats, opt_state, disc_params, disc_opt, pool = jax.lax.cond(
            finite, lambda: moved, lambda: kept)
        new_state = state.replace(
            step=state.step + 1, params=params, batch_stats=batch_stats, opt_state=opt_state,
            disc_params=disc_params, disc_opt_state=disc_opt, pool=pool,
            skipped=jnp.where(finite, 0, state.skipped + 1).astype(jnp.int32),
            skipped_total=state.skipped_total + (~finite).astype(jnp.int32))
        metrics["finite"] = finite.astype(jnp.float32)
        if schedule is not None:
            metrics["lr"] = jnp.asarray(schedule(state.step), jnp.float32)
        return new_state, metrics

    return step
