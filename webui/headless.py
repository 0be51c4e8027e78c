"""Debian's headless Chromium for page tests, screenshots and benchmarks (never a downloaded one).

The flags are the ones checked on this machine kind (``shared/notes/libraries.md``): no sandbox
as root, SwiftShader WebGL, and no background networking (the machine has no internet).
"""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
