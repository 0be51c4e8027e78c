"""The "Training" tab of each page: sign-in, the exercise picker, the last score card, progress.

Owns what the page shows of training (the training issue, item 7) and how it gets it:

- ``TrainingDesk``: what the page reads of training (``server.training.Desk`` is one): the
  exercises, a trainee token's operator, a finished trial's score card and its operator's
  progress. Each call may block (scoring a trial the first time reads its record), so the page
  never calls one on its update thread: sign-in runs in viser's callback thread, scoring in
  ``TrainingFeed``'s own.
- ``TrainingFeed``: one per page. It watches the session's snapshots for a finished exercise
  trial, waits for the store to have its end, scores it once and keeps the result
  (``Scored``: the card's HTML and the progress curve), which every tab then shows.
- ``build_training_tab`` adds the widgets; ``refresh_training`` pushes a new result to a tab.

A tab signed in as a trainee (here, or through the page's token dialog with a trainee token)
starts its exercises as that operator; the server records the trial as theirs. The score card
lists each metric's value, score, weight and colour (green, yellow, red: ``server.scoring``),
the overall score and pass; with no reference trials yet it shows the raw values and says so.
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser
import viser.uplot

from server import protocol

from .commands import notify
from .tab import Tab

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = ["Scored", "TrainingDesk", "TrainingFeed", "build_training_tab", "refresh_training", "score_card_html"]

log = logging.getLogger(__name__)

END_WAIT_S = 30.0  # how long the feed waits for the store to have a finished trial's end
SESSIONS_PERIOD_S = 1.0  # the instructor's list of live sessions is refreshed this often
_COLOURS = {"green": "#2e9e44", "yellow": "#d4a017", "red": "#c0392b"}


class TrainingDesk(Protocol):
    """Training as the page reads it (``server.training.Desk`` documents each member)."""

    def exercises(self) -> list[dict[str, Any]]: ...

    def sign_in(self, token: str) -> dict[str, Any] | None: ...

    def scored(self, trial_id: str) -> tuple[dict[str, Any], dict[str, Any] | None]: ...

    def ended(self, trial_id: str) -> bool: ...

    def live_sessions(self) -> list[dict[str, Any]]: ...

    def annotate(self, trial_id: str, t: float, text: str) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Scored:
    """A finished trial's score card as the page shows it, and its operator's progress curve."""

    trial_id: str
    card_html: str
    attempts: np.ndarray  # 1, 2, ... of the operator's scored trials of the exercise
    overall: np.ndarray  # their overall scores
    pass_level: float
    progress_html: str


def _fmt(v: Any, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    x = float(v)
    s = f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"
    return f"{s} {html.escape(unit)}".strip()


def score_card_html(card: dict[str, Any]) -> str:
    """The score card (``GET /trials/{id}/score``'s JSON) as one HTML block for the panel."""
    overall = card.get("overall")
    passed = card.get("passed")
    if passed is None:
        verdict, colour = "no reference yet", "#666"
    elif passed:
        verdict, colour = "PASS", _COLOURS["green"]
    else:
        verdict, colour = "NOT PASSED", _COLOURS["red"]
    head = (
        f"<div class='score-card' style='font-size:0.85em'>"
        f"<div style='display:flex;justify-content:space-between;align-items:baseline'>"
        f"<b>{html.escape(str(card.get('exercise', '')))}</b>"
        f"<span class='score-overall' style='font-size:1.4em;font-weight:bold'>"
        f"{'—' if overall is None else f'{overall:.0f} %'}</span></div>"
        f"<div class='score-verdict' style='color:{colour};font-weight:bold'>{verdict}"
        f"<span style='color:#666;font-weight:normal'> · pass level {card.get('pass_level', 0):g} %</span></div>"
    )
    note = card.get("note") or ""
    rows = []
    for m in card.get("metrics", []):
        dot = _COLOURS.get(m.get("colour") or "", "#bbb")
        safety = " ⚠" if m.get("safety") else ""
        score = "—" if m.get("score") is None else f"{m['score']:.0f}"
        rows.append(
            f"<tr title='{html.escape(str(m.get('explanation', '')))}'>"
            f"<td><span style='color:{dot}'>●</span> {html.escape(m['name'])}{safety}</td>"
            f"<td style='text-align:right'>{_fmt(m.get('value'), m.get('unit', ''))}</td>"
            f"<td style='text-align:right'>{score}</td>"
            f"<td style='text-align:right;color:#666'>×{m.get('weight', 0):g}</td></tr>"
        )
    table = (
        "<table style='width:100%;border-collapse:collapse;margin-top:4px'>"
        "<tr style='color:#666'><th style='text-align:left'>metric</th><th style='text-align:right'>value</th>"
        "<th style='text-align:right'>score</th><th style='text-align:right'>weight</th></tr>"
        + "".join(rows)
        + "</table>"
    )
    foot = f"<div style='color:#666;margin-top:4px'>{html.escape(note)}</div>" if note else ""
    return head + table + foot + "</div>"


def _progress_html(prog: dict[str, Any] | None, signed_in: bool = False) -> str:
    if prog is None:
        text = (
            "Finish an exercise: your learning curve starts with it."
            if signed_in
            else "No operator: sign in to keep a learning curve."
        )
        return f"<div class='progress-text' style='font-size:0.85em;color:#666'>{text}</div>"
    best = prog.get("best") or {}
    last = prog.get("last") or {}
    n = len(prog.get("trials", []))
    return (
        f"<div class='progress-text' style='font-size:0.85em'><b>{html.escape(prog['operator']['name'])}</b>: "
        f"{n} trial{'s' if n != 1 else ''} of {html.escape(prog['exercise'])}, "
        f"{len(prog.get('sittings', []))} sitting(s) · best {_fmt(best.get('overall'))} · "
        f"last {_fmt(last.get('overall'))} · pass streak {prog.get('pass_streak', 0)} of "
        f"{prog.get('proficiency_n', 0)} · {'<b>proficient</b>' if prog.get('proficient') else 'not proficient yet'}"
        "</div>"
    )


def scored_of(trial_id: str, card: dict[str, Any], prog: dict[str, Any] | None) -> Scored:
    """What the tabs show of a finished trial: its card, its operator's curve (scored trials)."""
    pts = [t["overall"] for t in (prog or {}).get("trials", []) if t.get("overall") is not None]
    return Scored(
        trial_id=trial_id,
        card_html=score_card_html(card),
        attempts=np.arange(1, len(pts) + 1, dtype=np.float64),
        overall=np.asarray(pts, dtype=np.float64),
        pass_level=float(card.get("pass_level", 0.0)),
        progress_html=_progress_html(prog),
    )


class TrainingFeed:
    """Scores each finished exercise trial of the page's sessions once, in a thread of its own;
    ``latest[session_id]`` is the last one scored of each session (the card its tabs show)."""

    def __init__(self, desk: TrainingDesk, *, end_wait_s: float = END_WAIT_S) -> None:
        self.desk = desk
        self.end_wait_s = end_wait_s
        self.latest: dict[str, Scored] = {}
        self.sessions_html = sessions_html([])
        self.failures = 0
        self._seen_seq: dict[str, int] = {}
        self._lock = threading.Lock()
        self._listing = False
        self._listed_at = -1e9

    def see(self, snap: Snapshot, list_sessions: bool, session_id: str = "default") -> None:
        """Called with every frame's snapshot of each session shown: starts the scoring of a newly
        finished trial of ``session_id`` and, while an instructor's tab shows the list
        (``list_sessions``), once a second its refresh."""
        now = time.monotonic()
        with self._lock:
            relist = list_sessions and not self._listing and now - self._listed_at >= SESSIONS_PERIOD_S
            if relist:
                self._listing, self._listed_at = True, now
        if relist:
            threading.Thread(target=self._list, name="webui-sessions", daemon=True).start()
        with self._lock:
            if snap.trial_seq == self._seen_seq.get(session_id):
                return
            self._seen_seq[session_id] = snap.trial_seq
        summary = snap.trial_summary or {}
        tid, exercise = summary.get("id"), summary.get("exercise")
        if not tid or not exercise:
            return
        threading.Thread(target=self._score, args=(str(tid), session_id), name="webui-score", daemon=True).start()

    def _list(self) -> None:
        try:
            self.sessions_html = sessions_html(self.desk.live_sessions())
        except Exception:  # noqa: BLE001 - the list stays as it was
            log.exception("webui: listing the live sessions failed")
        finally:
            self._listing = False

    def _score(self, trial_id: str, session_id: str) -> None:
        try:
            end = time.monotonic() + self.end_wait_s
            while not self.desk.ended(trial_id) and time.monotonic() < end:
                time.sleep(0.1)
            card, prog = self.desk.scored(trial_id)
            self.latest[session_id] = scored_of(trial_id, card, prog)
        except Exception:  # noqa: BLE001 - a trial that cannot be scored leaves the last card up
            self.failures += 1
            log.exception("webui: scoring trial %s failed", trial_id)


def sessions_html(sessions: list[dict[str, Any]]) -> str:
    """The instructor's table of live sessions: id, trainee, clients, the running trial."""
    if not sessions:
        return "<div class='live-sessions' style='font-size:0.85em;color:#666'>No live session.</div>"
    rows = []
    for s in sessions:
        tr = s.get("trial")
        if tr:
            what = html.escape(str(tr.get("exercise") or f"task {tr.get('task')}"))
            who = html.escape(str(tr.get("operator") or s.get("owner_name") or "—"))
            trial = (
                f"{what} · {who} · {float(tr.get('elapsed_s', 0.0)):.0f} s · in bin {len(tr.get('in_bin', []))} · "
                f"path {float(tr.get('path_m', 0.0)):.2f} m · {int(tr.get('collisions', 0))} collisions · "
                f"peak {float(tr.get('peak_force_N', 0.0)):.0f} N{_live_score_html(tr.get('live_score'))}"
            )
        else:
            trial = "<span style='color:#666'>no trial</span>"
        owner = html.escape(str(s.get("owner_name") or "instructor"))
        rows.append(
            f"<tr><td><b>{html.escape(str(s['id']))}</b></td><td>{owner}</td>"
            f"<td style='text-align:right'>{int(s.get('clients', 0))}</td><td>{trial}</td></tr>"
        )
    head = "<tr style='color:#666'><th>session</th><th>whose</th><th>tabs</th><th>trial</th></tr>"
    return (
        "<div class='live-sessions' style='font-size:0.8em'><table style='width:100%;border-collapse:collapse'>"
        + head
        + "".join(rows)
        + "</table></div>"
    )


def _live_score_html(live: dict[str, Any] | None) -> str:
    """The running trial's score so far (``server.training.live_score``): the best it can still
    get on its live metrics, each one's colour."""
    if not live or live.get("overall") is None:
        return ""
    dots = "".join(
        f"<span title='{html.escape(name)}' style='color:{_COLOURS.get(m.get('colour') or '', '#bbb')}'>●</span>"
        for name, m in live.get("metrics", {}).items()
    )
    return f" · <span class='live-score'><b>≤ {float(live['overall']):.0f} %</b> so far {dots}</span>"


def _exercise_html(ex: dict[str, Any] | None) -> str:
    if ex is None:
        return ""
    limit = ex.get("time_limit_s")
    metrics = ", ".join(f"{m['name']} ×{m['weight']:g}" for m in ex.get("metrics", []))
    return (
        f"<div class='exercise-info' style='font-size:0.85em'><b>{html.escape(ex.get('title') or ex['name'])}</b><br>"
        f"task {html.escape(ex['task'])} · mode {html.escape(ex['mode'])}"
        f"{'' if limit is None else f' · {limit:g} s limit'} · pass {ex.get('pass_level', 0):g} % · "
        f"proficient after {ex.get('proficiency_n', 0)} passes<br>"
        f"<span style='color:#666'>{html.escape(ex.get('description') or '')} {html.escape(metrics)}</span></div>"
    )


def signed_in_html(operator: dict[str, Any] | None) -> str:
    if operator is None:
        return "<div class='signed-in' style='font-size:0.85em'>Not signed in: trials record without an operator.</div>"
    name = html.escape(operator["name"])
    return f"<div class='signed-in' style='font-size:0.85em'>Signed in as <b>{name}</b> (trainee)</div>"


def build_training_tab(
    gui: viser.GuiApi,
    tab: Tab,
    desk: TrainingDesk,
    send: Callable[..., bool],
    replay_url: str | None = None,
    snapshot: Callable[[], Snapshot] | None = None,
) -> None:
    """Add the training widgets to ``gui`` (inside the tab they go in) and their callbacks;
    ``send(cls, **fields)`` acts on the session as the panel's controls do; ``replay_url``: the
    replay page (``webui.replay_page``), linked under the progress; ``snapshot``: the session's
    latest snapshot (the instructor's annotation of the running trial)."""
    h = tab.h
    exercises = {e["name"]: e for e in desk.exercises()}
    names = tuple(exercises) or ("—",)
    with gui.add_folder("Trainee", order=1):
        h["signed_in"] = gui.add_html(signed_in_html(tab.operator))
        signed = tab.operator is not None
        h["signin_token"] = gui.add_text(
            "Trainee token", "", hint="The token the instructor issued you", visible=not signed
        )
        h["signin"] = gui.add_button("Sign in", icon=viser.Icon.LOGIN, visible=not signed)
        h["signout"] = gui.add_button("Sign out", icon=viser.Icon.LOGOUT, visible=signed)
    with gui.add_folder("Exercise", order=2):
        h["exercise"] = gui.add_dropdown("Exercise", names, initial_value=names[0])
        h["exercise_info"] = gui.add_html(_exercise_html(exercises.get(names[0])))
        h["exercise_start"] = gui.add_button("Start exercise", icon=viser.Icon.PLAYER_PLAY)
    with gui.add_folder("Last score", order=3):
        h["score"] = gui.add_html(
            "<div class='score-card' style='font-size:0.85em;color:#666'>No exercise finished yet.</div>"
        )
    with gui.add_folder("Progress", order=4):
        h["progress_text"] = gui.add_html(_progress_html(None, tab.operator is not None))
        h["progress"] = gui.add_uplot(
            (np.zeros(0), np.zeros(0), np.zeros(0)),
            (
                viser.uplot.Series(label="attempt"),
                viser.uplot.Series(label="overall (%)", stroke="#1e8cff", width=2, points={"show": True}),
                viser.uplot.Series(label="pass level", stroke="#999", width=1, dash=(4.0, 4.0)),
            ),
            title="Overall score per attempt",
            scales={
                "x": viser.uplot.Scale(time=False, auto=True),
                "y": viser.uplot.Scale(auto=False, range=(0.0, 108.0)),
            },
            legend=viser.uplot.Legend(show=True),
            aspect=2.0,
        )
    with gui.add_folder("Instructor", order=6, visible=tab.operator is None) as h["instructor"]:
        h["sessions"] = gui.add_html(sessions_html([]))
        h["note"] = gui.add_text("Note", "", hint="A note on this session's running trial, at its current time")
        h["annotate"] = gui.add_button("Annotate the running trial", icon=viser.Icon.NOTE)
        h["takeover"] = gui.add_button(
            "Take over control", icon=viser.Icon.HAND_STOP, hint="From whoever holds it (a trainee's tab)"
        )
    if replay_url is not None:
        with gui.add_folder("Replay", order=5):
            gui.add_html(
                f"<div class='replay-link' style='font-size:0.85em'>Replay any of your trials, with a reference "
                f"as a ghost: <a href='{html.escape(replay_url)}' target='_blank'>open the replay page</a></div>"
            )

    @h["exercise"].on_update
    def _(event: Any) -> None:
        if event.client is not None:
            h["exercise_info"].content = _exercise_html(exercises.get(str(h["exercise"].value)))

    @h["exercise_start"].on_click
    def _(event: Any) -> None:
        name = str(h["exercise"].value)
        op = tab.operator["id"] if tab.operator is not None else None
        if send(protocol.TrialStart, exercise=name, operator=op):
            notify(tab.client, "exercise", f"{name} started", "blue", 3.0)

    @h["annotate"].on_click
    def _(event: Any) -> None:
        text = str(h["note"].value).strip()
        snap = snapshot() if snapshot is not None else None
        if not text or snap is None or snap.recording.state != "recording" or snap.recording.trial_id is None:
            notify(tab.client, "annotate", "Write a note while a trial of this session records.")
            return
        if tab.operator is not None:
            notify(tab.client, "forbidden", "Only the instructor annotates a trial.")
            return
        note = desk.annotate(snap.recording.trial_id, snap.trial.elapsed_s, text)
        h["note"].value = ""
        notify(tab.client, "annotated", f"at {note['t']:.1f} s: {text[:60]}", "green", 3.0)

    @h["takeover"].on_click
    def _(event: Any) -> None:
        if tab.operator is not None:
            notify(tab.client, "forbidden", "Only the instructor takes over control.")
            return
        if send(protocol.TakeControl, override=True):
            with tab.lock:
                tab.holds_control, tab.took_control_at, tab.last_ping = True, time.monotonic(), 0.0
                snap = snapshot() if snapshot is not None else None
                if snap is not None and tab.gizmo is not None:  # from where the hand is
                    tab.gizmo.position, tab.gizmo.wxyz = snap.hand.position, snap.hand.wxyz
            notify(tab.client, "control", "You took over control", "blue", 3.0)

    @h["signin"].on_click
    def _(event: Any) -> None:
        given = str(h["signin_token"].value).strip()
        op = desk.sign_in(given) if given else None
        if op is None:
            notify(tab.client, "unauthorized", "Not a live trainee token: ask the instructor for one.")
            return
        with tab.lock:
            tab.operator = {"id": op["id"], "name": op["name"]}
            _show_signed_in(tab)
        notify(tab.client, "signed in", f"as {op['name']}", "green", 3.0)

    @h["signout"].on_click
    def _(event: Any) -> None:
        with tab.lock:
            tab.operator = None
            _show_signed_in(tab)


def _show_signed_in(tab: Tab) -> None:
    h, signed = tab.h, tab.operator is not None
    h["signin_token"].value = ""
    h["signed_in"].content = signed_in_html(tab.operator)
    h["signin_token"].visible = not signed
    h["signin"].visible = not signed
    h["signout"].visible = signed
    h["instructor"].visible = not signed
    if not tab.card_shown:
        h["progress_text"].content = _progress_html(None, signed)


def refresh_training(tab: Tab, feed: TrainingFeed) -> None:
    """Show the feed's latest score card and curve in the tab if it has not got them (tab lock held)."""
    h = tab.h
    if "sessions" in h and tab.operator is None:
        h["sessions"].content = feed.sessions_html
    scored = feed.latest.get(tab.session.id)
    if scored is None or "score" not in h or tab.card_shown == scored.trial_id:
        return
    h["score"].content = scored.card_html
    h["progress_text"].content = scored.progress_html
    if len(scored.attempts):
        h["progress"].data = (scored.attempts, scored.overall, np.full(len(scored.attempts), scored.pass_level))
    tab.card_shown = scored.trial_id
