"""Mode ``coaching`` in an in-process cell (seed 004 on the tick): a cycle along the taught path,
stiff across it and compliant along it, ν following the operator (eq. 27), the path learned at
the cycle's end (eq. 19-22), teaching a path, coaching (eq. 30); the session's refusals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import scenes
from records.store import Store
from server import protocol as P
from server.cell import SetDemonstrations
from server.demonstrations import Demonstration, DemonstrationSet
from server.errors import BadMessage, ModeUnavailable
from server.modes.coaching import TANK_J
from server.session import Session
from tests.server.cellrig import LocalCell

DUR = 2.0  # the taught path's duration, s


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _path(p0: np.ndarray, T: int = 400) -> np.ndarray:
    u = np.linspace(0.0, 1.0, T)
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    return p0 + np.stack([0.2 * mj, 0.08 * np.sin(np.pi * mj), -0.05 * mj], 1)


def _cell(scene: scenes.Scene, tmp_path: Path) -> tuple[LocalCell, np.ndarray, list[float]]:
    c = LocalCell(scene, tmp_path)
    snap = c.step("c", 5)
    p0 = np.array(snap.master.position)
    path = _path(p0)
    X = np.hstack([path, np.zeros((len(path), 3))])
    demo = Demonstration("t1", "wooden_cube", np.zeros(3), X, DUR, 0.3)
    c.handle("c", SetDemonstrations(DemonstrationSet.of([demo])))
    c.handle("c", P.Mode(type="mode", mode="coaching"))
    c.step("c", 60)  # the first table (slow work)
    return c, path, list(snap.hand.wxyz)


def _drive(c: LocalCell, points: np.ndarray, wxyz: list[float], duration_s: float, every: int = 10) -> list[Any]:
    """The operator's hand along ``points`` in ``duration_s``; the states every ``every`` ticks."""
    out = []
    n = int(duration_s * 1000 / every)
    for k in range(n):
        i = min(len(points) - 1, int((k + 1) / n * (len(points) - 1)))
        c.handle("c", P.HandPose(type="hand_pose", position=points[i].tolist(), wxyz=wxyz))
        out.append(c.step("c", every).state_message())
    return out


def test_a_cycle_runs_along_the_path_and_its_end_learns_a_new_version(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    ms = c.snapshot().state_message()["mode_state"]
    assert ms["substate"] == "cooperate" and ms["path_version"] == 0 and ms["n_paths"] == 1
    off = np.array([0.0, 0.0, 0.02])  # the operator runs 2 cm above the path
    rows = _drive(c, path + off, wxyz, DUR)
    mid = rows[len(rows) // 2]["mode_state"]
    assert mid["cycle_state"] == "running" and 0.0 < mid["s"] < 1.0 and 0.0 <= mid["tank_J"] <= TANK_J
    assert mid["k_perp"][0] == pytest.approx(100.0, rel=0.05)  # k_init at speed (ρ ≈ 1, Σ = s₀ I)
    assert mid["k_x"] == pytest.approx(50.0)
    rows += _drive(c, np.repeat((path + off)[-1:], 10, 0), wxyz, 1.5)  # hold at the end: the cycle ends
    last = rows[-1]["mode_state"]
    assert last["cycle"] == 1 and last["path_version"] == 1 and last["cycle_state"] == "waiting"
    new = c.mode._path.table
    i = len(new.t) // 2
    # eq. 19 with ζ = 0.4: the path moved toward the handle's (which ran above it, pulled back down)
    assert 0.002 < new.p[i, 2] - np.interp(new.t[i], np.linspace(0, DUR, len(path)), path[:, 2]) < 0.02
    plan = c.mode.plan_message()
    assert plan["type"] == "coaching_path" and plan["path_version"] == 1 and len(plan["points"]) <= 400
    P.CoachingPath.model_validate({**plan, "key": "k"})


def test_stiff_across_the_path_and_compliant_along_it(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    c.handle("c", P.Tune(type="tune", params={"coaching_k_init_N_per_m": 1000.0}))
    rows = _drive(c, path[: len(path) // 2], wxyz, DUR * 0.5)  # at the taught speed to the middle
    ms = rows[-1]["mode_state"]
    assert ms["rho"] > 0.9
    K = c.mode._K[:3, :3]
    t = np.array(ms["frame"][:3])
    across = np.array(ms["frame"][3:6])
    assert t @ K @ t == pytest.approx(ms["k_x"], rel=0.05)
    assert across @ K @ across > 5.0 * (t @ K @ t)


def test_nu_follows_the_operator_faster_and_slower(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    fast = _drive(c, path, wxyz, DUR / 2.0)
    assert min(r["mode_state"]["nu"] for r in fast) < 0.8  # ahead of the reference: faster (eq. 27)
    c2, path2, wxyz2 = _cell(scene, tmp_path / "b")
    slow = _drive(c2, path2[: len(path2) // 2], wxyz2, DUR * 1.5)
    assert max(r["mode_state"]["nu"] for r in slow) > 1.5  # lagging: slower


def test_slowing_down_coaches_and_the_reference_follows_the_handle(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    n = len(path)
    rows = _drive(c, path[: n // 3], wxyz, DUR / 3)  # at the taught speed to a third
    assert rows[-1]["mode_state"]["substate"] == "cooperate"
    side = path[n // 3] + np.array([0.0, 0.0, 0.08])  # then slowly 8 cm off the path
    rows = _drive(c, np.linspace(path[n // 3], side, 50), wxyz, 2.0)
    subs = {r["mode_state"]["substate"] for r in rows}
    assert "coach" in subs
    zetas = [r["mode_state"]["zeta"] for r in rows]
    assert max(zetas) == pytest.approx(0.8) and min(zetas) == pytest.approx(0.4)
    follow = [r for r in rows if r["mode_state"]["zeta"] >= 0.8 - 1e-9]
    assert follow and all(r["mode_state"]["k_perp"] == [0.0, 0.0] for r in follow)


def test_teaching_a_path_replaces_it_and_too_short_a_path_says_why(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    c.handle("c", P.ModeSubstate(type="mode_substate", substate="teach_path"))
    c.step("c", 20)
    c.handle("c", P.ModeSubstate(type="mode_substate", substate="cooperate"))
    ms = c.step("c", 60).state_message()["mode_state"]
    assert ms["teach_error"] == "the handle did not move" and ms["path_version"] == 0
    c.handle("c", P.ModeSubstate(type="mode_substate", substate="teach_path"))
    p0 = path[0]
    line = p0 + np.linspace(0.0, 1.0, 100)[:, None] * np.array([0.0, -0.15, 0.0])
    rows = _drive(c, line, wxyz, 1.5)
    assert all(r["mode_state"]["substate"] == "teach_path" for r in rows)
    assert all(r["mode_state"].get("tau_coach") is None for r in rows)  # compliant: no coaching cue
    c.handle("c", P.ModeSubstate(type="mode_substate", substate="cooperate"))
    ms = c.step("c", 60).state_message()["mode_state"]
    assert ms["teach_error"] is None and ms["path_version"] == 1
    tab = c.mode._path.table
    np.testing.assert_allclose(tab.p[-1], line[-1], atol=0.01)  # the new path ends where the hand stopped


def test_the_learned_path_survives_a_reset(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    _drive(c, path, wxyz, DUR)
    _drive(c, np.repeat(path[-1:], 5, 0), wxyz, 1.5)
    assert c.mode._path.path_version == 1
    c.handle("c", P.Reset(type="reset"))
    ms = c.step("c", 5).state_message()["mode_state"]
    assert ms["path_version"] == 1 and ms["cycle"] == 1


def test_entering_coaching_without_a_taught_path_is_refused(scene: scenes.Scene, tmp_path: Path) -> None:
    store = Store(tmp_path)
    with pytest.raises(ModeUnavailable, match="needs a taught path.*'taught_path'.*there are none"):
        Session(scene, clock="lockstep", store=store, mode="coaching")
    sess = Session(scene, clock="lockstep", store=store)
    try:
        cid = sess.connect()
        sess.handle(cid, P.TakeControl(type="take_control"))
        with pytest.raises(ModeUnavailable) as err:
            sess.handle(cid, P.Mode(type="mode", mode="coaching"))
        assert err.value.code == "mode_unavailable"
        assert sess.step(cid, 5).mode == "teleop"
        with pytest.raises(BadMessage, match="has no sub-state 'teach_path'"):
            sess.handle(cid, P.ModeSubstate(type="mode_substate", substate="teach_path"))
    finally:
        sess.close()


def test_a_handle_left_at_the_start_does_not_run_a_cycle(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    hand = c.snapshot().hand
    for _ in range(50):  # 5 s, the hand held at home (the path's start)
        c.handle("c", P.HandPose(type="hand_pose", position=list(hand.position), wxyz=list(hand.wxyz)))
        ms = c.step("c", 100).state_message()["mode_state"]
    assert ms["cycle_state"] == "armed" and ms["cycle"] == 0 and ms["path_version"] == 0
    assert max(abs(v) for v in ms["tau_coach"]) < 1e-9  # no cue until the cycle begins
    rows = _drive(c, path[:100], wxyz, 0.5)
    assert rows[-1]["mode_state"]["cycle_state"] == "running"


def test_a_table_arriving_mid_cycle_restarts_it_and_stale_failures_are_ignored(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    from server.jobs import Job, JobFailed
    from server.modes.coaching import PathTable, learn_job

    c, path, wxyz = _cell(scene, tmp_path)
    _drive(c, path[:120], wxyz, 0.6)
    mode = c.mode
    assert mode._state == "running"
    old = mode._path
    mode._pending = Job("coaching_learn", learn_job)  # a learning job pending
    mode.apply_job(JobFailed("coaching_fit", "boom"))  # a superseded kind's failure: still pending
    assert mode._pending is not None
    mode._pending_token = 99
    new = PathTable(99, old.dataset_version, 0, old.table, old.zone)
    mode.apply_job(new)  # the pending job's table mid-cycle: the cycle restarts on it
    assert mode._pending is None and mode._state == "waiting" and mode._path.path_version == old.path_version + 1


def test_a_stored_path_is_taken_over_unless_the_cell_has_learned_further(scene: scenes.Scene, tmp_path: Path) -> None:
    import pickle

    from server.cell import SetKept

    c, path, wxyz = _cell(scene, tmp_path)
    first = pickle.dumps(c.mode.kept())  # the taught path's fit: version 0, nothing worth keeping
    assert c.mode.kept_key() is None
    _drive(c, path, wxyz, DUR)
    _drive(c, np.repeat(path[-1:], 10, 0), wxyz, 1.5)  # hold at the end: the cycle ends, is learned
    assert c.mode._path.path_version == 1
    key = c.mode.kept_key()
    assert key is not None and key.startswith(c.mode.demos.version)
    events = [e for e in c.cell.take_events() if e[0] == "kept"]
    assert events and events[-1][1][:2] == ("coaching", key)  # for the session to store
    learned = pickle.dumps(c.mode.kept())
    c.handle("c", SetKept("coaching", first))  # older than what this cell learned: kept its own
    c.handle("c", SetKept("coaching", b"not a pickle"))  # unreadable: ignored
    assert c.step("c", 5).state_message()["mode_state"]["path_version"] == 1
    # a fresh cell on the same taught path takes the stored one over
    c2, _, _ = _cell(scene, tmp_path / "2")
    assert c2.mode._path.path_version == 0
    c2.handle("c", SetKept("coaching", learned))
    ms = c2.step("c", 5).state_message()["mode_state"]
    assert ms["path_version"] == 1 and ms["cycle"] == 1
    np.testing.assert_array_equal(c2.mode._path.table.p, c.mode._path.table.p)


def test_a_cycle_ending_just_before_a_reset_is_still_learned(scene: scenes.Scene, tmp_path: Path) -> None:
    c, path, wxyz = _cell(scene, tmp_path)
    _drive(c, path, wxyz, DUR)
    for _ in range(3000):  # hold at the end until the cycle ends (its learning asked for, not yet run)
        c.handle("c", P.HandPose(type="hand_pose", position=path[-1].tolist(), wxyz=wxyz))
        c.cell.tick()
        if c.mode._cycles == 1:
            break
    assert c.mode._cycles == 1 and c.mode._pending is not None and c.mode._path.path_version == 0
    c.handle("c", P.Reset(type="reset"))  # a new instance of the mode, before the slow work ran
    ms = c.step("c", 200).state_message()["mode_state"]
    assert ms["path_version"] == 1 and ms["cycle"] == 1
