"""The replay page: a recorded trial redrawn from its record, beside the live console.

A viser page of its own (its own port: the live page's scene is shared by its tabs, and a tab
that replays must not move the others' cell). ``ReplayUI`` serves it; ``teleop-console serve``
starts one beside the console page and the console's Training tab links to it. Each browser tab
replays its own trial, in client-scoped scene nodes:

- pick a trial (the newest ended ones; a tab signed in as a trainee sees only theirs), *Open*
  (a tab opens with the newest one, paused at its start);
- *Play* / *Pause*, the time slider to scrub, the speed (0.25× to 4×), *Jump to* an event
  (grasps, releases, lifts, objects in the bin, collisions, cue peaks: ``server.replay``) or an
  instructor's annotation;
- the arms, the objects, the hand, the handle, the cue arrows and the spring (``webui.cell_view``,
  the live page's drawing), the vibration meters and the plots of H and |f| over the 10 s before
  the play head, all from the record;
- optionally a reference trial of the same exercise as a translucent ghost of the gripper arm,
  at the same time from its start.

The update thread draws every playing tab at ``rate_hz``; nothing it raises ends it (as the
console's). Reading a record runs in viser's callback thread of the tab that asked.
"""

from __future__ import annotations

import html
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser
import viser.uplot

from server.replay import Replay

from .cell_view import CellView
from .commands import notify
from .gate import TokenGate
from .geoms import GeomDrawing, drawings
from .loopsafe import LoopSafety
from .panel import PANEL_WIDTH_PX, add_cue_widgets, vib_html
from .rendering import Rendering, apply_rendering, check_page_settings, open_page_server, page_url

if TYPE_CHECKING:
    import scenes
    from server.snapshot import Snapshot

__all__ = ["SPEEDS", "ReplayDesk", "ReplayUI"]

log = logging.getLogger(__name__)

SPEEDS = ("0.25×", "0.5×", "1×", "2×", "4×")
PLOT_WINDOW_S = 10.0
SLOW_PERIOD_S = 0.1  # the status, the plots and the slider follow the play head at ~10 Hz
GHOST_OPACITY = 0.3
NONE = "—"
REPLAY_STALL_AFTER_S = 5.0  # webui.loopsafe: a tab unserved this long counts as stalled (no badge here)


class ReplayDesk(Protocol):
    """What the replay page reads of the store (``server.training.Desk`` documents each member)."""

    def trials(self, operator_id: str | None = None, limit: int = 50) -> list[dict[str, Any]]: ...

    def references(self, exercise: str) -> list[dict[str, Any]]: ...

    def record_path(self, trial_id: str) -> Path: ...

    def annotations(self, trial_id: str) -> list[dict[str, Any]]: ...

    def sign_in(self, token: str) -> dict[str, Any] | None: ...


def trial_label(t: dict[str, Any]) -> str:
    """A trial as the picker lists it: start, exercise or task, operator, end reason, id."""
    started = str(t.get("started") or "")[:19].replace("T", " ")
    what = t.get("exercise") or f"task {t.get('task')}"
    who = t.get("operator") or "no operator"
    return f"{started} · {what} · {who} · {t.get('end_reason') or t.get('status')} · {t['id'][-8:]}"


class GhostView:
    """The gripper arm of a reference trial, translucent, in one tab's scene."""

    def __init__(self, scene: viser.SceneApi, geoms: list[GeomDrawing], snap: Snapshot, arm_geoms: set[int]) -> None:
        self._nodes: list[tuple[int, Any]] = []
        for d in geoms:
            if d.geom_id not in arm_geoms:
                continue
            node = scene.add_mesh_simple(
                f"/ghost/{d.geom_id}",
                vertices=d.vertices,
                faces=d.faces,
                color=(120, 200, 255),
                opacity=GHOST_OPACITY,
                flat_shading=d.flat_shading,
                cast_shadow=False,
                position=snap.geom_xpos[d.geom_id],
                wxyz=snap.geom_wxyz[d.geom_id],
            )
            self._nodes.append((d.geom_id, node))

    def update(self, snap: Snapshot) -> None:
        for g, node in self._nodes:
            node.position = snap.geom_xpos[g]
            node.wxyz = snap.geom_wxyz[g]

    def remove(self) -> None:
        for _, node in self._nodes:
            node.remove()
        self._nodes = []


@dataclass
class ReplayTab:
    """One browser tab of the replay page: its trial, play head and widgets (under ``lock``)."""

    client: viser.ClientHandle
    operator: dict[str, Any] | None
    h: dict[str, Any] = field(default_factory=dict)
    replay: Replay | None = None
    view: CellView | None = None
    hand: Any = None
    ghost: GhostView | None = None
    ghost_replay: Replay | None = None
    t: float = 0.0
    playing: bool = False
    speed: float = 1.0
    drawn_t: float = -1.0
    last_slow: float = 0.0
    slow_key: tuple[float, bool, float] | None = None  # the (t, playing, speed) the status last showed
    frames: int = 0  # snapshots drawn (bench/bench_replay.py counts them while it plays)
    open_ms: float = 0.0  # how long the last Open took, from the record to the first drawn frame
    trials: dict[str, str] = field(default_factory=dict)  # label -> trial id
    jumps: dict[str, float] = field(default_factory=dict)  # label -> t
    refs: dict[str, str] = field(default_factory=dict)  # label -> reference trial id
    lock: threading.RLock = field(default_factory=threading.RLock)


class ReplayUI:
    """The replay page (module docstring) on ``host:port``, over ``desk`` and one ``scene``."""

    def __init__(
        self,
        desk: ReplayDesk,
        scene: scenes.Scene,
        *,
        host: str = "127.0.0.1",
        port: int = 8081,
        token: str | None = None,
        rate_hz: float = 30.0,
        rendering: Rendering = "fast",
    ) -> None:
        check_page_settings(rate_hz, rendering, token)
        self.desk = desk
        self.scene = scene
        self._host, self._port, self._rendering = host, port, rendering
        self._period_s = 1.0 / rate_hz
        self._gate = TokenGate(token, desk)
        self._geoms = drawings(scene.mj_model)
        self._geom_object = {g: o.name for o in scene.objects for g in o.geom_ids}
        prefix = scene.gripper_arm.prefix
        m = scene.mj_model
        self._arm_geoms = {g for g in range(m.ngeom) if str(m.body(int(m.geom_bodyid[g])).name).startswith(prefix)}
        self._server: viser.ViserServer | None = None
        self._safety: LoopSafety | None = None
        self._tabs: dict[int, ReplayTab] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frame_errors = 0

    @property
    def url(self) -> str:
        return page_url(self._server, self._host, self._port)

    def start(self) -> None:
        if self._server is not None:
            return
        self._stop.clear()
        server, self._safety = open_page_server(
            self._host, self._port, "Trial replay", self.scene.mj_model, self._geoms, REPLAY_STALL_AFTER_S
        )
        self._server = server
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._update_loop, name="webui-replay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._safety is not None:
            self._safety.stop()
            self._safety = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        with self._lock:
            self._tabs.clear()

    # ----------------------------------------------------------------------- tabs
    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self._rendering != "full":
            apply_rendering(client, self._rendering)
        self._gate.on_connect(client, self._admit)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._tabs.pop(client.client_id, None)

    def _admit(self, client: viser.ClientHandle, operator: dict[str, Any] | None) -> None:
        tab = ReplayTab(client=client, operator=operator)
        with client.atomic():
            self._build(tab)
        with self._lock:
            self._tabs[client.client_id] = tab
        with tab.lock:
            self._refresh_trials(tab)
            if tab.trials:  # the newest trial, paused at its start: the scene is there at once
                self._open(tab, next(iter(tab.trials.values())))

    def _build(self, tab: ReplayTab) -> None:
        gui, h = tab.client.gui, tab.h
        h["status"] = gui.add_html(self._status_html(tab), order=0)
        with gui.add_folder("Trial", order=1):
            h["trial"] = gui.add_dropdown("Trial", (NONE,), initial_value=NONE)
            h["open"] = gui.add_button("Open", icon=viser.Icon.FOLDER_OPEN)
            h["refresh"] = gui.add_button("Refresh the list", icon=viser.Icon.REFRESH)
        with gui.add_folder("Play", order=2):
            h["play"] = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            h["time"] = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True)
            h["speed"] = gui.add_dropdown("Speed", SPEEDS, initial_value="1×")
            h["jump"] = gui.add_dropdown("Jump to", (NONE,), initial_value=NONE, disabled=True)
        with gui.add_folder("Reference ghost", order=3):
            h["ghost"] = gui.add_dropdown("Reference", (NONE,), initial_value=NONE, disabled=True)
        with gui.add_folder("Annotations", order=4):
            h["notes"] = gui.add_html("<div class='replay-notes' style='font-size:0.85em;color:#666'>—</div>")
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH_PX)
        cues = gui.add_panel()
        with cues.add_tab("Cues", icon=viser.Icon.ACTIVITY):
            title = f"Plots ({PLOT_WINDOW_S:g} s before the play head)"
            add_cue_widgets(gui, h, title, np.array([-PLOT_WINDOW_S, 0.0]), x_label="t (s)")
        cues.dock_left()
        cues.set_width(PANEL_WIDTH_PX)

        def guard(fn: Callable[[], None]) -> Callable[[Any], None]:
            def run(event: Any) -> None:
                if event.client is None:
                    return
                try:
                    with tab.lock:
                        fn()
                except Exception as e:  # noqa: BLE001 - a bad record must not kill the tab's page
                    log.exception("webui: replay action failed")
                    notify(tab.client, "replay", f"{type(e).__name__}: {e}")

            return run

        h["refresh"].on_click(guard(lambda: self._refresh_trials(tab)))
        h["open"].on_click(guard(lambda: self._open(tab, tab.trials.get(str(h["trial"].value)))))
        h["play"].on_click(guard(lambda: self._toggle(tab)))
        h["time"].on_update(guard(lambda: self._seek(tab, float(h["time"].value))))
        h["speed"].on_update(guard(lambda: setattr(tab, "speed", float(str(h["speed"].value).rstrip("×")))))
        h["jump"].on_update(guard(lambda: self._jump(tab)))
        h["ghost"].on_update(guard(lambda: self._set_ghost(tab, tab.refs.get(str(h["ghost"].value)))))

    # ----------------------------------------------------------------------- actions
    def _refresh_trials(self, tab: ReplayTab) -> None:
        op = tab.operator["id"] if tab.operator is not None else None
        rows = self.desk.trials(op)
        tab.trials = {trial_label(r): r["id"] for r in rows}
        options = tuple(tab.trials) or (NONE,)
        tab.h["trial"].options = options
        tab.h["trial"].value = options[0]

    def _open(self, tab: ReplayTab, trial_id: str | None) -> None:
        if trial_id is None:
            notify(tab.client, "replay", "No trial chosen")
            return
        if tab.operator is not None and trial_id not in tab.trials.values():
            notify(tab.client, "forbidden", "That trial is not yours")
            return
        t0 = time.perf_counter()
        replay = Replay(self.desk.record_path(trial_id), self.scene)
        if replay.meta.get("scene") not in (None, self.scene.name):
            notify(
                tab.client, "replay", f"trial recorded in scene {replay.meta.get('scene')!r}, not {self.scene.name!r}"
            )
            return
        snap = replay.snapshot_at(0.0)
        scene = tab.client.scene
        with tab.client.atomic():
            if tab.view is None:
                tab.view = CellView(scene, self._geoms, snap, self._geom_object)
                tab.hand = scene.add_frame("/replay/hand", axes_length=0.06, axes_radius=0.004)
            self._set_ghost(tab, None)
            tab.replay, tab.t, tab.playing, tab.drawn_t = replay, 0.0, False, -1.0
            h = tab.h
            h["time"].max = max(replay.duration_s, 0.01)
            h["time"].value = 0.0
            h["time"].disabled = False
            h["play"].disabled = False
            h["play"].label = "Play"
            notes = self.desk.annotations(trial_id)
            tab.jumps = {f"{e.t:6.2f} s · {e.label}": e.t for e in replay.events}
            tab.jumps.update({f"{n['t']:6.2f} s · note: {n['text'][:40]}": float(n["t"]) for n in notes})
            tab.jumps = dict(sorted(tab.jumps.items(), key=lambda kv: kv[1]))
            h["jump"].options = (NONE, *tab.jumps)
            h["jump"].value = NONE
            h["jump"].disabled = not tab.jumps
            h["notes"].content = _notes_html(notes)
            ex = replay.meta.get("exercise")
            refs = [r for r in self.desk.references(str(ex)) if r["id"] != trial_id] if ex else []
            tab.refs = {trial_label(r): r["id"] for r in refs}
            h["ghost"].options = (NONE, *tab.refs)
            h["ghost"].value = NONE
            h["ghost"].disabled = not tab.refs
        self._draw(tab, force=True)
        tab.open_ms = (time.perf_counter() - t0) * 1e3
        log.info("webui: replay of %s ready in %.0f ms", trial_id, tab.open_ms)

    def _toggle(self, tab: ReplayTab) -> None:
        if tab.replay is None:
            return
        if not tab.playing and tab.t >= tab.replay.duration_s:
            tab.t = 0.0  # play again from the start
        tab.playing = not tab.playing
        tab.h["play"].label = "Pause" if tab.playing else "Play"

    def _seek(self, tab: ReplayTab, t: float) -> None:
        if tab.replay is not None:
            tab.t = min(max(t, 0.0), tab.replay.duration_s)

    def _jump(self, tab: ReplayTab) -> None:
        t = tab.jumps.get(str(tab.h["jump"].value))
        if t is not None:
            self._seek(tab, max(0.0, t - 0.5))  # half a second before: see it coming
            tab.h["time"].value = round(tab.t, 2)

    def _set_ghost(self, tab: ReplayTab, trial_id: str | None) -> None:
        if tab.ghost is not None:
            tab.ghost.remove()
            tab.ghost, tab.ghost_replay = None, None
        if trial_id is None:
            return
        ghost = Replay(self.desk.record_path(trial_id), self.scene)
        tab.ghost_replay = ghost
        tab.ghost = GhostView(tab.client.scene, self._geoms, ghost.snapshot_at(tab.t), self._arm_geoms)
        tab.drawn_t = -1.0

    # ----------------------------------------------------------------------- frames
    def _update_loop(self) -> None:
        """A frame every period (deadlines, as the console's: a slow frame does not slow the next)."""
        last = next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self._period_s
            delay = next_t - time.monotonic()
            if delay < -self._period_s:  # fell behind: do not try to catch up
                next_t, delay = time.monotonic(), 0.0
            if self._stop.wait(max(0.0, delay)):
                break
            now = time.monotonic()
            dt, last = now - last, now
            with self._lock:
                tabs = list(self._tabs.values())
            for tab in tabs:
                try:
                    with tab.lock:
                        if tab.replay is not None and tab.playing:
                            tab.t = min(tab.t + dt * tab.speed, tab.replay.duration_s)
                            if tab.t >= tab.replay.duration_s:
                                tab.playing = False
                                tab.h["play"].label = "Play"
                        self._draw(tab)
                except Exception:  # noqa: BLE001 - one tab must not stop the others
                    self.frame_errors += 1
                    log.exception("webui: replay frame failed")

    def _draw(self, tab: ReplayTab, force: bool = False) -> None:
        replay = tab.replay
        if replay is None or tab.view is None:
            return
        now = time.monotonic()
        key = (tab.t, tab.playing, tab.speed)
        slow = force or (now - tab.last_slow >= SLOW_PERIOD_S and key != tab.slow_key)
        if tab.t == tab.drawn_t and not slow:
            return  # paused: nothing is re-sent
        snap = replay.snapshot_at(tab.t)
        with tab.client.atomic():
            if tab.t != tab.drawn_t:
                tab.view.update(snap, snap.hand.position)
                tab.hand.position = snap.hand.position
                tab.hand.wxyz = snap.hand.wxyz
                for i, x in enumerate(np.clip(snap.vibration, 0.0, 1.0)):
                    tab.h["vib"][i].value = float(round(100.0 * x, 1))
                    tab.h["vib_label"][i].content = vib_html(i, float(x))
                if tab.ghost is not None and tab.ghost_replay is not None:
                    tab.ghost.update(tab.ghost_replay.snapshot_at(tab.t))
                tab.drawn_t = tab.t
                tab.frames += 1
            if slow:
                tab.last_slow, tab.slow_key = now, key
                tab.h["status"].content = self._status_html(tab, snap)
                s = replay.series(tab.t - PLOT_WINDOW_S, tab.t, ("H", "|tau|", "|tau_c|", "|tau_g|"), 150)
                tab.h["plot_H"].data = (s["t"], np.nan_to_num(s["H"]))
                tab.h["plot_f"].data = (s["t"], s["|tau|"], s["|tau_c|"], np.nan_to_num(s["|tau_g|"]))
                if tab.playing:
                    tab.h["time"].value = round(tab.t, 2)

    def _status_html(self, tab: ReplayTab, snap: Snapshot | None = None) -> str:
        r = tab.replay
        who = f" · signed in as <b>{html.escape(tab.operator['name'])}</b>" if tab.operator else ""
        if r is None or snap is None:
            return f"<div class='replay-status' style='font-size:0.9em'>No trial open: pick one, then Open{who}</div>"
        state = "playing" if tab.playing else "paused"
        m = r.meta
        return (
            f"<div class='replay-status' style='font-size:0.9em'>"
            f"<b>{html.escape(str(m.get('exercise') or 'task ' + str(m.get('task'))))}</b> · "
            f"{html.escape(str(m.get('operator') or 'no operator'))}<br>"
            f"<span class='replay-time'>t = {tab.t:.2f}</span> / {r.duration_s:.2f} s · {state} · "
            f"{tab.speed:g}× · mode {html.escape(snap.mode)}{who}</div>"
        )


def _notes_html(notes: list[dict[str, Any]]) -> str:
    if not notes:
        return "<div class='replay-notes' style='font-size:0.85em;color:#666'>No annotations.</div>"
    rows = "".join(f"<li><b>{n['t']:.1f} s</b> {html.escape(n['text'])}</li>" for n in notes)
    return (
        f"<div class='replay-notes' style='font-size:0.85em'><ul style='padding-left:1.2em;margin:0'>{rows}</ul></div>"
    )
