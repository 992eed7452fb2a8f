"""``python -m ldc_jax.convert --input model.pth --output DIR [--model ldcnet|sci]``.

The authors' PyTorch checkpoints to ldc_jax model checkpoints; the code is in
``ldc_jax.models.convert``, whose public functions are re-exported here.
"""

import sys

from ldc_jax.models.convert import (
    ConversionError,
    load_released_ldcnet,
    load_released_sci,
    load_released_sci_training,
    main,
    read_state_dict,
)

__all__ = ["ConversionError", "load_released_ldcnet", "load_released_sci", "load_released_sci_training", "main",
           "read_state_dict"]

if __name__ == "__main__":
    sys.exit(main())
