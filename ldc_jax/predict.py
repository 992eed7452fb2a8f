"""``python -m ldc_jax.predict --checkpoint DIR --image rgb.png --sparse sparse.png --output dense.png``
(or ``--velodyne X.bin`` with KITTI calibration, or ``--images DIR`` for a folder).

The code is in ``ldc_jax.evaluate.predict``, whose public functions are re-exported here.
"""

import sys

from ldc_jax.data.lidar import sparse_from_velodyne
from ldc_jax.evaluate.predict import main, make_predictor, predict_depth

__all__ = ["main", "make_predictor", "predict_depth", "sparse_from_velodyne"]

if __name__ == "__main__":
    sys.exit(main())
