"""The Training tab's pieces without a browser: the score card's HTML, what the tabs are shown
of a scored trial, the feed that scores each finished exercise trial once, and the desk over a
real store (``webui.training_tab``, ``server.training.Desk``)."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from records.store import Store
from server.training import Desk
from tests.server.trials import ended_trial
from webui.training_tab import TrainingFeed, score_card_html, scored_of, sessions_html

CARD: dict[str, Any] = {
    "trial_id": "t1",
    "exercise": "drill",
    "overall": 72.4,
    "passed": True,
    "pass_level": 60.0,
    "note": "",
    "metrics": [
        {"name": "completion_time_s", "value": 21.5, "score": 80.0, "colour": "green", "weight": 2.0,
         "safety": False, "unit": "s", "explanation": "time <to> finish"},
        {"name": "drops", "value": 1.0, "score": 40.0, "colour": "yellow", "weight": 1.0,
         "safety": True, "unit": "", "explanation": "objects released outside the bin"},
        {"name": "sparc", "value": float("nan"), "score": None, "colour": None, "weight": 1.0,
         "safety": False, "unit": "", "explanation": ""},
    ],
}  # fmt: skip


def test_the_score_card_shows_each_metric_value_score_weight_and_colour() -> None:
    out = score_card_html(CARD)
    assert "72 %" in out and "PASS" in out and "pass level 60 %" in out
    assert "21.5 s" in out and ">80<" in out and "×2" in out
    assert "#2e9e44" in out and "#d4a017" in out  # green, yellow dots
    assert "drops ⚠" in out  # a safety metric is marked
    assert "time &lt;to&gt; finish" in out  # the explanation is escaped, as a tooltip
    assert ">—<" in out  # a missing value and score
    assert "NOT PASSED" in score_card_html({**CARD, "passed": False})
    raw = score_card_html({**CARD, "overall": None, "passed": None, "note": "no reference trials"})
    assert "no reference yet" in raw and "no reference trials" in raw


def test_scored_of_keeps_the_operator_curve_of_scored_trials() -> None:
    prog = {
        "operator": {"id": "op-1", "name": "ana"},
        "exercise": "drill",
        "trials": [{"overall": 50.0}, {"overall": None}, {"overall": 70.0}],
        "sittings": [{}],
        "best": {"overall": 70.0},
        "last": {"overall": 70.0},
        "pass_streak": 1,
        "proficiency_n": 3,
        "proficient": False,
    }
    s = scored_of("t1", CARD, prog)
    np.testing.assert_array_equal(s.attempts, [1.0, 2.0])
    np.testing.assert_array_equal(s.overall, [50.0, 70.0])
    assert s.pass_level == 60.0 and "3 trials of drill" in s.progress_html and "streak 1 of 3" in s.progress_html
    assert "sign in" in scored_of("t1", CARD, None).progress_html


class FakeDesk:
    def __init__(self) -> None:
        self.scored_ids: list[str] = []
        self.ended_after = 0

    def exercises(self) -> list[dict[str, Any]]:
        return []

    def sign_in(self, token: str) -> dict[str, Any] | None:
        return None

    def ended(self, trial_id: str) -> bool:
        self.ended_after -= 1
        return self.ended_after < 0

    def live_sessions(self) -> list[dict[str, Any]]:
        return [{"id": "s1", "owner_name": "ana", "clients": 1, "trial": {"exercise": "drill", "elapsed_s": 3.2}}]

    def annotate(self, trial_id: str, t: float, text: str) -> dict[str, Any]:
        return {"trial_id": trial_id, "t": t, "text": text}

    def scored(self, trial_id: str) -> tuple[dict[str, Any], dict[str, Any] | None]:
        self.scored_ids.append(trial_id)
        if trial_id == "bad":
            raise OSError("record gone")
        return {**CARD, "trial_id": trial_id}, None


def _wait(pred: Any) -> bool:
    end = time.monotonic() + 10.0
    while time.monotonic() < end and not pred():
        time.sleep(0.01)
    return bool(pred())


def test_the_feed_scores_each_finished_exercise_trial_once() -> None:
    desk = FakeDesk()
    feed = TrainingFeed(desk)
    feed.see(SimpleNamespace(trial_seq=0, trial_summary=None), False)  # type: ignore[arg-type]
    time.sleep(0.05)
    assert "No live session" in feed.sessions_html  # no instructor's tab: not listed
    desk.ended_after = 3  # the store has the end only after a few looks
    snap = SimpleNamespace(trial_seq=1, trial_summary={"id": "t1", "exercise": "drill"})
    for _ in range(5):
        feed.see(snap, False)  # type: ignore[arg-type]
    assert _wait(lambda: "default" in feed.latest)
    assert feed.latest["default"].trial_id == "t1" and desk.scored_ids == ["t1"]
    feed.see(SimpleNamespace(trial_seq=2, trial_summary={"id": "t2", "exercise": None}), True)  # type: ignore[arg-type]
    feed.see(SimpleNamespace(trial_seq=3, trial_summary={"id": "bad", "exercise": "drill"}), False)  # type: ignore[arg-type]
    assert _wait(lambda: feed.failures == 1)
    assert desk.scored_ids == ["t1", "bad"] and feed.latest["default"].trial_id == "t1"  # the last good card stays
    # another session's trial of the same number is scored for that session, not lost as "seen"
    feed.see(SimpleNamespace(trial_seq=1, trial_summary={"id": "t9", "exercise": "drill"}), False, "s2")  # type: ignore[arg-type]
    assert _wait(lambda: "s2" in feed.latest)
    assert feed.latest["s2"].trial_id == "t9" and feed.latest["default"].trial_id == "t1"
    assert _wait(lambda: "drill" in feed.sessions_html)  # the instructor's list, refreshed off the frame


def test_the_instructor_list_of_live_sessions() -> None:
    assert "No live session" in sessions_html([])
    out = sessions_html(
        [
            {"id": "default", "owner_name": None, "clients": 2, "trial": None},
            {"id": "b7", "owner_name": "<ana>", "clients": 1,
             "trial": {"exercise": "seed-t-cube", "operator": "ana", "elapsed_s": 12.4, "in_bin": ["cube"],
                       "path_m": 0.42, "collisions": 1, "peak_force_N": 7.6}},
        ]
    )  # fmt: skip
    assert "default" in out and "instructor" in out and "no trial" in out
    assert "&lt;ana&gt;" in out and "seed-t-cube · ana · 12 s · in bin 1 · path 0.42 m · 1 collisions · peak 8 N" in out


def test_the_desk_over_a_store(tmp_path: Path) -> None:
    store = Store(tmp_path)
    try:
        store.put_exercise("drill", {"name": "drill", "task": "cube", "mode": "teleop"}, create=True)
        tid = ended_trial(store, 0, "ana", 20.0, {"drops": 0.0})
        desk = Desk(store)
        assert "drill" in [e["name"] for e in desk.exercises()] and "seed-t-cube" in [
            e["name"] for e in desk.exercises()
        ]
        token = store.issue_token("ana")["token"]
        assert desk.sign_in(token)["name"] == "ana"  # type: ignore[index]
        assert desk.sign_in("tc_00000000_" + "a" * 32) is None and desk.sign_in("x") is None
        card, prog = desk.scored(tid)
        assert card["exercise"] == "drill" and prog is not None and prog["operator"]["name"] == "ana"
        assert desk.ended(tid)
        assert desk.live_sessions() == []  # no session manager given
        note = desk.annotate(tid, 2.5, "late grasp")
        assert store.annotations(tid)[0]["text"] == "late grasp" and note["author"] == "instructor"
        listed = Desk(store, lambda: [{"id": "s1", "owner": store.operator("ana")["id"]}]).live_sessions()
        assert listed == [{"id": "s1", "owner": store.operator("ana")["id"], "owner_name": "ana"}]
    finally:
        store.close()
