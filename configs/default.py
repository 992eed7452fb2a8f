"""Every hyperparameter of a training run, grouped; experiments import and change it.

    python train.py --config configs/default.py --workdir runs/x --config.train.batch_size=4
"""

from __future__ import annotations

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0

    c.data = ml_collections.ConfigDict()
    c.data.name = "synthetic"  # synthetic | kitti | kitti_raw | kitti_like | carla | robotcar | list | tfds
    c.data.root = ""
    c.data.gt_root = ""  # kitti_raw: KITTI's annotated depth tree (empty: the sweeps are their own ground truth)
    c.data.cache_dir = ""  # kitti_raw: the projected sweeps' cache (empty: ~/.cache/ldc_jax/kitti_raw; "off")
    c.data.seed = -1  # synthetic scenes' seed; -1: the run's seed
    c.data.tfds_config = ""  # tfds: the config name given to ldc_jax.data.tfds_builder (default: synthetic)
    c.data.train_size = 2000  # synthetic: samples in the train split
    c.data.test_size = 100
    c.data.darkness = 0.0  # synthetic: light divided by 2**darkness (1-3: darker; noisier once gain is needed)
    c.data.noise_scale = 1.0  # synthetic: multiplies the night camera's shot and read noise
    # synthetic: the share of LiDAR returns dropped in shadow (5x5-blurred luma < shadow_luma)
    c.data.shadow_dropout = 0.0
    c.data.shadow_luma = 0.1
    c.data.height = 320  # synthetic render size
    c.data.width = 576
    c.data.crop_height = 320  # training crop
    c.data.crop_width = 576
    c.data.flip = True
    c.data.jitter = 0.0  # PCA colour jitter std (released: 0.1)
    c.data.workers = 0  # grain worker processes (0: in the main process)
    c.data.read_threads = 1  # threads per process that read ahead of the train step
    c.data.prefetch_batches = 2  # batches read ahead, at most (0: read on demand)
    c.data.depth_scale = 0.0  # 0: the reader's own (KITTI-style 256; CARLA as stored)

    c.model = ml_collections.ConfigDict()
    c.model.variant = "official"
    c.model.enhancer = "sci_ricd"
    c.model.fusion = ml_collections.config_dict.placeholder(str)
    c.model.ricd_kernels = (5, 3)
    c.model.stages = 3
    # None: the enhancer's own output (released sigmoid(f + u) with RICD); "clamp": SCI's
    c.model.illu_out = ml_collections.config_dict.placeholder(str)
    c.model.bc = 16
    c.model.first_stride = 1
    c.model.attention = True
    c.model.guide_kernel_size = 1
    c.model.size_policy = "error"
    c.model.use_scan = False
    c.model.dtype = "float32"  # bfloat16: mixed precision (float32 params)
    c.model.param_dtype = "float32"
    c.model.conv_impl = "auto"  # weight gradients per layer and backend; "xla" | "fast_wgrad" force one

    c.loss = ml_collections.ConfigDict()
    c.loss.reduction = "valid"  # paper: mean over valid pixels; released: "all"
    c.loss.alpha = 0.15
    c.loss.beta = 0.3
    c.loss.ycbcr_mode = "true"  # "released" reproduces the released reshape quirk

    c.optim = ml_collections.ConfigDict()
    c.optim.name = "paper"  # paper | released | sgd
    c.optim.lr = 1e-3
    c.optim.b1 = 0.9
    c.optim.b2 = 0.999
    c.optim.eps = 1e-8
    c.optim.weight_decay = 1e-6
    c.optim.halve_every = 5  # paper: epochs between lr halvings
    c.optim.milestones = (5, 10, 15)  # released: MultiStepLR epochs
    c.optim.gamma = 0.5
    c.optim.clip_norm = 0.0

    c.train = ml_collections.ConfigDict()
    c.train.batch_size = 12  # global batch
    c.train.epochs = 20
    c.train.num_steps = 0  # > 0 overrides epochs
    c.train.log_every = 10
    c.train.eval_every = 0  # steps; 0: only at the end
    c.train.checkpoint_every = 500
    c.train.keep_checkpoints = 3
    c.train.max_consecutive_skips = 5
    c.train.init_from = ""  # an ldc_jax model checkpoint (python -m ldc_jax.convert)
    c.train.num_devices = 0  # 0: all devices
    c.train.parallel = "jit"  # jit (global batch) | shard_map | pmap (per-device step, explicit psum)
    c.train.remat = False  # recompute each LDCNet segment in the backward pass: less activation memory
    c.train.remat_impl = "tied"  # "tied" (custom_vjp; XLA:CPU keeps it) or "checkpoint" (nnx.remat)
    # which segments remat recomputes: "*" (all 22), fnmatch patterns over
    # ldc_jax.models.ldcnet.REMAT_SEGMENTS, or "level<=1/N" (the 1/1 .. 1/N ones)
    c.train.remat_segments = "*"
    # XLA options for the train step's jit, "name=value,...", where "auto" stands for the
    # backend's measured defaults: ldc_jax/train/compiler.py
    c.train.compiler_options = "auto"
    c.train.debug_exit_after = 0  # tests: hard exit after saving this step

    c.eval = ml_collections.ConfigDict()
    c.eval.batch_size = 4
    c.eval.flip_tta = False
    c.eval.num_panels = 4
    c.eval.max_samples = 0  # 0: the whole split
    c.eval.dark_threshold = 0.1
    c.eval.bright_threshold = 0.9
    c.eval.illumination = True  # score the enhancer's map per image (NumPy: a blur and two rankings of H x W values)
    return c
