"""The status table at the top of each tab's panel, as HTML, from a snapshot.

Owns what the status says and how: mode, who controls (you, nobody, another tab), clutch,
e-stop, watchdog hold, trial, the trial's record (recording, failed), the scan and its grasp
candidates, mode integral's plan, the gripper, loop health (RTF, tick compute p99, lateness p99,
clock; a badge when the session's cell crashed or is paused) and sim time; one row each, values
as coloured badges. Pure functions of the snapshot and the session's status: no viser, no threads.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from server.session import Status
    from server.snapshot import Snapshot

__all__ = ["loop_text", "perception_text", "plan_text", "record_text", "status_html"]


def status_html(snap: Snapshot, *, you: bool, status: Status) -> str:
    """The table: ``you`` is whether this tab holds control, ``status`` the session's."""
    control = "you" if you else ("nobody" if snap.controller is None else "another tab")
    tr = snap.trial
    if tr.active:
        trial = f"{tr.task} · {tr.elapsed_s:.1f} s" + (" · started" if tr.started else "")
        if tr.grasped:
            trial += f" · holding {', '.join(tr.grasped)}"
        if tr.in_bin:
            trial += f" · in bin {len(tr.in_bin)}"
    else:
        trial = "idle"

    def badge(text: str, bg: str, fg: str = "white") -> str:
        return (
            f"<span style='background:{bg};color:{fg};border-radius:4px;padding:1px 6px;font-weight:600'>{text}</span>"
        )

    rows = [
        ("Mode", badge(snap.mode, "#2c6e9e")),
        (
            "Control",
            badge(control, "#2e8b57" if you else ("#7f8c8d" if control == "nobody" else "#b9770e")),
        ),
        (
            "Clutch",
            badge("engaged · decoupled", "#b9770e") if snap.clutch else badge("released · coupled", "#2e8b57"),
        ),
        ("E-stop", badge("ENGAGED", "#c0392b") if snap.estop else badge("off", "#7f8c8d")),
        ("Watchdog", badge("HOLD", "#c0392b") if snap.watchdog_hold else badge("ok", "#7f8c8d")),
        ("Trial", trial),
        ("Record", record_text(snap)),
        ("Scan", perception_text(snap)),
        *([("Plan", plan_text(snap))] if snap.plan else []),
        ("Gripper", f"{snap.gripper_width_m * 100:.1f} cm"),
        (
            "Loop",
            loop_text(snap, status),
        ),
        ("Sim time", f"<span class='sim-time'>t = {snap.t:.2f} s</span>"),
    ]
    body = "".join(
        f"<tr><td style='padding:1px 8px 1px 0;opacity:0.7'>{k}</td>"
        f"<td class='status-{k.lower().replace(' ', '-')}'>{v}</td></tr>"
        for k, v in rows
    )
    return f"<table style='font-size:0.9em;width:100%'>{body}</table>"


def record_text(snap: Snapshot) -> str:
    """The trial's record: being written (with its id), failed (and why), or none."""
    rec = snap.recording
    if rec.state == "recording":
        return (
            "<span style='background:#c0392b;color:white;border-radius:4px;padding:1px 6px;font-weight:600'>"
            f"● REC</span> {rec.trial_id}"
        )
    if rec.state == "failed":
        return (
            "<span style='background:#c0392b;color:white;border-radius:4px;padding:1px 6px;font-weight:600'>"
            f"RECORDING FAILED</span> {rec.message} · the trial ends incomplete"
        )
    return f"off · last {rec.trial_id}" if rec.trial_id else "off"


def loop_text(snap: Snapshot, status: Status) -> str:
    """RTF, tick compute p99 and lateness p99 (the cell's own figures), clock; a badge when the
    session's cell is not running (crashed: Reset scene starts a fresh one; paused)."""
    h = snap.health
    text = f"RTF {h.rtf:.2f} · tick p99 {h.tick_p99_s * 1e3:.2f} ms · late p99 {h.late_p99_s * 1e3:.2f} ms"
    if status == "crashed":
        return (
            "<span style='background:#c0392b;color:white;border-radius:4px;padding:1px 6px;"
            "font-weight:600'>CELL CRASHED · Reset scene</span> " + text
        )
    if status == "paused":
        return f"{text} · {snap.clock} · paused"
    return f"{text} · {snap.clock}"


def plan_text(snap: Snapshot) -> str:
    """Mode integral (``snap.plan`` set): the corrector's u, λ and |f|, and the plan's highest
    future cost H."""
    plan, ms = snap.plan, snap.extras.get("mode") or {}
    assert plan is not None
    H = max(plan.get("H") or [0.0])
    lam = ms.get("lambda") or [0.0, 0.0, 0.0]
    f = ms.get("f") or [0.0, 0.0, 0.0]
    return (
        f"u {float(ms.get('u', 0.0)):.2f} · λ ({', '.join(f'{x:+.2f}' for x in lam)}) · "
        f"|f| {float(np.linalg.norm(f)):.1f} N · future H max {H:.2f}"
    )


def perception_text(snap: Snapshot) -> str:
    """The scan's progress or failure, or the candidates, the guiding one and the target."""
    per = snap.perception
    if per is None or per.status == "none":
        return "not scanned (a guided/fixed mode or Rescan starts it)"
    if per.status in ("scanning", "detecting"):
        return f"{per.status} {per.progress * 100:.0f}% · {per.message}"
    if per.status == "failed":
        return f"<span style='color:#c0392b'>failed: {per.message}</span>"
    text = f"{len(per.grasp_p)} candidates"
    if snap.guide_index is not None:
        text += f" · guiding #{snap.guide_index} |f_g| {float(np.linalg.norm(snap.tau_g[:3])):.1f} N"
    if snap.selected_object:
        text += f" · target {snap.selected_object}"
    return text
