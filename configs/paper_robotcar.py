"""The published RobotCar-Night-DC setting (paper): 20 epochs, Adam 1e-3 halved every 5, batch 12.

    python train.py --config configs/paper_robotcar.py --workdir runs/robotcar --config.data.root=/data/RobotCar-Night-DC
"""

from configs import default


def get_config():
    c = default.get_config()
    c.data.name = "robotcar"
    c.data.root = ""  # user-supplied
    c.data.height, c.data.width = 320, 576
    c.data.crop_height, c.data.crop_width = 320, 576
    c.model.variant = "paper"
    c.loss.reduction = "valid"
    c.optim.name = "paper"
    c.train.batch_size = 12
    c.train.epochs = 20
    return c
