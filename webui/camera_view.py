"""The camera arm's image in each tab's "Camera" tab.

Owns ``CameraFeed``: arm 2's camera image (``perception.camera.CameraImageSource``: MuJoCo EGL,
or the projected drawing without GL), rendered from ``Snapshot.qpos`` in the update thread at
``CAMERA_PERIOD_S`` (10 Hz) while any tab is open and sent to the tab in control at that rate and
to the tabs that only watch at a fifth of it (2 Hz), so that several open tabs do not each decode
and upload 10 images a second; and the two widgets of the tab (the image and a line naming the
backend, the camera's target and whether both are in view). A camera that fails once is not
tried again: no camera image is no reason to stop the page.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from .tab import Tab

if TYPE_CHECKING:
    import scenes
    from perception.camera import CameraImageSource
    from server.snapshot import Snapshot

__all__ = ["CAMERA_PERIOD_S", "CAMERA_SIZE", "CameraFeed", "add_camera_widgets"]

log = logging.getLogger(__name__)

CAMERA_PERIOD_S = 0.1  # the camera arm's image: 10 Hz to the controlling tab, 2 Hz to watchers
CAMERA_SIZE = (320, 240)  # width, height, px
WATCHER_EVERY = 5  # a tab that only watches gets every 5th image


def add_camera_widgets(gui: viser.GuiApi, h: dict[str, Any]) -> None:
    """The image (black until the first one) and its caption, as ``h["camera"]`` and
    ``h["camera_info"]``; in whatever folder or tab ``gui`` is adding to."""
    h["camera"] = gui.add_image(
        np.zeros((CAMERA_SIZE[1], CAMERA_SIZE[0], 3), np.uint8), label="camera arm (a2_camera)", format="jpeg"
    )
    h["camera_info"] = gui.add_html("<div style='font-size:0.8em'>camera: starting…</div>")


class CameraFeed:
    """Arm 2's camera image of one scene, rendered on demand (update thread only).

    ``frames``: images rendered so far (it also decides which frames the watchers get).
    """

    def __init__(self, scene: scenes.Scene) -> None:
        self._scene = scene
        self._source: CameraImageSource | None = None  # made in the update thread, on first use
        self._failed = False
        self._t = 0.0
        self.frames = 0

    def image(self, snap: Snapshot, wanted: bool) -> Any:
        """Arm 2's camera image at 10 Hz (MuJoCo EGL, or the projected drawing without GL)."""
        now = time.monotonic()
        if not wanted or self._failed or snap.qpos is None or now - self._t < CAMERA_PERIOD_S:
            return None
        self._t = now
        try:
            if self._source is None:
                from perception.camera import CameraImageSource

                self._source = CameraImageSource(self._scene, *CAMERA_SIZE)
            img = self._source.render_qpos(np.asarray(snap.qpos))
        except Exception:  # noqa: BLE001 - no camera image is no reason to stop the page
            log.exception("webui: camera image unavailable")
            self._failed = True
            return None
        self.frames += 1
        return img

    def show(self, tab: Tab, snap: Snapshot, image: Any) -> None:
        """Send ``image`` (from :meth:`image` this frame, or None) to the tab's widgets: every one
        to the tab in control, every WATCHER_EVERY-th to the others."""
        watcher = tab.cid != snap.controller
        if image is not None and "camera" in tab.h and not (watcher and self.frames % WATCHER_EVERY):
            assert self._source is not None  # an image was rendered
            tab.h["camera"].image = image
            cam = snap.extras.get("camera") or {}
            tab.h["camera_info"].content = (
                f"<div style='font-size:0.8em'>{self._source.backend} · target {cam.get('target')} · "
                f"{'both in view' if cam.get('in_view') else 'recentring'}</div>"
            )

    def close(self) -> None:
        """Release the renderer (a GL context); the next image makes a new one."""
        source, self._source = self._source, None
        if source is not None:
            source.close()
