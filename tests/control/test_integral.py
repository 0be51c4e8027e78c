"""Tests of the planning-based shared control with integral cues (seed 000, §III-IV).

Modules: control.arm_kinematics, control.ik (solve_ik_path), control.plan_cost, control.trajectory,
control.corrector.

Every derived mapping has a finite-difference twin: the motion directions of eq. 7, the pose
gradient of eq. 9-12 through the IK, the determinant gradient, the cost gradient, the merge rule's
orientation integration and the corrector's effect on the integrated cost.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import arm_kinematics as ak
from control import bspline as bs
from control import constraints
from control import corrector as cor
from control import integral_kernel as ik_
from control import plan_cost as pc
from control import quatspline as qs
from control import trajectory as tr
from control.errors import ParameterError, ShapeError
from control.ik import solve_ik_path
from control.rotations import exp_so3, log_so3, matrix_to_quat, quat_multiply, quat_to_matrix
from tests.control.viper_model import Q_REST_DEG, build_viper

MODEL, _FLANGE, TCP = build_viper()
KIN = ak.ArmKinematics.from_model(MODEL, TCP)
Q_REST = np.deg2rad(np.array(Q_REST_DEG))
PRM = tr.IntegralParams()
COST = pc.IntegralCostParams()


def _pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = ak.forward_kinematics(KIN, np.asarray(q, dtype=float)[None])
    return k.p[0], k.R[0]


def _rot_err(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.linalg.norm(log_so3(Ra @ Rb.T)))


def _plan_to(q_end: np.ndarray, *, q_start: np.ndarray = Q_REST, params: tr.IntegralParams = PRM) -> tr.Trajectory:
    p0, R0 = _pose(q_start)
    pf, Rf = _pose(q_end)
    return tr.initial_plan(params, p0, R0, pf, Rf, plan_id=1)


def _sum_H(traj: tr.Trajectory, cost: pc.IntegralCostParams, q_start: np.ndarray) -> float:
    res = cor.corrector_step(PRM, cost, KIN, traj, np.zeros(3), q_start)
    return float(res.H.sum())


# --------------------------------------------------------------------------- kinematics


def test_forward_kinematics_matches_pinocchio() -> None:
    import pinocchio as pin

    data = MODEL.createData()
    rng = np.random.default_rng(1)
    q = rng.uniform(-3.0, 3.0, size=(25, 6))
    k = ak.forward_kinematics(KIN, q)
    for s in range(q.shape[0]):
        pin.computeJointJacobians(MODEL, data, q[s])
        pin.updateFramePlacements(MODEL, data)
        oMf = data.oMf[TCP]
        np.testing.assert_allclose(k.p[s], oMf.translation, atol=1e-13)
        np.testing.assert_allclose(k.R[s], oMf.rotation, atol=1e-13)
        J = pin.getFrameJacobian(MODEL, data, TCP, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        J_w = pin.getFrameJacobian(MODEL, data, TCP, pin.ReferenceFrame.WORLD)
        np.testing.assert_allclose(k.J[s], J, atol=1e-13)
        np.testing.assert_allclose(k.J_w[s], J_w, atol=1e-13)


def test_arm_kinematics_rejects_other_structures() -> None:
    import pinocchio as pin

    m = pin.Model()
    m.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide")
    with pytest.raises(ParameterError, match="six 1-DoF joints"):
        ak.ArmKinematics.from_model(m, 0)
    with pytest.raises(ShapeError):
        ak.forward_kinematics(KIN, np.zeros(6))


# --------------------------------------------------------------------------- cost (seed 000 §IV)


def _q_in_bands() -> list[np.ndarray]:
    """Configurations in the joint-limit bands and in both singularity regimes, both det signs."""
    out = []
    for q5_deg in (12.0, 3.0, 0.3, -0.3, -8.0):  # det J ∝ sin q5: above a_c, at/below a_c, both signs
        q = Q_REST.copy()
        q[4] = math.radians(q5_deg)
        q[0] = math.radians(160.0)  # 10° from the J1 upper limit
        q[1] = math.radians(-180.0)  # 10° from the J2 lower limit
        out.append(q)
    q = Q_REST.copy()
    q[2] = math.radians(262.0)  # beyond J3's upper limit: the quadratic penalty continues
    out.append(q)
    return out


def test_det_gradient_matches_constraints_and_finite_differences() -> None:
    data = MODEL.createData()
    rng = np.random.default_rng(2)
    qs_ = list(rng.uniform(-3.0, 3.0, size=(10, 6))) + _q_in_bands()
    q0 = Q_REST.copy()
    q0[4] = 0.0  # exactly on the wrist singularity
    qs_.append(q0)
    for q in qs_:
        k = ak.forward_kinematics(KIN, q[None])
        det, grad = ak.det_and_gradient_batch(k.J_w)
        det_ref, grad_ref = constraints.det_jacobian_and_gradient(MODEL, data, q, TCP)
        assert abs(det[0] - det_ref) < 1e-14
        np.testing.assert_allclose(grad[0], grad_ref, atol=1e-12)
        h = 1e-6
        fd = np.zeros(6)
        for j in range(6):
            e = np.zeros(6)
            e[j] = h
            kp = ak.forward_kinematics(KIN, (q + e)[None])
            km = ak.forward_kinematics(KIN, (q - e)[None])
            fd[j] = (np.linalg.det(kp.J_w[0]) - np.linalg.det(km.J_w[0])) / (2 * h)
        np.testing.assert_allclose(grad[0], fd, atol=1e-9)


def _bracket_det_gradient(J_w: np.ndarray) -> np.ndarray:
    """``∂det/∂q_k = Σ_{i>k} det(J_w with column i replaced by [ξ_k, ξ_i])`` (Jacobi's formula, by definition)."""

    def bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # [ξ_a, ξ_b] of twists [v; ω]
        return np.concatenate([np.cross(a[3:], b[:3]) + np.cross(a[:3], b[3:]), np.cross(a[3:], b[3:])])

    g = np.zeros(6)
    for k in range(6):
        for i in range(k + 1, 6):
            M = J_w.copy()
            M[:, i] = bracket(J_w[:, k], J_w[:, i])
            g[k] += np.linalg.det(M)
    return g


def test_det_gradient_of_an_exactly_singular_matrix() -> None:
    """An exactly singular ``J_w`` (zero pivot) takes the direct determinants; a regular one the LU."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    A[5] = 0.0  # exactly singular: the LU has a zero pivot
    B = rng.normal(size=(6, 6))
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.inv(A)
    det, grad = ak.det_and_gradient_batch(np.stack([A, B]))
    assert det[0] == 0.0
    assert np.abs(grad[0]).max() > 0.1  # the cue still has a direction at the singularity
    np.testing.assert_allclose(grad[0], _bracket_det_gradient(A), rtol=1e-10, atol=1e-12)
    assert det[1] == pytest.approx(np.linalg.det(B), rel=1e-12)
    np.testing.assert_allclose(grad[1], _bracket_det_gradient(B), rtol=1e-10, atol=1e-12)


def test_cost_gradient_matches_finite_differences() -> None:
    h = 1e-7
    for q in _q_in_bands():
        ce = pc.cost_and_gradient(COST, ak.forward_kinematics(KIN, q[None]))
        assert ce.H[0] > 0.0
        fd = np.zeros(6)
        for j in range(6):
            e = np.zeros(6)
            e[j] = h
            Hp = pc.cost_and_gradient(COST, ak.forward_kinematics(KIN, (q + e)[None])).H[0]
            Hm = pc.cost_and_gradient(COST, ak.forward_kinematics(KIN, (q - e)[None])).H[0]
            fd[j] = (Hp - Hm) / (2 * h)
        np.testing.assert_allclose(ce.dH_dq[0], fd, rtol=1e-5, atol=1e-6)
        # the tick's float kernel gives the same numbers
        H_JL, H_S, g = pc.tick_cost(
            COST, q, float(ce.det_J[0]), ak.det_and_gradient_batch(ak.forward_kinematics(KIN, q[None]).J_w)[1][0]
        )
        assert abs(H_JL - ce.H_JL[0]) < 1e-12 and abs(H_S - ce.H_S[0]) < 1e-12
        np.testing.assert_allclose(g, ce.dH_dq[0], atol=1e-12)


def test_singularity_cost_is_continuous_capped_and_zero_beyond_eps() -> None:
    p = COST
    a = np.array([0.0, p.a_c_m3 * (1 - 1e-12), p.a_c_m3, p.a_c_m3 * (1 + 1e-12), p.eps_m3 * (1 - 1e-12), p.eps_m3])
    H, dH = pc.singularity_cost(p, a)
    assert H[0] == pytest.approx(p.h_S_max, rel=1e-12)
    assert H[1] == pytest.approx(H[2], abs=1e-9) and H[3] == pytest.approx(H[2], abs=1e-9)
    assert dH[1] == pytest.approx(dH[3], rel=1e-9)  # C¹ at a_c
    assert H[4] == pytest.approx(0.0, abs=1e-9) and H[5] == 0.0 and dH[5] == 0.0  # continuous at ε
    grid = np.linspace(-2 * p.eps_m3, 2 * p.eps_m3, 2001)
    Hg, dg = pc.singularity_cost(p, grid)
    assert np.all(Hg >= 0.0) and np.all(Hg <= p.h_S_max)
    assert np.all(np.sign(dg[grid > 0]) <= 0) and np.all(np.sign(dg[grid < 0]) >= 0)  # away from det = 0
    # printed k_S/det would be negative for det < 0: here H depends on |det J|
    np.testing.assert_allclose(Hg, Hg[::-1], atol=1e-12)
    H_nan, _ = pc.singularity_cost(p, np.array([np.nan]))
    assert H_nan[0] == p.h_S_max


def test_joint_limit_cost_is_the_quadratic_penalty() -> None:
    q = Q_REST.copy()[None]
    H, g = pc.joint_limit_cost(COST, q)
    assert H[0] == 0.0 and not g.any()
    q2 = q.copy()
    q2[0, 0] = COST.q_max_rad[0] - 0.5 * COST.q_th_rad
    H, g = pc.joint_limit_cost(COST, q2)
    assert H[0] == pytest.approx(COST.k_JL_per_rad2 * (0.5 * COST.q_th_rad) ** 2, rel=1e-12)
    assert g[0, 0] == pytest.approx(2 * COST.k_JL_per_rad2 * 0.5 * COST.q_th_rad, rel=1e-12)


def test_parameters_are_validated() -> None:
    with pytest.raises(ParameterError, match="k_H"):
        tr.IntegralParams(k_H=(0.5, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 1.0))
    with pytest.raises(ParameterError, match="n_control_points"):
        tr.IntegralParams(n_control_points=4)
    with pytest.raises(ParameterError, match="k_tau_N"):
        tr.IntegralParams(k_tau_N=-1.0)
    with pytest.raises(ParameterError, match="h_S_max"):
        pc.IntegralCostParams(k_S_m3=1.0, eps_m3=0.01, h_S_max=5.0)
    with pytest.raises(ParameterError, match="q_th_rad"):
        pc.IntegralCostParams(q_th_rad=3.0)
    assert tr.IntegralParams(n_control_points=6).gains.tolist() == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]


# --------------------------------------------------------------------------- plan, spans, reference


def test_pregrasp_pose_and_initial_plan() -> None:
    p0, R0 = _pose(Q_REST)
    O = p0 + np.array([0.1, 0.15, -0.4])
    pf, Rf = tr.pregrasp_pose(p0, R0, O, 0.15)
    assert np.linalg.norm(pf - O) == pytest.approx(0.15, rel=1e-12)
    np.testing.assert_allclose(Rf[:, 2], (O - pf) / 0.15, atol=1e-12)  # approach axis toward the object
    axis = log_so3(Rf @ R0.T)  # the smallest turn: about z_0 × z_f, no extra roll
    np.testing.assert_allclose(np.cross(axis, np.cross(R0[:, 2], Rf[:, 2])), 0.0, atol=1e-12)
    traj = tr.initial_plan(PRM, p0, R0, pf, Rf)
    u = np.linspace(0.0, 1.0, 41)
    np.testing.assert_allclose(bs.position(traj.spline, traj.X, u), p0 + u[:, None] * (pf - p0), atol=1e-12)
    eta = qs.orientation(traj.spline, traj.P, np.array([0.0, 1.0]))
    assert _rot_err(quat_to_matrix(eta[0]), R0) < 1e-12 and _rot_err(quat_to_matrix(eta[1]), Rf) < 1e-12
    assert traj.u == 0.0 and not traj.integrals.any()


def test_first_free_matches_the_library() -> None:
    spline = PRM.spline
    us = [0.0, 1.0] + list(np.linspace(0.0, 1.0, 101))
    for t in spline.knots[4:-4]:
        us += [float(t), float(np.nextafter(t, 0.0)), float(np.nextafter(t, 1.0))]
    for u in us:
        assert tr.first_free(spline, u) == bs.first_free_control_point(spline, u), u


def test_reference_matches_the_library_and_finite_differences() -> None:
    q_end = Q_REST + np.deg2rad([30.0, 20.0, -30.0, 40.0, -50.0, 60.0])
    traj = _plan_to(q_end)
    rng = np.random.default_rng(4)
    P = traj.P * rng.choice([-1.0, 1.0], size=(traj.P.shape[0], 1))  # hostile signs
    table = tr.ReferenceTable(traj.spline)
    us = np.concatenate([rng.uniform(0, 1, 30), traj.spline.knots[3:-3], [0.0, 1.0]])
    for u in us:
        ref = tr.reference(table, traj.X, P, float(u))
        pd = bs.position_derivatives(traj.spline, traj.X, np.array([u]), order=1)
        od = qs.orientation_derivatives(traj.spline, P, np.array([u]))
        np.testing.assert_allclose(ref.p, pd[0, 0], atol=1e-13)
        np.testing.assert_allclose(ref.dp_du, pd[1, 0], atol=1e-12)
        assert _rot_err(quat_to_matrix(ref.wxyz), quat_to_matrix(od.q[0])) < 1e-13
        np.testing.assert_allclose(ref.omega_du, od.omega_world[0], atol=1e-12)
    h = 1e-6
    for u in (0.13, 0.5, 0.91):
        rp, rm, r0 = (tr.reference(table, traj.X, traj.P, u + d) for d in (h, -h, 0.0))
        np.testing.assert_allclose((rp.p - rm.p) / (2 * h), r0.dp_du, atol=1e-8)
        w_fd = log_so3(quat_to_matrix(rp.wxyz) @ quat_to_matrix(rm.wxyz).T) / (2 * h)
        np.testing.assert_allclose(w_fd, r0.omega_du, atol=1e-7)


# --------------------------------------------------------------------------- human input (eq. 6-7)


def test_motion_directions_orbit_the_sphere_and_keep_the_line_of_sight() -> None:
    rng = np.random.default_rng(5)
    O = np.array([0.5, -0.1, 0.05])
    X = O + rng.normal(size=(20, 3)) * 0.3
    Q = tr.motion_directions(X, O)
    h = 1e-6
    for i in range(X.shape[0]):
        x = X[i]

        def sight(p: np.ndarray) -> np.ndarray:
            return (O - p) / np.linalg.norm(O - p)

        s = sight(x)
        for c in (0, 1):
            lin, ang = Q[i, :3, c], Q[i, 3:, c]
            assert abs(lin @ s) < 1e-14  # tangent to the sphere
            dd = (np.linalg.norm(O - (x + h * lin)) - np.linalg.norm(O - (x - h * lin))) / (2 * h)
            assert abs(dd) < 1e-8  # distance kept to first order
            ds = (sight(x + h * lin) - sight(x - h * lin)) / (2 * h)
            np.testing.assert_allclose(np.cross(ang, s), ds, atol=1e-7)  # ω × s = ṡ
            # a frame whose z axis is on the line of sight stays on it to second order
            R = exp_so3(h * ang)
            assert np.linalg.norm(R @ s - sight(x + h * lin)) < 1e-9
        np.testing.assert_allclose(Q[i, :3, 2], 0.0)
        np.testing.assert_allclose(Q[i, 3:, 2], s, atol=1e-15)  # roll about the line of sight
    # sign convention: from above the object, λ₁ moves toward +x and λ₂ toward +y
    Qa = tr.motion_directions((O + np.array([0.0, 0.0, 0.3]))[None], O)
    np.testing.assert_allclose(Qa[0, :3, 0], [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(Qa[0, :3, 1], [0.0, 1.0, 0.0], atol=1e-15)


def test_human_lambda_moves_only_the_future_and_the_pose_does_not_jump() -> None:
    q_end = Q_REST + np.deg2rad([20.0, 10.0, -10.0, 0.0, -20.0, 30.0])
    traj = _plan_to(q_end)._replace(u=0.45)
    O = traj.X[-1] + np.array([0.0, 0.0, -0.15])
    first = tr.first_free(traj.spline, traj.u)
    assert first == 6  # span [0.4, 0.6) of 5: x_6, x_7 are free
    table = tr.ReferenceTable(traj.spline)
    before = tr.reference(table, traj.X, traj.P, traj.u)
    lam = (0.1, -0.05, 0.3)
    t = traj
    for _ in range(200):
        t = tr.tick_step(PRM, t, first, lam, O, None, None, 1e-3)
    assert np.array_equal(t.X[:first], traj.X[:first]) and np.array_equal(t.P[:first], traj.P[:first])
    assert np.linalg.norm(t.X[first:] - traj.X[first:], axis=1).min() > 1e-3
    after = tr.reference(table, t.X, t.P, traj.u)
    for a, b in zip(before, after, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    # the whole current span is untouched (library evaluation)
    u_span = np.linspace(0.0, traj.spline.knots[first], 30)
    np.testing.assert_array_equal(bs.position(t.spline, t.X, u_span), bs.position(traj.spline, traj.X, u_span))
    # the separately kept integrals: ∫ẋ_H moved, ∫ẋ_A did not
    assert np.abs(t.integrals[0]).max() > 0 and not t.integrals[1].any()
    np.testing.assert_allclose(t.X - traj.X, t.integrals[0] + t.integrals[1], atol=1e-15)


def test_human_velocities_follow_eq6_gains() -> None:
    traj = _plan_to(Q_REST + 0.3)
    O = np.array([0.4, 0.1, 0.0])
    lam = np.array([0.1, 0.2, 0.3])
    xd, wd = tr.human_velocities(PRM, traj.X, O, lam, 1)
    Q = tr.motion_directions(traj.X, O)
    for i in range(PRM.n_control_points):
        v = PRM.gains[i] * (Q[i] @ lam)
        np.testing.assert_allclose(np.concatenate([xd[i], wd[i]]), v if i >= 1 else 0.0, atol=1e-15)
    assert not xd[0].any() and not wd[0].any()  # k_H,0 = 0
    xd4, _ = tr.human_velocities(PRM, traj.X, O, lam, 4)
    assert not xd4[:4].any()
    np.testing.assert_allclose(tr.stacked_Q(PRM, traj.X, O, 4), (PRM.gains[4:, None, None] * Q[4:]).reshape(-1, 3))


def test_tick_step_equals_human_velocities_then_merge_step() -> None:
    traj = _plan_to(Q_REST + np.deg2rad([10.0, -10.0, 20.0, 30.0, -40.0, 50.0]))
    O = np.array([0.55, -0.1, 0.05])
    rng = np.random.default_rng(6)
    xA = rng.normal(size=(8, 3)) * 0.05
    wA = rng.normal(size=(8, 3)) * 0.5
    lam = (0.07, -0.03, 0.4)
    for first in (4, 6, 7):
        xH, wH = tr.human_velocities(PRM, traj.X, O, np.array(lam), first)
        ref = tr.merge_step(traj, first, xH, wH, xA, wA, 1e-3)
        fast = tr.tick_step(PRM, traj, first, lam, O, xA, wA, 1e-3)
        np.testing.assert_allclose(fast.X, ref.X, atol=1e-15)
        np.testing.assert_allclose(fast.P, ref.P, atol=1e-15)
        np.testing.assert_allclose(fast.integrals, ref.integrals, atol=1e-15)


def test_merge_step_integrates_world_angular_velocities_on_the_left() -> None:
    traj = _plan_to(Q_REST + 0.4)
    rng = np.random.default_rng(7)
    wH = rng.normal(size=(8, 3))
    wA = rng.normal(size=(8, 3))
    z = np.zeros((8, 3))
    dt = 1e-6
    new = tr.merge_step(traj, 4, z, wH, z, wA, dt)
    for i in range(8):
        w_fd = log_so3(quat_to_matrix(new.P[i]) @ quat_to_matrix(traj.P[i]).T) / dt
        np.testing.assert_allclose(w_fd, (wH[i] + wA[i]) if i >= 4 else 0.0, atol=1e-5)
    # one large step is the exact rotation exp(ω_A dt) exp(ω_H dt) R
    big = tr.merge_step(traj, 4, z, wH, z, wA, 0.3)
    R_expect = exp_so3(0.3 * wA[5]) @ exp_so3(0.3 * wH[5]) @ quat_to_matrix(traj.P[5])
    assert _rot_err(quat_to_matrix(big.P[5]), R_expect) < 1e-12


def test_advance_u_forward_backward_clamped() -> None:
    u = 0.5
    u = tr.advance_u(u, 0.2, 0.3, 1.0)
    assert u == pytest.approx(0.56)
    u = tr.advance_u(u, -0.4, 0.3, 1.0)
    assert u == pytest.approx(0.44)
    assert tr.advance_u(0.01, -1.0, 1.0, 1.0) == 0.0  # never before the start
    assert tr.advance_u(0.99, 1.0, 1.0, 1.0) == 1.0


# --------------------------------------------------------------------------- corrector (eq. 9-12, 16)


def test_ik_continuation_stays_on_the_branch() -> None:
    q_end = Q_REST + np.deg2rad([40.0, 20.0, -30.0, 60.0, -40.0, 90.0])
    traj = _plan_to(q_end)
    us = np.linspace(0.0, 1.0, 60)
    pos, _, R = tr.sample_trajectory(traj, us)
    ik = solve_ik_path(KIN, pos, R, None, Q_REST)
    assert ik.ok.all()
    assert np.abs(np.diff(ik.q, axis=0)).max() < 0.1  # continuous in u: one branch
    np.testing.assert_allclose(ik.q[0], Q_REST, atol=1e-6)
    np.testing.assert_allclose(ik.q[-1], q_end, atol=1e-3)  # the same branch as q_end (tolerances 0.1 mm, 1 mrad)
    warm = solve_ik_path(KIN, pos, R, ik.q + 1e-3, Q_REST)
    assert warm.ok.all() and np.abs(warm.q - ik.q).max() < 1e-3


def test_pose_gradient_is_dH_through_the_ik() -> None:
    q = _q_in_bands()[0]
    k = ak.forward_kinematics(KIN, q[None])
    ce = pc.cost_and_gradient(COST, k)
    w = cor.pose_gradient(k.J, ce.dH_dq, 1e-9)[0]
    p, R = k.p[0], k.R[0]
    h = 1e-5
    fd = np.zeros(6)
    for j in range(6):
        Hs = []
        for sgn in (1.0, -1.0):
            e = np.zeros(3)
            e[j % 3] = sgn * h
            pt, Rt = (p + e, R) if j < 3 else (p, exp_so3(e) @ R)
            sol = solve_ik_path(KIN, pt[None], Rt[None], q[None], q, tol_m=1e-13, tol_rad=1e-13, iters=8)
            Hs.append(pc.cost_and_gradient(COST, sol.kin).H[0])
        fd[j] = (Hs[0] - Hs[1]) / (2 * h)
    np.testing.assert_allclose(w, fd, rtol=1e-4, atol=1e-6)


def _limit_case() -> tuple[tr.Trajectory, pc.IntegralCostParams]:
    """A plan whose end needs q5 = 125°, beyond the Viper's 120° limit (band from 100°)."""
    q_end = Q_REST + np.deg2rad([25.0, 15.0, -20.0, 10.0, 35.0, 20.0])
    return _plan_to(q_end), COST


def test_corrector_mapping_matches_finite_differences() -> None:
    traj, cost = _limit_case()
    O = np.zeros(3)
    res = cor.corrector_step(PRM, cost, KIN, traj, O, Q_REST)
    assert res.H.max() > 0.5 and np.any(res.Pi)
    f = res.first_free
    us = res.u_samples
    # (1) the control-point velocities are the least-squares fits of eq. 10 and 12 (normal equations)
    k = ak.forward_kinematics(KIN, res.q)
    ce = pc.cost_and_gradient(cost, k)
    w = cor.pose_gradient(k.J, ce.dH_dq, PRM.jpinv_damping)
    B = bs.design_matrix(traj.spline, us)[:, f:]
    D = qs.rotation_design_matrix(traj.spline, traj.P, us)[:, 3 * f :]
    vmax = np.linalg.norm(-PRM.k_A_pos_m2_per_s * w[:, :3], axis=1)
    assert vmax.max() > 0
    scale_x = res.xdot_A[f:]
    # the residual is orthogonal to the columns (up to the small Tikhonov term and the common cap)
    x_fit = cor._damped_lstsq(B, -PRM.k_A_pos_m2_per_s * w[:, :3], PRM.design_damping)  # noqa: SLF001
    c = np.linalg.norm(scale_x) / np.linalg.norm(x_fit)
    np.testing.assert_allclose(scale_x, c * x_fit, atol=1e-12)
    assert abs(np.linalg.norm(B.T @ (B @ x_fit + PRM.k_A_pos_m2_per_s * w[:, :3]))) < 1e-3 * np.linalg.norm(
        B.T @ (PRM.k_A_pos_m2_per_s * w[:, :3])
    )
    # (2) the samples move as predicted by the design matrices (finite differences of the curves)
    dt = 1e-6
    z = np.zeros((8, 3))
    moved = tr.merge_step(traj, f, z, z, res.xdot_A, res.omega_A, dt)
    p1, _, R1 = tr.sample_trajectory(moved, us)
    p0, _, R0 = tr.sample_trajectory(traj, us)
    np.testing.assert_allclose((p1 - p0) / dt, B @ res.xdot_A[f:], atol=1e-7)
    phi_fd = np.array([log_so3(R1[s] @ R0[s].T) for s in range(us.size)]) / dt
    np.testing.assert_allclose(phi_fd.reshape(-1), D @ res.omega_A[f:].reshape(-1), atol=1e-5)
    # (3) d/dt Σ_s H(q(u_s)) along the correction: predicted g·J⁻¹[γ̇; φ̇] < 0, equal to the finite difference
    rates = np.concatenate([(B @ res.xdot_A[f:]), (D @ res.omega_A[f:].reshape(-1)).reshape(-1, 3)], axis=1)
    qdot = np.linalg.solve(k.J, rates[..., None])[..., 0]
    predicted = float(np.einsum("si,si->", ce.dH_dq, qdot))
    assert predicted < 0.0
    dt = 1e-4
    plus = tr.merge_step(traj, f, z, z, res.xdot_A, res.omega_A, dt)
    minus = tr.merge_step(traj, f, z, z, -res.xdot_A, -res.omega_A, dt)
    tight = tr.IntegralParams(ik_tol_m=1e-12, ik_tol_rad=1e-12, ik_iters=8)
    Hp = cor.corrector_step(tight, cost, KIN, plus, O, Q_REST, warm=res).H.sum()
    Hm = cor.corrector_step(tight, cost, KIN, minus, O, Q_REST, warm=res).H.sum()
    assert (Hp - Hm) / (2 * dt) == pytest.approx(predicted, rel=2e-3)


def test_corrector_lowers_H_on_a_trajectory_through_a_joint_limit() -> None:
    traj, cost = _limit_case()
    O = np.zeros(3)
    res = cor.corrector_step(PRM, cost, KIN, traj, O, Q_REST)
    H0 = res.H.copy()
    assert res.H_JL.max() > 1.0 and res.H_S.max() == 0.0  # through the J5 limit, far from singular
    sums = [float(H0.sum())]
    z = np.zeros((8, 3))
    for _ in range(60):
        traj = tr.merge_step(traj, res.first_free, z, z, res.xdot_A, res.omega_A, 0.05)
        res = cor.corrector_step(PRM, cost, KIN, traj, O, Q_REST, warm=res)
        sums.append(float(res.H.sum()))
    assert all(b <= a + 1e-9 for a, b in zip(sums, sums[1:], strict=False))  # decreases at every step
    assert sums[-1] < 0.1 * sums[0]
    assert res.H.max() < 0.2 * H0.max()
    assert res.ik_ok.all()
    # the start of the trajectory (the robot's pose) never moved
    np.testing.assert_array_equal(traj.X[:4], _limit_case()[0].X[:4])


def test_cues_are_zero_when_H_is_zero_along_the_trajectory() -> None:
    traj = _plan_to(Q_REST + np.deg2rad([15.0, 10.0, -10.0, 5.0, -10.0, 20.0]))
    res = cor.corrector_step(PRM, COST, KIN, traj, np.array([0.5, 0.0, 0.0]), Q_REST)
    assert not res.H.any()
    assert not res.Pi.any() and not res.f.any() and not res.xdot_A.any() and not res.omega_A.any()


def test_cue_points_where_the_correction_goes() -> None:
    """f = +k_τ Q†Π (eq. 16 with the sign of §IV-B): moving λ along f moves the control points along Π."""
    traj, cost = _limit_case()
    O = traj.X[-1] + np.array([0.05, 0.0, -0.15])
    res = cor.corrector_step(PRM, cost, KIN, traj, O, Q_REST)
    assert np.linalg.norm(res.f) > 0.0
    assert float((res.Q @ res.f) @ res.Pi) > 0.0
    lam = np.linalg.lstsq(res.Q, res.Pi, rcond=None)[0]
    cos = float(lam @ res.f) / (np.linalg.norm(lam) * np.linalg.norm(res.f))
    assert cos > 0.999
    assert np.linalg.norm(res.f) <= PRM.max_cue_N + 1e-12


def test_corrector_at_the_last_span_has_no_free_points() -> None:
    traj = _plan_to(Q_REST + 0.2)._replace(u=0.9)
    res = cor.corrector_step(PRM, COST, KIN, traj, np.zeros(3), Q_REST)
    assert res.first_free == 8 and res.Pi.shape == (0,) and res.Q.shape == (0, 3) and not res.f.any()
    assert res.u_samples[0] == 0.9 and res.u_samples[-1] == 1.0


def test_shapes_are_checked() -> None:
    traj = _plan_to(Q_REST + 0.2)
    with pytest.raises(ShapeError):
        tr.merge_step(traj, 4, np.zeros((3, 3)), np.zeros((8, 3)), np.zeros((8, 3)), np.zeros((8, 3)), 1e-3)
    with pytest.raises(ParameterError):
        tr.merge_step(traj, 4, *(np.zeros((8, 3)),) * 4, 0.0)
    with pytest.raises(ShapeError):
        cor.corrector_step(PRM, COST, KIN, traj, np.zeros(2), Q_REST)
    with pytest.raises(ShapeError):
        tr.motion_directions(np.zeros(3), np.zeros(3))
    assert matrix_to_quat(np.eye(3)).shape == (4,)


def test_neighbouring_control_rotations_stay_below_150_degrees() -> None:
    """A rotation of the last control point toward 180° from its neighbour stops at 150°, and the
    stored signs stay aligned, so the shorter-arc choice of the quaternion spline never flips."""
    p0, R0 = _pose(Q_REST)
    traj = tr.initial_plan(PRM, p0, R0, p0 + np.array([0.1, 0.0, -0.1]), R0)
    n = PRM.spline.n_control_points
    zeros = np.zeros((n, 3))
    w = zeros.copy()
    w[-1] = [0.0, 0.0, 2.0]  # rad/s about z for the last control point only
    for _ in range(2000):  # 2 s: would turn it by 115° per second, 229° in all
        traj = tr.merge_step(traj, n - 1, zeros, w, zeros, zeros, 1e-3)
        d = float(traj.P[-2] @ traj.P[-1])
        assert d >= math.cos(math.radians(150.0) / 2) - 1e-9
    angle = 2 * math.degrees(math.acos(min(1.0, float(traj.P[-2] @ traj.P[-1]))))
    assert 140.0 < angle <= 150.0 + 1e-6
    eta = qs.orientation(traj.spline, traj.P, np.linspace(0.9, 1.0, 50))
    assert np.all(np.isfinite(eta))


def _hostile_trajectory(rng: np.random.Generator) -> tr.Trajectory:
    traj = _plan_to(Q_REST + np.deg2rad(rng.uniform(-40.0, 40.0, 6)))
    P = traj.P * rng.choice([-1.0, 1.0], size=(traj.P.shape[0], 1))  # hostile signs
    P[5] = quat_multiply(np.array([0.0, 1.0, 0.0, 0.0]), P[4])  # 180° from its neighbour
    P[6] = P[5] * 1.0000001  # not unit
    return traj._replace(P=tr.readonly(P), integrals=tr.readonly(rng.normal(size=traj.integrals.shape)))


def test_the_compiled_tick_step_equals_its_scalar_python_on_hostile_inputs() -> None:
    rng = np.random.default_rng(11)
    for k in range(40):
        traj = _hostile_trajectory(rng)
        n = traj.X.shape[0]
        O = traj.X[int(rng.integers(1, n))].copy() if k % 4 == 0 else rng.normal(scale=0.5, size=3)  # d = 0
        lam = [float(v) for v in rng.normal(scale=0.2, size=3)] if k % 5 else [0.0, 0.0, 0.0]
        xA, wA = (None, None) if k % 3 == 0 else (rng.normal(size=(n, 3)) * 0.05, rng.normal(size=(n, 3)) * 3.0)
        if k % 7 == 0:
            wA = np.tile([math.pi * 1e3, 0.0, 0.0], (n, 1))  # half a turn in one ms
        first = int(rng.integers(0, n + 1))
        dt = float(rng.choice([1e-3, 0.3]))
        got = tr.tick_step(PRM, traj, first, lam, O, xA, wA, dt)
        ref = ik_.tick_step_reference(PRM, traj, first, lam, O, xA, wA, dt)
        for a, b in ((got.X, ref.X), (got.P, ref.P), (got.integrals, ref.integrals)):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
            assert not a.flags.writeable
        if first >= n:
            assert got is traj


def test_the_compiled_reference_equals_its_scalar_python_on_hostile_inputs() -> None:
    rng = np.random.default_rng(12)
    for _ in range(10):
        traj = _hostile_trajectory(rng)
        table = tr.ReferenceTable(traj.spline)
        knots = traj.spline.knots
        us = [0.0, 1.0, -0.5, 1.5, *rng.uniform(0.0, 1.0, 10)]
        us += [float(v) for t in knots[4:-4] for v in (t, np.nextafter(t, 0.0), np.nextafter(t, 1.0))]
        for u in us:
            got = tr.reference(table, traj.X, traj.P, float(u))
            ref = ik_.reference_py(table, traj.X, traj.P, float(u))
            assert got.first_free == ref.first_free == tr.first_free(traj.spline, float(u))
            for a, b in zip(got[:4], ref[:4], strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
