"""The published CARLA-Night-DC setting (paper): as RobotCar, at 320 x 640.

    python train.py --config configs/paper_carla.py --workdir runs/carla --config.data.root=/data/CARLA-Night-DC
"""

from configs import paper_robotcar


def get_config():
    c = paper_robotcar.get_config()
    c.data.name = "carla"
    c.data.height, c.data.width = 320, 640
    c.data.crop_height, c.data.crop_width = 320, 640
    return c
