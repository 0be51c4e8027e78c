"""The tunable ``guidance_pose`` decides where mode ``guided`` computes the guidance (seed 001 eq. 11-18).

Regression test: the mode compared the setting with ``"command"`` while the tunable's values are
``"commanded"``/``"measured"``, so the guidance was always computed at the measured pose
(docs/conventions.md: the choice that made a 5 Hz limit cycle). Here the master is anchored on
the slave and then moved 2 cm and 0.2 rad away while the slave has not moved yet: the commanded
pose (eq. 3, scale 1) is the master's, the measured one the slave's, and the guidance must be
the one of eq. 11-18 at the pose the setting names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import scenes
from control import guidance
from control.rotations import exp_so3
from server import protocol as P
from server import tuning
from server.errors import OutOfRange
from server.modes.base import TickInput
from server.modes.guided import GuidedMode
from tests.server.cellrig import LocalCell


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _tick(scene: scenes.Scene, p_m: np.ndarray, R_m: np.ndarray, **kw: Any) -> TickInput:
    arm = scene.gripper_arm
    data = arm.model.createData()
    q = np.array(arm.q_home, dtype=float)
    pin.computeJointJacobians(arm.model, data, q)
    pin.updateFramePlacement(arm.model, data, arm.tcp_frame_id)
    oMf = data.oMf[arm.tcp_frame_id]
    J = pin.getFrameJacobian(arm.model, data, arm.tcp_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return TickInput(
        t=0.0,
        dt=1e-3,
        q=q,
        p_s=oMf.translation.copy(),
        R_s=oMf.rotation.copy(),
        J=J,
        p_m=p_m,
        R_m=R_m,
        v_m=np.zeros(6),
        R_hand=np.eye(3),
        decoupled=False,
        pin_model=arm.model,
        pin_data=data,
        frame_id=arm.tcp_frame_id,
        **kw,
    )


@pytest.mark.parametrize("pose", ["commanded", "measured"])
def test_each_guidance_pose_value_selects_that_pose(scene: scenes.Scene, pose: str) -> None:
    rest = _tick(scene, np.zeros(3), np.eye(3))
    p_s, R_s = rest.p_s, rest.R_s
    # the commanded pose, 2 cm and 0.2 rad from the measured one; a candidate 1 cm beyond it
    p_cmd = p_s + np.array([0.02, 0.0, 0.0])
    R_cmd = exp_so3(np.array([0.0, 0.0, 0.2])) @ R_s
    grasp_p = (p_s + np.array([0.03, 0.0, -0.01]))[None]
    grasp_R = R_s[None]
    mode = GuidedMode(scene)
    mode.tune({**tuning.defaults(), "guidance_pose": pose})
    mode.reset(_tick(scene, p_s, R_s, grasp_p=grasp_p, grasp_R=grasp_R))  # master anchored on the slave
    out = mode.update(_tick(scene, p_cmd, R_cmd, grasp_p=grasp_p, grasp_R=grasp_R))

    params = guidance.GuidanceParams()
    at_cmd = guidance.guidance_wrench(params, p_cmd, R_cmd, grasp_p, grasp_R).tau_g
    at_meas = guidance.guidance_wrench(params, p_s, R_s, grasp_p, grasp_R).tau_g
    assert np.linalg.norm(at_cmd - at_meas) > 1.0  # the two poses give clearly different pulls
    expected, other = (at_cmd, at_meas) if pose == "commanded" else (at_meas, at_cmd)
    assert out.tau_g is not None
    np.testing.assert_allclose(out.tau_g, expected, atol=1e-9)
    assert np.linalg.norm(out.tau_g - other) > 1.0


def test_the_tune_message_reaches_the_guided_mode(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = LocalCell(scene, tmp_path, mode="guided"), "c1"  # looks inside the cell: in-process
    s.step(cid, 1)
    assert isinstance(s.mode, GuidedMode) and s.mode.guided_params.pose == "commanded"
    s.handle(cid, P.Tune(type="tune", params={"guidance_pose": "measured"}))
    s.step(cid, 1)
    assert s.mode.guided_params.pose == "measured"
    with pytest.raises(OutOfRange):  # the value the mode used to compare with
        s.handle(cid, P.Tune(type="tune", params={"guidance_pose": "command"}))
    s.handle(cid, P.Mode(type="mode", mode="teleop"))
    s.handle(cid, P.Mode(type="mode", mode="guided"))
    s.step(cid, 1)
    assert isinstance(s.mode, GuidedMode) and s.mode.guided_params.pose == "measured"  # kept across switches
