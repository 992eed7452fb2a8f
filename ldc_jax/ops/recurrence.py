"""The RICD recurrence as a pure, higher-order function.

LDCNet estimates illumination in ``steps`` weight-shared stages (SCI's cascade, which the
paper calls the recurrence of RICD): stage s maps its input u_s to an illumination m_s
and the next input u_{s+1}, with u_0 = x. ``ricd_recurrence`` runs any such ``stage``
under ``jax.lax.scan``; the enhancer modules (``ldc_jax.models.enhancer``) call it with
their own stage, so the recurrence exists once in the code.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax

P = TypeVar("P")

Stage = Callable[[Any, jax.Array], tuple[jax.Array, jax.Array, Any]]


def ricd_recurrence(stage: Stage, params: P, x: jax.Array, steps: int, *,
                    unroll: bool = False) -> tuple[jax.Array, jax.Array, P]:
    """Run ``stage`` ``steps`` times from ``u_0 = x``.

    Args:
      stage: ``stage(params, u) -> (illumination, next_input, params)``, pure. The
        params come back so that a stage can carry state that each step updates (the
        batch-norm running statistics of the released network move once per stage);
        a stateless stage returns them unchanged.
      params: any pytree (for an NNX module: its ``nnx.split`` state).
      x: the first input, e.g. (N, H, W, C).
      steps: the number of stages, >= 1.
      unroll: unroll the scan fully (the same numbers; one program per step, which
        XLA:CPU fuses better for small images).

    Returns:
      ``(illuminations, inputs, params)``: (steps, *x.shape) stacked per step (inputs[s]
      is u_s, the input stage s saw), and the params after the last step. Works under
      ``jit``, ``grad`` and ``vmap``.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")

    def body(carry, _):
        p, u = carry
        m, u_next, p = stage(p, u)
        return (p, u_next), (m, u)

    (params, _), (illuminations, inputs) = jax.lax.scan(
        body, (params, x), None, length=steps, unroll=steps if unroll else 1)
    return illuminations, inputs, params
