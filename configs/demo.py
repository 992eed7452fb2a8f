"""The README's main job: train on the built-in synthetic night data, then evaluate (2 CPU cores, ~10-15 min).

    python train.py --config configs/demo.py --workdir runs/demo
"""

from configs import default


def get_config():
    c = default.get_config()
    c.data.train_size, c.data.test_size = 400, 24
    c.data.height, c.data.width = 128, 224
    c.data.crop_height, c.data.crop_width = 64, 128
    c.model.bc = 4
    c.optim.lr = 2e-3
    c.optim.halve_every = 3  # epochs of 100 steps: halved at steps 300 and 600
    c.train.batch_size = 4
    c.train.num_steps = 800
    c.train.log_every = 20
    c.train.checkpoint_every = 200
    c.eval.batch_size = 4
    c.eval.num_panels = 4
    return c
