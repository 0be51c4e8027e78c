"""Training over REST (``server/training_api.py``): exercises, score cards against a reference
and progress, over a real store (the app never started, as in ``test_records_api``).

The scores are worked by hand from ``server.scoring``'s rule: 100 at or better than the
reference mean μ, falling linearly to 0 at μ + 3σ; green within σ, yellow within 2σ, red beyond.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from records.store import Store, new_trial_id
from tests.server.trials import T0, ended_trial

DRILL = {
    "name": "drill",
    "title": "A drill",
    "task": "cube",
    "mode": "teleop",
    "metrics": [{"name": "completion_time_s", "weight": 2}, {"name": "drops", "weight": 1}],
    "pass_level": 60,
    "proficiency_n": 2,
}


def _trial(
    store: Store,
    k: int,
    operator: str,
    time_s: float,
    drops: float,
    *,
    tags: tuple[str, ...] = (),
    success: bool = True,
) -> str:
    """An ended trial of ``drill`` with its metrics already kept (no record is read)."""
    return ended_trial(store, k, operator, time_s, {"drops": drops, "sparc": -1.5}, tags=tags, success=success)


def _error(r: Any, status: int, code: str) -> dict[str, Any]:
    body = r.json()
    assert r.status_code == status and body["code"] == code, body
    return body


def test_exercises_list_add_replace_delete(client: TestClient, store: Store) -> None:
    listed = client.get("/exercises").json()
    names = [e["name"] for e in listed]
    assert "seed-sh-cube" in names and "course-1-guided-cube" in names and all(e["builtin"] for e in listed)
    assert {"name", "weight", "safety", "higher_is_better", "unit", "explanation"} <= set(listed[0]["profile"][0])
    bad = _error(client.post("/exercises", json={**DRILL, "mode": "autopilot", "pass_level": 101}), 422, "bad_query")
    assert {f["field"] for f in bad["fields"]} == {"mode", "pass_level"}
    assert store.exercises() == []  # nothing written
    r = client.post("/exercises", json=DRILL)
    assert r.status_code == 201 and r.json()["name"] == "drill" and not r.json()["builtin"]
    _error(client.post("/exercises", json=DRILL), 409, "conflict")
    _error(client.post("/exercises", json={**DRILL, "name": "seed-t-cube"}), 409, "conflict")
    assert [e["name"] for e in client.get("/exercises").json()][-1] == "drill"
    assert client.put("/exercises/drill", json={**DRILL, "time_limit_s": 60}).json()["time_limit_s"] == 60.0
    assert client.get("/exercises/drill").json()["time_limit_s"] == 60.0
    _error(client.put("/exercises/drill", json={**DRILL, "name": "other"}), 422, "bad_query")
    _error(client.put("/exercises/nope", json={**DRILL, "name": "nope"}), 404, "unknown_exercise")
    _error(client.delete("/exercises/seed-t-cube"), 409, "conflict")
    assert client.delete("/exercises/drill").json() == {"name": "drill", "deleted": True}
    _error(client.get("/exercises/drill"), 404, "unknown_exercise")


def test_score_card_against_the_reference_by_hand(client: TestClient, store: Store) -> None:
    assert client.post("/exercises", json=DRILL).status_code == 201
    # no reference yet: the raw metrics, unscored
    first = _trial(store, 0, "ana", 16.0, 0.0)
    card = client.get(f"/trials/{first}/score").json()
    assert card["overall"] is None and card["passed"] is None and "no reference" in card["note"]
    assert [(m["name"], m["value"], m["score"]) for m in card["metrics"]] == [
        ("completion_time_s", 16.0, None),
        ("drops", 0.0, None),
    ]
    for k, (t, d) in enumerate([(10.0, 0.0), (12.0, 0.0), (14.0, 1.0)]):
        _trial(store, 10 + k, "expert", t, d, tags=("reference",))
    mu_t, sd_t = 12.0, 2.0
    mu_d, sd_d = 1 / 3, statistics.stdev([0.0, 0.0, 1.0])
    card = client.get(f"/trials/{first}/score").json()
    t_m, d_m = card["metrics"]
    assert t_m["reference"] == {"mean": mu_t, "sd": sd_t, "n": 3}
    assert t_m["score"] == pytest.approx(100 * (1 - (16 - mu_t) / (3 * sd_t)))  # 2 SD worse: 33.3, yellow
    assert t_m["colour"] == "yellow" and t_m["weight"] == 2.0 and not t_m["safety"]
    assert (d_m["score"], d_m["colour"], d_m["safety"]) == (100.0, "green", True)  # better than μ
    assert card["overall"] == pytest.approx((2 * t_m["score"] + 100) / 3)
    assert card["passed"] is False and card["pass_level"] == 60.0  # 55.6 < 60
    # a fast trial with three drops: a high overall score, failed by the red safety metric
    dropped = _trial(store, 1, "ana", 11.0, 3.0)
    c2 = client.get(f"/trials/{dropped}/score").json()
    k_d = (3.0 - mu_d) / sd_d
    assert k_d > 2 and c2["metrics"][1]["colour"] == "red" and c2["metrics"][1]["score"] == 0.0
    assert c2["overall"] == pytest.approx(2 * 100 / 3) and c2["overall"] >= 60 and c2["passed"] is False
    # two good trials: passed twice, proficient (proficiency_n = 2)
    _trial(store, 2, "ana", 12.0, 0.0)
    _trial(store, 3, "ana", 11.5, 0.0)
    prog = client.get("/operators/ana/progress", params={"exercise": "drill"}).json()
    assert [t["passed"] for t in prog["trials"]] == [False, False, True, True]
    assert prog["pass_streak"] == 2 and prog["proficient"] is True
    assert prog["best"]["overall"] == 100.0 and prog["last"]["overall"] == 100.0
    assert prog["references"]["completion_time_s"] == {"mean": 12.0, "sd": 2.0, "n": 3}
    assert math.isclose(prog["trials"][0]["metrics"]["completion_time_s"]["value"], 16.0)
    assert [m["name"] for m in prog["profile"]] == ["completion_time_s", "drops"]


def test_training_requests_with_errors(client: TestClient, store: Store) -> None:
    assert client.post("/exercises", json=DRILL).status_code == 201
    tid = _trial(store, 0, "ana", 12.0, 0.0)
    _error(client.get("/trials/20270101T000000000-00000000/score"), 404, "unknown_trial")
    _error(client.get("/operators/ana/progress"), 422, "bad_query")
    _error(client.get("/operators/ana/progress", params={"exercise": "nope"}), 404, "unknown_exercise")
    _error(client.get("/operators/nobody/progress", params={"exercise": "drill"}), 404, "unknown_operator")
    _error(client.get(f"/trials/{tid}/score", params={"x": 1}), 422, "bad_query")
    plain = new_trial_id(T0 + 5)
    store.trial_started(
        {
            "id": plain,
            "session": "s",
            "scene": "romans_cell",
            "seed": 0,
            "mode": "teleop",
            "task": "cube",
            "started": T0 + 5,
            "record": str(store.record_path(plain)),
        }  # fmt: skip
    )
    _error(client.get(f"/trials/{plain}/score"), 422, "bad_query")  # not an exercise


def test_sittings_and_the_progress_command(client: TestClient, store: Store, tmp_path: Path) -> None:
    """Trials more than 30 min apart are two sittings; ``teleop-console progress`` writes the
    table (a row per trial) and the plot."""
    from server import cli

    assert client.post("/exercises", json=DRILL).status_code == 201
    for k, (t, d) in enumerate([(10.0, 0.0), (12.0, 0.0), (14.0, 1.0)]):
        _trial(store, k, "expert", t, d, tags=("reference",))
    for k, t in enumerate([18.0, 15.0, 13.0]):  # a first sitting
        _trial(store, 100 + 60 * k, "ana", t, 0.0)
    for k, t in enumerate([12.0, 11.0]):  # two hours later, a second one
        _trial(store, 100 + 7200 + 60 * k, "ana", t, 0.0)
    prog = client.get("/operators/ana/progress", params={"exercise": "drill"}).json()
    assert [t["sitting"] for t in prog["trials"]] == [0, 0, 0, 1, 1]
    s0, s1 = prog["sittings"]
    assert (s0["trials"], s1["trials"], s0["exercises"], s1["start"] - s0["end"]) == (3, 2, ["drill"], 7200 - 120)
    assert s1["overall_mean"] == 100.0 and s0["overall_mean"] < s1["overall_mean"]
    csv_path, png_path = tmp_path / "p.csv", tmp_path / "p.png"
    argv = ["progress", "ana", "--exercise", "drill", "--csv", str(csv_path), "--png", str(png_path)]
    assert cli.main([*argv, "--data-dir", str(store.data_dir)]) == 0
    rows = csv_path.read_text().splitlines()
    assert rows[0].split(",")[:6] == ["n", "trial_id", "started_unix_s", "sitting", "overall", "passed"]
    assert len(rows) == 6 and rows[-1].split(",")[3] == "1"
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png_path.stat().st_size > 10_000
    assert cli.main(["progress", "ana", "--exercise", "nope", "--data-dir", str(store.data_dir)]) == 2


def test_a_trial_that_did_not_complete_never_passes_nor_sets_a_reference(client: TestClient, store: Store) -> None:
    """Stopped after a second, a trial has small times and paths: scored, shown, never passed;
    tagged reference, it is left out of the reference."""
    assert client.post("/exercises", json=DRILL).status_code == 201
    for k, (t, d) in enumerate([(10.0, 0.0), (12.0, 0.0), (14.0, 1.0)]):
        _trial(store, k, "expert", t, d, tags=("reference",))
    _trial(store, 3, "expert", 1.0, 0.0, tags=("reference",), success=False)  # would drag μ down
    quick = _trial(store, 4, "ana", 1.0, 0.0, success=False)
    card = client.get(f"/trials/{quick}/score").json()
    assert card["overall"] == 100.0 and card["completed"] is False and card["passed"] is False
    assert "did not complete" in card["note"]
    assert card["metrics"][0]["reference"] == {"mean": 12.0, "sd": 2.0, "n": 3}


def test_metrics_of_a_record_still_being_written_are_not_kept(client: TestClient, store: Store) -> None:
    """A realtime trial is indexed complete before its writer has written the END block: scored
    then, its training metrics are computed from what is there but not kept."""
    import numpy as np

    from records import columns as rc
    from records.recorder import Recorder

    assert client.post("/exercises", json=DRILL).status_code == 201
    tid = new_trial_id(T0)
    meta = {"id": tid, "session": "s", "scene": "romans_cell", "seed": 0, "mode": "teleop", "task": "cube",
            "started": T0, "dt": 0.001, "record": str(store.record_path(tid)), "exercise": "drill"}  # fmt: skip
    store.trial_started(meta)
    rec = Recorder(store.record_path(tid), meta, dt=0.001)
    cols = rc.segment_columns(["joint_limits"], [], [])
    rec.segment(cols, "teleop", 0)
    for k in range(100):
        rec.row(k, k * 0.001, np.zeros(len(cols)))
    rec.close(None)  # no END block yet
    store.trial_ended(tid, {"reason": "completed", "success": True, "completion_time_s": 0.1}, "complete")
    card = client.get(f"/trials/{tid}/score").json()
    assert [m["name"] for m in card["metrics"]] == ["completion_time_s", "drops"]
    assert store.scoring_row(tid)["metrics"] is None


def test_the_instructors_list_scores_a_running_exercise_trial_so_far(store: Store) -> None:
    """Live score by hand: time refs 10, 12, 14 s (μ 12, σ 2), path refs 1.0, 1.2, 1.4 m (μ 1.2,
    σ 0.2). 15 s so far is 1.5 σ worse: 100 (1 − 1.5/3) = 50, yellow; 1.1 m is better than μ: 100,
    green; weights 2 and 1: (2·50 + 100)/3 = 66.67. Collisions have no reference: unscored."""
    from server.training import Desk

    ex = {
        "name": "live-drill",
        "task": "cube",
        "mode": "teleop",
        "metrics": [
            {"name": "completion_time_s", "weight": 2},
            {"name": "linear_path_m", "weight": 1},
            {"name": "collisions", "weight": 1},
            {"name": "drops", "weight": 1},
        ],
        "pass_level": 60,
    }
    store.put_exercise("live-drill", ex, create=True)
    for k, (t, p) in enumerate(((10.0, 1.0), (12.0, 1.2), (14.0, 1.4))):
        ended_trial(store, k, "expert", t, {"linear_path_m": p}, exercise="live-drill", tags=("reference",))
    running = {
        "exercise": "live-drill",
        "task": "cube",
        "elapsed_s": 15.0,
        "path_m": 1.1,
        "collisions": 2,
        "peak_force_N": 3.0,
    }
    sessions = [{"id": "s1", "owner": None, "clients": 1, "trial": running}, {"id": "s2", "owner": None, "trial": None}]
    desk = Desk(store, lambda: sessions)
    s1, s2 = desk.live_sessions()
    live = s1["trial"]["live_score"]
    assert live["overall"] == pytest.approx(200.0 / 3.0)
    assert live["metrics"]["completion_time_s"] == {"value": 15.0, "score": pytest.approx(50.0), "colour": "yellow"}
    assert live["metrics"]["linear_path_m"]["score"] == 100.0 and live["metrics"]["linear_path_m"]["colour"] == "green"
    assert live["metrics"]["collisions"]["score"] is None  # no reference for it
    assert "drops" not in live["metrics"]  # not a live metric: only at the end
    assert s2["trial"] is None
    from webui.training_tab import sessions_html

    assert "≤ 67 %" in sessions_html([s1, s2])
    # a trial of an exercise without references: no live score, the raw metrics only
    sessions[0] = {"id": "s1", "trial": {**running, "exercise": "seed-t-cube"}}
    assert desk.live_sessions()[0]["trial"]["live_score"] is None
