#!/usr/bin/env bash
# The main job in .venv (created on first use). Until the trainer lands
# (issues 5-7) this is the operator demo; it writes runs/demo/report.md.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "$ROOT"
exec python -m ldc_jax.demo --out "${1:-runs/demo}"
