#!/usr/bin/env bash
# The enhancement study of the README: train SCI and SCI+RICD self-supervised on the
# synthetic night renders (configs/enhance_*.py), then compare them with the input and
# SCI's released weights on synthetic night/day pairs and on real night images.
# Rerunning resumes (finished trainings only re-export their model).
#   bash scripts/enhance.sh [WORKDIR]        (default runs/)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/venv.sh"
cd "$ROOT"
W="${1:-runs}"
SHARED="${LDC_SHARED:-$ROOT/../shared}"
python -m ldc_jax.enhance train --config configs/enhance_sci.py --workdir "$W/enhance_sci"
python -m ldc_jax.enhance train --config configs/enhance_sci_ricd.py --workdir "$W/enhance_sci_ricd"
python -m ldc_jax.enhance compare \
  --method identity \
  --method "SCI (released medium.pt)=$SHARED/fixtures/sci/medium.pt" \
  --method "SCI (ours)=$W/enhance_sci/model" \
  --method "SCI+RICD (ours)=$W/enhance_sci_ricd/model" \
  --synthetic 24 --synthetic-darkness 3 --synthetic-noise-scale 0.02 \
  --folder "$SHARED/fixtures/night_rgb" --folder "$SHARED/fixtures/sci/input" \
  --figure "$SHARED/fixtures/night_rgb/robotcar_night_1418756721422679.png" \
  --out "$W/enhance_compare"
