"""Tests of the joint-limit / singularity cost and cues (seed 001, eq. 4-10)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control.constraints import (
    ConstraintParams,
    arm_chain,
    constraint_cost,
    constraint_cue,
    det_jacobian_and_gradient,
    joint_limit_cost,
    singularity_cost,
    vibration_levels,
)
from control.errors import ParameterError, ShapeError
from control.rotations import exp_so3
from tests.control.viper_model import Q_REST_DEG, build_viper, visp_fMe

P = ConstraintParams()
MODEL, FLANGE, TCP = build_viper()
Q_REST = np.deg2rad(np.array(Q_REST_DEG))
Q_MIN = np.array(P.q_min_rad)
Q_MAX = np.array(P.q_max_rad)


@pytest.fixture
def data() -> pin.Data:
    return MODEL.createData()


def _fd(f, x: np.ndarray, eps: float) -> np.ndarray:
    g = np.zeros_like(x)
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = eps
        g[k] = (f(x + e) - f(x - e)) / (2 * eps)
    return g


def _q_with(**joints_deg: float) -> np.ndarray:
    q = Q_REST.copy()
    for name, deg in joints_deg.items():
        q[int(name[1:]) - 1] = math.radians(deg)
    return q


def _dpinv(J: np.ndarray, mu: float) -> np.ndarray:
    return J.T @ np.linalg.inv(J @ J.T + mu * mu * np.eye(6))


# --- the test model --------------------------------------------------------------------------


def test_viper_model_matches_visp_dh(data: pin.Data) -> None:
    rng = np.random.default_rng(0)
    for q in rng.uniform(-math.pi, math.pi, size=(10, 6)):
        pin.framesForwardKinematics(MODEL, data, q)
        np.testing.assert_allclose(data.oMf[FLANGE].homogeneous, visp_fMe(q), atol=1e-12)
    pin.framesForwardKinematics(MODEL, data, Q_REST)
    np.testing.assert_allclose(data.oMf[FLANGE].translation, [0.48, 0.0, 0.71], atol=1e-12)


# --- eq. 4: joint limits ---------------------------------------------------------------------


def test_joint_limit_hand_worked_values() -> None:
    q_th = P.q_th_rad
    q = np.zeros(6)
    q[0] = Q_MAX[0] - q_th / 2  # u = 1/2: tan²(π/4) = 1
    q[1] = Q_MIN[1] + q_th / 3  # u = 1/3: tan²(π/3) = 3
    q[2] = Q_MAX[2] - 2 * q_th / 3  # u = 2/3: tan²(π/6) = 1/3
    q[3] = Q_MIN[3] + q_th / 2
    q[4] = 0.0  # mid-range
    q[5] = Q_MAX[5] - q_th  # exactly at the band edge: 0
    h, g = joint_limit_cost(P, q)
    np.testing.assert_allclose(h, [1.0, 3.0, 1.0 / 3.0, 1.0, 0.0, 0.0], rtol=1e-12, atol=1e-15)
    # d/dq k tan²(π/2 (1 − (q_max − q)/q_th)) at u = 1/2: k π cot(π/4) csc²(π/4) / q_th = 2π k / q_th.
    assert g[0] == pytest.approx(2 * math.pi / q_th, rel=1e-12)
    assert g[3] == pytest.approx(-2 * math.pi / q_th, rel=1e-12)
    # u = 1/3 at the lower limit: −k π cot(π/6) csc²(π/6) / q_th = −4√3 π / q_th.
    assert g[1] == pytest.approx(-4 * math.sqrt(3) * math.pi / q_th, rel=1e-12)
    assert g[4] == 0.0 and g[5] == pytest.approx(0.0, abs=1e-12)


def test_joint_limit_zero_outside_band() -> None:
    q = (Q_MIN + Q_MAX) / 2
    h, g = joint_limit_cost(P, q)
    np.testing.assert_array_equal(h, 0.0)
    np.testing.assert_array_equal(g, 0.0)
    h, g = joint_limit_cost(P, Q_MAX - P.q_th_rad - 1e-9)
    np.testing.assert_array_equal(h, 0.0)


def test_joint_limit_finite_at_and_beyond_limits_and_points_away() -> None:
    for q, sign in ((Q_MAX, 1.0), (Q_MAX + 0.5, 1.0), (Q_MAX + 100.0, 1.0), (Q_MIN, -1.0), (Q_MIN - 0.5, -1.0)):
        h, g = joint_limit_cost(P, q)
        assert np.isfinite(h).all() and np.isfinite(g).all()
        np.testing.assert_allclose(h, P.h_max)
        assert np.all(sign * g > 0)  # descent moves away from the limit
    h, g = joint_limit_cost(P, np.full(6, np.nan))
    np.testing.assert_array_equal(h, 0.0)


def test_joint_limit_is_bounded_monotone_and_c1() -> None:
    u = np.linspace(1.2, -0.2, 20001)  # from outside the band to beyond the upper limit
    qs = Q_MAX[0] - u * P.q_th_rad
    hs, gs = [], []
    for qi in qs:
        q = np.zeros(6)
        q[0] = qi
        h, g = joint_limit_cost(P, q)
        hs.append(h[0])
        gs.append(g[0])
    hs_a, gs_a = np.array(hs), np.array(gs)
    assert hs_a.max() <= P.h_max
    assert np.all(np.diff(hs_a) >= -1e-12)
    # C¹ at the tangent start u_c: the gradient has no jump (finest-grid jump ≪ its size).
    i_c = int(np.argmin(np.abs(u - P._jl_u_c)))
    assert abs(gs_a[i_c + 1] - gs_a[i_c - 1]) < 1e-2 * abs(gs_a[i_c])


def test_joint_limit_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.uniform(0.01, 0.99, size=6)
        upper = rng.random(6) < 0.5
        q = np.where(upper, Q_MAX - u * P.q_th_rad, Q_MIN + u * P.q_th_rad)
        _, g = joint_limit_cost(P, q)
        g_fd = _fd(lambda x: float(joint_limit_cost(P, x)[0].sum()), q, 1e-7)
        np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-6)


# --- eq. 5: singularity ----------------------------------------------------------------------


def test_singularity_hand_worked_values() -> None:
    d = P.delta_m6
    h, g = singularity_cost(P, math.sqrt(d / 2))  # x/δ = 1/2: tan²(π/4) = 1
    assert h == pytest.approx(1.0, rel=1e-12)
    # dh/d det = −2 k π |det| cot(π/4) csc²(π/4) / δ = −4 π |det| / δ.
    assert g == pytest.approx(-4 * math.pi * math.sqrt(d / 2) / d, rel=1e-12)
    h2, g2 = singularity_cost(P, -math.sqrt(d / 2))
    assert h2 == pytest.approx(1.0) and g2 == pytest.approx(-g)
    assert singularity_cost(P, math.sqrt(2 * d / 3))[0] == pytest.approx(1.0 / 3.0, rel=1e-12)
    assert singularity_cost(P, math.sqrt(d / 3))[0] == pytest.approx(3.0, rel=1e-12)


def test_singularity_zero_outside_and_capped_at_zero_det() -> None:
    assert singularity_cost(P, math.sqrt(P.delta_m6) * (1 + 1e-12)) == (0.0, 0.0)
    assert singularity_cost(P, math.sqrt(P.delta_m6))[0] < 1e-20
    assert singularity_cost(P, -0.07) == (0.0, 0.0)
    h, g = singularity_cost(P, 0.0)
    assert h == P.h_max and math.isfinite(g) and g < 0  # one-sided, toward det > 0
    for det in (1e-300, -1e-300, 1e-12, -1e-9):
        h, g = singularity_cost(P, det)
        assert math.isfinite(h) and math.isfinite(g) and h <= P.h_max
        assert g * det < 0  # descent increases |det|
    assert singularity_cost(P, math.nan) == (P.h_max, 0.0)


def test_singularity_derivative_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    s = math.sqrt(P.delta_m6)
    for det in rng.uniform(-0.99 * s, 0.99 * s, size=200):
        if abs(det) < 1e-5:
            continue
        _, g = singularity_cost(P, det)
        eps = 1e-8
        g_fd = (singularity_cost(P, det + eps)[0] - singularity_cost(P, det - eps)[0]) / (2 * eps)
        assert g == pytest.approx(g_fd, rel=1e-5, abs=1e-3)


# --- det J and its gradient ------------------------------------------------------------------


def test_det_matches_numpy_and_is_frame_independent(data: pin.Data) -> None:
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, size=(10, 6)):
        det, _ = det_jacobian_and_gradient(MODEL, data, q, TCP)
        for frame in (TCP, FLANGE):
            for ref in (pin.LOCAL_WORLD_ALIGNED, pin.LOCAL, pin.WORLD):
                pin.computeJointJacobians(MODEL, data, q)
                J = pin.getFrameJacobian(MODEL, data, frame, ref)
                assert np.linalg.det(J) == pytest.approx(det, rel=1e-10, abs=1e-14)
    det_rest, _ = det_jacobian_and_gradient(MODEL, data, Q_REST, TCP)
    assert det_rest == pytest.approx(-0.070956, rel=1e-5)


def test_det_gradient_matches_finite_differences(data: pin.Data) -> None:
    rng = np.random.default_rng(4)
    qs = list(rng.uniform(-3, 3, size=(20, 6)))
    qs.append(_q_with(j5=0.0))  # exactly singular: the formula needs no inverse
    for q in qs:
        _, g = det_jacobian_and_gradient(MODEL, data, q, TCP)
        g_fd = _fd(lambda x: det_jacobian_and_gradient(MODEL, data, x, TCP)[0], q, 1e-6)
        np.testing.assert_allclose(g, g_fd, rtol=1e-6, atol=1e-9)
    # Wrist singularity: det ∝ sin q5, so ∂det/∂q5 ≠ 0 at q5 = 0.
    det0, g0 = det_jacobian_and_gradient(MODEL, data, _q_with(j5=0.0), TCP)
    assert abs(det0) < 1e-15 and abs(g0[4]) == pytest.approx(0.070956, rel=1e-5)


# --- eq. 6: total cost -----------------------------------------------------------------------


def _active_configs(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    qs = []
    for _ in range(n):
        q = rng.uniform(Q_MIN + 0.5, Q_MAX - 0.5)
        q[4] = math.radians(rng.uniform(-11, 11))  # in the singularity band, both signs
        if abs(q[4]) < math.radians(0.5):
            q[4] = math.radians(3.0)
        j = rng.integers(0, 6)
        q[j] = Q_MAX[j] - rng.uniform(0.02, 0.95) * P.q_th_rad  # one joint in its band
        qs.append(q)
    return qs


def test_total_cost_terms_and_gradient_match_finite_differences(data: pin.Data) -> None:
    rng = np.random.default_rng(5)
    n_sing = 0
    for q in _active_configs(rng, 20):
        ev = constraint_cost(P, MODEL, data, q, TCP)
        h_jl, _ = joint_limit_cost(P, q)
        h_s, _ = singularity_cost(P, ev.det_J)
        assert ev.H_terms["joint_limits"] == pytest.approx(h_jl.sum())
        assert ev.H_terms["singularity"] == pytest.approx(h_s)
        assert ev.H == pytest.approx(h_jl.sum() + h_s)
        n_sing += h_s > 0
        g_fd = _fd(lambda x: constraint_cost(P, MODEL, data, x, TCP).H, q, 1e-7)
        np.testing.assert_allclose(ev.dH_dq, g_fd, rtol=2e-5, atol=1e-4 * max(1.0, float(np.abs(g_fd).max())))
    assert n_sing >= 5


def test_total_cost_finite_at_singularity_and_beyond_limits(data: pin.Data) -> None:
    for q in (_q_with(j5=0.0), Q_MAX + 0.1, Q_MIN - 0.1, _q_with(j3=97.0, j5=0.0)):
        ev = constraint_cost(P, MODEL, data, q, TCP)
        assert math.isfinite(ev.H) and np.isfinite(ev.dH_dq).all() and np.isfinite(ev.J).all()
        assert ev.H <= 7 * P.h_max
        tau = constraint_cue(P, ev.dH_dq, ev.J)
        assert np.isfinite(tau).all()


def test_zero_cost_and_cue_at_rest(data: pin.Data) -> None:
    ev = constraint_cost(P, MODEL, data, Q_REST, TCP)
    assert ev.H == 0.0
    np.testing.assert_array_equal(constraint_cue(P, ev.dH_dq, ev.J), np.zeros(6))


def test_chain_of_a_model_with_gripper_fingers(data: pin.Data) -> None:
    """nv = 8 (two finger slides after the wrist): same cost through arm_chain."""
    model8, _, tcp8 = build_viper()
    for name in ("finger_left", "finger_right"):
        jid = model8.addJoint(6, pin.JointModelPX(), pin.SE3.Identity(), name)
        model8.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    tcp8 = model8.getFrameId("tcp")
    data8 = model8.createData()
    chain = arm_chain(model8, tcp8)
    assert chain.idx_v == (0, 1, 2, 3, 4, 5)
    q = _q_with(j1=160.0, j5=5.0)
    ev6 = constraint_cost(P, MODEL, data, q, TCP)
    ev8 = constraint_cost(P, model8, data8, np.concatenate([q, [0.01, 0.02]]), tcp8, chain=chain)
    assert ev8.H == pytest.approx(ev6.H)
    np.testing.assert_allclose(ev8.dH_dq, ev6.dH_dq)
    np.testing.assert_allclose(ev8.J, ev6.J)
    with pytest.raises(ShapeError, match="chain"):
        constraint_cost(P, model8, data8, np.zeros(8), tcp8)


# --- eq. 9: cue ------------------------------------------------------------------------------


def test_cue_is_descent_direction(data: pin.Data) -> None:
    rng = np.random.default_rng(6)
    for q in _active_configs(rng, 20) + [_q_with(j5=0.3), _q_with(j1=169.0), _q_with(j5=0.0)]:
        ev = constraint_cost(P, MODEL, data, q, TCP)
        tau = constraint_cue(P, ev.dH_dq, ev.J)
        assert np.linalg.norm(tau) > 0
        dq = _dpinv(ev.J, P.jpinv_damping) @ tau
        step = 1e-4 / np.abs(dq).max()  # ≤ 1e-4 rad per joint
        h1 = constraint_cost(P, MODEL, data, q + step * dq, TCP).H
        assert h1 < ev.H


def test_cue_matches_eq9_before_saturation(data: pin.Data) -> None:
    q = _q_with(j5=11.0)
    ev = constraint_cost(P, MODEL, data, q, TCP)
    expected = -P.nu_c * (ev.dH_dq @ _dpinv(ev.J, P.jpinv_damping))
    tau = constraint_cue(P, ev.dH_dq, ev.J)
    assert np.linalg.norm(expected[:3]) < P.max_force_N
    np.testing.assert_allclose(tau, expected, rtol=1e-10, atol=1e-12)


def test_cue_saturates_at_device_limits(data: pin.Data) -> None:
    ev = constraint_cost(P, MODEL, data, _q_with(j5=1.0), TCP)
    tau = constraint_cue(P, ev.dH_dq, ev.J)
    raw = -P.nu_c * (ev.dH_dq @ _dpinv(ev.J, P.jpinv_damping))
    assert np.linalg.norm(tau[:3]) == pytest.approx(P.max_force_N)
    assert np.linalg.norm(tau[3:]) == pytest.approx(P.max_torque_Nm)
    # Directions kept.
    np.testing.assert_allclose(tau[:3] / np.linalg.norm(tau[:3]), raw[:3] / np.linalg.norm(raw[:3]))
    np.testing.assert_allclose(tau[3:] / np.linalg.norm(tau[3:]), raw[3:] / np.linalg.norm(raw[3:]))


def test_cue_magnitude_grows_into_the_band(data: pin.Data) -> None:
    norms = []
    for q5 in (14.0, 11.0, 9.0, 7.0, 5.0):
        ev = constraint_cost(P, MODEL, data, _q_with(j5=q5), TCP)
        norms.append(np.linalg.norm(constraint_cue(P, ev.dH_dq, ev.J)[:3]))
    assert norms[0] == 0.0
    assert 0.1 < norms[1] < 3.0 < norms[2] < 10.0 < norms[3]
    assert norms[4] == pytest.approx(P.max_force_N)


def test_cue_non_finite_inputs_give_zero() -> None:
    J = np.eye(6)
    np.testing.assert_array_equal(constraint_cue(P, np.array([np.nan, 0, 0, 0, 0, 0]), J), 0.0)
    np.testing.assert_array_equal(constraint_cue(P, np.ones(6), np.full((6, 6), np.inf)), 0.0)
    # Exactly singular J: finite.
    J0 = np.eye(6)
    J0[:, 5] = 0.0
    assert np.isfinite(constraint_cue(P, np.ones(6), J0)).all()


# --- eq. 10: vibration -----------------------------------------------------------------------


def test_vibration_uniform() -> None:
    np.testing.assert_array_equal(vibration_levels(P, np.zeros(6)), np.zeros(4))
    tau = np.array([3.0, 0.0, 4.0, 0.0, 0.0, 0.0])  # 5 N → 0.25
    np.testing.assert_allclose(vibration_levels(P, tau), np.full(4, 0.05 * 5.0))
    np.testing.assert_allclose(vibration_levels(P, np.array([30.0, 0, 0, 3.0, 0, 0])), np.ones(4))
    np.testing.assert_array_equal(vibration_levels(P, np.full(6, np.nan)), np.zeros(4))


def test_vibration_directional() -> None:
    pd = ConstraintParams(vibration_mode="directional")
    f = 10.0  # τ_v = 0.5
    np.testing.assert_allclose(vibration_levels(pd, np.array([f, 0, 0, 0, 0, 0])), [0.5, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(vibration_levels(pd, np.array([0, -f, 0, 0, 0, 0])), [0, 0, 0, 0.5], atol=1e-15)
    diag = np.array([f, f, 0, 0, 0, 0]) / math.sqrt(2)
    np.testing.assert_allclose(vibration_levels(pd, diag), [0.5, 0.5, 0, 0], atol=1e-15)
    # Hand turned +90° about its forearm (z): a world +x force is along the hand's −y → motor 3.
    R_hand = exp_so3([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(vibration_levels(pd, np.array([f, 0, 0, 0, 0, 0]), R_hand), [0, 0, 0, 0.5], atol=1e-12)
    # Along the forearm or torque only: uniform.
    np.testing.assert_allclose(vibration_levels(pd, np.array([0, 0, f, 0, 0, 0])), np.full(4, 0.5))
    np.testing.assert_allclose(vibration_levels(pd, np.array([0, 0, 0, 2.0, 0, 0])), np.full(4, 0.1))
    levels = vibration_levels(pd, np.array([3.0, 1.0, 0.5, 0.2, 0, 0]))
    assert levels.max() == pytest.approx(0.05 * np.linalg.norm([3.0, 1.0, 0.5, 0.2]))
    assert np.all((levels >= 0) & (levels <= 1))


# --- params ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("k_JL", 0.0, "k_JL"),
        ("delta_m6", -1.0, "delta_m6"),
        ("h_max", math.inf, "h_max"),
        ("nu_c", math.nan, "nu_c"),
        ("vibration_mode", "loud", "uniform"),
        ("q_th_rad", 2.2, "q_th_rad"),
        ("q_min_rad", (0.0,) * 5, "q_min_rad"),
    ],
)
def test_params_validation(field: str, value: object, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        ConstraintParams(**{field: value})  # type: ignore[arg-type]


def test_cap_continuation_reaches_h_max_exactly() -> None:
    for params in (P, ConstraintParams(h_max=3.0, k_JL=2.0, k_s=0.5), ConstraintParams(h_max=1e4)):
        q = np.array(params.q_max_rad)
        assert joint_limit_cost(params, q)[0] == pytest.approx(np.full(6, params.h_max), rel=1e-9)
        assert singularity_cost(params, 0.0)[0] == pytest.approx(params.h_max, rel=1e-9)
        # Continuous at the tangent start.
        d_c = params._s_d_c
        assert singularity_cost(params, d_c * (1 + 1e-12))[0] == pytest.approx(
            singularity_cost(params, d_c * (1 - 1e-12))[0], rel=1e-9
        )
