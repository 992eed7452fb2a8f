"""The main job on the hard split: darker nights (``darkness=3``, the enhancer configs'
calibration) whose shadows return no LiDAR, so the depth there is in the dim image alone.

    python train.py --config configs/demo_hard.py --workdir runs/demo_hard
"""

from configs import demo


def get_config():
    c = demo.get_config()
    c.data.darkness = 3.0
    c.data.noise_scale = 0.02
    c.data.shadow_dropout = 1.0
    return c
