"""The paper's ablations at the published scale, for an accelerator (one GPU: days, not minutes).

    python -m ldc_jax.experiments --config configs/experiments/ablation_gpu.py --workdir runs/ablation_gpu \\
        --config.data.name=robotcar --config.data.root=/data/RobotCar-Night-DC

The paper's "halved" setting (stride 2 in the first convolution of both
branches) on RobotCar-Night-DC: full width (bc=16), 320 x 576 images, batch
12, 20 epochs, Adam 1e-3 halved every 5 epochs. With ``data.name=synthetic``
(the default here) it runs on 10,000 synthetic scenes of the same size.
Three seeds per row.
"""

from configs import default
from configs.experiments import ablation_cpu


def get_config():
    c = default.get_config()
    c.data.seed = 0
    c.data.train_size, c.data.test_size = 10000, 400
    c.data.height, c.data.width = 320, 576
    c.data.crop_height, c.data.crop_width = 320, 576
    c.data.workers = 8
    c.model.first_stride = 2
    c.model.bc = 16
    c.train.batch_size = 12
    c.train.epochs = 20
    c.train.eval_every = 2000
    c.train.checkpoint_every = 1000
    c.eval.batch_size = 12
    c.eval.num_panels = 0
    c.experiment = ablation_cpu.get_config().experiment
    c.experiment.seeds = (0, 1, 2)
    return c
