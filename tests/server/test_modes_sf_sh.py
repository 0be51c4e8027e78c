"""Modes guided (SH) and fixed (SF) in a lockstep session, with hand-placed grasp candidates.

The scan is replaced by a fixed :class:`PerceptionState` so these tests need no perception run;
the end-to-end tests (tests/e2e/test_guided_e2e.py) use the real scan and detector.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import scenes
from control.rotations import exp_so3, log_so3, matrix_to_quat
from server import protocol as P
from server.perceive import PerceptionState
from tests.server.cellrig import LocalCell


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def session_with_candidates(
    scene: scenes.Scene, tmp_path: Path, mode: str, P_g: np.ndarray, R_g: np.ndarray
) -> tuple[LocalCell, str]:
    s = LocalCell(scene, tmp_path)
    s.perception.run = lambda *a, **k: None  # type: ignore[method-assign]  # no scan in these tests
    s.perception.state = PerceptionState(
        seq=1,
        status="ready",
        grasp_p=_ro(P_g),
        grasp_R=_ro(R_g),
        scores=_ro(np.ones(len(P_g))),
        widths_m=_ro(np.full(len(P_g), 0.04)),
        grasp_object=("wooden_cube",) * len(P_g),
    )
    cid = "c1"
    s.handle(cid, P.Mode(type="mode", mode=mode))
    s.step(cid, 1)
    return s, cid


def test_guided_pulls_toward_the_nearby_candidate(scene: scenes.Scene, tmp_path: Path) -> None:
    s0 = LocalCell(scene, tmp_path)
    p_s, R_s = s0.sim.tcp_pose()
    target = p_s + np.array([0.03, 0.0, -0.02])  # 3.6 cm away, same orientation
    far = p_s + np.array([0.0, 0.3, 0.0])  # beyond d_max
    s, cid = session_with_candidates(scene, tmp_path, "guided", np.array([far, target]), np.array([R_s, R_s]))
    snap = s.step(cid, 1)
    assert snap.mode == "guided"
    assert snap.guide_index == 1
    f_g = np.asarray(snap.tau_g[:3])
    direction = (target - p_s) / np.linalg.norm(target - p_s)
    assert np.linalg.norm(f_g) > 0.5
    assert float(f_g @ direction) / np.linalg.norm(f_g) > 0.99
    np.testing.assert_allclose(snap.tau_g[3:], 0.0, atol=1e-9)  # same orientation: no torque
    # τ = τ_c + τ_g − B v_m: H = 0 and the master only starting to move, so τ ≈ τ_g
    np.testing.assert_allclose(snap.tau[:3], f_g, atol=0.1 * np.linalg.norm(f_g))
    msg = snap.state_message(cid)
    assert msg["guide_index"] == 1 and len(msg["tau_g"]) == 6
    # clutched: no guidance (the slave would not follow)
    s.handle(cid, P.Clutch(type="clutch", engaged=True))
    snap = s.step(cid, 1)
    assert snap.guide_index is None and not np.any(snap.tau_g)


def test_guided_passive_hand_converges_onto_the_candidate(scene: scenes.Scene, tmp_path: Path) -> None:
    s0 = LocalCell(scene, tmp_path)
    p_s, R_s = s0.sim.tcp_pose()
    R_g = exp_so3(np.array([0.0, 0.0, 0.15])) @ R_s  # 8.6° about z_W
    p_g = p_s + np.array([0.02, -0.03, -0.02])
    s, cid = session_with_candidates(scene, tmp_path, "guided", p_g[None], R_g[None])
    s.handle(cid, P.HandWrench(type="hand_wrench", force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)))
    snap = s.step(cid, 6000)
    d = np.linalg.norm(np.asarray(snap.slave.position) - p_g)
    from control.rotations import quat_to_matrix

    theta = np.linalg.norm(log_so3(quat_to_matrix(np.asarray(snap.slave.wxyz)).T @ R_g))
    assert d < 0.005, d
    assert theta < np.radians(5.0), np.degrees(theta)


def test_fixed_points_the_approach_axis_at_the_object(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = session_with_candidates(scene, tmp_path, "fixed", np.zeros((0, 3)), np.zeros((0, 3, 3)))
    snap = s.step(cid, 1)
    assert snap.selected_object is not None  # the nearest object was chosen
    s.handle(cid, P.SelectObject(type="select_object", object="wooden_cube"))
    o = scene.object("wooden_cube")
    centre = np.mean(s.sim.data.geom_xpos[list(o.geom_ids)], axis=0)

    def misalignment() -> float:
        p, R = s.sim.tcp_pose()
        v = (centre - p) / np.linalg.norm(centre - p)
        return float(np.arccos(np.clip(R[:, 2] @ v, -1, 1)))

    s.step(cid, 1)
    a0 = misalignment()
    assert a0 > np.radians(5)
    # the hand holds still at its pose: the autonomy alone turns the gripper toward the object
    hand = s.snapshot().hand
    s.handle(cid, P.HandPose(type="hand_pose", position=tuple(hand.position), wxyz=tuple(hand.wxyz)))
    s.step(cid, 3000)
    assert misalignment() < 0.2 * a0
    # push/pull along the approach axis (λ1): the gripper approaches along the line of sight
    p0, R0 = s.sim.tcp_pose()
    d0 = np.linalg.norm(centre - p0)
    mp = np.asarray(s.snapshot().master.position)
    s.handle(
        cid,
        P.HandPose(type="hand_pose", position=tuple(mp + 0.08 * R0[:, 2]), wxyz=tuple(matrix_to_quat(R0))),
    )
    s.step(cid, 2500)
    p1, _ = s.sim.tcp_pose()
    assert np.linalg.norm(centre - p1) < d0 - 0.04
    assert misalignment() < np.radians(6)
