"""The browser console: a viser page on one ``server.Session``.

Wiring only (STYLE.md, lesson 9): snapshots in, batched viser updates out; operator input in,
``server.protocol`` messages to ``session.handle`` out. The page reads its session through
``webui.session_view.SessionView``.

Conventions (viser's and ours): world frame W, +z up, metres; quaternions (w, x, y, z);
every pose set on a scene node is the world pose of that node (nodes hang under the root).

What the page shows, and the module that owns each part
- the cell, the master and slave frames, the hand-master spring, the cue arrows, the scan's
  cloud and candidates and mode integral's plan (``webui.cell_view``), lit the "full" or the
  "fast" way and first seen from the operator's side (``webui.rendering``);
- the operator's hand as a transform gizmo, one per browser tab (``webui.hand``); while this tab
  holds control, dragging it sends ``HandPose`` and a ``Ping`` every 100 ms (this module's
  keep-alive thread) keeps the server's 200 ms watchdog fed;
- per tab, on the right: the "updates live" badge (``webui.heartbeat``), the status
  (``webui.status``) and the controls, the tuning folder among them (``webui.panel``,
  ``webui.tuning_folder``); on the left: the vibration meters, the plots of H and |f|
  (``webui.history``) and the camera arm's image (``webui.camera_view``). Every control acts
  through ``webui.commands.send``; a tab's state is a ``webui.tab.Tab``.

This module owns the page's lifecycle (``ConsoleUI.start`` / ``stop``), the tabs (connection,
the access token, authorisation, disconnection), the update and keep-alive threads, and the
page's health figures (``frame_stats``, ``page_stats``).

Updates from threads: the update thread, the keep-alive thread and viser's callback threads all
call viser directly; ``webui.loopsafe`` makes that safe (viser 1.1.1 woke its websocket senders
with an ``asyncio.Event`` set from the calling thread, and a sender could miss the wake-up and stop
sending to a tab for good: see that module for the mechanism). The update thread survives any
exception of a frame or of one tab; a tab whose update failed is sent everything afresh next frame.
When a tab stops getting updates, its own badge says so (``webui.heartbeat``).

Access token (``webui.gate``): when a token is set, a tab sees an empty scene and a modal asking
for it (or a trainee's token). Until then the tab gets no session client, no scene and no
controls: with a token, the cell is drawn per tab (client-scoped nodes) instead of once for all.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from server import protocol

from .camera_view import CameraFeed
from .cell_view import CellView
from .commands import notify, send
from .gate import TokenGate
from .geoms import drawings
from .hand import add_hand_gizmo
from .heartbeat import STALL_AFTER_S, scene_heartbeat_html
from .history import History
from .loopsafe import LoopSafety
from .panel import Panel, mode_names
from .rendering import Rendering, apply_rendering, check_page_settings, open_page_server, page_url
from .session_view import SessionDirectory, SessionView
from .tab import Tab
from .training_tab import TrainingDesk, TrainingFeed
from .tuning_folder import show_tuning

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = ["ConsoleUI"]

log = logging.getLogger(__name__)

PING_PERIOD_S = 0.1  # keep-alive period while a tab holds control (watchdog: 200 ms)
SLOW_PERIOD_S = 0.1  # status text, plots, the heartbeat badge: ~10 Hz


class ConsoleUI:
    """The viser page of one session (see the module docstring).

    ``session``: what the page reads of it is ``webui.session_view.SessionView`` (a
    ``server.session.Session`` is one). ``token``: if set, a tab must enter it before it sees or
    controls anything. ``rate_hz``: the update thread's frame rate, in [1, 120]; ``rendering``:
    the lighting each tab starts with, one of ``webui.rendering.RENDERINGS``; ``training``: the
    exercises, sign-in and scores of the Training tab (``server.training.Desk``; ``None``: no
    such tab); ``replay_url``: the replay page's address, linked from that tab. With both a token
    and a desk, the token dialog also takes a trainee's token: the tab is then signed in as that
    trainee. ``sessions``: the live sessions (``server.sessions.SessionManager``); with it, each
    tab has a Session dropdown and shows the session it picks (of the page's scene: the
    instructor any, a signed-in trainee the page's own and theirs), each drawn in the tab's own
    scene; without it, the page shows ``session`` only.
    """

    def __init__(
        self,
        session: SessionView,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        rate_hz: float = 30.0,
        rendering: Rendering = "full",
        training: TrainingDesk | None = None,
        replay_url: str | None = None,
        sessions: SessionDirectory | None = None,
    ) -> None:
        check_page_settings(rate_hz, rendering, token)
        self._rendering = rendering
        self._session = session
        self._directory = sessions
        self._per_tab_scene = token is not None or sessions is not None
        self._host = host
        self._port = port
        self._token = token
        self._period_s = 1.0 / rate_hz
        self._geoms = drawings(session.scene.mj_model)
        self._geom_object = {g: o.name for o in session.scene.objects for g in o.geom_ids}
        self._histories: dict[str, History] = {}  # per session id: the plotted signals
        self._cameras: dict[str, CameraFeed] = {}  # per session id: the camera arm's image
        self._training = TrainingFeed(training) if training is not None else None
        self._gate = TokenGate(token, training)
        self._panel = Panel(
            self._history_of,
            modes=mode_names(),
            object_names=tuple(o.name for o in session.scene.objects),
            rendering=rendering,
            views=self._views,
            rate_hz=self._rate_hz,
            training=self._training,
            replay_url=replay_url,
            sessions_of=self._sessions_of if sessions is not None else None,
            switch=self._switch if sessions is not None else None,
        )
        self._server: viser.ViserServer | None = None
        self._shared: CellView | None = None
        self._tabs: dict[int, Tab] = {}
        self._gone: set[int] = set()  # viser clients that disconnected (an authorisation may lag)
        self._pending: set[int] = set()  # viser clients being authorised
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._frame_s: deque[float] = deque(maxlen=600)  # compute time of the recent frames, s
        self._frame_t: deque[float] = deque(maxlen=120)  # when they started (monotonic), s
        self.frame_errors = 0  # frames (or tabs of a frame) whose update raised
        self._safety: LoopSafety | None = None
        self._scene_heartbeat: Any = None  # the shared scene's badge (no token)
        self._scene_heartbeats = 0

    # ----------------------------------------------------------------------- lifecycle

    @property
    def url(self) -> str:
        """The page's address, e.g. ``http://127.0.0.1:8080/``."""
        return page_url(self._server, self._host, self._port)

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def camera_frames(self) -> int:
        """Camera arm images rendered so far (``webui.camera_view.CameraFeed``), of every session."""
        return sum(c.frames for c in list(self._cameras.values()))

    def _history_of(self, session: SessionView) -> History:
        h = self._histories.get(session.id)
        if h is None:
            h = self._histories.setdefault(session.id, History(window_s=10.0))
        return h

    def _camera_of(self, session: SessionView) -> CameraFeed:
        c = self._cameras.get(session.id)
        if c is None:
            c = self._cameras.setdefault(session.id, CameraFeed(session.scene))
        return c

    # ----------------------------------------------------------------------- sessions

    def _visible(self, tab: Tab) -> list[SessionView]:
        """The sessions ``tab`` may show: of the page's scene; a trainee's own and the page's."""
        if self._directory is None:
            return [self._session]
        scene = self._session.scene.name
        op = tab.operator["id"] if tab.operator is not None else None
        out = [
            session
            for session in self._directory.live()
            if session.scene.name == scene and (op is None or session.owner == op or session.id == self._session.id)
        ]
        return sorted(out, key=lambda session: (session.id != self._session.id, session.id))

    def _sessions_of(self, tab: Tab) -> tuple[str, ...]:
        ids = [s.id for s in self._visible(tab)]
        if tab.session.id not in ids:
            ids.insert(0, tab.session.id)
        return tuple(ids)

    def _switch(self, tab: Tab, session_id: str) -> bool:
        """Move ``tab`` to the session ``session_id`` (one it may show): a client there, the old
        one released (its control with it), everything sent afresh."""
        session = next((s for s in self._visible(tab) if s.id == session_id), None)
        if session is None:
            notify(tab.client, "session", f"Session {session_id!r} is not one this tab may show.", "red", 5.0)
            return False
        try:
            cid = session.connect()
        except Exception as e:  # noqa: BLE001 - a closing or crashed session: say so, stay
            notify(tab.client, "session", f"Session {session_id!r}: {e}", "red", 5.0)
            return False
        with tab.lock:
            old, old_cid = tab.session, tab.cid
            tab.session, tab.cid = session, cid
            tab.holds_control = False
            tab.dragging = False
            tab.invalidate()
            show_tuning(tab.h.get("tune", {}), session.tuning)
        self._safe(lambda: old.disconnect(old_cid))
        notify(tab.client, "session", f"Showing session {session.id}", "blue", 3.0)
        return True

    def start(self) -> None:
        """Start the viser server, the 30 Hz update thread and the keep-alive thread."""
        if self._server is not None:
            return
        self._stop.clear()
        server, self._safety = open_page_server(
            self._host,
            self._port,
            "Haptic shared-control console",
            self._session.scene.mj_model,
            self._geoms,
            STALL_AFTER_S,
        )
        self._server = server
        snap = self._session.snapshot()
        if not self._per_tab_scene:
            with server.atomic():
                self._shared = CellView(server.scene, self._geoms, snap, self._geom_object, self._on_object_click)
            self._scene_heartbeat = server.gui.add_html(scene_heartbeat_html(0), order=-0.5)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        for target, name in ((self._update_loop, "webui-update"), (self._ping_loop, "webui-ping")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop the threads, release the session clients, stop the server."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        with self._lock:
            tabs = list(self._tabs.values())
            self._tabs.clear()
        for tab in tabs:
            self._safe(lambda tab=tab: tab.session.disconnect(tab.cid))
        if self._safety is not None:
            self._safety.stop()
            self._safety = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._shared = None
        self._scene_heartbeat = None
        for cam in list(self._cameras.values()):
            self._safe(cam.close)
        self._cameras.clear()

    def frame_stats(self) -> dict[str, float]:
        """Compute time of the recent update frames (up to 600): count, mean, p50, p95, p99, max
        in ms; and the update thread's frame rate over its last frames (frames/s)."""
        d = np.array(self._frame_s, dtype=np.float64)
        if not len(d):
            return {
                "frames": 0,
                "mean_ms": 0.0,
                "p50_ms": 0.0,
                "p95_ms": 0.0,
                "p99_ms": 0.0,
                "max_ms": 0.0,
                "rate_hz": 0.0,
            }
        p50, p95, p99 = np.percentile(d, [50, 95, 99]) * 1e3
        return {
            "frames": float(len(d)),
            "mean_ms": float(d.mean() * 1e3),
            "p50_ms": float(p50),
            "p95_ms": float(p95),
            "p99_ms": float(p99),
            "max_ms": float(d.max() * 1e3),
            "rate_hz": self._rate_hz(),
        }

    def page_stats(self) -> dict[str, Any]:
        """The page's health: badges sent, failed frames, and from ``webui.loopsafe``: buffers
        made loop-safe, lost wake-ups repaired, stall episodes and the clients stalled now."""
        safety = self._safety
        with self._lock:
            heartbeats = sum(t.heartbeats for t in self._tabs.values())
        return {
            "heartbeats": heartbeats,
            "scene_heartbeats": self._scene_heartbeats,
            "frame_errors": self.frame_errors,
            "buffers_made_safe": safety.installed if safety else 0,
            "lost_wakeups_repaired": safety.woken if safety else 0,
            "stall_episodes": safety.stalls if safety else 0,
            "stalled_clients": sorted(safety.stalled()) if safety else [],
        }

    def _rate_hz(self) -> float:
        t = list(self._frame_t)
        if len(t) < 2 or t[-1] <= t[0]:
            return 0.0
        return (len(t) - 1) / (t[-1] - t[0])

    def __enter__(self) -> ConsoleUI:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ----------------------------------------------------------------------- clients

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self._rendering != "full":  # "full" is viser's default: nothing to send
            apply_rendering(client, self._rendering)
        self._gate.on_connect(client, self._authorise)

    def _authorise(self, client: viser.ClientHandle, operator: dict[str, Any] | None = None) -> None:
        """Give the tab a session client, its scene (token mode), gizmo and panel; once.
        ``operator``: the trainee the tab signed in as with its token."""
        vid = client.client_id
        with self._lock:
            if vid in self._tabs or vid in self._pending or vid in self._gone or self._stop.is_set():
                return
            self._pending.add(vid)
        try:
            cid = self._session.connect()
            tab = Tab(client=client, cid=cid, session=self._session, operator=operator)
            snap = self._session.snapshot()
            with client.atomic():
                if self._per_tab_scene:
                    tab.view = CellView(client.scene, self._geoms, snap, self._geom_object, self._on_object_click)
                add_hand_gizmo(tab, snap)
                self._panel.build(tab)
            with self._lock:
                if vid in self._gone or self._stop.is_set():  # left while being set up
                    self._safe(lambda: self._session.disconnect(cid))
                    return
                self._tabs[vid] = tab
        finally:
            with self._lock:
                self._pending.discard(vid)
        self._panel.refresh_slow(tab, snap)

    def _on_object_click(self, event: Any, name: str) -> None:
        """A click on an object selects it as the target of mode fixed (seed 001 §4.3.1.2)."""
        client = getattr(event, "client", None)
        if client is None:
            return
        with self._lock:
            tab = self._tabs.get(client.client_id)
        if tab is None:
            return
        if send(tab.session, tab, protocol.SelectObject, object=name):
            notify(tab.client, "target", f"{name} selected (mode fixed points at it)", "blue", 3.0)
            if "target" in tab.h and name in tab.h["target"].options:
                tab.h["target"].value = name

    def _views(self, tab: Tab) -> list[CellView]:
        """The cell views a tab sees: its own (token mode) and the shared one (no token)."""
        return [v for v in (tab.view, self._shared) if v is not None]

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            tab = self._tabs.pop(client.client_id, None)
            self._gone.add(client.client_id)
        if tab is not None:
            self._safe(lambda: tab.session.disconnect(tab.cid))

    @staticmethod
    def _safe(fn: Any) -> None:
        try:
            fn()
        except Exception:  # noqa: BLE001 - teardown must go on
            log.exception("webui: ignored error during teardown")

    # ----------------------------------------------------------------------- frames

    def _update_loop(self) -> None:
        """The update thread: a frame every period. Nothing that a frame raises ends it (an
        error is logged once per kind every 10 s); only ``stop()`` does."""
        next_t = time.monotonic()
        last_slow = 0.0
        errors: dict[str, float] = {}  # "Type: message" -> when last logged
        while not self._stop.is_set():
            t_start = time.monotonic()
            t0 = time.perf_counter()
            slow = t_start - last_slow >= SLOW_PERIOD_S
            try:
                snap = self._session.snapshot()
                self._frame(snap, slow=slow, errors=errors)
            except BaseException as e:  # noqa: B036 - the page's only update thread: it must go on
                self.frame_errors += 1
                self._log_frame_error(errors, e, "webui: frame update failed")
                with self._lock:
                    tabs = list(self._tabs.values())
                for tab in tabs:
                    tab.invalidate()
                if self._shared is not None:
                    self._shared.invalidate()
            self._frame_s.append(time.perf_counter() - t0)
            self._frame_t.append(t_start)
            if slow:
                last_slow = t_start
            next_t += self._period_s
            delay = next_t - time.monotonic()
            if delay < -self._period_s:  # fell behind: do not try to catch up
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    @staticmethod
    def _log_frame_error(errors: dict[str, float], e: BaseException, what: str) -> None:
        key = f"{type(e).__name__}: {e}"
        now = time.monotonic()
        if now - errors.get(key, -1e9) > 10.0:
            errors[key] = now
            log.error(what, exc_info=e)

    def _frame(self, snap: Snapshot, *, slow: bool, errors: dict[str, float] | None = None) -> None:
        """One frame: the shared scene, then each session's tabs, each tab on its own (one tab's
        failure is logged, that tab is sent everything afresh next frame, and the other tabs are
        updated). ``snap`` is the page's own session's."""
        server = self._server
        if server is None:
            return
        with self._lock:
            tabs = list(self._tabs.values())
        groups: dict[str, tuple[SessionView, list[Tab]]] = {self._session.id: (self._session, [])}
        for tab in tabs:
            groups.setdefault(tab.session.id, (tab.session, []))[1].append(tab)
        instructor_looks = any(t.operator is None for t in tabs)  # the instructor's list only then
        live = server.get_clients()
        for sid, (session, group) in groups.items():
            s_snap = snap if session is self._session else session.snapshot()
            self._history_of(session).push(s_snap)
            if self._training is not None:
                self._training.see(s_snap, instructor_looks, sid)
            controller_tab = next((t for t in group if t.cid == s_snap.controller), None)
            hand = s_snap.hand.position
            if controller_tab is not None and controller_tab.dragging:
                hand = controller_tab.gizmo.position  # the live hand, ahead of the snapshot
            if self._shared is not None and session is self._session:
                with server.atomic():
                    self._shared.update(s_snap, hand)
                    if slow and self._scene_heartbeat is not None:
                        self._scene_heartbeats += 1
                        self._scene_heartbeat.content = scene_heartbeat_html(self._scene_heartbeats)
            image = self._camera_of(session).image(s_snap, bool(group))
            for tab in group:
                if tab.client.client_id not in live:  # closed, its disconnect callback not yet run
                    continue
                try:
                    if tab.session is not session:  # switched during this frame: next frame
                        continue
                    self._frame_tab(tab, s_snap, hand, image, slow=slow)
                except Exception as e:  # noqa: BLE001 - one tab must not stop the others
                    self.frame_errors += 1
                    self._log_frame_error(errors if errors is not None else {}, e, "webui: update of a tab failed")
                    tab.invalidate()

    def _frame_tab(self, tab: Tab, snap: Snapshot, hand: Any, image: Any, *, slow: bool) -> None:
        with tab.client.atomic():
            if tab.view is not None:
                tab.view.update(snap, hand)
            self._panel.refresh_fast(tab, snap)
            if slow:
                self._panel.refresh_slow(tab, snap)
            self._camera_of(tab.session).show(tab, snap, image)

    def _ping_loop(self) -> None:
        """The keep-alive thread: a ``Ping`` every PING_PERIOD_S from the tab in control (the
        session's 200 ms watchdog). Survives any exception, like the update thread."""
        errors: dict[str, float] = {}
        while not self._stop.wait(PING_PERIOD_S / 2):
            try:
                now = time.monotonic()
                with self._lock:
                    tabs = list(self._tabs.values())
                snaps: dict[str, Snapshot] = {}
                for tab in tabs:
                    session = tab.session
                    snap = snaps.get(session.id)
                    if snap is None:
                        snap = snaps[session.id] = session.snapshot()
                    if tab.in_control(snap) and now - tab.last_ping >= PING_PERIOD_S:
                        tab.last_ping = now
                        send(session, tab, protocol.Ping, quiet=True)
            except BaseException as e:  # noqa: B036 - the watchdog's feed must go on
                self._log_frame_error(errors, e, "webui: keep-alive failed")
