"""Night self-supervised monocular depth estimation (STEPS on Monodepth2, with LDCNet's
RICD and IAICD): the camera geometry that synthesises a view from depth and pose, the
photometric and smoothness losses, STEPS's evaluation metrics (``metrics``; ``predictions``
scores folders of saved predictions, ``python -m ldc_jax.estimation.predictions``), the
networks (``networks``, ``model``), the objective and train steps (``objective``, ``gan``,
``train_step``), the run ``train.py`` drives (``run``), its evaluation (``evaluate``) and
the comparison of the paper's table (``report``, ``python -m ldc_jax.estimation.report``)."""

from ldc_jax.estimation.geometry import (
    backproject,
    bilinear_sample,
    disp_to_depth,
    pixel_grid,
    pose_from_network,
    pose_input_order,
    project,
    rotation_from_axis_angle,
    sampling_location,
    transformation_from_parameters,
    warp,
)
from ldc_jax.estimation.losses import (
    automask_min,
    lower_median,
    reprojection_loss,
    robust_l1,
    smooth_loss,
    ssim_loss,
    uncertain_pixel_mask,
)
from ldc_jax.estimation.metrics import (
    METRIC_KEYS,
    ROBOTCAR_CROP,
    centre_crop_gt,
    estimation_image_metrics,
    mean_metrics,
    resize_prediction,
    robotcar_image_metrics,
)

__all__ = [
    "METRIC_KEYS", "ROBOTCAR_CROP", "automask_min", "backproject", "bilinear_sample", "centre_crop_gt",
    "disp_to_depth", "estimation_image_metrics", "lower_median", "mean_metrics", "pixel_grid",
    "pose_from_network", "pose_input_order", "project", "reprojection_loss", "resize_prediction",
    "robotcar_image_metrics", "robust_l1", "rotation_from_axis_angle", "sampling_location",
    "smooth_loss", "ssim_loss", "transformation_from_parameters",
    "uncertain_pixel_mask", "warp",
]
