"""Re-execution (server.reexecute): a trial's start state and recorded inputs give its states again,
bit for bit, whichever clock recorded it."""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

import scenes
from records.reader import read_blobs, read_record
from records.recorder import Recorder
from records.store import Store, new_trial_id
from server import protocol as P
from server.cell import SetTuning
from server.reexecute import CELL_STATE, ReexecutionFailed, Report, reexecute
from server.session import Session
from tests.server.cellrig import LocalCell
from tests.waiting import wait_until

DOWN = (0.0, 0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _hand(k: int) -> P.HandPose:
    return P.HandPose(type="hand_pose", position=[0.48 + 0.002 * k, 0.001 * k, 0.6 - 0.002 * k], wxyz=DOWN)


def _lockstep_trial(scene: scenes.Scene, tmp_path: Path, mode: str) -> Path:
    c = LocalCell(scene, tmp_path, mode=mode)
    c.step("c", 50)
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    for k in range(40):
        c.handle("c", _hand(k))
        if k == 12:
            c.handle("c", P.Clutch(type="clutch", engaged=True))
        if k == 18:
            c.handle("c", P.Clutch(type="clutch", engaged=False))
        if k == 25:
            c.handle("c", P.Gripper(type="gripper", width_m=0.03))
        c.step("c", 20)
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 1)
    return Path(c.cell.trial_summaries[-1]["record"])


@pytest.mark.parametrize("mode", ["teleop", "guided", "fixed", "integral"])
def test_a_lockstep_trial_reexecutes_bit_for_bit(scene: scenes.Scene, tmp_path: Path, mode: str) -> None:
    path = _lockstep_trial(scene, tmp_path, mode)
    rep = reexecute(path, scene)
    assert isinstance(rep, Report)
    assert rep.identical, rep.first_divergence
    assert rep.ticks == read_record(path).rows == 800 and rep.max_abs_diff == 0.0
    assert rep.end_reason == rep.reexecuted_end_reason == "stopped"
    assert rep.commands >= 43 and rep.job_results > 0  # the camera arm's 30 Hz steps at least
    assert rep.to_json()["identical"] is True


def test_a_missing_input_shows_as_a_divergence(
    scene: scenes.Scene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The comparison is not vacuous: re-executing without one recorded command diverges, and says where."""
    path = _lockstep_trial(scene, tmp_path, "teleop")
    from server import reexecute as rx

    real = rx._command  # noqa: SLF001

    def drop_the_clutch(d: dict) -> object:
        return real({"type": "SetWatchdog", "hold": False} if d.get("type") == "clutch" else d)

    monkeypatch.setattr(rx, "_command", drop_the_clutch)
    rep = reexecute(path, scene)
    assert not rep.identical and rep.max_abs_diff > 0.0
    assert rep.first_divergence is not None and rep.first_divergence["tick"] is not None
    # the first unequal number is at or after the clutch's tick
    clutch_tick = min(t for t, kind, d in read_record(path).events if kind == "command" and d["type"] == "clutch")
    assert rep.first_divergence["tick"] >= clutch_tick


def test_a_record_without_a_start_state_is_refused(
    scene: scenes.Scene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from server import reexecute as rx

    monkeypatch.setattr(rx, "CELL_STATE", "not_a_start_state")  # a record as older consoles wrote it
    path = _lockstep_trial(scene, tmp_path, "teleop")
    monkeypatch.undo()
    assert CELL_STATE not in [h["kind"] for h, _ in read_blobs(path)]
    with pytest.raises(ReexecutionFailed, match="no start state"):
        reexecute(path, scene)


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["realtime", "fast"])
def test_a_trial_recorded_in_a_cell_process_reexecutes_bit_for_bit(
    scene: scenes.Scene, tmp_path: Path, clock: str
) -> None:
    """Commands arrive while the cell ticks on its own clock (and, in realtime, slow-work results
    come from the worker whenever they are done): the record's inputs still give its states."""
    s = Session(scene, clock=clock, data_dir=tmp_path, mode="integral")
    try:
        s.start()
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        assert wait_until(lambda: s.snapshot().tick > 300)
        s.handle(cid, P.TrialStart(type="trial_start", task="all"))
        assert wait_until(lambda: s.snapshot().trial.active)
        for k in range(40):
            s.handle(cid, _hand(k))
            if k == 20:
                s.handle(cid, P.Tune(type="tune", params={"integral_k_u_per_s": 0.2}))
            time.sleep(0.02)
        s.handle(cid, P.TrialStop(type="trial_stop"))
        assert wait_until(lambda: not s.snapshot().trial.active)
        (path,) = (tmp_path / "records").glob("*.tcr")
        assert wait_until(lambda: read_record(path).ended)
    finally:
        s.close()
    rep = reexecute(path, scene)
    assert rep.clock == clock
    assert rep.identical, rep.first_divergence
    assert rep.ticks == read_record(path).rows > 100
    assert rep.commands > 40 and rep.job_results > 0
    events = read_record(path).events
    # the tune reached the cell as the session's whole validated tuning, and was replayed
    assert any(k == "command" and d["type"] == SetTuning.__name__ for _, k, d in events)


def test_the_start_state_holds_the_mode_and_the_trial(scene: scenes.Scene, tmp_path: Path) -> None:
    path = _lockstep_trial(scene, tmp_path, "integral")
    (data,) = [d for h, d in read_blobs(path) if h["kind"] == CELL_STATE]
    assert len(data) < 2_000_000
    for module in (b"server.modes.integral", b"server.camera_arm", b"server.metrics", b"control.master"):
        assert module in data, module  # the mode, the camera arm's tracker, the trial, the master
    with pytest.raises(pickle.UnpicklingError):
        pickle.loads(data)  # it refers to the scene and the runner by name: only restore() reads it


def test_the_api_reexecutes_a_stored_trial_in_a_process_of_its_own(
    scene: scenes.Scene, tmp_path: Path, store: Store, client: TestClient
) -> None:
    path = _lockstep_trial(scene, store.data_dir, "guided")
    rec = read_record(path)
    meta = {**rec.meta, "record": str(path)}
    store.trial_started(meta)
    store.trial_ended(meta["id"], dict(rec.summary or {}), "complete")
    r = client.post(f"/trials/{meta['id']}/reexecute")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["identical"] is True and body["ticks"] == rec.rows and body["trial_id"] == meta["id"]
    assert body["clock"] == "lockstep" and body["first_divergence"] is None
    # a record with no start state (an older console's): 409, and the trial is unchanged
    old = new_trial_id()
    m = {**meta, "id": old, "record": str(store.record_path(old))}
    w = Recorder(store.record_path(old), m, dt=0.001)
    w.segment(["a"], "teleop", 0)
    w.row(0, 0.0, np.array([1.0]))
    w.close({"reason": "stopped"})
    store.trial_started(m)
    store.trial_ended(old, {"reason": "stopped"}, "complete")
    r = client.post(f"/trials/{old}/reexecute")
    assert r.status_code == 409 and r.json()["code"] == "not_reexecutable", r.text
    assert "no start state" in r.json()["message"]
    assert store.get_trial(old)["status"] == "complete"
    assert client.post("/trials/19990101T000000000-00000000/reexecute").status_code == 404


def test_a_trial_that_enters_mode_learned_reexecutes_bit_for_bit(scene: scenes.Scene, tmp_path: Path) -> None:
    """The demonstrations handed to the cell mid-trial are a recorded input like any other."""
    from server.cell import SetDemonstrations
    from server.demonstrations import Demonstration, DemonstrationSet

    c = LocalCell(scene, tmp_path)
    c.step("c", 50)
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    s = c.sim.data.xpos[scene.object("wooden_cube").body_id].copy()
    u = np.linspace(0.0, 1.0, 40)[:, None]
    paths = [np.hstack([[0.48, 0.03, 0.6] + u * [0.05, -0.1 - 0.01 * k, -0.3], np.zeros((40, 3))]) for k in range(3)]
    demos = [Demonstration(f"d{k}", "wooden_cube", s + [0.01 * k, 0, 0], X, 1.5, 0.3) for k, X in enumerate(paths)]
    for k in range(30):
        c.handle("c", _hand(k))
        if k == 5:
            c.handle("c", SetDemonstrations(DemonstrationSet.of(demos)))
            c.handle("c", P.Mode(type="mode", mode="learned"))
        c.step("c", 20)
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 1)
    path = Path(c.cell.trial_summaries[-1]["record"])
    rec = read_record(path)
    assert [seg.mode for seg in rec.segments] == ["teleop", "learned"]
    assert "mode_tau_learn_1" in rec.segments[1].columns
    assert np.nanmax(np.abs(rec.segments[1].column("mode_tau_learn_1"))) > 0.1  # the cue acted
    rep = reexecute(path, scene)
    assert rep.identical, rep.first_divergence
    assert rep.ticks == rec.rows == 600 and rep.max_abs_diff == 0.0


def test_a_trial_in_mode_coaching_with_a_learned_cycle_reexecutes_bit_for_bit(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    """The taught path, the first table and each cycle's learned table (slow work) are recorded
    inputs; the learned path the cell kept from before the trial is in its start state."""
    from server.cell import SetDemonstrations
    from server.demonstrations import Demonstration, DemonstrationSet

    c = LocalCell(scene, tmp_path)
    p0 = np.array(c.step("c", 5).master.position)
    u = np.linspace(0.0, 1.0, 200)[:, None]
    path = p0 + u * [0.15, 0.05, -0.05] + np.sin(np.pi * u) * [0.0, 0.04, 0.0]
    X = np.hstack([path, np.zeros((200, 3))])
    c.handle(
        "c", SetDemonstrations(DemonstrationSet.of([Demonstration("t1", "wooden_cube", np.zeros(3), X, 1.0, 0.2)]))
    )
    c.handle("c", P.Mode(type="mode", mode="coaching"))
    c.step("c", 60)
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    for k in range(80):  # along the path in 1.2 s, then held: a cycle ends mid-trial
        i = min(199, int(k / 60 * 199))
        c.handle("c", P.HandPose(type="hand_pose", position=(path[i] + [0, 0, 0.01]).tolist(), wxyz=DOWN))
        c.step("c", 20)
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 1)
    assert c.mode._path.path_version == 1
    rec_path = Path(c.cell.trial_summaries[-1]["record"])
    rec = read_record(rec_path)
    assert [seg.mode for seg in rec.segments] == ["coaching"]
    assert np.nanmax(np.abs(rec.segments[0].column("mode_tau_coach_1"))) > 0.1
    rep = reexecute(rec_path, scene)
    assert rep.identical, rep.first_divergence
    assert rep.ticks == rec.rows


def test_a_learned_path_from_the_store_taken_mid_trial_reexecutes_bit_for_bit(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    """``SetKept`` (what an earlier cell's mode coaching learned, from the store) applied during a
    trial: its bytes are recorded beside the command, and the re-execution applies them again."""
    import pickle

    from records.reader import read_blobs
    from server.cell import KEPT_BLOB, SetDemonstrations, SetKept
    from server.demonstrations import Demonstration, DemonstrationSet

    c1 = LocalCell(scene, tmp_path / "1")
    p0 = np.array(c1.step("c", 5).master.position)
    u = np.linspace(0.0, 1.0, 200)[:, None]
    path = p0 + u * [0.15, 0.05, -0.05] + np.sin(np.pi * u) * [0.0, 0.04, 0.0]
    demos = DemonstrationSet.of([Demonstration("t1", "wooden_cube", np.zeros(3), np.hstack([path, np.zeros((200, 3))]),
                                               1.0, 0.2)])  # fmt: skip
    c1.handle("c", SetDemonstrations(demos))
    c1.handle("c", P.Mode(type="mode", mode="coaching"))
    c1.step("c", 60)
    for k in range(80):  # one learned cycle
        i = min(199, int(k / 60 * 199))
        c1.handle("c", P.HandPose(type="hand_pose", position=(path[i] + [0, 0, 0.01]).tolist(), wxyz=DOWN))
        c1.step("c", 20)
    assert c1.mode._path.path_version == 1
    blob = pickle.dumps(c1.mode.kept())
    c2 = LocalCell(scene, tmp_path / "2")
    c2.step("c", 5)
    c2.handle("c", P.TrialStart(type="trial_start", task="cube"))
    c2.step("c", 50)
    c2.handle("c", SetDemonstrations(demos))
    c2.handle("c", SetKept("coaching", blob))
    c2.handle("c", P.Mode(type="mode", mode="coaching"))
    for k in range(30):
        c2.handle("c", P.HandPose(type="hand_pose", position=(path[min(199, 3 * k)] + [0, 0, 0.01]).tolist(),
                                  wxyz=DOWN))  # fmt: skip
        ms = c2.step("c", 20).state_message()["mode_state"]
    assert ms["path_version"] == 1
    c2.handle("c", P.TrialStop(type="trial_stop"))
    c2.step("c", 1)
    rec_path = Path(c2.cell.trial_summaries[-1]["record"])
    kept = [data for head, data in read_blobs(rec_path) if head["kind"] == KEPT_BLOB]
    assert kept == [blob]
    event = [d for _t, k, d in read_record(rec_path).events if k == "command" and d.get("type") == "SetKept"]
    assert event == [{"type": "SetKept", "mode": "coaching", "blob_bytes": len(blob)}]
    rep = reexecute(rec_path, scene)
    assert rep.identical, rep.first_divergence
