#!/usr/bin/env bash
# The same benchmarks/train_step.py measurement at two commits, alternating, so that this
# VM's drift over minutes falls on both alike (issue #10).
#
#   bash benchmarks/compare_commits.sh REV_A REV_B [ROUNDS] -- [train_step.py arguments]
#   e.g. bash benchmarks/compare_commits.sh 59c39e9 HEAD 2 -- --height 320 --width 640 --bc 16 \
#            --batch 1 --runs 3 --mode train --set model.conv_impl=fast_wgrad --set train.remat=True
#
# Each revision is checked out (git worktree, detached) under a temporary directory and run
# with its own benchmarks/train_step.py and ldc_jax (the script puts its own tree first on
# sys.path) with the Python of $PYTHON, else .venv/bin/python. ROUNDS (default 2) rounds of
# A then B. JSON of every run goes to $OUT_DIR (default benchmarks/results/compare_commits/,
# named <rev>_<round>.json); a markdown table of median, min and peak RSS per run and mode
# goes to stdout. --no-compile-cache is added so that every run compiles cold.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ $# -lt 2 ]; then
  sed -n '2,13p' "$0" >&2
  exit 2
fi
REV_A=$1 REV_B=$2
shift 2
ROUNDS=2
if [ $# -gt 0 ] && [ "$1" != "--" ]; then
  ROUNDS=$1
  shift
fi
[ $# -gt 0 ] && [ "$1" = "--" ] && shift
PY="${PYTHON:-$ROOT/.venv/bin/python}"
OUT_DIR="${OUT_DIR:-$ROOT/benchmarks/results/compare_commits}"
mkdir -p "$OUT_DIR"
WORK="$(mktemp -d)"
cleanup() {
  for rev in "$REV_A" "$REV_B"; do
    git -C "$ROOT" worktree remove --force "$WORK/$(git -C "$ROOT" rev-parse --short "$rev")" 2>/dev/null || true
  done
  rm -rf "$WORK"
}
trap cleanup EXIT

declare -a TREES NAMES
for rev in "$REV_A" "$REV_B"; do
  short="$(git -C "$ROOT" rev-parse --short "$rev^{commit}")" || { echo "unknown revision $rev" >&2; exit 2; }
  [ -d "$WORK/$short" ] || git -C "$ROOT" worktree add --detach -q "$WORK/$short" "$short"
  TREES+=("$WORK/$short")
  NAMES+=("$short")
done

RESULTS=()
for round in $(seq 1 "$ROUNDS"); do
  for i in 0 1; do
    out="$OUT_DIR/${NAMES[$i]}_$round.json"
    echo "[compare_commits] round $round: ${NAMES[$i]}" >&2
    (cd "${TREES[$i]}" && "$PY" benchmarks/train_step.py --no-compile-cache "$@" --out "$out" >&2)
    RESULTS+=("$out")
  done
done

"$PY" - "${RESULTS[@]}" <<'EOF'
import json, sys
print("| run | mode | median (s) | min (s) | peak RSS (GiB) |")
print("|---|---|---:|---:|---:|")
for path in sys.argv[1:]:
    d = json.load(open(path))
    name = path.rsplit("/", 1)[-1].removesuffix(".json")
    for mode in ("train", "infer"):
        r = d.get(mode)
        if isinstance(r, dict) and "median_ms" in r:
            print(f"| {name} | {mode} | {r['median_ms'] / 1e3:.2f} | {r['min_ms'] / 1e3:.2f} | {r['peak_rss_gib']:.2f} |")
EOF
