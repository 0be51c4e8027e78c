#!/usr/bin/env bash
# Sets up and runs the checks: ruff, mypy, then the whole pytest suite (fast unit tests and the
# end-to-end tests marked slow: real uvicorn server, websocket client, headless Chromium page).
# Pass pytest arguments through, e.g. `bash scripts/test.sh -m "not slow"`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --test
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy control scenes perception records server study webui
exec .venv/bin/python -m pytest -q "$@"
