"""IBVS of the camera arm (control.ibvs): Jacobians against finite differences, closed loops.

Finite differences move the camera by a small body twist ``T_wc ← T_wc exp(ξ h)`` (ξ = [v; ω]
in C, Pinocchio's ``exp6``) and reproject: the central difference must match ``L ξ`` to
``1e-6`` relative (the truncation error is O(h²) with h = 1e-5). The closed loops integrate
``q ← integrate(q, q̇ dt)`` on the Pinocchio model of arm 2 from ``scenes`` (kinematic, no
MuJoCo stepping).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache

import numpy as np
import pinocchio as pin
import pytest

from control import ibvs
from control.camera_model import CameraIntrinsics
from control.dls import limit_joint_velocity
from control.errors import ParameterError, ShapeError
from control.plan_cost import joint_limit_penalty

H_FD = 1e-5
RTOL_FD = 1e-6


@cache
def _arm():  # type: ignore[no-untyped-def]
    import scenes  # the scene loader imports mujoco: keep it out of module import

    return scenes.load("romans_cell").camera_arm


def _random_pose(rng: np.random.Generator) -> pin.SE3:
    R = pin.exp3(rng.normal(size=3))
    return pin.SE3(R, rng.uniform(-1.0, 1.0, size=3))


def _points_in_front(rng: np.random.Generator, T_wc: pin.SE3, n: int) -> np.ndarray:
    pc = np.column_stack((rng.uniform(-0.4, 0.4, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.3, 1.5, n)))
    return np.asarray([T_wc.act(p) for p in pc])


def _moved(T_wc: pin.SE3, xi: np.ndarray, h: float) -> pin.SE3:
    return T_wc * pin.exp6(pin.Motion(xi * h))


def _fd(f: Callable[[pin.SE3], np.ndarray], T_wc: pin.SE3, xi: np.ndarray) -> np.ndarray:
    return (f(_moved(T_wc, xi, H_FD)) - f(_moved(T_wc, xi, -H_FD))) / (2.0 * H_FD)


def _assert_close(fd: np.ndarray, an: np.ndarray) -> None:
    scale = max(1.0, float(np.max(np.abs(an))))
    np.testing.assert_allclose(fd, an, rtol=0.0, atol=RTOL_FD * scale)


# -- camera model -------------------------------------------------------------------------------


def test_project_opencv_convention() -> None:
    # camera at (0, 0, 1) looking down the world −z axis, image x = world x, image y = world −y
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.0, 0.0, 1.0]
    xy, Z = ibvs.project([[0.0, 0.0, 0.0], [0.2, 0.1, 0.5]], T)
    np.testing.assert_allclose(Z, [1.0, 0.5])
    np.testing.assert_allclose(xy, [[0.0, 0.0], [0.4, -0.2]])
    xy_se3, _ = ibvs.project([[0.2, 0.1, 0.5]], pin.SE3(T))
    np.testing.assert_allclose(xy_se3, [[0.4, -0.2]])
    xy_floor, Z_behind = ibvs.project([[0.1, 0.0, 2.0]], T, z_min_m=0.05)
    assert Z_behind[0] == pytest.approx(-1.0) and xy_floor[0, 0] == pytest.approx(0.1 / 0.05)


def test_intrinsics_round_trip_and_mujoco_fovy() -> None:
    K = CameraIntrinsics.from_fovy(fovy_rad=math.radians(60.0), width_px=320, height_px=240)
    assert K.fx_px == pytest.approx(120.0 / math.tan(math.radians(30.0)))
    assert (K.cx_px, K.cy_px) == (159.5, 119.5)
    hx, hy = K.half_extent_norm
    assert hy == pytest.approx(math.tan(math.radians(30.0))) and hx == pytest.approx(hy * 4.0 / 3.0)
    xy = np.random.default_rng(0).uniform(-0.5, 0.5, (10, 2))
    np.testing.assert_allclose(K.to_normalised(K.to_pixels(xy)), xy, atol=1e-12)
    # the image corners (outer pixel edges) are at the half-extents
    np.testing.assert_allclose(K.to_normalised([[-0.5, -0.5]]), [[-hx, -hy]])
    with pytest.raises(ParameterError, match="fovy_rad"):
        CameraIntrinsics.from_fovy(fovy_rad=0.0, width_px=320, height_px=240)
    with pytest.raises(ParameterError, match="width_px"):
        CameraIntrinsics(width_px=0, height_px=240, fx_px=100.0, fy_px=100.0, cx_px=0.0, cy_px=0.0)


# -- interaction matrices against finite differences -------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_point_interaction_matrix_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T_wc = _random_pose(rng)
    pts = _points_in_front(rng, T_wc, 4)
    xy, Z = ibvs.project(pts, T_wc)
    L = ibvs.interaction_matrix(xy[:, 0], xy[:, 1], Z)
    assert L.shape == (8, 6)
    for j in range(6):
        xi = np.eye(6)[j]
        fd = _fd(lambda T: ibvs.project(pts, T)[0].reshape(-1), T_wc, xi)
        _assert_close(fd, L @ xi)
    xi = rng.normal(size=6)
    _assert_close(_fd(lambda T: ibvs.project(pts, T)[0].reshape(-1), T_wc, xi), L @ xi)


def test_interaction_matrix_is_chaumette_hutchinson_eq_11() -> None:
    x, y, Z = 0.3, -0.2, 0.8
    expected = [
        [-1 / Z, 0.0, x / Z, x * y, -(1 + x * x), y],
        [0.0, -1 / Z, y / Z, 1 + y * y, -x * y, -x],
    ]
    np.testing.assert_allclose(ibvs.interaction_matrix(x, y, Z), expected)
    with pytest.raises(ParameterError, match="non-zero"):
        ibvs.interaction_matrix(0.0, 0.0, 0.0)
    with pytest.raises(ShapeError):
        ibvs.interaction_matrix([0.0, 1.0], [0.0, 1.0, 2.0], 1.0)


@pytest.mark.parametrize("seed", range(5))
def test_direction_interaction_matrix_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T_wc = _random_pose(rng)
    # anywhere around the camera: in front, beside (Z ≈ 0) and behind
    pc = np.vstack((rng.normal(size=(4, 3)), [[0.34, 0.0, 0.015], [0.1, -0.2, -0.7]]))
    pts = np.asarray([T_wc.act(p) for p in pc])

    def directions(T: pin.SE3) -> np.ndarray:
        p = (pts - T.translation) @ T.rotation
        return (p / np.linalg.norm(p, axis=1, keepdims=True)).reshape(-1)

    Lu = ibvs.direction_interaction_matrix(pc).reshape(-1, 6)
    for xi in [*np.eye(6), rng.normal(size=6)]:
        _assert_close(_fd(directions, T_wc, xi), Lu @ xi)


def _task_errors(params: ibvs.IbvsParams, pts: np.ndarray) -> Callable[[pin.SE3], np.ndarray]:
    def f(T: pin.SE3) -> np.ndarray:
        return ibvs.visibility_task(params, (pts - T.translation) @ T.rotation).error

    return f


@pytest.mark.parametrize("roll", ["free", "hold"])
def test_task_rows_match_finite_differences(roll: str) -> None:
    params = ibvs.IbvsParams(roll=roll)  # type: ignore[arg-type]
    rng = np.random.default_rng(7)
    T_wc = _random_pose(rng)
    # one point inside the box, one beyond the right edge, one beyond the bottom and the left,
    # one beside the camera, so that every row kind is active somewhere; the mean distance
    # is below d_min (distance row active)
    pc = np.array([[0.05, 0.02, 0.4], [0.5, 0.0, 0.6], [-0.4, 0.4, 0.5], [0.3, 0.1, 0.01]])
    pts = np.asarray([T_wc.act(p) for p in pc])
    task = ibvs.visibility_task(params, pc)
    assert task.weights[-2] > 0.0  # distance row active
    assert np.count_nonzero(task.error[2:-2]) >= 4
    assert not task.in_margin
    for xi in [*np.eye(6), rng.normal(size=6)]:
        _assert_close(_fd(_task_errors(params, pts), T_wc, xi), task.L @ xi * (task.error != 0.0) + 0.0)
        # the centroid and distance rows are smooth everywhere: compare them unmasked
        fd = _fd(_task_errors(params, pts), T_wc, xi)
        _assert_close(fd[[0, 1, -2]], (task.L @ xi)[[0, 1, -2]])


def test_margin_row_is_u_z_times_a_row_of_L_on_the_box_edge() -> None:
    params = ibvs.IbvsParams()
    bx, by = params.margin_box_norm
    b_in = bx - params.band_norm
    Z = 0.7
    y = 0.1
    p = np.array([b_in * Z, y * Z, Z])  # on the inner edge of the box: the row is L's x row × u_z
    task = ibvs.visibility_task(params, p[None, :])
    u_z = Z / np.linalg.norm(p)
    L = ibvs.interaction_matrix(b_in, y, Z)
    np.testing.assert_allclose(task.L[2], u_z * L[0], atol=1e-12)
    p[0] = -p[0]  # left edge: the sign flips
    task = ibvs.visibility_task(params, p[None, :])
    np.testing.assert_allclose(task.L[2], -u_z * ibvs.interaction_matrix(-b_in, y, Z)[0], atol=1e-12)


def test_moving_points_rate_matches_finite_differences() -> None:
    params = ibvs.IbvsParams()
    pc = np.array([[0.5, -0.1, 0.6], [-0.1, 0.45, 0.5], [0.0, 0.0, 2.0]])
    vel = np.array([[0.05, -0.02, 0.01], [0.0, 0.05, -0.03], [0.01, 0.0, 0.2]])
    task = ibvs.visibility_task(params, pc, velocity_c=vel)
    fd = (ibvs.visibility_task(params, pc + H_FD * vel).error - ibvs.visibility_task(params, pc - H_FD * vel).error) / (
        2.0 * H_FD
    )
    _assert_close(fd, task.rate)
    assert np.any(task.rate[2:-2] != 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_camera_jacobian_matches_finite_differences(seed: int) -> None:
    arm = _arm()
    model, data = arm.model, arm.model.createData()
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.q_min, arm.q_max) * 0.7
    T_fc = pin.SE3(pin.exp3(rng.normal(size=3) * 0.3), rng.normal(size=3) * 0.05) if seed else None
    T_wc, J_c = ibvs.camera_jacobian(model, data, arm.tcp_frame_id, q, T_fc)
    M_wc = pin.SE3(T_wc)
    for j in range(6):
        dq = np.eye(6)[j] * H_FD
        Tp = pin.SE3(ibvs.camera_jacobian(model, data, arm.tcp_frame_id, q + dq, T_fc)[0])
        Tm = pin.SE3(ibvs.camera_jacobian(model, data, arm.tcp_frame_id, q - dq, T_fc)[0])
        twist = (pin.log6(M_wc.inverse() * Tp).vector - pin.log6(M_wc.inverse() * Tm).vector) / (2.0 * H_FD)
        np.testing.assert_allclose(twist, J_c[:, j], atol=1e-6)


def test_joint_limit_penalty_gradient_matches_finite_differences() -> None:
    q_min, q_max, q_th = -np.ones(6), np.ones(6), 0.3
    q = np.array([0.95, -0.9, 0.0, 0.71, -0.71, 1.2])
    H, g = joint_limit_penalty(q, q_min, q_max, q_th, 0.5)
    assert H == pytest.approx(0.5 * (0.25**2 + 0.2**2 + 0.01**2 + 0.01**2 + 0.5**2))
    fd = np.array(
        [
            (
                joint_limit_penalty(q + H_FD * e, q_min, q_max, q_th, 0.5)[0]
                - joint_limit_penalty(q - H_FD * e, q_min, q_max, q_th, 0.5)[0]
            )
            / (2 * H_FD)
            for e in np.eye(6)
        ]
    )
    np.testing.assert_allclose(fd, g, atol=1e-8)
    assert joint_limit_penalty(np.zeros(6), q_min, q_max, q_th, 0.5) == (0.0, pytest.approx(np.zeros(6)))


# -- the twist ----------------------------------------------------------------------------------


def test_twist_is_zero_when_everything_is_in_place() -> None:
    params = ibvs.IbvsParams()
    pc = np.array([[0.1, 0.05, 0.7], [-0.1, -0.05, 0.7]])  # centred, inside, ρ in range
    task = ibvs.visibility_task(params, pc)
    assert task.in_margin and np.all(task.error[2:] == 0.0)
    np.testing.assert_allclose(ibvs.ibvs_camera_twist(params, pc), 0.0, atol=1e-15)


def test_twist_decreases_every_active_error_and_respects_the_speed_limits() -> None:
    params = ibvs.IbvsParams(max_linear_speed_m_s=0.1, max_angular_speed_rad_s=0.2)
    pc = np.array([[0.6, 0.1, 0.5], [0.3, -0.4, 0.6]])
    task = ibvs.visibility_task(params, pc)
    v = ibvs.ibvs_camera_twist(params, pc)
    assert np.linalg.norm(v[:3]) <= 0.1 + 1e-12 and np.linalg.norm(v[3:]) <= 0.2 + 1e-12
    # weighted error rate is a descent direction: d/dt ½‖W e‖² < 0
    we = task.weights * task.error
    assert float(we @ (task.weights[:, None] * task.L @ v)) < 0.0


def test_roll_hold_keeps_omega_z_at_zero() -> None:
    pc = np.array([[0.6, 0.3, 0.5], [-0.2, 0.4, 0.6]])
    free = ibvs.ibvs_camera_twist(ibvs.IbvsParams(roll="free"), pc)
    held = ibvs.ibvs_camera_twist(ibvs.IbvsParams(roll="hold", w_roll=10.0), pc)
    assert abs(free[5]) > 1e-3
    assert abs(held[5]) < 1e-2 * abs(free[5])


def test_params_validation() -> None:
    with pytest.raises(ParameterError, match="gain_per_s"):
        ibvs.IbvsParams(gain_per_s=0.0)
    with pytest.raises(ParameterError, match="roll must be one of 'free', 'hold'"):
        ibvs.IbvsParams(roll="spin")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="margin_norm"):
        ibvs.IbvsParams(margin_norm=0.6)
    with pytest.raises(ParameterError, match="centre_norm"):
        ibvs.IbvsParams(centre_norm=(0.6, 0.0))
    with pytest.raises(ParameterError, match="distance_band_log"):
        ibvs.IbvsParams(distance_min_m=0.9, distance_max_m=1.0)
    with pytest.raises(ParameterError, match="qdot_max_rad_s"):
        ibvs.IbvsParams(qdot_max_rad_s=(1.0, 1.0, 1.0, 1.0, 1.0, 0.0))
    with pytest.raises(ShapeError, match=r"\(N, 3\)"):
        ibvs.visibility_task(ibvs.IbvsParams(), np.zeros((2, 2)))
    K = CameraIntrinsics.from_fovy(fovy_rad=math.radians(60.0), width_px=320, height_px=240)
    p = ibvs.IbvsParams.from_intrinsics(K, margin_px=25.0, gain_per_s=2.0)
    assert p.margin_norm == pytest.approx(25.0 / K.fy_px) and p.gain_per_s == 2.0
    assert p.half_height_norm == pytest.approx(math.tan(math.radians(30.0)))


# -- closed loops on arm 2 ---------------------------------------------------------------------

DT = 0.01


def _close_loop(
    params: ibvs.IbvsParams,
    q0: np.ndarray,
    points: Callable[[float], tuple[np.ndarray, np.ndarray | None]],
    duration_s: float,
) -> tuple[np.ndarray, list[tuple[float, bool, float, ibvs.CameraArmCommand]]]:
    arm = _arm()
    data = arm.model.createData()
    q = np.array(q0, dtype=float)
    log = []
    for k in range(round(duration_s / DT)):
        t = k * DT
        pts, vel = points(t)
        cmd = ibvs.camera_arm_qdot(params, arm.model, data, arm.tcp_frame_id, q, pts, velocity_w=vel)
        assert np.all(np.isfinite(cmd.qdot))
        assert np.all(np.abs(cmd.qdot) <= np.asarray(params.qdot_max_rad_s) + 1e-9)
        qd = limit_joint_velocity(q, cmd.qdot, arm.q_min, arm.q_max, DT, 0.01, params.qdot_max_rad_s)
        q = pin.integrate(arm.model, q, qd * DT)
        log.append((t, cmd.in_margin, cmd.joint_limit_cost, cmd))
    return q, log


GRIPPER_W = np.array([0.55, 0.15, 0.25])
OBJECT_W = np.array([0.50, 0.20, 0.02])


def test_closed_loop_brings_off_centre_points_into_the_margin_and_centres_them() -> None:
    params = ibvs.IbvsParams()
    arm = _arm()
    pts = np.array([GRIPPER_W, OBJECT_W])
    _, log = _close_loop(params, arm.q_home, lambda t: (pts, None), 6.0)
    first = log[0][3]
    assert not first.in_margin  # both off-centre to the left, the gripper beyond the margin
    assert np.all(first.xy[:, 0] < -0.5)
    t_in = next(t for t, inside, _, _ in log if inside)
    assert t_in < 3.0
    assert all(inside for t, inside, _, _ in log if t >= t_in)
    last = log[-1][3]
    assert np.linalg.norm(last.twist_c) < 1e-2
    assert np.linalg.norm(last.xy.mean(axis=0)) < 0.03  # centred (the u_z-weighted centroid)


def test_closed_loop_finds_the_gripper_level_with_the_camera_at_home() -> None:
    # the cell's home pose: the gripper TCP is 1.5 cm below the camera and 34 cm beside it
    params = ibvs.IbvsParams()
    arm = _arm()
    pts = np.array([[0.48, 0.0, 0.61], [0.52, -0.06, 0.02]])
    _, log = _close_loop(params, arm.q_home, lambda t: (pts, None), 6.0)
    assert log[0][3].Z[0] < 0.02 and not log[0][1]
    t_in = next(t for t, inside, _, _ in log if inside)
    assert t_in < 5.0
    assert all(inside for t, inside, _, _ in log if t >= t_in)


@pytest.mark.parametrize("feed_forward", [False, True])
def test_closed_loop_keeps_a_moving_gripper_in_view(feed_forward: bool) -> None:
    params = ibvs.IbvsParams()
    arm = _arm()
    v = np.array([0.0, -0.05, -0.02])
    v *= 0.05 / np.linalg.norm(v)  # 5 cm/s

    def points(t: float) -> tuple[np.ndarray, np.ndarray | None]:
        moving = max(0.0, t - 3.0)  # still for 3 s, then 5 cm/s for 6 s (30 cm)
        pts = np.array([GRIPPER_W + v * moving, OBJECT_W])
        vel = np.array([v if t >= 3.0 else np.zeros(3), np.zeros(3)]) if feed_forward else None
        return pts, vel

    _, log = _close_loop(params, arm.q_home, points, 9.0)
    assert all(inside for t, inside, _, _ in log if t >= 3.0)
    bx, by = params.margin_box_norm
    worst = max(float(np.max(np.abs(c.xy) / [bx, by])) for t, _, _, c in log if t >= 3.0)
    assert worst < 1.0


def test_null_space_joint_limit_avoidance_does_not_disturb_the_task() -> None:
    # the camera roll joint 0.15 rad from its limit with the roll free: the projected gradient
    # unwinds it (a pure roll of the image) while the points stay centred
    arm = _arm()
    data = arm.model.createData()
    q0 = np.array(arm.q_home, dtype=float)
    q0[5] = arm.q_max[5] - 0.15
    pts = np.array([[0.87, 0.05, 0.0], [0.77, -0.05, 0.0]])  # below the camera at home
    off = ibvs.IbvsParams(roll="free", k_joint_limits_per_s=0.0)
    on = ibvs.IbvsParams(roll="free", k_joint_limits_per_s=2.0)
    H0 = joint_limit_penalty(q0, arm.q_min, arm.q_max, on.q_th_rad, 0.5)[0]
    assert H0 > 0.01
    # the secondary motion is invisible to the active rows
    cmd_on = ibvs.camera_arm_qdot(on, arm.model, data, arm.tcp_frame_id, q0, pts)
    cmd_off = ibvs.camera_arm_qdot(off, arm.model, data, arm.tcp_frame_id, q0, pts)
    assert cmd_on.in_margin
    extra = cmd_on.qdot - cmd_off.qdot
    _, J_c = ibvs.camera_jacobian(arm.model, data, arm.tcp_frame_id, q0)
    task = ibvs.visibility_task(on, (pts - cmd_on.T_wc[:3, 3]) @ cmd_on.T_wc[:3, :3])
    A_q = (task.weights[:, None] * task.L) @ J_c
    assert np.linalg.norm(extra) > 0.1
    assert np.linalg.norm(A_q @ extra) < 1e-3 * np.linalg.norm(extra)
    # closed loop: the penalty vanishes while the points stay inside the margin box
    _, log_on = _close_loop(on, q0, lambda t: (pts, None), 4.0)
    _, log_off = _close_loop(off, q0, lambda t: (pts, None), 4.0)
    assert all(inside for _, inside, _, _ in log_on)
    assert log_on[-1][2] < 0.01 * H0
    assert log_off[-1][2] > 0.9 * H0
    assert np.linalg.norm(log_on[-1][3].xy.mean(axis=0)) < 0.01


def test_joint_limit_damping_keeps_the_joints_out_of_the_bands() -> None:
    arm = _arm()
    pts = np.array([GRIPPER_W, OBJECT_W])
    worst = {}
    for k_d in (0.0, 3.0):
        _, log = _close_loop(ibvs.IbvsParams(joint_limit_damping=k_d), arm.q_home, lambda t: (pts, None), 4.0)
        assert log[-1][1]
        worst[k_d] = max(h for _, _, h, _ in log)
    assert worst[0.0] > 0.04  # a joint reaches its limit (0.34 rad into the 0.35 rad band)
    assert worst[3.0] < 0.2 * worst[0.0]


@pytest.mark.parametrize("solver", ["joint", "twist"])
def test_both_arm_solvers_centre_off_centre_points(solver: str) -> None:
    params = ibvs.IbvsParams(arm_solver=solver)  # type: ignore[arg-type]
    pts = np.array([GRIPPER_W, OBJECT_W])
    _, log = _close_loop(params, _arm().q_home, lambda t: (pts, None), 5.0)
    assert log[-1][1] and np.linalg.norm(log[-1][3].xy.mean(axis=0)) < 0.05


def test_joint_solver_brings_gripper_wrist_and_object_into_view_from_home() -> None:
    # three points: the gripper TCP, a point 8 cm up its body, the cube; the gripper starts
    # level with the camera. (The "twist" solver stalls here against the wrist limit.)
    pts = np.array([[0.48, 0.0, 0.61], [0.48, 0.0, 0.69], [0.52, -0.06, 0.02]])
    _, log = _close_loop(ibvs.IbvsParams(), _arm().q_home, lambda t: (pts, None), 8.0)
    t_in = next(t for t, inside, _, _ in log if inside)
    assert t_in < 7.0
    assert all(inside for t, inside, _, _ in log if t >= t_in)
