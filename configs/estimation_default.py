"""Every hyperparameter of a depth-estimation run (STEPS with RICD and IAICD), grouped.

    python train.py --config configs/estimation_default.py --workdir runs/est \\
        --config.train.stage=night --config.train.day_model=runs/est_day/model

The defaults are the paper's method on STEPS's RobotCar settings (``configs/steps_rc.yaml``):
batch 4 at 320 x 576, 30 epochs, Adam 1e-4 halved at epoch 15.
"""

from __future__ import annotations

import ml_collections

from ldc_jax.data.video.sources import data_config
from ldc_jax.estimation.objective import loss_config


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.task = "estimation"
    c.seed = 0

    c.data = data_config()
    c.data.workers = 0  # grain worker processes (0: in the main process)
    c.data.read_threads = 1
    c.data.prefetch_batches = 2

    c.model = ml_collections.ConfigDict()
    c.model.depth_layers = 50  # STEPS: ResNet-50 for depth
    c.model.pose_layers = 18
    c.model.enhancer = "sci_ricd"  # sci_ricd (LDCNet) | sci (STEPS) | none (Monodepth2, RNW)
    c.model.fusion = "iaicd"  # iaicd (LDCNet) | none
    c.model.fusion_levels = (0, 1, 2, 3)
    c.model.ricd_kernels = (5, 3)
    c.model.stages = 3

    c.init = ml_collections.ConfigDict()
    c.init.depth_encoder = ""  # a torchvision ResNet state dict (.pth or .npz): ImageNet weights
    c.init.pose_encoder = ""

    c.loss = loss_config()

    c.optim = ml_collections.ConfigDict()
    c.optim.lr = 1e-4
    c.optim.milestones = (15,)  # epochs
    c.optim.gamma = 0.5
    c.optim.enhancer_weight_decay = 3e-4
    c.optim.enhancer_clip = 5.0

    c.train = ml_collections.ConfigDict()
    c.train.stage = "night"  # night (STEPS/LDCNet) | mono (Monodepth2 on night) | day (RNW's day model)
    c.train.prior = True  # RNW's day-disparity prior (discriminator, image pool); stage night only
    c.train.day_model = ""  # the day stage's exported model (WORKDIR/model), needed by the prior
    c.train.pool_size = 50
    c.train.batch_size = 4
    c.train.epochs = 30
    c.train.num_steps = 0  # >0 overrides epochs
    c.train.log_every = 20
    c.train.checkpoint_every = 500
    c.train.keep_checkpoints = 3
    c.train.eval_every = 0
    c.train.max_consecutive_skips = 20
    c.train.debug_exit_after = 0
    c.train.num_devices = 0
    c.train.parallel = "jit"

    c.eval = ml_collections.ConfigDict()
    c.eval.batch_size = 4
    c.eval.max_samples = 0  # 0: the whole test split
    c.eval.num_panels = 4
    c.eval.median_scaling = True
    c.eval.min_depth = 1e-5
    c.eval.max_depth = 60.0
    c.eval.crop = ()  # (width, height) centre crop of the ground truth; RobotCar: (1152, 640)
    return c
