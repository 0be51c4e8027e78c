#!/usr/bin/env bash
# Sets up and runs the checks: ruff, mypy, then the whole pytest suite (fast unit tests and the
# end-to-end tests marked slow: real uvicorn server, websocket client, headless Chromium page).
# Pass pytest arguments through, e.g. `bash scripts/test.sh -m "not slow"` (one pytest run, serial
# unless given -n).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --test
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy control scenes perception records server study webui
if [ "$#" -gt 0 ]; then
  exec .venv/bin/python -m pytest -q "$@"
fi
# The whole suite in two runs: the fast tests spread over the cores (pytest-xdist), then the slow
# end-to-end ones (real servers, consoles, headless Chromium tabs) one at a time: two software-
# rendered tabs at once on a 2-core machine starve each other past their timeouts.
.venv/bin/python -m pytest -q -n auto -m "not slow"
exec .venv/bin/python -m pytest -q -m slow
