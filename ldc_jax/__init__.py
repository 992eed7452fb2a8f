"""ldc_jax: LDCNet (learnable differencing centre) in JAX and Flax NNX."""

__version__ = "0.1.0"
