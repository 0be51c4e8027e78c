"""Grasping by friction in the real physics, and the slow-work schedule of the loop."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

import scenes
from server import protocol as P
from server import session as session_module
from server.modes import TeleopMode, TickInput
from server.operator import ScriptedOperator
from server.session import Session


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
    R = op.hand_R
    from server.operator import grasp_orientation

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


class CountingMode(TeleopMode):
    name = "counting"
    slow_every_n_ticks: ClassVar[int] = 10

    def __init__(self, scene: scenes.Scene) -> None:
        super().__init__(scene)
        self.calls: list[tuple[float, str]] = []

    def slow_update(self, inp: TickInput) -> None:
        self.calls.append((inp.t, threading.current_thread().name))


def test_slow_work_is_synchronous_in_lockstep_and_on_a_worker_in_realtime(
    scene: scenes.Scene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(session_module.MODES, "counting", CountingMode)
    s = Session(scene, clock="lockstep", data_dir=tmp_path, mode="counting")
    s.step(None, 100)
    mode = s.mode
    assert isinstance(mode, CountingMode)
    assert len(mode.calls) == 10 and all(name == threading.current_thread().name for _, name in mode.calls)
    rt = Session(scene, clock="realtime", data_dir=tmp_path, mode="counting")
    rt.start()
    try:
        time.sleep(0.5)
    finally:
        rt.close()
    calls = rt.mode.calls  # type: ignore[attr-defined]
    assert len(calls) > 5
    assert {name for _, name in calls} == {f"slow-{rt.id}"}
