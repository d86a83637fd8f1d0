#!/usr/bin/env bash
# Run the test suite, setting up .venv first if needed (see setup.sh).
#
#   bash launch_scripts/test.sh                # the default suite
#   bash launch_scripts/test.sh --run-slow     # also the long checks
#   bash launch_scripts/test.sh tests/node -x  # any pytest arguments
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${INSMAPPER_VENV:-$ROOT/.venv}"
bash "$ROOT/launch_scripts/setup.sh"
cd "$ROOT"
echo "[test] pytest (tests/test_style.py runs ruff)"
exec "$VENV/bin/python" -m pytest "$@"
