"""Demonstrations from trial records (server/demonstrations.py): the stretch, the context, the refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import scenes
from control.learned import pose_features
from control.rotations import quat_to_matrix
from records.reader import read_record
from server import protocol as P
from server.demonstrations import R_REST, DemonstrationRejected, demonstration_of
from tests.server.cellrig import LocalCell

DOWN = (0.0, 0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _record(scene: scenes.Scene, tmp_path: Path, goal: list[float], steps: int, *, close: bool = True,
            select: str | None = None) -> Path:  # fmt: skip
    c = LocalCell(scene, tmp_path)
    c.step("c", 20)
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    c.step("c", 100)  # still: the stretch starts at the first motion, not here
    if select is not None:
        c.handle("c", P.SelectObject(type="select_object", object=select))
    start = np.array(c.snapshot().hand.position)
    for k in range(1, steps + 1):
        p = start + (np.array(goal) - start) * k / steps
        c.handle("c", P.HandPose(type="hand_pose", position=p.tolist(), wxyz=DOWN))
        c.step("c", 10)
    if close:
        c.handle("c", P.Gripper(type="gripper", command="close"))
    c.step("c", 300)  # after the closing: not part of the demonstration
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 1)
    return Path(c.cell.trial_summaries[-1]["record"])


def test_a_demonstration_runs_from_the_first_motion_to_the_gripper_closing(scene: scenes.Scene, tmp_path: Path) -> None:
    cube = scene.object("wooden_cube")
    data = scene.make_data()
    goal = (data.xpos[cube.body_id] + [0.0, 0.0, 0.12]).tolist()
    path = _record(scene, tmp_path, goal, 120)
    rec = read_record(path)
    demo = demonstration_of(rec, T=50)
    assert demo.X.shape == (50, 6) and demo.trial_id == rec.meta["id"]
    # the hand moved for 1.2 s; the slave lags it a little: the stretch is about that long
    assert 1.0 < demo.duration_s < 1.45 and demo.path_m > 0.1
    assert demo.target == "wooden_cube"  # the nearest object at the end
    seg = rec.segments[0]
    np.testing.assert_allclose(demo.s, [seg.column(f"obj_wooden_cube_p_{a}")[-1] for a in "xyz"], atol=1e-3)
    # the first step is the handle where the gripper first moved; its orientation stays down
    first = next(i for i in range(len(seg.ticks)) if np.linalg.norm(
        [seg.column(f"slave_p_{a}")[i] - seg.column(f"slave_p_{a}")[0] for a in "xyz"]) > 2e-3)  # fmt: skip
    m0 = [float(seg.column(f"master_{c}")[first]) for c in ("p_x", "p_y", "p_z", "q_w", "q_x", "q_y", "q_z")]
    np.testing.assert_allclose(demo.X[0], pose_features(m0[:3], quat_to_matrix(m0[3:]), R_REST), atol=1e-6)
    assert np.abs(demo.X[:, 3:]).max() < 0.05
    # the last step is near the goal (the handle follows the hand through its spring, a few cm behind)
    assert np.linalg.norm(demo.X[-1, :3] - goal) < 0.2 * np.linalg.norm(demo.X[0, :3] - goal)


def test_the_selected_object_is_the_context(scene: scenes.Scene, tmp_path: Path) -> None:
    other = next(o.name for o in scene.objects if o.name != "wooden_cube")
    cube = scene.make_data().xpos[scene.object("wooden_cube").body_id]
    path = _record(scene, tmp_path, (cube + [0.0, 0.0, 0.12]).tolist(), 80, select=other)
    assert demonstration_of(read_record(path), T=20).target == other


def test_a_demonstration_too_short_is_refused_with_why(scene: scenes.Scene, tmp_path: Path) -> None:
    path = _record(scene, tmp_path, [0.50, 0.0, 0.60], 10)  # 2 cm in 0.1 s
    with pytest.raises(DemonstrationRejected, match=r"at least 0.5 s and 5 cm .* has 0\.\d+ s and \d\.\d cm"):
        demonstration_of(read_record(path))
    still = _record(scene, tmp_path, [0.48, 0.0, 0.61], 1, close=False)
    with pytest.raises(DemonstrationRejected, match="never moved"):
        demonstration_of(read_record(still))
