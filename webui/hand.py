"""The operator's hand: one transform gizmo per browser tab.

Owns the gizmo and its drag handling. While this tab holds control, dragging the gizmo sends
``HandPose`` (and the keep-alive ``Ping`` of ``webui.console`` keeps the server's 200 ms watchdog
fed); in the other tabs, and whenever it is not being dragged, the gizmo follows
``Snapshot.hand``. A drag from a tab that is not in control is not sent: on release the gizmo
snaps back to the hand and the tab is told to take control. Poses are world poses (m, wxyz).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
import viser

from server import protocol

from .cell_view import POSE_EPS
from .commands import notify, send
from .tab import Tab

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = ["add_hand_gizmo", "follow_hand"]

HINT_EVERY_S = 3.0  # "take control" hints to a tab at most this often


def add_hand_gizmo(tab: Tab, snap: Snapshot) -> None:
    """Add the tab's gizmo at the hand's pose (``tab.gizmo``) and handle its drags."""
    gizmo = tab.client.scene.add_transform_controls(
        "/hand",
        scale=0.2,
        line_width=3.0,
        depth_test=False,
        opacity=0.45,
        position=snap.hand.position,
        wxyz=snap.hand.wxyz,
    )
    tab.gizmo = gizmo

    # async: runs on viser's event loop, so the start/update/end events of a drag arrive in
    # order (a plain def runs in a thread pool, where an "update" may overtake the "end").
    # session.handle only takes a lock and queues: it does not block the loop.
    @gizmo.on_update
    async def _(event: viser.TransformControlsEvent) -> None:
        phase = getattr(event, "phase", "update")
        tab.dragging = phase != "end"
        session = tab.session  # the one the tab shows now (its Session dropdown may change it)
        snap_now = session.snapshot()
        if not tab.in_control(snap_now):
            # On release, when the gizmo snaps back to the hand (a hint at "start" was seen
            # to get lost while the browser is busy with the drag).
            now = time.monotonic()
            if phase == "end" and now - tab.last_hint > HINT_EVERY_S:
                tab.last_hint = now
                notify(tab.client, "not in control", "Take control to move the hand.", "yellow", 8.0)
            return
        ok = send(
            session,
            tab,
            protocol.HandPose,
            quiet=phase == "update",
            position=tuple(float(v) for v in gizmo.position),
            wxyz=tuple(float(v) for v in gizmo.wxyz),
        )
        if ok:
            tab.last_ping = time.monotonic()


def follow_hand(tab: Tab, snap: Snapshot) -> None:
    """Move the gizmo to ``snap.hand`` unless it is being dragged (or is there already)."""
    if tab.gizmo is not None and not tab.dragging:
        if (
            np.abs(np.asarray(tab.gizmo.position) - snap.hand.position).max() > POSE_EPS
            or np.abs(np.asarray(tab.gizmo.wxyz) - snap.hand.wxyz).max() > POSE_EPS
        ):
            tab.gizmo.position = snap.hand.position
            tab.gizmo.wxyz = snap.hand.wxyz
