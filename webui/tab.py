"""One connected, authorised browser tab: its session client, its widgets and what was sent to it.

Owns ``Tab``, the per-tab state that the update thread, the keep-alive thread and viser's
callback threads share (under ``Tab.lock``): the session it shows and its client id there, the hand gizmo, the
client-scoped cell (token mode only), the signed-in trainee, the panel's widget handles, the local view of control
(``in_control``: the snapshot may lag a just-granted take_control), and the last values pushed
to the panel, forgotten by ``invalidate`` so that the next frame sends everything afresh.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from .cell_view import CellView

if TYPE_CHECKING:
    from server.snapshot import Snapshot

    from .session_view import SessionView

__all__ = ["CONTROL_LAG_S", "Tab"]

CONTROL_LAG_S = 0.5  # a take_control granted this recently counts even if the snapshot lags it


@dataclass
class Tab:
    """The state and GUI handles of one connected, authorised browser tab."""

    client: viser.ClientHandle
    cid: str  # session client id
    session: SessionView  # the session the tab shows (the page's, or one picked in its Session dropdown)
    view: CellView | None = None  # client-scoped cell (token mode only)
    gizmo: Any = None
    dragging: bool = False
    holds_control: bool = False
    took_control_at: float = 0.0
    last_ping: float = 0.0
    last_hint: float = 0.0
    mode_user_set_at: float = 0.0
    h: dict[str, Any] = field(default_factory=dict)  # GUI handles
    last_status: str = ""
    last_vib: np.ndarray = field(default_factory=lambda: np.full(4, -1.0))
    flags: dict[str, Any] = field(default_factory=dict)  # last values pushed to the GUI
    lock: threading.RLock = field(default_factory=threading.RLock)  # update thread vs callbacks
    heartbeats: int = 0  # badges sent (see webui.heartbeat.heartbeat_html)
    operator: dict[str, Any] | None = None  # the signed-in trainee (id, name), else None
    card_shown: str = ""  # the trial whose score card the training tab shows
    demo_saved: dict[str, Any] | None = None  # recording a demonstration: the assistance to put back
    demo_started_seen: bool = False  # its trial has been seen active
    demo_info_shown: str = ""
    demo_button: str = "demo"  # the toggle that started the recording ("demo", "taught")
    dataset_choice: str | None = None  # the store dataset modes learned and coaching run on (None: all)
    dataset_options_shown: tuple[str, ...] = ()
    coaching_info_shown: str = ""

    def in_control(self, snap: Snapshot) -> bool:
        """Whether this tab holds control, from the snapshot and the local take/release."""
        if snap.controller == self.cid:
            return True
        # The snapshot may lag a just-granted take_control by a tick or a frame.
        return self.holds_control and time.monotonic() - self.took_control_at < CONTROL_LAG_S

    def invalidate(self) -> None:
        """Forget what was sent to this tab's panel and scene: the next frame sends it all."""
        self.last_status = ""
        self.last_vib = np.full(4, -1.0)
        self.flags = {}
        self.card_shown = ""
        if self.view is not None:
            self.view.invalidate()
