"""The paper's ablations on the synthetic night data, sized for a 2-core CPU (about an hour).

    python -m ldc_jax.experiments --config configs/experiments/ablation_cpu.py --workdir runs/ablation

"Halved" setting of the paper (stride 2 in the first convolution of both
branches), bc=4, 128 x 224 scenes with 64 x 128 training crops, 2 seeds per
row, the same number of steps for every row. All runs see the same scenes
(``data.seed``); the seed changes the initialisation and the batch order.
"""

import ml_collections

from configs import default


def get_config():
    c = default.get_config()
    c.data.seed = 0
    c.data.train_size, c.data.test_size = 400, 24
    c.data.height, c.data.width = 128, 224
    c.data.crop_height, c.data.crop_width = 64, 128
    c.model.first_stride = 2  # the paper's "halved" ablation setting
    c.model.bc = 4
    c.optim.lr = 2e-3
    c.optim.halve_every = 1  # epochs of 100 steps: halved at steps 100 and 200
    c.train.batch_size = 4
    c.train.num_steps = 300
    c.train.log_every = 25
    c.train.eval_every = 100
    c.train.checkpoint_every = 100
    c.train.keep_checkpoints = 1
    c.eval.batch_size = 8
    c.eval.num_panels = 0
    c.experiment = ml_collections.ConfigDict()
    c.experiment.suites = ("components", "ricd_kernels", "stages")  # ldc_jax.experiments.SUITES
    c.experiment.seeds = (0, 1)
    c.experiment.only = ()  # row labels to run (empty: all rows of the suites)
    c.experiment.baselines = True  # IP-Basic and interpolation on the same test split
    c.experiment.vmap_seeds = False  # True: a row's seeds as one vmapped program (ldc_jax.train.seeds)
    return c
