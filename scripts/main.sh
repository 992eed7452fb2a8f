#!/usr/bin/env bash
# The main job in .venv (created on first use): train configs/demo.py on the
# built-in synthetic night data, evaluate it with eval.py beside the classical
# IP-Basic baseline, and write the report (WORKDIR/report/report.md).
# Rerunning resumes training from the last checkpoint. Extra args go to train.py
# and eval.py (e.g. --config.train.num_steps=100).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "$ROOT"
WORKDIR="${WORKDIR:-runs/demo}"
python train.py --config configs/demo.py --workdir "$WORKDIR" "$@"
python eval.py --config configs/demo.py --workdir "$WORKDIR" "$@"
echo "report: $WORKDIR/report/report.md"
