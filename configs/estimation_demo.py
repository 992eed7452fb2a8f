"""The depth-estimation demo on 2 CPU cores: synthetic night clips at 64 x 96, ResNet-18
depth, a few hundred steps per row (``bash scripts/estimation.sh``).

    python train.py --config configs/estimation_demo.py --workdir runs/est_day --config.train.stage=day
    python train.py --config configs/estimation_demo.py --workdir runs/est \\
        --config.train.day_model=runs/est_day/model
"""

from configs import estimation_default


def get_config():
    c = estimation_default.get_config()
    c.data.height, c.data.width = 64, 96
    c.data.train_size, c.data.test_size = 400, 24
    c.model.depth_layers = 18
    c.optim.lr = 2e-4
    c.train.batch_size = 2
    c.train.num_steps = 150
    c.train.log_every = 10
    c.train.checkpoint_every = 50
    c.eval.batch_size = 4
    c.eval.num_panels = 3
    return c
