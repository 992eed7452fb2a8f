"""SCI trained self-supervised as its authors do (loss 1.5 L_f + L_s per stage, Adam 3e-4 with
L2 weight decay 3e-4, gradients clipped to norm 5), on the synthetic night renders by default.

    python -m ldc_jax.enhance train --config configs/enhance_sci.py --workdir runs/enhance_sci
    python -m ldc_jax.enhance train --config configs/enhance_sci.py --workdir runs/sci_lol \\
        --config.data.name=folder --config.data.root=/data/low_light_images

SCI itself trains on whole images with batch 1 (``--config.data.crop_height=0
--config.data.crop_width=0 --config.train.batch_size=1``); the defaults here
use random 96 x 96 crops, batch 4, to fit a few CPU minutes.
"""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0

    c.data = ml_collections.ConfigDict()
    c.data.name = "synthetic"  # synthetic | folder
    c.data.root = ""  # folder: low-light training images (PNG/JPEG/BMP, any sizes)
    c.data.test_root = ""  # folder: preview images (default: root)
    c.data.seed = 0  # synthetic scenes
    c.data.train_size, c.data.test_size = 400, 8
    c.data.height, c.data.width = 128, 224  # synthetic render size
    # Nights about as dark as the nuScenes night frame and nearly as clean (README, "Low-light
    # enhancement": mean luma 0.144 against 0.148, 1.8 grey levels of dark noise against 1.0).
    # On the renderer's own, brighter nights (darkness 0, noise_scale 1) SCI's loss collapses the
    # illumination to 1, the released code's as ours.
    c.data.noise_scale = 0.02  # synthetic: times the night camera's shot and read noise
    c.data.darkness = 3.0  # synthetic: light divided by 2**darkness (1-3: darker; noisier once gain is needed)
    c.data.crop_height, c.data.crop_width = 96, 96  # 0, 0: whole images
    c.data.flip = True
    c.data.workers = 0  # grain worker processes (0: in the main process)
    c.data.read_threads = 1  # threads per process that read ahead of the train step
    c.data.prefetch_batches = 2  # batches read ahead, at most (0: read on demand)

    c.model = ml_collections.ConfigDict()
    c.model.kind = "sci"  # sci | sci_ricd
    c.model.ricd_kernels = (5, 3)
    c.model.stages = 3

    c.loss = ml_collections.ConfigDict()
    c.loss.fidelity = 1.5
    c.loss.smoothness = 1.0
    c.loss.sigma = 10.0
    c.loss.ycbcr_mode = "true"  # "released": SCI's reshape quirk (see the spec)

    c.optim = ml_collections.ConfigDict()
    c.optim.lr = 3e-4
    c.optim.b1, c.optim.b2, c.optim.eps = 0.9, 0.999, 1e-8
    c.optim.weight_decay = 3e-4
    c.optim.clip_norm = 5.0

    c.train = ml_collections.ConfigDict()
    c.train.batch_size = 4
    c.train.num_steps = 800
    c.train.log_every = 50
    c.train.eval_every = 200  # steps between preview grids (WORKDIR/samples/)
    c.train.num_previews = 3
    c.train.checkpoint_every = 200
    c.train.keep_checkpoints = 2
    c.train.max_consecutive_skips = 5
    c.train.num_devices = 0
    c.train.debug_exit_after = 0
    return c
