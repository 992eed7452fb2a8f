"""SCI with RICD in its illumination estimator (the paper's generalisation study), SCI's recipe.

    python -m ldc_jax.enhance train --config configs/enhance_sci_ricd.py --workdir runs/enhance_sci_ricd
"""

from configs import enhance_sci


def get_config():
    c = enhance_sci.get_config()
    c.model.kind = "sci_ricd"
    return c
