"""The page's controls for mode coaching (seed 004): teach a path, pick the sub-state, see the cycle.

Owns the "Coaching (seed 004)" folder: a toggle that records a taught path (the assistance off,
a trial tagged ``taught_path``: ``webui.demonstrations.toggle``), a dropdown of the mode's
sub-states (``mode_substate``: cooperate, teach the speed, teach a new path, coach), and a line
with the number of taught paths of the scene and, in mode coaching, the cycle: its state, the
phase s, the speed scale ν, the learning factor ζ, the stiffnesses along and across the path, the
path's version and why a taught path was refused.
"""

from __future__ import annotations

import html
from typing import TYPE_CHECKING, Any

import viser

from server import protocol
from server.demonstrations import TAUGHT_TAG
from server.modes import MODES

from .commands import send
from .demonstrations import TOGGLES
from .tab import Tab

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = ["SUBSTATE_LABELS", "add_coaching_widgets", "coaching_html", "refresh_coaching", "send_substate"]

SUBSTATE_LABELS = {
    "cooperate": "cooperate (repetitions)",
    "teach_speed": "teach the speed (stiff across)",
    "teach_path": "teach a new path (compliant)",
    "coach": "coach (ζ from the error, eq. 30)",
}


def add_coaching_widgets(gui: viser.GuiApi, h: dict[str, Any]) -> None:
    h["taught"] = gui.add_button(
        TOGGLES["taught"][1],
        icon=viser.Icon.PLAYER_RECORD,
        hint="A trial tagged taught_path with every cue off (τ = 0): move the handle along the path "
        "(holding the object if it is a transport path) and stop. Mode coaching learns its SS-DMP from it.",
    )
    subs = MODES["coaching"].substates
    h["coach_substate"] = gui.add_dropdown(
        "Coaching step",
        tuple(SUBSTATE_LABELS[s] for s in subs),
        initial_value=SUBSTATE_LABELS[subs[0]],
        hint="The sub-state of mode coaching: a cycle runs from the path's start (bring the handle "
        "there) to its end; slowing down below v₀ coaches by itself.",
    )
    h["coach_info"] = gui.add_html(coaching_html(0, None))


def send_substate(tab: Tab, label: str) -> None:
    """The dropdown's choice as a ``mode_substate`` (in mode coaching only)."""
    by_label = {v: k for k, v in SUBSTATE_LABELS.items()}
    sub = by_label.get(label)
    if sub is not None and tab.session.snapshot().mode == "coaching":
        send(tab.session, tab, protocol.ModeSubstate, substate=sub)


def refresh_coaching(tab: Tab, snap: Snapshot) -> None:
    ms = (snap.extras.get("mode") or {}) if snap.mode == "coaching" else None
    text = coaching_html(tab.session.demonstration_count(TAUGHT_TAG), ms)
    if text != tab.coaching_info_shown:
        tab.h["coach_info"].content = text
        tab.coaching_info_shown = text
    h = tab.h
    h["coach_substate"].disabled = snap.mode != "coaching"


def coaching_html(count: int, ms: dict[str, Any] | None) -> str:
    lines = [f"<b>{count}</b> taught path{'s' if count != 1 else ''} in this scene"]
    if ms:
        sub = html.escape(str(ms.get("substate")))
        state = html.escape(str(ms.get("cycle_state")))
        ds = ms.get("dataset")
        of = f" (dataset {html.escape(str(ds.get('name')))} v{int(ds.get('version') or 0)})" if ds else ""
        lines.append(f"{sub}, {state}: cycle {int(ms.get('cycle') or 0)}, path v{ms.get('path_version')}{of}")
        if ms.get("s") is not None:
            kp = ms.get("k_perp") or (0.0, 0.0)
            lines.append(
                f"s {float(ms['s']):.2f} · ν {float(ms['nu']):.2f} · ζ {float(ms['zeta']):.2f} · "
                f"k∥ {float(ms['k_x']):.0f}, k⊥ {float(kp[0]):.0f}/{float(kp[1]):.0f} N/m"
            )
        if state == "waiting":
            lines.append("bring the handle to the path's start (the ghost) and hold it still")
        elif state == "armed":
            lines.append("move along the path to begin the cycle")
        if ms.get("teach_error"):
            lines.append(f'<span style="color:#d33">taught path refused: {html.escape(str(ms["teach_error"]))}</span>')
    return '<div style="font-size:0.85em;line-height:1.4">' + "<br>".join(lines) + "</div>"
