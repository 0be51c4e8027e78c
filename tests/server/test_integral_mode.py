"""Mode ``integral`` (seed 000): the mode class driven tick by tick, and a lockstep session smoke test.

The rig builds each :class:`TickInput` the way ``server.session.Session._tick_input`` does (Pinocchio
kinematics at the measured q, world-aligned TCP Jacobian) and closes the slave loop with the same
damped least squares, without MuJoCo; the corrector runs every 10 ticks as in lockstep.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import scenes
from control import dls, trajectory
from control.errors import ParameterError
from control.rotations import exp_so3, quat_to_matrix
from server import protocol as P
from server.modes.base import TickInput
from server.modes.integral import IntegralMode

OBJECT = np.array([0.55, -0.10, 0.05])  # on the table, in front of and below the gripper's home pose


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def run_slow(mode: IntegralMode, inp: TickInput) -> None:
    """The cell's synchronous slow work: the mode's job, run here, its result applied."""
    job = mode.slow_job(inp)
    if job is not None:
        mode.apply_job(job.fn(*job.args))


class Rig:
    """A gripper arm at ``q`` (integrated from the mode's twist), a scripted master, the mode."""

    def __init__(self, scene: scenes.Scene, mode: IntegralMode, target: np.ndarray | None = OBJECT) -> None:
        self.arm = scene.gripper_arm
        self.data = self.arm.model.createData()
        self.q = self.arm.q_home.copy()
        self.t = 0.0
        self.tick = 0
        self.target = target
        self.mode = mode
        inp = self.inp(*self.slave_pose(), np.zeros(6))
        self.p_rest, self.R_rest = inp.p_s.copy(), inp.R_s.copy()
        mode.reset(self.inp(self.p_rest, self.R_rest, np.zeros(6)))

    def slave_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pin.forwardKinematics(self.arm.model, self.data, self.q)
        oMf = pin.updateFramePlacement(self.arm.model, self.data, self.arm.tcp_frame_id)
        return oMf.translation.copy(), oMf.rotation.copy()

    def inp(self, p_m: np.ndarray, R_m: np.ndarray, v_m: np.ndarray, decoupled: bool = False) -> TickInput:
        m, d, fid = self.arm.model, self.data, self.arm.tcp_frame_id
        pin.computeJointJacobians(m, d, self.q)
        oMf = pin.updateFramePlacement(m, d, fid)
        return TickInput(
            t=self.t,
            dt=1e-3,
            q=self.q.copy(),
            p_s=oMf.translation.copy(),
            R_s=oMf.rotation.copy(),
            J=pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED),
            p_m=p_m,
            R_m=R_m,
            v_m=v_m,
            R_hand=np.eye(3),
            decoupled=decoupled,
            pin_model=m,
            pin_data=d,
            frame_id=fid,
            target_p=self.target,
        )

    def step(self, dp: np.ndarray, rot: np.ndarray | None = None, *, decoupled: bool = False, slow: bool = True):
        """One tick with the handle at ``p_rest + dp``, turned by ``rot`` (rotation vector, world)."""
        R_m = self.R_rest if rot is None else exp_so3(rot) @ self.R_rest
        inp = self.inp(self.p_rest + dp, R_m, np.zeros(6), decoupled)
        out = self.mode.update(inp)
        if slow and self.tick % self.mode.slow_every_n_ticks == 0:
            run_slow(self.mode, inp)
        if not decoupled:
            self.q = self.q + dls.dls_joint_velocity(inp.J, out.v_s) * inp.dt
        self.t += inp.dt
        self.tick += 1
        return out


def _traj(mode: IntegralMode) -> trajectory.Trajectory:
    traj = mode._traj  # noqa: SLF001 - the tick's trajectory
    assert traj is not None
    return traj


def _future_H(mode: IntegralMode) -> float:
    res = mode._result  # noqa: SLF001 - the latest corrector result
    return 0.0 if res is None else float(res.H.max())


def test_push_toward_a_joint_limit_gives_an_opposing_cue_before_the_limit(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode)
    # the same push without autonomous correction (gains 1e-12): the reference for "bends away";
    # its trajectory does not depend on its corrector, which is run once at the end to read H
    passive = IntegralMode(scene, params=trajectory.IntegralParams(k_A_pos_m2_per_s=1e-12, k_A_rot_rad2_per_s=1e-12))
    rig_passive = Rig(scene, passive)
    push = np.array([0.08, 0.0, 0.0])  # handle 8 cm along +x: λ₁ > 0, orbit toward +x (and down the sphere)
    first_warning = None
    for k in range(2300):
        out = rig.step(push)
        rig_passive.step(push, slow=False)
        assert out.H == 0.0  # the gripper itself stays away from every constraint (u = 0)
        assert out.extras["lambda"][0] > 0.0
        if first_warning is None and _future_H(mode) > 0.0 and np.any(out.extras["f"]):
            first_warning = k
            assert out.extras["f"][0] < 0.0  # from the first warning on, against the push
    run_slow(passive, rig_passive.inp(rig_passive.p_rest, rig_passive.R_rest, np.zeros(6)))
    assert first_warning is not None and first_warning < 2100
    f = np.array(out.extras["f"])
    assert f[0] < -0.5  # the cue pushes the handle back along −x, against λ₁
    # the corrector bent the future trajectory: far less deep in the constraint than without it
    assert 0.0 < _future_H(mode) < 0.2 * _future_H(passive)
    assert out.H_terms == {"joint_limits": 0.0, "singularity": 0.0}
    # rendered through PSPM: the spring anchor moved along −x (the handle is pushed back)
    assert out.tau_c[0] < -0.5 and out.tau[0] < 0.0
    assert out.extras["plan_seq"] > 200


def test_lambda_u_moves_along_the_trajectory_both_ways_without_jumps(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode)
    table = trajectory.ReferenceTable(mode.params.spline)
    prev = None
    us = []
    for k in range(4000):
        turn = 0.6 if k < 2500 else -0.6  # counter-clockwise about z_W: forward; clockwise: back
        push = np.array([0.0, 0.06, 0.0])  # reshaping the future at the same time
        out = rig.step(push, np.array([0.0, 0.0, turn]))
        us.append(out.extras["u"])
        traj = _traj(mode)
        ref = trajectory.reference(table, traj.X, traj.P, traj.u)
        if prev is not None:
            # the reference only slides along the curve: |Δγ| ≤ |γ'| |Δu| (no jump from the reshaping)
            step = float(np.linalg.norm(ref.p - prev.p))
            assert step <= 1.05 * np.linalg.norm(ref.dp_du) * abs(us[-1] - us[-2]) + 1e-12
        prev = ref
    u_max = max(us)
    assert us[2499] == u_max and u_max > 0.35
    assert us[-1] < u_max - 0.2  # moved back
    assert all(b >= a for a, b in zip(us[:2500], us[1:2500], strict=False))
    # the slave followed the reference
    p_s, _ = rig.slave_pose()
    assert prev is not None and np.linalg.norm(prev.p - p_s) < 0.01


def test_decoupled_holds_everything(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode)
    X0 = _traj(mode).X.copy()
    for _ in range(50):
        out = rig.step(np.array([0.1, 0.1, 0.1]), np.array([0.0, 0.0, 0.5]), decoupled=True)
    assert not out.v_s.any() and out.extras["lambda"] == [0.0, 0.0, 0.0] and out.extras["lambda_u"] == 0.0
    assert out.extras["u"] == 0.0 and np.array_equal(_traj(mode).X, X0)
    # the soft spring still pulls the handle home, the blocked axes and the λ_u spring hold
    assert out.tau[0] < 0.0 and out.tau[5] < 0.0


def test_without_a_target_the_plan_aims_20_cm_ahead(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode, target=None)
    out = rig.step(np.zeros(3))
    assert out.extras["target"] == "ahead"
    msg = mode.plan_message()
    p_s, R_s = rig.slave_pose()
    np.testing.assert_allclose(msg["object"], p_s + 0.2 * R_s[:, 2], atol=1e-9)
    np.testing.assert_allclose(msg["final_pose"]["position"], p_s + 0.05 * R_s[:, 2], atol=1e-6)
    R_f = quat_to_matrix(np.array(msg["final_pose"]["wxyz"]))
    assert np.linalg.norm(R_f - R_s) < 1e-6


def test_plan_message_is_json_ready(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode)
    before = mode.plan_message()
    assert before["type"] == "plan" and before["evaluated"] is False and len(before["H"]) == mode.params.n_samples
    rig.step(np.zeros(3))  # tick 0: the first corrector run
    msg = mode.plan_message()
    json.dumps(msg)
    S, n = mode.params.n_samples, mode.params.n_control_points
    assert msg["evaluated"] is True and msg["seq"] >= 1
    assert np.shape(msg["samples"]["positions"]) == (S, 3) and np.shape(msg["samples"]["wxyz"]) == (S, 4)
    assert np.shape(msg["H"]) == (S,) and np.shape(msg["H_terms"]["joint_limits"]) == (S,)
    assert np.shape(msg["control_points"]["positions"]) == (n, 3)
    assert np.shape(msg["control_points"]["wxyz"]) == (n, 4)
    assert np.shape(msg["initial"]) == (S, 3)
    assert len(msg["final_pose"]["position"]) == 3 and len(msg["final_pose"]["wxyz"]) == 4
    p_s, _ = rig.slave_pose()
    np.testing.assert_allclose(msg["samples"]["positions"][0], p_s, atol=1e-6)
    assert np.linalg.norm(np.array(msg["final_pose"]["position"]) - OBJECT) == pytest.approx(0.15, abs=1e-9)
    # plan_reset: a new plan from the current pose
    mode.plan_reset(rig.inp(rig.p_rest, rig.R_rest, np.zeros(6)))
    assert mode.plan_message()["plan_id"] == msg["plan_id"] + 1


def test_stale_corrector_results_are_dropped(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode)
    inp = rig.inp(rig.p_rest, rig.R_rest, np.zeros(6))
    run_slow(mode, inp)
    old = mode._result  # noqa: SLF001
    mode.plan_reset(inp)  # re-plan while the "worker" holds the old result
    mode._result = old  # noqa: SLF001 - a late worker swap of the previous plan's result
    out = mode.update(inp)
    assert out.extras["plan_seq"] == 0 and out.extras["f"] == [0.0, 0.0, 0.0]
    assert mode.plan_message()["evaluated"] is False


def test_tune_reads_its_names_and_ignores_the_others(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    mode.tune(
        {
            "B_lin_Ns_per_m": 7.0,
            "integral_k_tau_N": 42.0,
            "integral_K_lambda_per_s": 2.0,
            "integral_q_th_rad": 0.3,
            "rho_p_N": 4.0,  # another mode's
            "no_such_key": 1,
        }
    )
    assert mode.damping.B_lin_Ns_per_m == 7.0 and mode.params.k_tau_N == 42.0
    assert mode.mode_params.K_lambda == (2.0, 2.0, 5.0) and mode.cost_params.q_th_rad == 0.3
    # the session validates a tuning before the mode sees it (server.tuning); an invalid value
    # that bypasses it raises and changes nothing
    params, cost = mode.params, mode.cost_params
    with pytest.raises(ParameterError, match="k_tau_N"):
        mode.tune({"integral_k_tau_N": -1.0, "integral_q_th_rad": 0.2})
    assert mode.params is params and mode.cost_params is cost


def test_lockstep_session_smoke(scene: scenes.Scene, tmp_path: Path) -> None:
    """Across the process boundary: the same commands give the same states and plans."""
    from server.session import Session

    def run() -> tuple[dict, dict, np.ndarray]:
        s = Session(scene, clock="lockstep", data_dir=tmp_path, mode="integral")
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        s.step(cid, 1)
        hand = s.snapshot().hand
        x, y, z = (float(v) for v in np.array(hand.position) + [0.05, 0.0, 0.0])
        w, a, b, c = (float(v) for v in hand.wxyz)
        s.handle(cid, P.HandPose(type="hand_pose", position=(x, y, z), wxyz=(w, a, b, c)))
        snap = s.step(cid, 600)
        s.close()
        assert snap.mode == "integral" and snap.plan is not None
        assert math.isfinite(snap.H) and np.isfinite(snap.tau).all()
        return dict(snap.extras["mode"]), dict(snap.plan), np.asarray(snap.slave.position)

    extras, msg, p = run()
    # the session selects the nearest object for mode integral
    assert extras["lambda"][0] > 0.0 and extras["plan_seq"] >= 60 and extras["target"] == "object"
    assert set(extras) >= {"lambda", "lambda_u", "f", "u", "plan_seq"}
    json.dumps(msg)
    extras2, msg2, p2 = run()  # lockstep: the same commands give the same states
    assert extras2 == extras and msg2["H"] == msg["H"] and np.array_equal(p, p2)


def test_a_stale_result_stops_moving_the_plan(scene: scenes.Scene) -> None:
    mode = IntegralMode(scene)
    rig = Rig(scene, mode)
    rig.step(np.zeros(3))
    res = mode._result  # noqa: SLF001
    assert res is not None
    n = mode.params.n_control_points
    push = np.zeros((n, 3))
    push[-1] = [0.0, 0.0, 0.1]
    live = res._replace(xdot_A=push, Pi=np.ones(6), f=np.array([1.0, 0.0, 0.0]), stamp_s=rig.t)
    mode._result = live  # noqa: SLF001 - as if the worker had just swapped it in
    out = rig.step(np.zeros(3), slow=False)
    assert out.extras["f"] == [1.0, 0.0, 0.0] and _traj(mode).integrals[1][-1, 2] > 0.0
    mode._result = live._replace(stamp_s=rig.t - 1.0)  # noqa: SLF001 - the worker stalled for 1 s
    X = _traj(mode).X.copy()
    out = rig.step(np.zeros(3), slow=False)
    assert out.extras["f"] == [0.0, 0.0, 0.0] and np.array_equal(_traj(mode).X, X)
