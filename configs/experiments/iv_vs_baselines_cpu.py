"""LDCNet-iv (RICD + IAICD) at full resolution against the classical baselines, 2-core CPU (~30 min).

    python -m ldc_jax.experiments --config configs/experiments/iv_vs_baselines_cpu.py --workdir runs/iv_vs_baselines

The ablation's data, test split and seeds (``ablation_cpu.py``), but the
paper's full network rather than its "halved" ablation setting (stride 1 in
the first convolutions), trained 4x longer (1200 steps of batch 4, lr 2e-3
halved every 300 steps). It answers "does LDCNet-iv beat IP-Basic on the
synthetic nights", which the 300-step halved ablation rows are too short and
too coarse to answer.
"""

from configs.experiments import ablation_cpu


def get_config():
    c = ablation_cpu.get_config()
    c.model.first_stride = 1
    c.train.num_steps = 1200
    c.optim.halve_every = 3  # epochs of 100 steps: halved at steps 300, 600, 900
    c.train.eval_every = 200
    c.train.checkpoint_every = 200
    c.experiment.suites = ("components",)
    c.experiment.only = ("LDCNet-iv (RICD + IAICD)",)
    return c
