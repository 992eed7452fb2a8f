"""The nuScenes-Night setting of STEPS (``steps_ns.yaml``) with RICD and IAICD: frames as
STEPS stores them, 768 x 384, batch 1, SCI loss weight 0.15, no ground-truth crop.

    python train.py --config configs/estimation_nuscenes.py --workdir runs/ns \\
        --config.data.root=/data/nuscenes --config.train.day_model=runs/ns_day/model
"""

from configs import estimation_default


def get_config():
    c = estimation_default.get_config()
    c.data.name = "nuscenes"
    c.data.height, c.data.width = 384, 768
    c.loss.sci_weight = 0.15
    c.train.batch_size = 1
    c.eval.batch_size = 1
    return c
