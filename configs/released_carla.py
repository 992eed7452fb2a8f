"""The released config (configs/GNS.yaml): AdamW 1e-3, decay 0.05 except 1-D params, milestones 5/10/15,
batch 3, 25 epochs, flip augmentation and flip TTA, the released loss.

    python train.py --config configs/released_carla.py --workdir runs/released --config.data.root=/data/CARLA-Night-DC
"""

from configs import paper_carla


def get_config():
    c = paper_carla.get_config()
    c.seed = 1600
    c.model.variant = "official"
    c.loss.reduction = "all"
    c.loss.ycbcr_mode = "released"
    c.optim.name = "released"
    c.optim.weight_decay = 0.05
    c.optim.milestones = (5, 10, 15)
    c.optim.gamma = 0.5
    c.data.jitter = 0.1
    c.train.batch_size = 3
    c.train.epochs = 25
    c.eval.flip_tta = True
    return c
