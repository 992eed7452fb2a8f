#!/usr/bin/env bash
# Run the test suite in .venv (created on first use). Extra args go to pytest.
# Test files run in LDC_TEST_WORKERS pytest-xdist processes (default 2: most of
# the suite is single-threaded XLA compilation); LDC_TEST_WORKERS=0 runs in-process.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "$ROOT"
exec python -m pytest -q -n "${LDC_TEST_WORKERS:-2}" --dist loadfile "$@"
