"""The packed snapshot frame (server.snapshot_frame): what the tick writes is what a reader gets."""

from __future__ import annotations

import os
import pickle
import threading
from pathlib import Path

import numpy as np
import pytest

import scenes
from control.rotations import matrix_to_quat
from server import protocol as P
from server.shm import SnapshotBuffer
from server.snapshot_frame import FIXED_FIELDS, OBJECT_WIDTH, Layout, Unpacker
from tests.server.cellrig import LocalCell

DOWN = (0.0, 0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def test_the_layout_places_every_field_once_and_pickles_small() -> None:
    lay = Layout(n_geoms=5, n_qpos=9, objects=("a", "b"))
    fixed = sum(n for _, n in FIXED_FIELDS)
    assert lay.size == fixed + 2 * OBJECT_WIDTH + 5 * 7 + 9
    covered = np.zeros(lay.size, dtype=int)
    for sl in lay.at.values():
        covered[sl] += 1
    assert np.all(covered == 1)  # no gap, no overlap
    back = pickle.loads(pickle.dumps(lay))
    assert back == lay and back.at == lay.at and back.size == lay.size


def test_an_unpacked_snapshot_is_the_cell_state_of_that_tick(scene: scenes.Scene, tmp_path: Path) -> None:
    names = tuple(o.name for o in scene.objects)
    present = names[:-1]  # one object parked: it must not appear
    c = LocalCell(scene, tmp_path, objects=present)
    c.handle("c", P.TrialStart(type="trial_start", task="all"))
    c.handle("c", P.HandPose(type="hand_pose", position=[0.45, 0.05, 0.55], wxyz=DOWN))
    c.handle("c", P.Clutch(type="clutch", engaged=True))
    snap = c.step("c", 300)
    cell, sim = c.cell, c.sim
    data = sim.data
    assert snap.tick == cell.tick_count == 300 and snap.t == pytest.approx(sim.t)
    assert snap.mode == "teleop" and snap.clock == "lockstep"
    np.testing.assert_array_equal(snap.q, sim.q)
    p_s, R_s = sim.tcp_pose()
    np.testing.assert_array_equal(snap.slave.position, p_s)
    np.testing.assert_array_equal(snap.slave.wxyz, matrix_to_quat(R_s))
    np.testing.assert_array_equal(snap.master.position, cell.master_state.p)
    np.testing.assert_array_equal(snap.hand.position, [0.45, 0.05, 0.55])
    np.testing.assert_array_equal(snap.qpos, data.qpos)
    np.testing.assert_array_equal(snap.geom_xpos, data.geom_xpos)
    assert snap.geom_wxyz.shape == (scene.mj_model.ngeom, 4)
    np.testing.assert_allclose(np.linalg.norm(snap.geom_wxyz, axis=1), 1.0, atol=1e-12)
    assert set(snap.objects) == set(present)
    for o in scene.objects:
        if o.name in present:
            np.testing.assert_array_equal(snap.objects[o.name].position, data.xpos[o.body_id])
            np.testing.assert_array_equal(snap.objects[o.name].wxyz, data.xquat[o.body_id])
    assert snap.clutch and not snap.estop and not snap.watchdog_hold
    assert snap.guide_index is None and snap.selected_object is None
    assert snap.trial.active and snap.trial.task == "all" and snap.trial.elapsed_s == pytest.approx(0.3)
    assert snap.trial.collisions == 0 and isinstance(snap.trial.collisions, int)
    assert snap.H_terms.keys() == cell._out.H_terms.keys()  # noqa: SLF001
    assert snap.extras["camera"] == cell.camera_arm.status()
    np.testing.assert_array_equal(snap.extras["tau_h"], cell.tau_h)
    for a in (snap.q, snap.tau, snap.qpos, snap.geom_xpos, snap.slave.position):
        assert not a.flags.writeable
    msg = snap.state_message("c")
    assert msg["trial"]["active"] and msg["objects"].keys() == set(present)
    # the trial's end: the summary and its counter come through the slow part
    c.handle("c", P.TrialStop(type="trial_stop"))
    end = c.step("c", 1)
    assert not end.trial.active and end.trial_seq == snap.trial_seq + 1
    assert end.trial_summary is not None and end.trial_summary["reason"] == "stopped"


def test_the_feedback_in_the_frame_is_the_saturated_wrench(scene: scenes.Scene, tmp_path: Path) -> None:
    c = LocalCell(scene, tmp_path)
    c.step("c", 2)
    cell = c.cell
    big = np.array([500.0, 0.0, 0.0, 0.0, 0.0, 90.0])
    cell._out = type(cell._out)(**{**cell._out.__dict__, "tau": big})  # noqa: SLF001
    snap = cell.publish()
    mp = cell.master_params
    assert np.linalg.norm(snap.tau[:3]) == pytest.approx(mp.max_force_N)
    assert np.linalg.norm(snap.tau[3:]) == pytest.approx(mp.max_torque_Nm)


def test_the_slow_part_is_pickled_and_unpickled_once_per_change(scene: scenes.Scene, tmp_path: Path) -> None:
    c = LocalCell(scene, tmp_path)
    cell = c.cell
    c.step("c", 1)
    u = Unpacker()
    first = cell.pack().frame()
    seq0 = int(np.frombuffer(first, dtype=np.uint64, count=4)[3])
    s0 = u.unpack(first)
    again = cell.pack().frame()  # nothing slow changed: the same slow bytes, the same objects back
    assert int(np.frombuffer(again, dtype=np.uint64, count=4)[3]) == seq0
    assert u.unpack(again).health is s0.health
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 2)
    changed = cell.pack().frame()
    assert int(np.frombuffer(changed, dtype=np.uint64, count=4)[3]) > seq0
    assert u.unpack(changed).trial_summary is not None


def test_a_reader_of_frames_written_in_parts_never_sees_a_torn_one() -> None:
    buf = SnapshotBuffer.create(slot_bytes=1 << 16)
    reader = SnapshotBuffer(os.dup(buf.fd), buf.slot_bytes)
    stop = threading.Event()
    bad: list[int] = []
    seen = [0]

    def read() -> None:
        while not stop.is_set():
            got = reader.read_bytes()
            if got is None:
                continue
            a = np.frombuffer(got[1], dtype=np.int64)
            seen[0] += 1
            if not (len(a) == 3000 and np.all(a == a[0])):
                bad.append(int(a[0]))

    t = threading.Thread(target=read)
    t.start()
    try:
        for k in range(20_000):
            head, tail = np.full(1000, k, dtype=np.int64), np.full(2000, k, dtype=np.int64)
            buf.write_parts((memoryview(head).cast("B"), tail.tobytes()))
    finally:
        stop.set()
        t.join()
    assert not bad and seen[0] > 100
