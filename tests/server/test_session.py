"""The session in-process: control ownership, clutch, e-stop, watchdog, trials, modes."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

import scenes
from records.reader import read_record
from server import protocol as P
from server.cell import default_master_params, scene_regions
from server.errors import BadMessage, ControlTaken, NotController, UnknownMode, WrongClock
from server.session import Session

DOWN = (0.0, 0.0, 1.0, 0.0)  # TCP pointing down: π about y_W (x_S = -x_W, z_S = -z_W), the home orientation


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def lockstep(scene: scenes.Scene, tmp_path: Path, seed: int = 0) -> tuple[Session, str]:
    s = Session(scene, clock="lockstep", seed=seed, data_dir=tmp_path)
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    return s, cid


def pose(p: list[float]) -> P.HandPose:
    return P.HandPose(type="hand_pose", position=p, wxyz=DOWN)


def test_home_pose_and_snapshot(scene: scenes.Scene, tmp_path: Path) -> None:
    s, _ = lockstep(scene, tmp_path)
    snap = s.step(None, 1)
    np.testing.assert_allclose(snap.slave.position, [0.48, 0.0, 0.61], atol=1e-4)
    np.testing.assert_allclose(np.abs(snap.slave.wxyz), DOWN, atol=1e-4)
    assert snap.H == 0.0 and not np.any(snap.tau_c)
    assert snap.geom_xpos.shape == (scene.mj_model.ngeom, 3)
    with pytest.raises(ValueError):
        snap.q[0] = 1.0  # snapshots are read-only
    assert s.summary()["regions"] == s.regions == scene_regions(scene)


def test_regions_are_the_bin_site_and_the_master_workspace(scene: scenes.Scene) -> None:
    r = scene_regions(scene)
    P.WireRegions.model_validate(r)
    data = scene.make_data()
    np.testing.assert_allclose(r["bin"]["center_m"], data.site_xpos[scene.bin_site_id])
    assert r["bin"]["center_m"] == pytest.approx([0.40, -0.58, 0.10])  # cell.xml: bin body + bin_region site
    assert r["bin"]["half_m"] == pytest.approx([0.13, 0.13, 0.10])
    mp = default_master_params(np.zeros(3), np.eye(3))
    assert r["workspace"] == {"center_m": list(mp.workspace_center_m), "half_m": list(mp.workspace_half_extents_m)}


def test_slave_follows_the_hand(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path)
    s.handle(cid, pose([0.55, 0.05, 0.45]))
    snap = s.step(cid, 2500)
    np.testing.assert_allclose(snap.slave.position, [0.55, 0.05, 0.45], atol=3e-3)
    np.testing.assert_allclose(snap.master.position, snap.slave.position, atol=3e-3)


def test_only_the_controller_moves_the_robot(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path)
    other = s.connect()
    with pytest.raises(ControlTaken):
        s.handle(other, P.TakeControl(type="take_control"))
    with pytest.raises(NotController):
        s.handle(other, pose([0.3, 0.3, 0.3]))
    with pytest.raises(NotController):
        s.handle(other, P.ReleaseControl(type="release_control"))
    s.disconnect(cid)  # a disconnect releases control
    assert s.controller is None
    s.handle(other, P.TakeControl(type="take_control"))
    assert s.controller == other
    third = s.connect()  # the instructor takes over: the previous controller's commands are refused
    s.handle(third, P.TakeControl(type="take_control", override=True))
    assert s.controller == third
    with pytest.raises(NotController):
        s.handle(other, pose([0.3, 0.3, 0.3]))


def test_clutch_decouples_and_release_does_not_jump(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path)
    s.handle(cid, P.Clutch(type="clutch", engaged=True))
    s.handle(cid, pose([0.40, -0.10, 0.50]))
    snap = s.step(cid, 1500)
    np.testing.assert_allclose(snap.slave.position, [0.48, 0.0, 0.61], atol=1e-3)  # decoupled
    np.testing.assert_allclose(snap.master.position, [0.40, -0.10, 0.50], atol=3e-3)
    s.handle(cid, P.Clutch(type="clutch", engaged=False))
    snap = s.step(cid, 800)
    np.testing.assert_allclose(snap.slave.position, [0.48, 0.0, 0.61], atol=1e-3)  # no jump
    s.handle(cid, pose([0.45, -0.10, 0.50]))  # 5 cm in +x from the re-anchored hand
    snap = s.step(cid, 2000)
    np.testing.assert_allclose(snap.slave.position, [0.53, 0.0, 0.61], atol=3e-3)


def test_estop_holds_and_anyone_can_engage_it(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path)
    watcher = s.connect()
    s.handle(watcher, P.EStop(type="estop", engaged=True))
    s.handle(cid, pose([0.60, 0.1, 0.40]))
    snap = s.step(cid, 1000)
    assert snap.estop
    np.testing.assert_allclose(snap.slave.position, [0.48, 0.0, 0.61], atol=1e-3)
    with pytest.raises(NotController):
        s.handle(watcher, P.EStop(type="estop", engaged=False))
    s.handle(cid, P.EStop(type="estop", engaged=False))
    snap = s.step(cid, 500)
    assert not snap.estop
    np.testing.assert_allclose(snap.slave.position, [0.48, 0.0, 0.61], atol=1e-3)  # re-anchored


def test_step_outside_lockstep_and_unknown_mode(scene: scenes.Scene, tmp_path: Path) -> None:
    s = Session(scene, clock="fast", data_dir=tmp_path)
    with pytest.raises(WrongClock):
        s.step(None, 1)
    with pytest.raises(UnknownMode):
        Session(scene, clock="lockstep", mode="warp", data_dir=tmp_path)


def test_watchdog_holds_the_slave_in_realtime(scene: scenes.Scene, tmp_path: Path) -> None:
    s = Session(scene, clock="realtime", data_dir=tmp_path)
    s.start()
    try:
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        s.handle(cid, pose([0.48, 0.0, 0.30]))  # far below: the slave starts moving down
        time.sleep(0.1)
        assert not s.snapshot().watchdog_hold
        time.sleep(0.35)  # silence > 200 ms
        a = s.snapshot()
        time.sleep(0.3)
        b = s.snapshot()
        assert a.watchdog_hold and b.watchdog_hold
        assert np.linalg.norm(b.slave.position - a.slave.position) < 2e-3
        s.handle(cid, P.Ping(type="ping"))
        time.sleep(0.1)
        c = s.snapshot()
        assert not c.watchdog_hold
        # resuming re-anchors like a clutch release: the slave does not jump
        assert np.linalg.norm(c.slave.position - b.slave.position) < 2e-3
    finally:
        s.close()


def test_trial_records_and_stops(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path)
    s.handle(cid, P.TrialStart(type="trial_start", task="cube"))
    s.handle(cid, pose([0.50, 0.0, 0.55]))
    s.step(cid, 5000)
    s.handle(cid, P.TrialStop(type="trial_stop"))
    snap = s.step(cid, 1)
    assert snap.trial_seq == 1 and snap.trial_summary is not None
    summ = snap.trial_summary
    assert summ["reason"] == "stopped" and not summ["success"]
    straight = np.hypot(0.02, 0.06)  # a step of the hand: the path overshoots a little
    assert straight - 2e-3 < summ["linear_path_m"] < 1.5 * straight
    rec = read_record(Path(summ["record"]))  # every tick of the trial, in the store's record
    assert rec.rows == summ["ticks"] and rec.summary is not None and rec.summary["reason"] == "stopped"
    assert s.store.get_trial(summ["id"])["status"] == "complete"


@pytest.mark.parametrize("hand", [[0.5, 0.45, 0.7], [0.9, 0.0, 0.3], [0.98, 0.0, 0.3], [1.0, -0.5, 0.1]])
def test_cue_equilibrium_at_a_constraint_does_not_limit_cycle(
    scene: scenes.Scene, tmp_path: Path, hand: list[float]
) -> None:
    """Hand held past a joint limit or past full reach (elbow singularity): no chatter."""
    s, cid = lockstep(scene, tmp_path)
    s.handle(cid, pose(hand))
    s.step(cid, 3000)
    forces, positions = [], []
    for _ in range(200):
        snap = s.step(cid, 10)
        forces.append(np.linalg.norm(snap.tau[:3]))
        positions.append(snap.slave.position)
    assert snap.H > 0.0 and np.mean(forces) > 1.0  # the cue is active
    assert np.std(forces) < 0.5  # N
    assert np.max(np.std(positions, axis=0)) < 1e-3  # m (it may creep along a level set of H)
    assert snap.H < 90.0  # the slave was not driven onto the cap of the cost (block_deeper)


def test_an_exercise_sets_its_mode_and_tuning_and_ends_at_its_time_limit(scene: scenes.Scene, tmp_path: Path) -> None:
    """``trial_start {exercise}``: the stored exercise's mode and assistance switch are applied
    before its trial, the trial is indexed with the exercise, ends ``time_limit``, and scores."""
    from server import training

    s, cid = lockstep(scene, tmp_path)
    spec = {
        "name": "short",
        "task": "cube",
        "mode": "integral",
        "tuning": {"assist_guidance": False},
        "time_limit_s": 1.0,
        "metrics": ["completion_time_s", "drops"],
    }
    s.store.put_exercise("short", spec, create=True)
    with pytest.raises(BadMessage) as info:
        s.handle(cid, P.TrialStart(type="trial_start", exercise="nope"))
    assert info.value.code == "unknown_exercise"
    with pytest.raises(BadMessage):
        s.handle(cid, P.TrialStart(type="trial_start", exercise="short", task="all"))
    s.handle(cid, P.Tune(type="tune", params={"assist_constraints": False}))  # the session's own
    s.handle(cid, P.TrialStart(type="trial_start", exercise="short", operator="ana"))
    assert s.tuning["assist_guidance"] is False and s.tuning["assist_constraints"] is True  # defaults + its own
    snap = s.step(cid, 999)
    assert snap.mode == "integral" and snap.trial_summary is None
    snap = s.step(cid, 2)
    summ = snap.trial_summary
    assert summ is not None and summ["reason"] == "time_limit" and summ["exercise"] == "short"
    assert summ["completion_time_s"] == pytest.approx(1.0, abs=2e-3)
    stored = s.store.get_trial(summ["id"])
    assert stored["exercise"] == "short" and stored["end_reason"] == "time_limit"
    assert stored["assistance"]["guidance"] is False and stored["operator"] == "ana"
    card = training.score_trial(s.store, summ["id"])
    assert card["overall"] is None and [m["name"] for m in card["metrics"]] == ["completion_time_s", "drops"]
    assert s.store.scoring_row(summ["id"])["metrics"]["drops"] == 0.0  # computed from the record once, kept
