#!/usr/bin/env bash
# The main job: replay the bundled sample bag through insmapper_node with the bundled
# checkpoint, record the outputs and report the map and its accuracy in out/.
#
#   bash launch_scripts/demo.sh                 # everything, setup included on first use
#   bash launch_scripts/demo.sh --help          # options (bag, checkpoint, device, out, ...)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${INSMAPPER_VENV:-$ROOT/.venv}"
bash "$ROOT/launch_scripts/setup.sh"
cd "$ROOT"
exec "$VENV/bin/python" -m insmapper_ros.cli demo "$@"
