"""Pure operators: the differencing convolutions, the RICD recurrence, training-mode
batch norm and the position attention's spatial sums (NHWC activations, HWIO kernels)."""

from ldc_jax.ops.batch_norm import batch_norm_train
from ldc_jax.ops.conv import cdc, conv2d, conv_transpose2d, pointwise_conv, ricd_step, window_sum
from ldc_jax.ops.iaicd import (
    NEIGHBOUR_OFFSETS,
    iaicd,
    neighbour_centre,
    neighbour_centre_one,
    normalise_affinity,
)
from ldc_jax.ops.pooling import row_column_product, sum_over_height, sum_over_width
from ldc_jax.ops.recurrence import ricd_recurrence

__all__ = [
    "NEIGHBOUR_OFFSETS",
    "batch_norm_train",
    "cdc",
    "conv2d",
    "conv_transpose2d",
    "iaicd",
    "neighbour_centre",
    "neighbour_centre_one",
    "normalise_affinity",
    "pointwise_conv",
    "ricd_recurrence",
    "ricd_step",
    "row_column_product",
    "sum_over_height",
    "sum_over_width",
    "window_sum",
]
