"""Each tab's panels: the status and controls on the right, the cues on the left.

Owns the widgets of one tab's panels, their callbacks and their refreshes from a snapshot. On
the right: the heartbeat badge (``webui.heartbeat``), the status table (``webui.status``) and the
controls (take / release control, clutch, mode, e-stop, gripper, scene reset, trial, rescan,
re-plan, target object, what the view shows, lighting, the tuning folder of
``webui.tuning_folder``); on the left: the four bracelet vibration meters and plots of H and of
|f|, |f_c|, |f_g| over the last 10 s, the camera arm's image (``webui.camera_view``) and, with a
training desk, the Training tab (``webui.training_tab``). Controls
that the session accepts only from the controlling client are disabled in the other tabs; the
e-stop is always enabled (anyone may engage it). Every control acts through
``webui.commands.send``: a refused command shows the session's error code and message as a
transient notification. GUI events with ``client`` None come from programmatic sets and are
ignored. Refreshes run under ``Tab.lock`` (update thread vs callbacks): the meters and the
gizmo every frame, the rest at ~10 Hz, the heartbeat badge last.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import KW_ONLY, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.uplot

from server import protocol

from .camera_view import add_camera_widgets
from .cell_view import CellView
from .coaching import add_coaching_widgets, refresh_coaching, send_substate
from .commands import send
from .demonstrations import add_demonstration_widgets, choose_dataset, mode_fields, refresh_demonstrations
from .demonstrations import toggle as toggle_demonstration
from .hand import follow_hand
from .heartbeat import HEARTBEAT_STYLE_HTML, heartbeat_html
from .history import History, cycle_grid
from .rendering import Rendering, apply_rendering
from .session_view import SessionView
from .status import status_html
from .tab import Tab
from .training_tab import TrainingFeed, build_training_tab, refresh_training
from .tuning_folder import build_tuning_folder

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = ["PANEL_WIDTH_PX", "PLOT_SCALES", "Panel", "add_cue_widgets", "mode_names", "vib_html"]

PANEL_WIDTH_PX = 340
MODE_USER_HOLD_S = 1.0  # the mode dropdown does not follow the snapshot this long after the operator set it

# Plot scales, set once (viser 1.1's plot keeps its x window relative to the data's x span, and
# under a starved browser a changing span or changed options make it drift; so the x data is a
# fixed grid of ages, see History.resampled). y: at least [0, 1], growing with the data.
PLOT_SCALES: dict[str, Any] = {
    "x": viser.uplot.Scale(time=False, auto=True),
    "y": viser.uplot.Scale(
        auto=True,
        range={"min": {"pad": 0.1, "soft": 0.0, "mode": 2}, "max": {"pad": 0.1, "soft": 1.0, "mode": 2}},
    ),
}


def mode_names() -> tuple[str, ...]:
    """The session modes offered in the mode dropdown (``server.modes.MODE_NAMES``)."""
    try:
        from server.modes import MODE_NAMES
    except ImportError:
        return ("teleop",)
    return tuple(MODE_NAMES) or ("teleop",)


def add_cue_widgets(
    gui: viser.GuiApi,
    h: dict[str, Any],
    plots_title: str,
    x: np.ndarray,
    x_label: str = "t − now (s)",
    *,
    learned: bool = False,
) -> None:
    """The four bracelet meters (``h["vib"]``, ``h["vib_label"]``) and the plots of H and of |f|,
    |f_c|, |f_g| (``h["plot_H"]``, ``h["plot_f"]``, x data ``x`` at first), in the folder being added
    to: the live page's cues and the replay page's; with ``learned``, mode learned's plot of
    |τ_learn| and the stiffness acting (``h["plot_learn"]``) and mode coaching's of the path-frame
    stiffnesses and of ν and ζ (``h["plot_coach_k"]``, ``h["plot_coach_nu"]``)."""
    with gui.add_folder("Vibration", order=1):
        h["vib_label"], h["vib"] = [], []
        for i in range(4):
            h["vib_label"].append(gui.add_html(vib_html(i, 0.0)))
            h["vib"].append(gui.add_progress_bar(0.0, color="teal"))

    def plot(title: str, series: tuple[tuple[str, str], ...], over: Any = None, over_label: str = "") -> Any:
        """A plot over ``x`` (or ``over``, labelled ``over_label``) of ``series`` (label, colour), all 0 at first."""
        xs = x if over is None else over
        z = np.zeros(len(xs))
        return gui.add_uplot(
            (xs, *(z for _ in series)),
            (
                viser.uplot.Series(label=x_label if over is None else over_label),
                *(viser.uplot.Series(label=label, stroke=stroke, width=2) for label, stroke in series),
            ),
            title=title,
            scales=PLOT_SCALES,
            legend=viser.uplot.Legend(show=True),
            aspect=2.2,
        )

    with gui.add_folder(plots_title, order=2):
        h["plot_H"] = plot("Constraint cost H", (("H", "#c0392b"),))
        h["plot_f"] = plot(
            "Feedback force |τ| (force part)",
            (("|f| total (N)", "#1e8cff"), ("|f_c| cue (N)", "#ff8c00"), ("|f_g| guidance (N)", "#28c85a")),
        )
        if learned:
            h["plot_learn"] = plot(
                "Mode learned: cue and stiffness", (("|τ_learn| (N)", "#aa3cdc"), ("K_p (100 N/m)", "#e62828"))
            )
            h["plot_coach_k"] = plot(
                "Coaching over the cycle: stiffness, path frame (eq. 24)",
                (("k_⊥n (100 N/m)", "#e62828"), ("k_⊥b (100 N/m)", "#28a0e6"), ("k_∥ (100 N/m)", "#8c8c8c")),
                cycle_grid(),
                "t'/τ",
            )
            h["plot_coach_nu"] = plot(
                "Coaching over the cycle: ν (eq. 27), ζ (eq. 30)",
                (("ν speed scale", "#1e8cff"), ("ζ learning factor", "#ff8c00")),
                cycle_grid(),
                "t'/τ",
            )


def vib_html(i: int, x: float) -> str:
    """The label of bracelet motor ``i`` (0-based) at level ``x`` (0..1)."""
    return (
        f"<div class='vib-label' style='font-size:0.8em;display:flex;justify-content:space-between;"
        f"margin:0 6px -4px 6px'><span>bracelet motor {i + 1}</span><b>{x:.2f}</b></div>"
    )


@dataclass(frozen=True, eq=False)
class Panel:
    """Builds and refreshes the panels of every tab of a page; each tab acts on ``tab.session``.

    ``history_of(session)``: a session's plotted signals (cleared when a tab resets the scene);
    ``sessions_of(tab)``: the ids of the sessions the tab may pick in its Session dropdown
    (``None``: no dropdown, the page shows one session) and ``switch(tab, session_id)`` moves the
    tab to one (returns whether it did); ``modes``: the mode
    dropdown's choices; ``object_names``: the target dropdown's; ``rendering``: the lighting a
    tab starts with (``webui.rendering.RENDERINGS``); ``views(tab)``: the cell views whose
    show-flags the tab's checkboxes set; ``rate_hz()``: the update thread's frame rate (shown in
    the heartbeat badge); ``training``: the page's score feed (``webui.training_tab``), whose
    desk the Training tab reads (``None``: no Training tab).
    """

    history_of: Callable[[SessionView], History]
    _: KW_ONLY
    modes: tuple[str, ...]
    object_names: tuple[str, ...]
    rendering: Rendering
    views: Callable[[Tab], list[CellView]]
    rate_hz: Callable[[], float]
    training: TrainingFeed | None = None
    replay_url: str | None = None
    sessions_of: Callable[[Tab], tuple[str, ...]] | None = None
    switch: Callable[[Tab, str], bool] | None = None

    def _send(self, tab: Tab, cls: type[protocol.ClientModel], **fields: Any) -> bool:
        return send(tab.session, tab, cls, **fields)

    def build(self, tab: Tab) -> None:
        """Add the tab's panels and their callbacks (``tab.h``: name -> widget handle)."""
        gui = tab.client.gui
        h = tab.h
        gui.add_html(HEARTBEAT_STYLE_HTML, order=-2)
        h["heartbeat"] = gui.add_html(heartbeat_html(0, 0.0), order=-1)
        h["status"] = gui.add_html("<div>connecting…</div>", order=0)

        with gui.add_folder("Control", order=1):
            if self.sessions_of is not None:
                ids = self.sessions_of(tab)
                h["session"] = gui.add_dropdown(
                    "Session",
                    ids or (tab.session.id,),
                    initial_value=tab.session.id,
                    hint="The session this tab shows and controls (a trainee's own, or any for the instructor).",
                )
                tab.flags["sessions"] = ids
            h["take"] = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB)
            h["release"] = gui.add_button("Release control", icon=viser.Icon.HAND_OFF)
            h["clutch"] = gui.add_checkbox(
                "Clutch", False, hint="Engaged: the hand is decoupled, the slave holds still."
            )
            h["mode"] = gui.add_dropdown("Mode", self.modes, initial_value=self.modes[0])
            h["estop"] = gui.add_button(
                "EMERGENCY STOP",
                color="red",
                icon=viser.Icon.ALERT_OCTAGON,
                hint="Toggle the emergency stop.",
            )

        with gui.add_folder("Gripper", order=2):
            h["open"] = gui.add_button("Open gripper", icon=viser.Icon.ARROWS_HORIZONTAL)
            h["close"] = gui.add_button("Close gripper", icon=viser.Icon.ARROWS_MINIMIZE)
            h["width"] = gui.add_slider("Width (m)", min=0.0, max=0.10, step=0.001, initial_value=0.08)

        with gui.add_folder("Scene & trial", order=3):
            h["reset"] = gui.add_button("Reset scene", icon=viser.Icon.REFRESH)
            h["task"] = gui.add_dropdown("Trial task", ("cube", "all"), initial_value="cube")
            h["trial_start"] = gui.add_button("Start trial", icon=viser.Icon.PLAYER_PLAY)
            h["trial_stop"] = gui.add_button("Stop trial", icon=viser.Icon.PLAYER_STOP)

        with gui.add_folder("Grasps & guidance", order=4):
            h["scan"] = gui.add_button("Rescan the cell", icon=viser.Icon.SCAN)
            h["replan"] = gui.add_button(
                "Re-plan (integral)", icon=viser.Icon.ROUTE, hint="Mode integral: a new plan from the gripper's pose."
            )
            h["target"] = gui.add_dropdown(
                "Target object",
                ("—", *self.object_names),
                initial_value="—",
                hint="The object mode fixed points the approach axis at (or click the object).",
            )
            h["show_guidance"] = gui.add_checkbox(
                "Show guidance",
                True,
                hint="The τ_g arrow and the red guiding candidate (off: as in the paper's study).",
            )
            h["show_grasps"] = gui.add_checkbox("Show candidates", True)
            h["show_cloud"] = gui.add_checkbox("Show point cloud", True)

        with gui.add_folder("Demonstrations (learned)", order=4.2, expand_by_default=False):
            add_demonstration_widgets(gui, h)

        with gui.add_folder("Coaching (seed 004)", order=4.3, expand_by_default=False):
            add_coaching_widgets(gui, h)

        with gui.add_folder("View", order=4.5, expand_by_default=False):
            h["fast_render"] = gui.add_checkbox(
                "Fast rendering",
                self.rendering == "fast",
                hint="No shadows and no environment lighting: for a browser without a GPU "
                "(software WebGL), where it draws several times more frames a second.",
            )

        with gui.add_folder("Tuning", order=5, expand_by_default=False):
            h["tune"] = build_tuning_folder(
                gui, tab.session.tuning, lambda params: self._send(tab, protocol.Tune, params=params)
            )

        # The cues (meters, plots) in their own panel on the left, the controls on the right.
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH_PX)
        cues = gui.add_panel()
        h["cues_panel"] = cues
        with cues.add_tab("Cues", icon=viser.Icon.ACTIVITY):
            window_s = self.history_of(tab.session).window_s
            add_cue_widgets(gui, h, "Plots (last 10 s)", np.linspace(-window_s, 0.0, 2), learned=True)
        with cues.add_tab("Camera", icon=viser.Icon.CAMERA):
            add_camera_widgets(gui, h)
        if self.training is not None:
            with cues.add_tab("Training", icon=viser.Icon.SCHOOL):
                build_training_tab(
                    gui,
                    tab,
                    self.training.desk,
                    lambda cls, **f: self._send(tab, cls, **f),
                    self.replay_url,
                    lambda: tab.session.snapshot(),
                )
        cues.dock_left()
        cues.set_width(PANEL_WIDTH_PX)

        # Callbacks: GUI events with ``client`` None come from programmatic sets: ignore them.
        @h["take"].on_click
        def _(event: Any) -> None:
            if self._send(tab, protocol.TakeControl):
                tab.holds_control = True
                tab.took_control_at = time.monotonic()
                tab.last_ping = 0.0
                snap = tab.session.snapshot()
                tab.gizmo.position = snap.hand.position  # start from where the hand is
                tab.gizmo.wxyz = snap.hand.wxyz
                self.refresh_slow(tab, snap)

        @h["release"].on_click
        def _(event: Any) -> None:
            tab.holds_control = False
            self._send(tab, protocol.ReleaseControl)
            self.refresh_slow(tab, tab.session.snapshot())

        @h["clutch"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            self._send(tab, protocol.Clutch, engaged=bool(h["clutch"].value))

        @h["mode"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            tab.mode_user_set_at = time.monotonic()
            self._send(tab, protocol.Mode, **mode_fields(tab, str(h["mode"].value)))

        @h["dataset"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            choose_dataset(tab, str(h["dataset"].value))

        @h["estop"].on_click
        def _(event: Any) -> None:
            engaged = not bool(tab.session.snapshot().estop)
            self._send(tab, protocol.EStop, engaged=engaged)

        @h["open"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.Gripper, command="open")

        @h["close"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.Gripper, command="close")

        @h["width"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            self._send(tab, protocol.Gripper, width_m=float(h["width"].value))

        @h["reset"].on_click
        def _(event: Any) -> None:
            if self._send(tab, protocol.Reset):
                self.history_of(tab.session).clear()

        @h["trial_start"].on_click
        def _(event: Any) -> None:
            op = tab.operator["id"] if tab.operator is not None else None  # the signed-in trainee's
            self._send(tab, protocol.TrialStart, task=str(h["task"].value), operator=op)

        @h["trial_stop"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.TrialStop)

        @h["demo"].on_click
        def _(event: Any) -> None:
            with tab.lock:
                op = tab.operator["id"] if tab.operator is not None else None
                toggle_demonstration(tab, str(h["task"].value), op)

        @h["taught"].on_click
        def _(event: Any) -> None:
            with tab.lock:
                op = tab.operator["id"] if tab.operator is not None else None
                toggle_demonstration(tab, str(h["task"].value), op, button="taught")

        @h["coach_substate"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            with tab.lock:
                send_substate(tab, str(h["coach_substate"].value))

        @h["scan"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.Scan)

        @h["replan"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.PlanReset)

        @h["target"].on_update
        def _(event: Any) -> None:
            if event.client is None or h["target"].value == "—":
                return
            self._send(tab, protocol.SelectObject, object=str(h["target"].value))

        def on_session(event: Any) -> None:
            picked = str(h["session"].value)
            if event.client is None or self.switch is None or picked == tab.session.id:
                return
            if not self.switch(tab, picked):
                h["session"].value = tab.session.id

        if "session" in h:
            h["session"].on_update(on_session)

        @h["fast_render"].on_update
        def _(event: Any) -> None:
            if event.client is not None:
                apply_rendering(tab.client, "fast" if h["fast_render"].value else "full")

        for key, attr in (
            ("show_guidance", "show_guidance"),
            ("show_grasps", "show_grasps"),
            ("show_cloud", "show_cloud"),
        ):

            def toggle(event: Any, key: str = key, attr: str = attr) -> None:
                if event.client is None:
                    return
                for view in self.views(tab):
                    setattr(view, attr, bool(h[key].value))

            h[key].on_update(toggle)

    # ----------------------------------------------------------------------- per-frame updates

    def refresh_fast(self, tab: Tab, snap: Snapshot) -> None:
        """Gizmo follow and vibration meters (every frame)."""
        with tab.lock:
            self._refresh_fast_locked(tab, snap)

    def _refresh_fast_locked(self, tab: Tab, snap: Snapshot) -> None:
        follow_hand(tab, snap)
        vib = np.clip(np.asarray(snap.vibration, dtype=np.float64), 0.0, 1.0)
        if np.abs(vib - tab.last_vib).max() >= 0.01:
            for i, x in enumerate(vib):
                if abs(x - tab.last_vib[i]) >= 0.01:
                    tab.h["vib"][i].value = float(round(100.0 * x, 1))
                    tab.h["vib_label"][i].content = vib_html(i, float(x))
            tab.last_vib = vib

    def refresh_slow(self, tab: Tab, snap: Snapshot) -> None:
        """Status, enabled states, mode dropdown and plots (~10 Hz)."""
        with tab.lock:
            self._refresh_slow_locked(tab, snap)

    def _refresh_slow_locked(self, tab: Tab, snap: Snapshot) -> None:
        h = tab.h
        if not h:
            return
        you = tab.in_control(snap)
        if snap.controller is not None and snap.controller != tab.cid:
            tab.holds_control = False
        status = status_html(snap, you=tab.in_control(snap), status=tab.session.status)
        if status != tab.last_status:
            h["status"].content = status
            tab.last_status = status
        flags = {
            "you": you,
            "estop": bool(snap.estop),
            "clutch": bool(snap.clutch),
            "mode": snap.mode,
        }
        old = tab.flags
        tab.flags = {}  # until all of them are applied (a failure half way re-sends them all)
        if old.get("you") != you:
            h["take"].disabled = you
            h["release"].disabled = not you
            h["clutch"].disabled = not you
            h["open"].disabled = not you
            h["close"].disabled = not you
            h["width"].disabled = not you
            h["mode"].disabled = not you
            h["reset"].disabled = not you
            h["trial_start"].disabled = not you
            h["trial_stop"].disabled = not you
            h["demo"].disabled = not you
            h["taught"].disabled = not you
            if "exercise_start" in h:
                h["exercise_start"].disabled = not you
            h["scan"].disabled = not you
            h["replan"].disabled = not you
            h["target"].disabled = not you
            for handle in h.get("tune", {}).values():
                handle.disabled = not you
            if tab.gizmo is not None:
                tab.gizmo.opacity = 1.0 if you else 0.45
        if old.get("mode") != snap.mode:
            h["plot_learn"].visible = snap.mode == "learned"
            h["plot_coach_k"].visible = snap.mode == "coaching"
            h["plot_coach_nu"].visible = snap.mode == "coaching"
        if old.get("estop") != flags["estop"]:
            h["estop"].label = "RELEASE E-STOP" if snap.estop else "EMERGENCY STOP"
        if old.get("clutch") != flags["clutch"] and h["clutch"].value != snap.clutch:
            h["clutch"].value = bool(snap.clutch)
        if (
            h["mode"].value != snap.mode
            and snap.mode in self.modes
            and time.monotonic() - tab.mode_user_set_at > MODE_USER_HOLD_S
        ):
            h["mode"].value = snap.mode
        tab.flags = flags

        if self.sessions_of is not None and "session" in h:
            ids = self.sessions_of(tab)
            # Only when the list or the tab's session changed: resetting the value whenever it
            # differs raced the operator's pick (the value changes before its callback switches).
            if old.get("sessions") != ids or old.get("session_shown") != tab.session.id:
                h["session"].options = ids or (tab.session.id,)
                h["session"].value = tab.session.id
            flags["sessions"] = ids
            flags["session_shown"] = tab.session.id
        age, H, f, f_c, f_g, f_learn, k_learn, k_py, k_pz, k_par, nu, zeta = self.history_of(tab.session).resampled()
        h["plot_H"].data = (age, H)
        h["plot_f"].data = (age, f, f_c, f_g)
        if snap.mode == "learned":
            h["plot_learn"].data = (age, f_learn, k_learn / 100.0)
        elif snap.mode == "coaching":  # over the cycle's phase: this cycle so far, the last one beyond
            x, c_py, c_pz, c_par, c_nu, c_zeta = self.history_of(tab.session).cycle.curves()
            h["plot_coach_k"].data = (x, c_py / 100.0, c_pz / 100.0, c_par / 100.0)
            h["plot_coach_nu"].data = (x, c_nu, c_zeta)
        refresh_demonstrations(tab, snap)
        refresh_coaching(tab, snap)
        if self.training is not None:
            refresh_training(tab, self.training)
        # Last: a badge that arrives says that the whole refresh before it did.
        tab.heartbeats += 1
        h["heartbeat"].content = heartbeat_html(tab.heartbeats, self.rate_hz())
