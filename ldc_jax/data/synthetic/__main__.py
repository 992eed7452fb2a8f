"""Entry point of ``python -m ldc_jax.data.synthetic``: runs ``cli.main`` on the
command-line arguments and exits with its status."""

from __future__ import annotations

import sys

from ldc_jax.data.synthetic.cli import main

if __name__ == "__main__":
    sys.exit(main())
