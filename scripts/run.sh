#!/usr/bin/env bash
# Sets up and starts the console on the default scene; extra arguments go to `teleop-console serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/teleop-console serve "$@"
