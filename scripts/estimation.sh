#!/usr/bin/env bash
# Night depth estimation in .venv (created on first use): train Monodepth2, STEPS and
# LDCNet on synthetic night clips from nothing (configs/estimation_demo.py, seeds 0 and
# 1, RNW's day model first), evaluate each by STEPS's protocol and write
# WORKDIR/report.md. Rerunning skips finished runs and resumes the others. Extra args go
# to python -m ldc_jax.estimation.report (e.g. --seeds 0,1,2 --config.train.num_steps=300).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "$ROOT"
WORKDIR="${WORKDIR:-runs/estimation}"
python -m ldc_jax.estimation.report --config configs/estimation_demo.py --workdir "$WORKDIR" "$@"
