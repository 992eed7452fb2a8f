"""Parameter-holding building blocks (Flax NNX) that call the pure operators.

Activations NHWC; kernels HWIO. Conventions follow the released PyTorch code
so that its checkpoints load one to one:
- ``Conv`` pads symmetrically (PyTorch ``padding=k//2``) and is initialised
  with the released truncated normal (+-2 std, std = sqrt(1.3 * 2 / fan_in)).
- ``BatchNorm`` uses PyTorch's momentum convention (new = (1 - m) old + m
  batch, m = 0.1) and updates the running variance with the unbiased batch
  variance, while normalising with the biased one.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ldc_jax.ops.batch_norm import batch_count, batch_norm_train
from ldc_jax.ops.conv_fast import conv_transpose2d_fast_wgrad
from ldc_jax.ops.conv_select import conv_function, select_transpose_wgrad

Dtype = Any


def _host_rng(key: jax.Array) -> np.random.Generator | None:
    """A NumPy generator seeded by a concrete JAX key; None while tracing (abstract keys)."""
    if isinstance(key, jax.core.Tracer):
        return None
    try:
        data = np.asarray(jax.random.key_data(key)).ravel()
    except Exception:  # abstract (eval_shape) keys
        return None
    return np.random.default_rng(data.astype(np.uint64))


# Eager model construction would compile jax.random's samplers once per kernel
# shape (~0.4 s each on a CPU, ~30 s for one network): with a concrete key the
# same distributions are drawn on the host instead, deterministically from the key.


def released_conv_init(key: jax.Array, shape: tuple[int, ...], dtype: Dtype = jnp.float32) -> jax.Array:
    """Truncated normal at +-2 std, std = sqrt(1.3 * 2 / (kh * kw * C_in)) for HWIO shapes."""
    kh, kw, cin, _ = shape
    std = math.sqrt(1.3 * 2.0 / (kh * kw * cin))
    rng = _host_rng(key)
    if rng is None:
        return (jax.random.truncated_normal(key, -2.0, 2.0, shape, jnp.float32) * std).astype(dtype)
    x = rng.standard_normal(shape)
    bad = np.abs(x) > 2.0
    while bad.any():  # rejection sampling: redraw values outside +-2
        x[bad] = rng.standard_normal(int(bad.sum()))
        bad = np.abs(x) > 2.0
    return jnp.asarray((x * std).astype(np.float32), dtype)


def torch_default_init(key: jax.Array, shape: tuple[int, ...], dtype: Dtype = jnp.float32) -> jax.Array:
    """PyTorch's default conv init, kaiming_uniform(a=sqrt(5)): U(-1/sqrt(fan), 1/sqrt(fan)).

    Used for the transposed convolutions, which the released init skips; their
    PyTorch fan is computed from weight dim 1 (C_out) times the window.
    """
    kh, kw, _, cout = shape
    bound = 1.0 / math.sqrt(kh * kw * cout)
    rng = _host_rng(key)
    if rng is None:
        return jax.random.uniform(key, shape, jnp.float32, -bound, bound).astype(dtype)
    return jnp.asarray(rng.uniform(-bound, bound, shape).astype(np.float32), dtype)


class Conv(nnx.Module):
    """2-D convolution, ``padding`` per side (default k // 2 * dilation)."""

    def __init__(
        self,
        in_features: int,
        out_features: int,
        kernel_size: int,
        *,
        stride: int = 1,
        padding: int | None = None,
        use_bias: bool = True,
        dtype: Dtype | None = None,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        shape = (kernel_size, kernel_size, in_features, out_features)
        self.kernel = nnx.Param(released_conv_init(rngs.params(), shape, param_dtype))
        self.bias = nnx.Param(jnp.zeros((out_features,), param_dtype)) if use_bias else None
        self.stride = stride
        self.padding = kernel_size // 2 if padding is None else padding
        self.dtype = dtype
        # "auto" (per layer and backend: ops.conv_select), "xla" or "fast_wgrad";
        # LDCNetConfig.conv_impl sets it on every Conv.
        self.conv_impl = "auto"

    @property
    def conv_op(self):
        """The convolution function ``conv_impl`` names (same value, its own weight gradient)."""
        return conv_function(self.conv_impl)

    def __call__(self, x: jax.Array) -> jax.Array:
        dtype = self.dtype or x.dtype
        y = self.conv_op(x.astype(dtype), self.kernel[...], stride=self.stride, padding=self.padding)
        if self.bias is not None:
            y = y + self.bias[...].astype(dtype)
        return y


class ConvTranspose(nnx.Module):
    """PyTorch-style ``ConvTranspose2d`` without bias (k=3, stride 2, padding 1, output_padding 1)."""

    def __init__(
        self,
        in_features: int,
        out_features: int,
        kernel_size: int = 3,
        *,
        stride: int = 2,
        padding: int = 1,
        output_padding: int = 1,
        dtype: Dtype | None = None,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        shape = (kernel_size, kernel_size, in_features, out_features)
        self.kernel = nnx.Param(torch_default_init(rngs.params(), shape, param_dtype))
        self.stride, self.padding, self.output_padding = stride, padding, output_padding
        self.dtype = dtype
        self.conv_impl = "auto"  # kernel gradient: "fast_wgrad" blocked, "xla" XLA's, "auto" per backend

    def __call__(self, x: jax.Array) -> jax.Array:
        dtype = self.dtype or x.dtype
        # Always the custom VJP: ``jax.vjp`` of ``ops.conv_transpose2d`` gives a reversed,
        # base-dilated kernel-gradient convolution that XLA:CPU runs in its generic loop
        # (30 s for one decoder layer at 320 x 640; see ldc_jax/ops/conv_fast.py).
        return conv_transpose2d_fast_wgrad(
            x.astype(dtype),
            self.kernel[...],
            stride=self.stride,
            padding=self.padding,
            output_padding=self.output_padding,
            wgrad=self._wgrad(x.shape),
        )

    def _wgrad(self, x_shape: tuple[int, ...]) -> str:
        if self.conv_impl == "auto":
            return select_transpose_wgrad(x_shape, self.kernel.shape)
        return "blocked" if self.conv_impl == "fast_wgrad" else "xla"


class BatchNorm(nnx.Module):
    """Batch normalisation over N, H, W with PyTorch's statistics conventions.

    In training mode the batch statistics are those of the whole batch the
    function sees: under ``jax.jit`` with a sharded global batch that is the
    global batch; under ``shard_map``/``pmap`` set ``axis_name`` to average
    them across devices (synchronised BN). Training mode goes through
    ``ops.batch_norm_train`` (a hand-written, exact VJP that keeps less for
    the backward pass); eval mode normalises with the running statistics.
    """

    def __init__(
        self,
        num_features: int,
        *,
        momentum: float = 0.1,
        epsilon: float = 1e-5,
        use_running_average: bool = False,
        axis_name: str | None = None,
        scale_init: Any = None,
        dtype: Dtype | None = None,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        scale = (
            jnp.ones((num_features,), param_dtype)
            if scale_init is None
            else scale_init(rngs.params(), (num_features,), param_dtype)
        )
        self.scale = nnx.Param(scale)
        self.bias = nnx.Param(jnp.zeros((num_features,), param_dtype))
        self.mean = nnx.BatchStat(jnp.zeros((num_features,), jnp.float32))
        self.var = nnx.BatchStat(jnp.ones((num_features,), jnp.float32))
        self.momentum, self.epsilon = momentum, epsilon
        self.use_running_average = use_running_average
        self.axis_name = axis_name
        self.dtype = dtype

    def __call__(self, x: jax.Array) -> jax.Array:
        dtype = self.dtype or x.dtype
        if self.use_running_average:
            mean, var = self.mean[...], self.var[...]
            inv = jax.lax.rsqrt(var + self.epsilon) * self.scale[...].astype(jnp.float32)
            y = (x.astype(jnp.float32) - mean) * inv + self.bias[...].astype(jnp.float32)
            return y.astype(dtype)
        y, mean, var = batch_norm_train(x, self.scale[...], self.bias[...], self.epsilon, self.axis_name)
        count = batch_count(x, self.axis_name)
        unbiased = var * (count / max(count - 1, 1))
        m = self.momentum
        # Cast back: the running statistics keep their dtype whatever x's (float64 tests).
        # set_value, not `stat[...] = `: flax's indexed assignment asks traced values for
        # their sharding, and each refusal builds a long error message, which over the
        # model's 200 statistics slows tracing the train step (benchmarks/trace_time.py).
        old_mean, old_var = self.mean[...], self.var[...]
        self.mean.set_value(((1 - m) * old_mean + m * jax.lax.stop_gradient(mean)).astype(old_mean.dtype))
        self.var.set_value(((1 - m) * old_var + m * jax.lax.stop_gradient(unbiased)).astype(old_var.dtype))
        return y.astype(dtype)


class PReLU(nnx.Module):
    """PReLU with one slope shared over channels (PyTorch ``nn.PReLU()``, init 0.25)."""

    def __init__(self, init: float = 0.25, *, param_dtype: Dtype = jnp.float32):
        self.slope = nnx.Param(jnp.full((1,), init, param_dtype))

    def __call__(self, x: jax.Array) -> jax.Array:
        return jnp.where(x >= 0, x, self.slope[...].astype(x.dtype) * x)


class ConvBN(nnx.Module):
    """Conv (optionally with bias) + BatchNorm + optional ReLU."""

    def __init__(
        self,
        in_features: int,
        out_features: int,
        kernel_size: int,
        *,
        stride: int = 1,
        use_bias: bool = False,
        relu: bool = True,
        bn_scale_init: Any = None,
        dtype: Dtype | None = None,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.conv = Conv(in_features, out_features, kernel_size, stride=stride, use_bias=use_bias, **kw)
        self.bn = BatchNorm(out_features, scale_init=bn_scale_init, **kw)
        self.relu = relu

    def __call__(self, x: jax.Array) -> jax.Array:
        y = self.bn(self.conv(x))
        return jax.nn.relu(y) if self.relu else y


class DeconvBN(nnx.Module):
    """Transposed conv (x2 upsampling) + BatchNorm + ReLU: one decoder step."""

    def __init__(self, in_features: int, out_features: int, *, dtype=None, param_dtype=jnp.float32, rngs: nnx.Rngs):
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.conv = ConvTranspose(in_features, out_features, **kw)
        self.bn = BatchNorm(out_features, **kw)

    def __call__(self, x: jax.Array) -> jax.Array:
        return jax.nn.relu(self.bn(self.conv(x)))


class BasicBlock(nnx.Module):
    """ResNet BasicBlock: two 3x3 convs without bias, BN, ReLU; 1x1 conv + BN shortcut
    when the stride or the width changes. ``final_relu=False`` leaves the sum as is."""

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        stride: int = 1,
        final_relu: bool = True,
        dtype: Dtype | None = None,
        param_dtype: Dtype = jnp.float32,
        rngs: nnx.Rngs,
    ):
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.conv1 = Conv(in_features, out_features, 3, stride=stride, use_bias=False, **kw)
        self.bn1 = BatchNorm(out_features, **kw)
        self.conv2 = Conv(out_features, out_features, 3, use_bias=False, **kw)
        self.bn2 = BatchNorm(out_features, **kw)
        if stride != 1 or in_features != out_features:
            self.downsample = ConvBN(in_features, out_features, 1, stride=stride, relu=False, **kw)
        else:
            self.downsample = None
        self.final_relu = final_relu

    def __call__(self, x: jax.Array) -> jax.Array:
        y = jax.nn.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        shortcut = x if self.downsample is None else self.downsample(x)
        y = y + shortcut
        return jax.nn.relu(y) if self.final_relu else y


class ResLayer(nnx.Module):
    """``blocks`` BasicBlocks; the first one carries the stride and the width change."""

    def __init__(self, in_features: int, out_features: int, *, stride: int, blocks: int = 2, dtype=None, param_dtype=jnp.float32, rngs: nnx.Rngs):
        kw = dict(dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.blocks = nnx.List(
            [BasicBlock(in_features if i == 0 else out_features, out_features, stride=stride if i == 0 else 1, **kw) for i in range(blocks)]
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        for block in self.blocks:
            x = block(x)
        return x
