"""Grasping by friction in the real physics, and the slow-work schedule of the loop."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import numpy as np
import pytest

import scenes
from server import cell as cell_module
from server import procs
from server import protocol as P
from server.cell import Cell, CellSpec
from server.jobs import Job, JobFailed, JobRunner, worker_main
from server.modes import TeleopMode, TickInput
from server.session import Session
from study.scripted import ScriptedOperator


class InProcessConnection:
    """The subset of ``ConsoleConnection`` that ``ScriptedOperator`` uses, on a local Session."""

    def __init__(self, session: Session) -> None:
        self.s = session
        self.cid = session.connect()
        session.handle(self.cid, P.TakeControl(type="take_control"))

    def step(self, n: int) -> dict[str, Any]:
        return self.s.step(self.cid, n).state_message(self.cid)

    def hand_pose(self, position: list[float], wxyz: list[float]) -> None:
        self.s.handle(self.cid, P.HandPose(type="hand_pose", position=position, wxyz=wxyz))

    def gripper(self, command: str | None = None, width_m: float | None = None) -> None:
        self.s.handle(self.cid, P.Gripper(type="gripper", command=command, width_m=width_m))


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def test_cube_stays_in_the_gripper_when_lifted(scene: scenes.Scene, tmp_path: Path) -> None:
    s = Session(scene, clock="lockstep", data_dir=tmp_path)
    conn = InProcessConnection(s)
    op = ScriptedOperator(conn)  # type: ignore[arg-type]
    cube = np.array(op.state["objects"]["wooden_cube"]["position"])
    R = op.R_hand
    from study.scripted import grasp_orientation

    Rg = grasp_orientation(R, np.array(op.state["objects"]["wooden_cube"]["wxyz"]))
    centre = cube + [0, 0, 0.02]
    op.move(centre + [0, 0, 0.15], Rg, 2.0)
    op.move(centre + [0, 0, 0.004], None, 1.5)
    conn.gripper(command="close")
    op.wait(0.6)
    state = op.move(centre + [0, 0, 0.20], None, 1.5)
    for _ in range(4):  # hold it up for 2 s: no slip
        state = op.wait(0.5)
        tcp = np.array(state["slave"]["position"])
        box = np.array(state["objects"]["wooden_cube"]["position"])
        assert box[2] > 0.15, "the cube fell"
        assert np.linalg.norm((box + [0, 0, 0.02]) - tcp) < 0.01
    assert 0.035 < state["gripper_width_m"] < 0.041  # the fingers rest on the 4 cm faces
    assert state["trial"]["active"] is False


def _count_job(t: float) -> tuple[float, int]:
    return t, os.getpid()


def _slow_job(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


class CountingMode(TeleopMode):
    name = "counting"
    slow_every_n_ticks: ClassVar[int] = 10

    def __init__(self, scene: scenes.Scene) -> None:
        super().__init__(scene)
        self.calls: list[tuple[float, int]] = []

    def slow_job(self, inp: TickInput) -> Job | None:
        return Job("count", _count_job, (inp.t,))

    def apply_job(self, result: Any) -> None:
        self.calls.append(result)


def test_slow_work_is_synchronous_at_fixed_ticks_outside_realtime(
    scene: scenes.Scene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(cell_module.MODES, "counting", CountingMode)
    cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", data_dir=tmp_path, mode="counting"))
    cell.run(100)
    mode = cell.mode
    assert isinstance(mode, CountingMode)
    # at ticks 0, 10, ..., 90 (t = 0.000, 0.010, ...), in this process, applied in the same tick
    assert [round(t, 6) for t, _ in mode.calls] == [round(0.01 * k, 6) for k in range(10)]
    assert {pid for _, pid in mode.calls} == {os.getpid()}


@contextlib.contextmanager
def _worker() -> Iterator[tuple[JobRunner, Any]]:
    """A job worker process (server.jobs.worker_main) and a runner on the cell's end of its pipe
    (closed at the end: the worker then ends)."""
    ctx = procs.context()
    a, b = ctx.Pipe(duplex=True)
    worker = ctx.Process(target=worker_main, args=(b,), daemon=True)
    worker.start()
    b.close()
    runner = JobRunner(a)
    try:
        yield runner, worker
    finally:
        runner.close()
        worker.join(10.0)


def test_realtime_jobs_run_in_a_worker_process_one_per_kind() -> None:
    with _worker() as (runner, worker):
        got: list[Any] = []
        assert runner.submit(Job("slow", _slow_job, (0.3,)), got.append)
        assert not runner.submit(Job("slow", _slow_job, (0.0,)), got.append)  # one in flight per kind
        assert runner.submit(Job("other", _count_job, (1.0,)), got.append)  # another kind runs beside it
        runner.send_outgoing(runner.take_outgoing())  # (the realtime cell's sender thread does this)
        deadline = time.monotonic() + 30.0
        while len(got) < 2 and time.monotonic() < deadline:
            runner.poll()
            time.sleep(0.005)
        assert got[0] == (1.0, worker.pid)  # the quick one first: kinds do not wait for each other
        assert got[1] == worker.pid != os.getpid()
        assert runner.skipped == 1
    assert worker.exitcode == 0  # the worker ends when its pipe closes


def test_camera_step_pickles_compactly_and_round_trips(scene: scenes.Scene) -> None:
    """A camera-arm result crosses from the worker and into the record as a pickle, 30 times a
    second: the estimates packed once when they are the tracker's own, packed apart otherwise."""
    import pickle

    import mujoco

    from perception import tracker
    from server.camera_arm import CameraStep

    data = mujoco.MjData(scene.mj_model)
    mujoco.mj_forward(scene.mj_model, data)
    tr = tracker.Tracker(scene, seed=2)
    est = tr.update(0.0, data)
    st = tr.state()
    own = CameraStep(3, st, dict(est), "wooden_cube", np.arange(6.0), True)
    moved = {n: e._replace(p_w=e.p_w + 1.0) for n, e in est.items()}
    other = CameraStep(4, st, moved, None, None, None)
    for step in (own, other):
        back = pickle.loads(pickle.dumps(step, protocol=pickle.HIGHEST_PROTOCOL))
        assert (back.generation, back.target, back.in_margin) == (step.generation, step.target, step.in_margin)
        if step.q_des is None:
            assert back.q_des is None
        else:
            np.testing.assert_array_equal(back.q_des, step.q_des)
        assert list(back.estimates) == list(step.estimates)
        for n, e in step.estimates.items():
            np.testing.assert_array_equal(back.estimates[n].p_w, e.p_w)
            np.testing.assert_array_equal(back.tracker_state.estimates[n].p_w, st.estimates[n].p_w)
    assert len(pickle.dumps(own)) < len(pickle.dumps(other))  # (the tracker's estimates once, not twice)


@dataclass(frozen=True)
class _Params:
    gain: float
    blob: tuple[float, ...] = tuple(range(2000))  # large: worth not pickling again


def _accumulate_job(params: _Params, warm: tuple[int, float] | None, x: float) -> tuple[int, float]:
    n, total = warm if warm is not None else (0, 0.0)
    return n + 1, total + params.gain * x


def _wait_for(runner: JobRunner, got: list[Any], n: int) -> None:
    deadline = time.monotonic() + 30.0
    while len(got) < n and time.monotonic() < deadline:
        runner.poll()
        time.sleep(0.002)
    assert len(got) >= n


def test_a_worker_job_refers_to_what_the_worker_holds_and_gets_the_same_results() -> None:
    """Unchanged frozen inputs and the last result (a warm start) go as references (server.jobs):
    the jobs are smaller, the results those of a synchronous runner; a reference the worker cannot
    resolve fails one job, and the next one goes whole."""
    import pickle

    with _worker() as (runner, _):
        sync = JobRunner()
        params = _Params(2.0)
        got: list[Any] = []
        want: list[Any] = []
        sizes = []
        for i in range(6):
            warm = got[-1] if got else None
            if i == 3:
                params = _Params(3.0)  # a new object: sent whole again
            job = Job("acc", _accumulate_job, (params, warm, float(i)))
            assert runner.submit(job, got.append)
            sync.submit(Job("acc", _accumulate_job, (params, want[-1] if want else None, float(i))), want.append)
            out = runner.take_outgoing()
            sizes.append(len(pickle.dumps(out[0])))
            runner.send_outgoing(out)
            _wait_for(runner, got, i + 1)
        assert got == want
        assert got[-1] == (6, 2.0 * (0 + 1 + 2) + 3.0 * (3 + 4 + 5))
        whole, refs = [sizes[0], sizes[3]], [sizes[1], sizes[2], sizes[4], sizes[5]]
        assert max(refs) * 10 < min(whole), sizes  # the 2,000-number params went once each
        # a warm start the worker no longer holds: one JobFailed, then whole again
        runner._last_result["acc"] = (10_000, got[-1], {})
        assert runner.submit(Job("acc", _accumulate_job, (params, got[-1], 1.0)), got.append)
        runner.send_outgoing(runner.take_outgoing())
        _wait_for(runner, got, 7)
        assert isinstance(got[-1], JobFailed)
        assert runner.submit(Job("acc", _accumulate_job, (params, got[-2], 1.0)), got.append)
        runner.send_outgoing(runner.take_outgoing())
        _wait_for(runner, got, 8)
        assert got[-1] == (7, got[-3][1] + 3.0)


class _Trail(NamedTuple):
    n: int
    trail: tuple[float, ...]


def _trail_job(trail: tuple[float, ...], x: float) -> _Trail:
    return _Trail(len(trail) + 1, (*trail, x))


def test_a_field_of_the_last_result_goes_as_a_reference() -> None:
    """The camera arm's pattern: a job takes a field of the last result (the tracker's state)."""
    import pickle

    with _worker() as (runner, _):
        got: list[Any] = []
        trail: tuple[float, ...] = tuple(float(i) for i in range(3000))
        sizes = []
        for i in range(4):
            assert runner.submit(Job("trail", _trail_job, (trail, float(-i))), got.append)
            out = runner.take_outgoing()
            sizes.append(len(pickle.dumps(out[0])))
            runner.send_outgoing(out)
            _wait_for(runner, got, i + 1)
            trail = got[-1].trail
        assert [r.n for r in got] == [3001, 3002, 3003, 3004]
        assert got[-1].trail[-4:] == (0.0, -1.0, -2.0, -3.0)
        assert sizes[0] > 10 * max(sizes[1:]), sizes
