"""``python -m ldc_jax.enhance``: see ``ldc_jax.enhance.cli``."""

import sys

from ldc_jax.enhance.cli import main

sys.exit(main())
