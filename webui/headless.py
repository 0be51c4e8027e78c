"""Debian's headless Chromium for page tests, screenshots and benchmarks (never a downloaded one).

The flags are the ones checked on this machine kind (``shared/notes/libraries.md``): no sandbox
as root, SwiftShader WebGL, and no background networking (the machine has no internet).
"""

from __future__ import annotations

from typing import Any

import numpy as np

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


def page_pixel(camera: Any, box: dict[str, float], p_w: Any) -> tuple[float, float]:
    """Page pixel (x, y) of the world point ``p_w`` (m) seen from ``camera`` (a viser initial
    camera: ``position``, ``look_at``, vertical ``fov`` rad; +z up) drawn in the canvas ``box``
    (Playwright's ``bounding_box()``: x, y, width, height in page pixels)."""
    pos, look = np.asarray(camera.position, dtype=float), np.asarray(camera.look_at, dtype=float)
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = np.asarray(p_w, dtype=float) - pos
    t = np.tan(camera.fov / 2.0)
    ndc_x = (d @ right) / ((d @ fwd) * t * box["width"] / box["height"])
    ndc_y = (d @ up) / ((d @ fwd) * t)
    return box["x"] + (ndc_x + 1.0) / 2.0 * box["width"], box["y"] + (1.0 - ndc_y) / 2.0 * box["height"]
