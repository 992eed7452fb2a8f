"""Recomputation in the backward pass that XLA:CPU keeps (``train.remat_impl="tied"``).

``jax.checkpoint`` (``nnx.remat``) marks what to recompute, but on XLA:CPU the
compiler hoists the recomputed forward ops back next to the original ones and
merges them, so nothing is saved (``benchmarks/remat_memory.py``). Its CSE
barriers do not survive that backend's pipeline either.

``tied_remat(f)`` does the recomputation by hand in a ``jax.custom_vjp``: the
forward keeps only ``f``'s inputs; the backward first adds to every floating
input a zero computed from the incoming cotangent, then runs ``jax.vjp(f, ...)``
on those. The recomputed ops now depend on the cotangent, so no compiler can
merge them with the forward ones or schedule them before the backward reaches
them. The zero is ``0 * c`` of one cotangent element ``c`` made finite first,
so it is exactly ``+-0.0``: the recomputation repeats the forward's ops on the
same values, and the gradients are plain autodiff's up to the compiler's own
reordering of sums (``tests/test_remat.py``: 1e-10 relative in float64).

Costs: one more forward of what is wrapped, in the backward pass; and, as with
any ``custom_vjp``, no forward-mode differentiation through it. XLA:CPU's
memory-optimised scheduler (``train.compiler_options``) works against it:
with both, LDCNet's step needs more temporaries than with that scheduler alone
(``benchmarks/remat_memory.py --compiler-options ...``), so use one or the other.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from flax import nnx

F = TypeVar("F", bound=Callable[..., Any])


def _is_float(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)


def _varying_axes(x: Any) -> frozenset[str]:
    """The mesh axes ``x`` varies over inside ``shard_map`` (empty outside it)."""
    manual = getattr(jax.typeof(x), "manual_axis_type", None)
    return frozenset(manual.varying) if manual is not None else frozenset()


def _like_output(cotangent: jax.Array, output: jax.Array) -> jax.Array:
    """``cotangent`` cast to vary over the same mesh axes as its ``output``.

    Under ``shard_map`` a cotangent JAX makes up (zeros for an unused output such
    as BN's new running statistics) can be device-invariant where the output
    varies; ``jax.vjp``'s function then refuses it.
    """
    missing = _varying_axes(output) - _varying_axes(cotangent)
    if missing and _is_float(cotangent):
        return jax.lax.pcast(cotangent, tuple(sorted(missing)), to="varying")
    return cotangent


def _zero_from(cotangent: Any) -> jax.Array:
    """A float32 zero that XLA cannot constant-fold: it is computed from ``cotangent``."""
    leaves = [c for c in jax.tree.leaves(cotangent) if _is_float(c) and c.size]
    if not leaves:
        return jnp.zeros((), jnp.float32)
    c = leaves[0].reshape(-1)[0].astype(jnp.float32)
    # x * 0 is not folded for floats (NaN semantics); finite first so it is never NaN.
    return jnp.where(jnp.isfinite(c), c, 0.0) * 0.0


def tied_remat(f: F) -> F:
    """``f`` with a backward pass that recomputes ``f``'s inside from its inputs.

    ``f(*args)`` takes and returns pytrees of arrays (any shapes; integer
    leaves get ``float0`` cotangents as usual). Values and gradients are those
    of ``f`` itself; what the backward keeps is ``args`` instead of ``f``'s
    intermediate activations.
    """

    @jax.custom_vjp
    def wrapped(*args):
        return f(*args)

    def fwd(*args):
        return f(*args), args

    def bwd(args, cotangent):
        zero = _zero_from(cotangent)
        zero_axes = _varying_axes(zero)

        def tie(a):
            # Under shard_map only inputs that vary at least as the zero does are tied:
            # tying a device-invariant parameter to a per-device zero would make its
            # gradient per-device. The activations, which carry the work, always vary.
            if _is_float(a) and zero_axes <= _varying_axes(a):
                return a + zero.astype(a.dtype)
            return a

        out, vjp = jax.vjp(f, *jax.tree.map(tie, args))
        return vjp(jax.tree.map(_like_output, cotangent, out))

    wrapped.defvjp(fwd, bwd)
    return wrapped  # type: ignore[return-value]


def tied_remat_call(module: nnx.Module, *args: Any) -> Any:
    """``module(*args)`` under ``tied_remat``, state updates (BN running stats) included.

    The module is split into its graph and state, called as a pure function of
    ``(state, *args)`` returning ``(output, new_state)``, and updated in place
    with the new state, as ``nnx.remat`` does.
    """
    graphdef, state = nnx.split(module)

    def pure(state, *args):
        m = nnx.merge(graphdef, state)
        out = m(*args)
        return out, nnx.state(m)

    out, new_state = tied_remat(pure)(state, *args)
    nnx.update(module, new_state)
    return out
