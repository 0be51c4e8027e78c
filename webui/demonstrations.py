"""The page's demonstration controls for mode learned (seed 003 §IV): record a demonstration, see how
many there are, and what the learned mode is doing.

Owns the "Demonstrations" folder: one toggle button that starts a demonstration (the assistance
switched off, so the master is fully compliant, τ = 0, then a trial tagged ``demonstration``) and
stops it (the trial stopped, the assistance put back as it was), and a line with the number of
demonstrations of the scene in the store and, in mode learned, the phase, the stiffness acting, the
dataset's size and the last execution's information gain and whether it was aggregated. A trial
that ends by itself (completed, time limit) also ends the demonstration. A dropdown picks the
store dataset modes learned and coaching run on (``mode {dataset}``; :data:`EVERY`: every tagged
trial of the scene): a pick re-enters the mode running, and the page's mode switches carry it.
"""

from __future__ import annotations

import html
from typing import TYPE_CHECKING, Any

import viser

from server import protocol
from server.modes import MODES

from .commands import send
from .tab import Tab

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = [
    "ASSIST",
    "EVERY",
    "TOGGLES",
    "add_demonstration_widgets",
    "choose_dataset",
    "demonstration_html",
    "mode_fields",
    "refresh_demonstrations",
    "toggle",
]

ASSIST = ("assist_constraints", "assist_guidance", "assist_mode_cue")
EVERY = "every tagged trial"  # the dataset dropdown's first choice: no store dataset
START_LABEL = "Record a demonstration"
STOP_LABEL = "Stop the demonstration"


def add_demonstration_widgets(gui: viser.GuiApi, h: dict[str, Any]) -> None:
    h["demo"] = gui.add_button(
        START_LABEL,
        icon=viser.Icon.PLAYER_RECORD,
        hint="A trial tagged demonstration with every cue off (τ = 0): reach the target object and close "
        "the gripper. Mode learned learns its approach from these.",
    )
    h["demo_info"] = gui.add_html(demonstration_html(0, None, recording=False))
    h["dataset"] = gui.add_dropdown(
        "Dataset",
        (EVERY,),
        initial_value=EVERY,
        hint="Which trials modes learned and coaching learn from: every demonstration (taught path) of "
        "the scene, or a store dataset's (POST /datasets).",
    )


def mode_fields(tab: Tab, mode: str) -> dict[str, Any]:
    """The fields of a ``mode`` message the page sends: with the chosen dataset for a mode that runs on one."""
    if tab.dataset_choice is not None and MODES[mode].needs_demonstrations:
        return {"mode": mode, "dataset": tab.dataset_choice}
    return {"mode": mode}


def choose_dataset(tab: Tab, value: str) -> None:
    """The operator picked a dataset: kept for the page's mode switches, and the running mode re-entered on it."""
    tab.dataset_choice = None if value == EVERY else value
    mode = tab.session.snapshot().mode
    if MODES[mode].needs_demonstrations:
        send(tab.session, tab, protocol.Mode, **mode_fields(tab, mode))


#: the recording toggles: button key -> (trial tag, label to start, label to stop)
TOGGLES = {
    "demo": ("demonstration", START_LABEL, STOP_LABEL),
    "taught": ("taught_path", "Record a taught path", "Stop the taught path"),
}


def toggle(tab: Tab, task: str, operator: str | None, button: str = "demo") -> None:
    """Start a recording (assistance off, a trial tagged as :data:`TOGGLES` says for ``button``)
    or stop the one running (whichever button started it)."""
    if tab.demo_saved is None:
        tag, _, stop = TOGGLES[button]
        saved = {k: tab.session.tuning[k] for k in ASSIST}
        if not send(tab.session, tab, protocol.Tune, params=dict.fromkeys(ASSIST, False)):
            return
        if not send(tab.session, tab, protocol.TrialStart, task=task, operator=operator, tags=(tag,)):
            send(tab.session, tab, protocol.Tune, params=saved, quiet=True)
            return
        tab.demo_saved = saved
        tab.demo_button = button
        tab.h[button].label = stop
    else:
        send(tab.session, tab, protocol.TrialStop)
        end(tab)


def end(tab: Tab) -> None:
    """The recording is over: the assistance as it was before it."""
    saved, tab.demo_saved = tab.demo_saved, None
    if saved is not None:
        send(tab.session, tab, protocol.Tune, params=saved, quiet=True)
    if tab.demo_button in tab.h:
        tab.h[tab.demo_button].label = TOGGLES[tab.demo_button][1]


def refresh_demonstrations(tab: Tab, snap: Snapshot) -> None:
    """The count and the learned mode's line; a demonstration whose trial has ended is closed."""
    any_recording = tab.demo_saved is not None  # a demonstration or a taught path
    if any_recording and not snap.trial.active and tab.demo_started_seen:
        end(tab)
        any_recording = False
    tab.demo_started_seen = any_recording and snap.trial.active
    recording = any_recording and tab.demo_button == "demo"
    names = (EVERY, *tab.session.dataset_names())
    if names != tab.dataset_options_shown:
        tab.h["dataset"].options = names
        tab.dataset_options_shown = names
    ms = (snap.extras.get("mode") or {}) if snap.mode == "learned" else None
    text = demonstration_html(tab.session.demonstration_count(), ms, recording=recording)
    if text != tab.demo_info_shown:
        tab.h["demo_info"].content = text
        tab.demo_info_shown = text


def demonstration_html(count: int, mode_state: dict[str, Any] | None, *, recording: bool) -> str:
    lines = [f"<b>{count}</b> demonstration{'s' if count != 1 else ''} recorded in this scene"]
    if recording:
        lines.append('<span style="color:#d33">● recording a demonstration (cues off)</span>')
    if mode_state:
        phase = float(mode_state.get("phase") or 0.0)
        stiff = float(mode_state.get("stiffness_N_per_m") or 0.0)
        version = html.escape(str(mode_state.get("dataset_version")))
        n = int(mode_state.get("n_demos") or 0)
        ds = mode_state.get("dataset")
        of = f" of dataset {html.escape(str(ds.get('name')))} v{int(ds.get('version') or 0)}" if ds else ""
        lines.append(f"learned on {n}{of} (v {version}): phase {100 * phase:.0f} %, K {stiff:.0f} N/m")
        gain = mode_state.get("information_gain")
        if gain is not None:
            agg = "aggregated" if mode_state.get("aggregate") else "not aggregated"
            lines.append(f"last execution: I = {float(gain):.3g} nats, {agg}")
    return '<div style="font-size:0.85em;line-height:1.4">' + "<br>".join(lines) + "</div>"
