#!/usr/bin/env bash
# Create (once) and refresh (when pyproject.toml changes) the virtualenv at
# .venv in the repository root. Sourced by scripts/main.sh and scripts/test.sh.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  echo "[venv] creating $VENV"
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.ldc_jax-installed"
WANT="$(cat "$ROOT/pyproject.toml" | sha256sum | cut -d' ' -f1)-${LDC_EXTRAS:-test}"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[venv] installing ldc_jax[${LDC_EXTRAS:-test}] into $VENV"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  "$VENV/bin/python" -m pip install --quiet -e "$ROOT[${LDC_EXTRAS:-test}]"
  # The optional PyTorch reader: the CPU wheel (pip finds it on this kind of
  # machine without a download); parity tests of the .pth path skip without it.
  if [ "${LDC_WITH_TORCH:-1}" = "1" ]; then
    "$VENV/bin/python" -m pip install --quiet "torch==2.13.0" \
      || echo "[venv] torch 2.13.0 not installable here: .pth tests will skip"
  fi
  echo "$WANT" > "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
# Persistent compilation cache: reruns of the tests and the demo skip XLA
# compilation of programs already seen.
export JAX_COMPILATION_CACHE_DIR="${JAX_COMPILATION_CACHE_DIR:-$ROOT/.cache/jax}"
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="${JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS:-0.5}"
