"""A bare viser websocket client for tests that need many tabs and no browser.

It speaks viser 1.1's wire format (``viser/infra/_infra.py`` ``_message_producer``): each
websocket frame is an 8-byte decompressed size, an 8-byte compressed size, a zstd-compressed
msgpack ``{"messages": [...]}`` and raw binary buffers (not decoded here). It sends one
``ViewerCameraMessage``, which is what makes viser call the page's ``on_client_connect``
(``ConsoleUI`` then builds the tab), and then only reads, in a thread of its own, keeping the
last value of each watched scene node's position and each GUI element's ``content``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import msgspec
import viser
import zstandard
from websockets.sync.client import connect

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (1.0, 1.0, 1.0),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": (0.0, 0.0, 0.0),
    "up_direction": (0.0, 0.0, 1.0),
}


def decode_frame(raw: bytes, dz: zstandard.ZstdDecompressor) -> list[dict[str, Any]]:
    """The messages of one websocket frame of viser 1.1 (binary buffers left as placeholders)."""
    n = int.from_bytes(raw[:8], "little")
    c = int.from_bytes(raw[8:16], "little")
    inner = msgspec.msgpack.decode(dz.decompress(raw[16 : 16 + c], max_output_size=n))
    return list(inner["messages"])


class WireClient:
    """One tab without a browser: connects, announces a camera, records what arrives."""

    def __init__(self, url: str) -> None:
        ws_url = url.replace("http://", "ws://", 1)
        self._ws = connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=30)
        self._ws.send(msgspec.msgpack.encode(CAMERA))
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.positions: dict[str, tuple[float, ...]] = {}  # scene node name -> last position
        self.gui_updates: dict[str, int] = {}  # GUI uuid -> number of updates received
        self.lighting: list[dict[str, Any]] = []  # EnableLightsMessage / EnvironmentMapMessage, in order
        self.frames = 0
        self.last_frame_t = time.monotonic()
        self._thread = threading.Thread(target=self._read, name="wire-client", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        dz = zstandard.ZstdDecompressor()
        while not self._stop.is_set():
            try:
                raw = self._ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed: the reader ends
                return
            assert isinstance(raw, bytes)
            messages = decode_frame(raw, dz)
            with self._lock:
                self.frames += 1
                self.last_frame_t = time.monotonic()
                for m in messages:
                    if m["type"] == "SetPositionMessage":
                        self.positions[m["name"]] = tuple(m["position"])
                    elif m["type"] == "GuiUpdateMessage":
                        self.gui_updates[m["uuid"]] = self.gui_updates.get(m["uuid"], 0) + 1
                    elif m["type"] in ("EnableLightsMessage", "EnvironmentMapMessage"):
                        self.lighting.append(m)

    def position(self, name: str) -> tuple[float, ...] | None:
        with self._lock:
            return self.positions.get(name)

    def updates_of(self, uuid: str) -> int:
        with self._lock:
            return self.gui_updates.get(uuid, 0)

    def lighting_messages(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self.lighting)

    def close(self) -> None:
        self._stop.set()
        try:
            self._ws.close()
        except Exception:  # noqa: BLE001 - already closed
            pass
        self._thread.join(timeout=5.0)
