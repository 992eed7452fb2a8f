"""``python -m ldc_jax.predict --checkpoint DIR --image rgb.png --sparse sparse.png --output dense.png``.

The code is in ``ldc_jax.evaluate.predict``, whose public functions are re-exported here.
"""

import sys

from ldc_jax.evaluate.predict import main, predict_depth

__all__ = ["main", "predict_depth"]

if __name__ == "__main__":
    sys.exit(main())
