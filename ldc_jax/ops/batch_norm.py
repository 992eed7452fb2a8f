"""Training-mode batch normalisation with a hand-written backward pass.

``batch_norm_train`` normalises over N, H, W (NHWC) with the batch's own
statistics and returns them too, for the running averages. Its value is the
same expression the autodiff version computed; only the VJP is written out.
Autodiff of ``mean`` / ``mean of squares`` gives a backward of several
separate reductions and broadcasts; here the backward reads ``dy`` and ``x``
once for both per-channel sums (one fused reduction) and once more for
``dx``: fewer passes over the activations, measured by ``benchmarks/batch_norm.py``
(``benchmarks/README.md``, "Batch norm's backward").

With ``axis_name`` the statistics are those of the global batch over that
axis: synchronised batch norm. The hand-written backward is used inside
``shard_map`` (where ``x`` is typed as varying over the axis and parameters
as replicated, so its global sums are the right cotangents); under ``pmap``
or ``vmap(axis_name=...)``, whose gradients of replicated values are
per-device partials, JAX differentiates the same forward instead.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

_REDUCE_AXES = (0, 1, 2)


def batch_count(x: jax.Array, axis_name: str | None = None) -> jax.Array | int:
    """How many values per channel the statistics of (N, H, W, C) ``x`` average over."""
    count = x.shape[0] * x.shape[1] * x.shape[2]
    if axis_name is not None:
        count = count * jax.lax.psum(1, axis_name)
    return count


def _sum(values, axis_name: str | None):
    """Per-channel sums over N, H, W (and over the device axis when given)."""
    sums = jax.tree.map(lambda v: jnp.sum(v, axis=_REDUCE_AXES), values)
    return sums if axis_name is None else jax.lax.psum(sums, axis_name)


def _stat_dtype(x: jax.Array):
    """float32, or wider when ``x`` is (float64 under ``jax.enable_x64``)."""
    return jnp.promote_types(x.dtype, jnp.float32)


def _forward(x, scale, bias, epsilon, axis_name):
    xf = x.astype(_stat_dtype(x))
    count = batch_count(x, axis_name)
    total, total_sq = _sum((xf, jnp.square(xf)), axis_name)
    mean = total / count
    var = jnp.maximum(total_sq / count - jnp.square(mean), 0.0)
    rstd = jax.lax.rsqrt(var + epsilon)
    y = (xf - mean) * (rstd * scale.astype(xf.dtype)) + bias.astype(xf.dtype)
    return (y.astype(x.dtype), mean, var), (x, mean, rstd, scale)


def batch_norm_train(
    x: jax.Array,
    scale: jax.Array,
    bias: jax.Array,
    epsilon: float = 1e-5,
    axis_name: str | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Batch-normalise ``x`` with its own statistics.

    Args:
      x: (N, H, W, C) activations, any float dtype (statistics in float32, or
        float64 for float64 input).
      scale, bias: (C,) affine parameters.
      epsilon: added to the variance.
      axis_name: the device axis to synchronise the statistics over, or None.

    Returns:
      ``(y, mean, var)``: y (N, H, W, C) in ``x``'s dtype; the (C,) batch
      mean and biased variance that normalised it, in the statistics' dtype.
    """
    if x.ndim != 4:
        raise ValueError(f"batch_norm_train: x must be NHWC (rank 4), got shape {x.shape}")
    channels = x.shape[-1]
    for name, value in (("scale", scale), ("bias", bias)):
        if value.shape != (channels,):
            raise ValueError(f"batch_norm_train: {name} must have shape ({channels},) for x {x.shape}, got {value.shape}")
    if axis_name is None or (
        axis_name in _varying_axes(x) and axis_name not in _varying_axes(scale) | _varying_axes(bias)
    ):
        return _batch_norm_vjp(x, scale, bias, epsilon, axis_name)
    return _batch_norm_autodiff(x, scale, bias, epsilon, axis_name)


def _varying_axes(x: jax.Array) -> frozenset:
    """The manual axes ``x`` varies over (shard_map's type system); empty elsewhere."""
    manual = getattr(jax.typeof(x), "manual_axis_type", None)
    return getattr(manual, "varying", frozenset())


def _batch_norm_autodiff(x, scale, bias, epsilon, axis_name):
    """The forward only; JAX differentiates it (for pmap / vmap axes)."""
    return _forward(x, scale, bias, epsilon, axis_name)[0]


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _batch_norm_vjp(x, scale, bias, epsilon, axis_name):
    return _forward(x, scale, bias, epsilon, axis_name)[0]


def _fwd(x, scale, bias, epsilon, axis_name):
    return _forward(x, scale, bias, epsilon, axis_name)


def _bwd(epsilon, axis_name, residuals, cotangents):
    del epsilon
    x, mean, rstd, scale = residuals
    dy, dmean, dvar = cotangents
    count = batch_count(x, axis_name)
    dyf = dy.astype(mean.dtype)
    centred = x.astype(mean.dtype) - mean
    dbias, dcentred = _sum((dyf, dyf * centred), axis_name)
    dscale = dcentred * rstd
    gamma = scale.astype(mean.dtype)
    # y = centred * rstd * gamma + bias, with mean and var functions of x:
    # dx = rstd*gamma*(dy - mean(dy) - xhat*mean(dy*xhat)) + dmean/n + 2*dvar*centred/n.
    coef_dy = rstd * gamma
    coef_centred = 2.0 * dvar / count - gamma * dscale * jnp.square(rstd) / count
    shift = dmean / count - coef_dy * dbias / count
    dx = dyf * coef_dy + centred * coef_centred + shift
    # bias is not a residual; it has scale's dtype wherever BatchNorm creates them.
    return dx.astype(x.dtype), dscale.astype(scale.dtype), dbias.astype(scale.dtype)


_batch_norm_vjp.defvjp(_fwd, _bwd)
