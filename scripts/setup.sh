#!/usr/bin/env bash
# Sets up everything the console needs on a fresh Debian machine with Python 3.11 and pip:
# the Debian packages (libusb for open3d, Mesa EGL for the camera image; chromium for the page
# tests with --test), a venv in
# .venv and the project installed into it in editable mode. Idempotent and quick when done.
set -euo pipefail
cd "$(dirname "$0")/.."
want_test=0
[ "${1:-}" = "--test" ] && want_test=1

debs=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri)  # open3d; EGL rendering of the camera arm
[ "$want_test" = 1 ] && debs+=(chromium)
missing=()
for p in "${debs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" != 0 ] && SUDO="sudo"
  echo "setup: installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
extra=""; [ "$want_test" = 1 ] && extra="[test]"
stamp=".venv/.installed${extra}-$(sha1sum pyproject.toml | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  echo "setup: installing the project into .venv (first run takes a minute)"
  log=.venv/pip-install.log
  # uv (from PyPI, into the venv) installs the same packages as pip in a tenth of the time
  # (parallel downloads, a shared cache): CI sets up a fresh venv every run. pip if uv fails.
  if ! { .venv/bin/python -m pip install -q uv \
      && .venv/bin/python -m uv pip install -q --python .venv/bin/python -e ".${extra}"; } >"$log" 2>&1; then
    echo "setup: uv failed (log in $log); installing with pip" >&2
    if ! { .venv/bin/python -m pip install -q --upgrade pip && .venv/bin/python -m pip install -q -e ".${extra}"; } >>"$log" 2>&1; then
      cat "$log" >&2
      echo "setup: pip install failed (log above, also in $log)" >&2
      exit 1
    fi
  fi
  touch "$stamp"
fi
