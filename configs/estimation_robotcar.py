"""The paper's RobotCar-Night setting: STEPS's ``steps_rc.yaml`` with RICD and IAICD.

    python train.py --config configs/estimation_robotcar.py --workdir runs/rc_day \\
        --config.train.stage=day --config.data.root=/data/robotcar
    python train.py --config configs/estimation_robotcar.py --workdir runs/rc \\
        --config.data.root=/data/robotcar --config.train.day_model=runs/rc_day/model \\
        --config.init.depth_encoder=resnet50.npz --config.init.pose_encoder=resnet18.npz

The day stage follows ``mono2_rc.yaml`` where it differs: batch 2, 20 epochs (STEPS takes
the day model of epoch 5). ImageNet encoders come from torchvision state dicts
(``python -m ldc_jax.estimation.networks.torchvision_weights resnet50.pth resnet50.npz``).
"""

from configs import estimation_default


def get_config():
    c = estimation_default.get_config()
    c.data.name = "robotcar"
    c.data.height, c.data.width = 320, 576
    c.eval.crop = (1152, 640)
    c.eval.batch_size = 1
    return c
