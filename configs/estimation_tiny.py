"""Tests: a few steps of depth estimation on tiny synthetic clips (ResNet-18, 64 x 96).

    python train.py --config configs/estimation_tiny.py --workdir /tmp/est_tiny
"""

from configs import estimation_default


def get_config():
    c = estimation_default.get_config()
    c.data.height, c.data.width = 64, 96
    c.data.train_size, c.data.test_size = 8, 2
    c.model.depth_layers = 18
    c.train.prior = False
    c.train.batch_size = 2
    c.train.num_steps = 3
    c.train.log_every = 1
    c.train.checkpoint_every = 2
    c.eval.batch_size = 2
    c.eval.num_panels = 1
    return c
