#!/usr/bin/env bash
# Run the test suite in .venv (created on first use). Extra args go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "$ROOT"
exec python -m pytest -q "$@"
