"""Tests: a few steps of a narrow network on small synthetic images (CPU, well under a minute).

    python train.py --config configs/tiny.py --workdir /tmp/tiny
"""

from configs import default


def get_config():
    c = default.get_config()
    c.data.train_size, c.data.test_size = 16, 4
    c.data.height, c.data.width = 64, 96
    c.data.crop_height, c.data.crop_width = 32, 64
    c.model.bc = 2
    c.train.batch_size = 2
    c.train.num_steps = 3
    c.train.log_every = 1
    c.train.checkpoint_every = 2
    c.eval.batch_size = 2
    c.eval.num_panels = 1
    return c
