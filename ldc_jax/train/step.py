"""The pure train step ``(state, batch, rng) -> (state, metrics)`` and the train state.

The model is split once into a static ``graphdef`` and two pytrees, params and
batch stats (``nnx.split``); the step merges them back inside the traced
function (``nnx.merge``), so it is an ordinary pure function for ``jax.jit``
and ``jax.shard_map``.

- Global-batch form (``make_train_step(..., axis_name=None)``): jit it over a
  mesh with the batch sharded on ``"data"`` and the state replicated; batch
  statistics are those of the global batch.
- Per-device form (``axis_name="data"``): the same function under ``jax.pmap``
  or ``jax.shard_map(..., check_vma=False)`` (``train.parallel``). Each device
  computes its share of the loss (its own error sums over the global counts),
  takes that share's gradient and sums the gradients and the loss terms with
  ``lax.psum``; batch norm synchronises its statistics with ``psum`` inside the
  forward. Every device then holds the global gradient and applies the same
  update, so the replicas stay identical. (Under ``shard_map`` with its default
  ``check_vma=True`` JAX would sum the gradients of replicated parameters itself,
  and the explicit sum would count them again.)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from ldc_jax import losses
from ldc_jax.models.ldcnet import select_remat_segments

Batch = dict[str, jax.Array]


@struct.dataclass
class TrainState:
    """Everything that changes during training, as one pytree."""

    step: jax.Array
    params: Any
    batch_stats: Any
    opt_state: Any
    skipped: jax.Array  # consecutive skipped (non-finite) updates
    skipped_total: jax.Array


def create_train_state(params: Any, batch_stats: Any, tx: optax.GradientTransformation) -> TrainState:
    zero = jnp.zeros((), jnp.int32)
    return TrainState(
        step=zero, params=params, batch_stats=batch_stats, opt_state=tx.init(params),
        skipped=zero, skipped_total=zero,
    )


def norm_and_finite(tree: Any) -> tuple[jax.Array, jax.Array]:
    """The global L2 norm of ``tree`` (in float32) and whether it is finite: two scalars from one
    reduction, the gradient-norm metric and the gate of the update in one.

    A NaN or an infinity in any leaf makes the norm non-finite, and so does a sum of squares
    beyond float32's range (a norm above about 1.8e19), an update no step should take either.
    A separate ``isfinite`` reduction per leaf would add some fifty kernels to the step that
    XLA:CPU compiles (``benchmarks/compile_breakdown.py``).
    """
    norm = optax.tree.norm(jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree))
    return norm, jnp.isfinite(norm)


def make_train_step(
    graphdef: nnx.GraphDef,
    tx: optax.GradientTransformation,
    loss_cfg: Any,
    *,
    schedule: optax.Schedule | None = None,
    axis_name: str | None = None,
    remat: bool = False,
    remat_impl: str = "tied",
    remat_segments: str = "*",
    gate_nonfinite: bool = True,
    compute_loss: Callable[[nnx.Module, Batch], dict[str, jax.Array]] | None = None,
) -> Callable[[TrainState, Batch, jax.Array], tuple[TrainState, dict[str, jax.Array]]]:
    """Build ``train_step(state, batch, rng) -> (state, metrics)``.

    ``batch``: ``rgb`` (N, H, W, 3), ``gray`` (N, H, W, 1), ``sparse`` and ``gt``
    (N, H, W, 1) metres. ``loss_cfg`` holds ``reduction``, ``alpha``, ``beta``,
    ``ycbcr_mode``. Another task passes ``compute_loss(model, batch)`` returning
    its loss terms with the objective under ``"total"`` (``loss_cfg`` is then unused;
    with ``axis_name``, each device's share of every term, summing to the global one);
    the metrics are ``loss`` plus every other term. A step whose loss or gradients are not finite leaves params,
    batch stats and optimiser state unchanged and counts itself in ``skipped``.
    ``remat=True`` recomputes LDCNet's encoder layers, decoder steps and fusions
    in the backward pass (``LDCNet.remat``; models without that attribute are
    run as they are): the backward keeps only each segment's inputs, for about
    one more forward of compute, with the same gradients. ``remat_impl`` says
    how: ``"tied"`` (default; ``models.remat.tied_remat``, a ``custom_vjp``
    whose recomputation depends on the cotangent) or ``"checkpoint"``
    (``nnx.remat``). XLA:CPU merges ``"checkpoint"``'s recomputation back into
    the forward, so there it saves nothing; ``"tied"`` it keeps
    (``benchmarks/remat_memory.py``, ``benchmarks/README.md``, "Recomputation that XLA:CPU keeps").
    ``gate_nonfinite=False`` applies every update and leaves the skipping to the caller
    (``train.seeds`` gates its stacked seeds together: under ``vmap`` the per-step
    ``lax.cond`` would become the per-leaf select that compiles ten times slower).
    ``remat_segments`` picks which segments are recomputed
    (``models.ldcnet.select_remat_segments``: ``"*"`` all, or patterns such as
    ``"level<=1/2"``); fewer keeps more memory and saves recomputation.
    """

    if remat and remat_impl not in ("tied", "checkpoint"):
        raise ValueError(f"remat_impl must be 'tied' or 'checkpoint', got {remat_impl!r}")
    segments = select_remat_segments(remat_segments) if remat else None

    def ldcnet_objective(model: nnx.Module, batch: Batch) -> dict[str, jax.Array]:
        out = model(batch["rgb"], batch["gray"], batch["sparse"])
        return losses.ldcnet_loss(
            out, batch["gt"], reduction=loss_cfg.reduction, alpha=loss_cfg.alpha,
            beta=loss_cfg.beta, ycbcr_mode=loss_cfg.ycbcr_mode, axis_name=axis_name,
            share=axis_name is not None,
        )

    def train_step(state: TrainState, batch: Batch, rng: jax.Array):
        del rng  # no stochastic layers; kept for the step's signature.

        def loss_fn(params, batch_stats):
            # Fresh Variable objects at this trace level, so BN may update them.
            batch_stats = jax.tree.map(jnp.asarray, batch_stats)
            model = nnx.merge(graphdef, params, batch_stats)
            if remat:
                model.set_attributes(remat=remat_impl, remat_segments=segments, raise_if_not_found=False)
            terms = (compute_loss or ldcnet_objective)(model, batch)
            return terms["total"], (terms, nnx.state(model, nnx.BatchStat))

        (loss, (terms, new_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params, state.batch_stats
        )
        if axis_name is not None:  # this device's shares -> the global loss and gradient
            grads, terms = jax.lax.psum((grads, terms), axis_name)
            loss = terms["total"]
        grad_norm, grads_finite = norm_and_finite(grads)
        finite = jnp.isfinite(loss) & grads_finite
        updates, new_opt = tx.update(grads, state.opt_state, state.params)
        new_params = optax.apply_updates(state.params, updates)
        # lax.cond, not a per-leaf jnp.where: the select over ~300 leaves gated by one
        # global predicate made XLA:CPU compile the step ten times slower.
        params, batch_stats, opt_state = jax.lax.cond(
            finite if gate_nonfinite else True,
            lambda: (new_params, new_stats, new_opt),
            lambda: (state.params, state.batch_stats, state.opt_state),
        )
        new_state = TrainState(
            step=state.step + 1,
            params=params,
            batch_stats=batch_stats,
            opt_state=opt_state,
            skipped=jnp.where(finite, 0, state.skipped + 1).astype(jnp.int32),
            skipped_total=state.skipped_total + (~finite).astype(jnp.int32),
        )
        metrics = {
            "loss": terms["total"],
            **{k: v for k, v in terms.items() if k != "total"},
            "grad_norm": grad_norm,
            "finite": finite.astype(jnp.float32),
        }
        if schedule is not None:
            metrics["lr"] = jnp.asarray(schedule(state.step), jnp.float32)
        return new_state, metrics

    return train_step
