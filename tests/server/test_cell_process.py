"""The cell in its own process: determinism across the boundary, torn-free snapshots, crashes,
pausing and the idle timeout (issue: the haptic core in its own process)."""

from __future__ import annotations

import os
import pickle
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import scenes
from records.reader import read_blobs, read_record
from server import procs
from server import protocol as P
from server.errors import CellCrashed
from server.session import Session
from server.sessions import SessionManager
from server.shm import SnapshotBuffer
from tests.waiting import wait_until

DOWN = (0.0, 0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _script(s: Session) -> list[dict]:
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    out = []
    for k, p in enumerate(([0.55, 0.05, 0.45], [0.45, -0.1, 0.5], [0.5, 0.1, 0.3])):
        s.handle(cid, P.HandPose(type="hand_pose", position=p, wxyz=DOWN))
        if k == 1:
            s.handle(cid, P.Gripper(type="gripper", command="close"))
            s.handle(cid, P.Tune(type="tune", params={"nu_c": 0.3}))
        out.append(s.step(cid, 700).state_message(cid))
    return out


def test_lockstep_is_deterministic_across_the_process_boundary(scene: scenes.Scene, tmp_path: Path) -> None:
    a = Session(scene, clock="lockstep", data_dir=tmp_path, mode="guided")
    b = Session(scene, clock="lockstep", data_dir=tmp_path, mode="guided")
    try:
        assert a.cell_pid != b.cell_pid != os.getpid()
        ra, rb = _script(a), _script(b)
    finally:
        a.close()
        b.close()
    for x, y in zip(ra, rb, strict=True):
        x.pop("health"), y.pop("health")
        # the scan's seq counts its progress reports: fewer when one session finds the other's
        # scan in the disk cache; what it found is compared (candidates drive the guidance)
        px, py = x.pop("perception"), y.pop("perception")
        assert px["status"] == py["status"] == "ready"
        assert x == y
    assert ra[0]["tick"] == 700 and ra[-1]["tick"] == 2100


def test_a_reader_hammering_the_snapshot_never_sees_a_torn_one() -> None:
    buf = SnapshotBuffer.create(slot_bytes=1 << 16)
    reader = SnapshotBuffer(os.dup(buf.fd), buf.slot_bytes)
    stop = threading.Event()
    bad: list[str] = []
    seen = [0]

    def read() -> None:
        while not stop.is_set():
            got = reader.read()
            if got is None:
                continue
            _, (k, arr) = got
            seen[0] += 1
            if not np.all(arr == k):  # every element of a snapshot carries the same number
                bad.append(f"torn snapshot {k}")

    t = threading.Thread(target=read)
    t.start()
    try:
        for k in range(20_000):
            buf.write((k, np.full(2000, k, dtype=np.int64)))
    finally:
        stop.set()
        t.join()
    assert not bad and seen[0] > 100
    assert reader.read()[1][0] == 19_999  # type: ignore[index]


def test_snapshot_pickling_keeps_every_array_and_freezes_them() -> None:
    """The buffer's pickler (arrays as raw bytes) gives back what it was given, arrays read-only."""
    obj = {
        "f8": np.arange(12.0).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
        "view": np.arange(10.0)[::3],
        "i8": np.array([1, -2, 3], dtype=np.int64),
        "b": np.array([True, False]),
        "empty": np.zeros((0, 4)),
        "scalar": np.float64(2.5),
        "obj": np.array([None, "x"], dtype=object),
        "nested": [(np.ones(3), "s", 1.0)],
    }
    buf = SnapshotBuffer.create(slot_bytes=8192)
    buf.write(obj)
    got = buf.read()[1]  # type: ignore[index]
    for key in ("f8", "fortran", "view", "i8", "b", "empty"):
        np.testing.assert_array_equal(got[key], obj[key])
        assert got[key].dtype == obj[key].dtype and got[key].shape == obj[key].shape
        assert not got[key].flags.writeable
    assert got["scalar"] == 2.5 and list(got["obj"]) == [None, "x"]
    np.testing.assert_array_equal(got["nested"][0][0], np.ones(3))


def test_a_torn_write_is_never_returned() -> None:
    """A writer that died half-way (sequence left odd) leaves the last whole snapshot readable."""
    buf = SnapshotBuffer.create(slot_bytes=4096)
    buf.write("first")
    buf.write("second")
    hdr = buf._hdr  # noqa: SLF001 - simulate a writer killed mid-copy of the next slot
    slot = 1 - int(hdr[0])
    hdr[1 + slot] += 1  # odd: being written, never finished
    assert buf.read()[1] == "second"  # type: ignore[index]


def test_kill_9_of_a_cell_mid_trial(scene: scenes.Scene, tmp_path: Path) -> None:
    crashed = Session(scene, clock="lockstep", data_dir=tmp_path)
    other = Session(scene, clock="lockstep", data_dir=tmp_path)
    events: list[str] = []
    crashed.add_listener(lambda ev, _payload: events.append(ev))
    try:
        cid = crashed.connect()
        crashed.handle(cid, P.TakeControl(type="take_control"))
        crashed.handle(cid, P.TrialStart(type="trial_start", task="cube"))
        crashed.handle(cid, P.HandPose(type="hand_pose", position=[0.5, 0.05, 0.5], wxyz=DOWN))
        crashed.step(cid, 2500)  # a trial with 2.5 s recorded
        os.kill(crashed.cell_pid, signal.SIGKILL)
        assert wait_until(lambda: crashed.status == "crashed")
        assert events == ["crashed"]
        with pytest.raises(CellCrashed):
            crashed.step(cid, 1)
        with pytest.raises(CellCrashed):
            crashed.handle(cid, P.HandPose(type="hand_pose", position=[0.5, 0.0, 0.5], wxyz=DOWN))
        assert crashed.summary()["status"] == "crashed"
        # the interrupted trial: its summary says so, and what was recorded is readable
        summary = crashed.trial_summaries[-1]
        assert summary["reason"] == "interrupted" and summary["index"] == 1
        from records.reader import read_record

        # recovered to its last whole block (written at least every 50 ms of wall time)
        assert summary["status"] == "interrupted" and crashed.store.get_trial(summary["id"])["status"] == "interrupted"
        rec = read_record(Path(summary["record"]))
        t = rec.segments[0].t
        assert 0 < rec.rows <= 2500 and rec.rows == summary["ticks"] and np.all(np.diff(t) > 0)
        # the other session is unaffected
        ocid = other.connect()
        assert other.step(ocid, 10).tick == 10 and other.status == "running"
        # reset starts a fresh cell
        old = crashed.cell_pid
        crashed.handle(cid, P.Reset(type="reset"))
        snap = crashed.step(cid, 5)
        assert crashed.cell_pid != old and crashed.status == "running" and snap.tick == 5
        crashed.handle(cid, P.TrialStart(type="trial_start", task="cube"))
        crashed.handle(cid, P.TrialStop(type="trial_stop"))
        crashed.step(cid, 1)
        assert crashed.trial_summaries[-1]["index"] == 2  # trial numbers are not reused
    finally:
        crashed.close()
        other.close()


def test_a_paused_fast_session_does_not_advance(scene: scenes.Scene, tmp_path: Path) -> None:
    s = Session(scene, clock="fast", data_dir=tmp_path)
    try:
        s.start()
        time.sleep(0.5)
        assert s.status == "paused" and s.snapshot().tick == 0
        cid = s.connect()
        assert wait_until(lambda: s.snapshot().tick > 500)
        assert s.status == "running"
        s.disconnect(cid)
        assert wait_until(lambda: s.status == "paused")
        time.sleep(0.2)
        tick = s.snapshot().tick
        time.sleep(0.5)
        assert s.snapshot().tick == tick
    finally:
        s.close()


def test_the_idle_timeout_closes_a_session_and_abandons_its_trial(tmp_path: Path) -> None:
    m = SessionManager(data_dir=tmp_path, idle_timeout_s=0.5)
    m.start()
    try:
        keep = m.create(clock="lockstep", session_id="default")
        s = m.create(clock="lockstep")
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        s.handle(cid, P.TrialStart(type="trial_start", task="cube"))
        s.step(cid, 10)
        s.disconnect(cid)
        assert wait_until(lambda: s.id not in {x["id"] for x in m.list()}, 60.0)
        assert wait_until(lambda: bool(s.trial_summaries), 30.0)  # the close ends the trial
        assert s.trial_summaries[-1]["reason"] == "abandoned" and s.status == "closing"
        assert "default" in {x["id"] for x in m.list()} and keep.status == "running"
    finally:
        m.stop()


def test_max_sessions_is_checked_atomically(tmp_path: Path) -> None:
    m = SessionManager(data_dir=tmp_path, max_sessions=2)
    results: list[object] = []

    def create() -> None:
        try:
            results.append(m.create(clock="lockstep"))
        except Exception as e:  # noqa: BLE001
            results.append(e)

    threads = [threading.Thread(target=create) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        made = [r for r in results if isinstance(r, Session)]
        refused = [r for r in results if not isinstance(r, Session)]
        assert len(made) == 2 and len(refused) == 2
        assert all("too many sessions" in str(e) for e in refused)
    finally:
        m.stop()


def _thread_policies(pid: int) -> dict[int, tuple[str, int, int]]:
    """Each thread of ``pid``: (name, policy: 0 normal, 2 SCHED_RR, real-time priority)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/stat") as f:
            fields = f.read().split(")")[-1].split()
        with open(f"/proc/{pid}/task/{tid}/comm") as f:
            name = f.read().strip()
        out[int(tid)] = (name, int(fields[38]), int(fields[37]))
    return out


def test_only_the_tick_thread_is_real_time(scene: scenes.Scene, tmp_path: Path) -> None:
    """The tick thread has the real-time class at REALTIME_PRIORITY; the cell's GIL-taking
    helpers (sender, readers, a record writer) one below it (server.procs says why); the
    worker process and its threads are in the normal class."""
    if os.geteuid() != 0:
        pytest.skip("SCHED_RR needs root (or CAP_SYS_NICE); the loop then runs at nice -10 or normal")
    s = Session(scene, clock="realtime", data_dir=tmp_path)
    try:
        s.start()
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        s.handle(cid, P.TrialStart(type="trial_start", task="all"))  # a record writer too
        assert wait_until(lambda: s.snapshot().tick > 100 and s.snapshot().trial is not None)
        policies = _thread_policies(s.cell_pid)
        assert policies[s.cell_pid][1:] == (2, procs.REALTIME_PRIORITY), policies  # the main thread ticks
        helpers = {tid: v for tid, v in policies.items() if tid != s.cell_pid}
        assert len(helpers) >= 4, policies  # sender, command reader, job-result reader, record writer
        assert all(v[1:] == (2, procs.HELPER_PRIORITY) for v in helpers.values()), policies
        assert procs.HELPER_PRIORITY < procs.REALTIME_PRIORITY
        worker = s.worker_pid
        assert worker is not None
        assert all(v[1] == 0 for v in _thread_policies(worker).values())
    finally:
        s.close()


def test_a_fast_cells_threads_are_all_in_the_normal_class(scene: scenes.Scene, tmp_path: Path) -> None:
    s = Session(scene, clock="fast", data_dir=tmp_path)
    try:
        s.start()
        s.connect()
        assert wait_until(lambda: s.snapshot().tick > 100)
        assert all(v[1] == 0 for v in _thread_policies(s.cell_pid).values())
    finally:
        s.close()


def test_realtime_slow_work_arrives_from_the_worker(scene: scenes.Scene, tmp_path: Path) -> None:
    """Mode integral in realtime: corrector results (the plan) and camera-arm estimates come back
    from the worker process and are applied on the tick."""
    s = Session(scene, clock="realtime", data_dir=tmp_path, mode="integral")
    try:
        s.start()
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        assert s.worker_pid is not None and s.worker_pid != s.cell_pid
        assert wait_until(lambda: (s.snapshot().plan or {}).get("evaluated") is True, 60.0)
        seq0 = s.snapshot().plan["seq"]  # type: ignore[index]
        assert wait_until(lambda: s.snapshot().plan["seq"] > seq0 + 5, 30.0)  # type: ignore[index]
        cam = s.snapshot().extras["camera"]
        assert wait_until(lambda: bool(s.snapshot().extras["camera"]["visible"]), 30.0), cam
        # inside a trial, the results are recorded as the bytes they came from the worker in
        s.handle(cid, P.TrialStart(type="trial_start", task="all"))
        seq1 = s.snapshot().plan["seq"]  # type: ignore[index]
        assert wait_until(lambda: s.snapshot().plan["seq"] > seq1 + 5, 30.0)  # type: ignore[index]
        s.handle(cid, P.TrialStop(type="trial_stop"))
        assert wait_until(lambda: not s.snapshot().trial.active, 30.0)
        (path,) = (tmp_path / "records").glob("*.tcr")
        assert wait_until(lambda: read_record(path).ended, 30.0)
    finally:
        s.close()
    blobs = read_blobs(path)
    jobs = [(h, d) for h, d in blobs if h["kind"] == "job"]
    kinds = {h["info"]["job"] for h, _ in jobs}
    assert "corrector" in kinds, kinds
    for head, data in jobs:
        assert type(pickle.loads(data)).__name__ == head["info"]["type"]
    (start,) = [pickle.loads(d) for h, d in blobs if h["kind"] == "start_state"]  # the trial's start state
    assert type(start).__name__ == "StartState" and start.mode == "integral"


def test_a_dead_worker_stops_slow_work_not_the_tick(scene: scenes.Scene, tmp_path: Path) -> None:
    s = Session(scene, clock="realtime", data_dir=tmp_path, mode="integral")
    try:
        s.start()
        assert wait_until(lambda: s.snapshot().tick > 200)
        assert s.worker_pid is not None
        os.kill(s.worker_pid, signal.SIGKILL)
        tick = s.snapshot().tick
        assert wait_until(lambda: s.snapshot().tick > tick + 1000, 30.0)  # a second later it still ticks
        assert s.status == "running"
    finally:
        s.close()
