"""Tests of damped least squares and joint-velocity limiting."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control.dls import VIPER_QDOT_MAX_RAD_S, dls_damping, dls_joint_velocity, limit_joint_velocity
from control.errors import ParameterError, ShapeError
from tests.control.viper_model import Q_MAX_DEG, Q_MIN_DEG, Q_REST_DEG, build_viper

MODEL, _, TCP = build_viper()
DATA = MODEL.createData()
Q_MIN = np.deg2rad(np.array(Q_MIN_DEG))
Q_MAX = np.deg2rad(np.array(Q_MAX_DEG))
QDOT_MAX = np.array(VIPER_QDOT_MAX_RAD_S)


def _J(q: np.ndarray) -> np.ndarray:
    pin.computeJointJacobians(MODEL, DATA, q)
    return pin.getFrameJacobian(MODEL, DATA, TCP, pin.LOCAL_WORLD_ALIGNED)


def test_viper_speed_limits() -> None:
    np.testing.assert_allclose(np.rad2deg(QDOT_MAX), [250, 250, 250, 375, 375, 600])


def test_damping_schedule() -> None:
    assert dls_damping(0.0, 0.05, 0.1) == pytest.approx(0.05**2)
    assert dls_damping(0.1, 0.05, 0.1) == 0.0
    assert dls_damping(1.0, 0.05, 0.1) == 0.0
    values = [dls_damping(s, 0.05, 0.1) for s in np.linspace(0, 0.1, 50)]
    assert np.all(np.diff(values) <= 0)


def test_exact_away_from_singularity() -> None:
    J = _J(np.deg2rad(np.array(Q_REST_DEG)))
    v = np.array([0.1, -0.05, 0.2, 0.3, -0.1, 0.2])
    qdot = dls_joint_velocity(J, v)
    np.testing.assert_allclose(J @ qdot, v, atol=1e-12)


def test_matches_svd_formula_near_singularity() -> None:
    q = np.deg2rad(np.array(Q_REST_DEG))
    q[4] = math.radians(0.5)
    J = _J(q)
    v = np.array([0.1, -0.05, 0.2, 0.3, -0.1, 0.2])
    U, S, Vt = np.linalg.svd(J)
    assert S[-1] < 0.05
    lam2 = dls_damping(S[-1], 0.05, 0.05)
    expected = Vt.T @ ((S / (S**2 + lam2)) * (U.T @ v))
    np.testing.assert_allclose(dls_joint_velocity(J, v), expected, rtol=1e-9, atol=1e-12)


def test_bounded_at_exact_singularity() -> None:
    q = np.deg2rad(np.array(Q_REST_DEG))
    q[4] = 0.0
    J = _J(q)
    v = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.0])
    qdot = dls_joint_velocity(J, v, damping_max=0.05, sigma_threshold=0.05)
    assert np.isfinite(qdot).all()
    # Gain along any direction ≤ 1/(2 λ_max) at σ = 0, and ≤ 1/σ elsewhere.
    assert np.linalg.norm(qdot) <= np.linalg.norm(v) / (2 * 0.05) + 1e-9
    J_rank_def = np.zeros((6, 6))
    np.testing.assert_array_equal(dls_joint_velocity(J_rank_def, v), np.zeros(6))


def test_non_finite_and_validation() -> None:
    J = np.eye(6)
    np.testing.assert_array_equal(dls_joint_velocity(J, np.full(6, np.nan)), 0.0)
    with pytest.raises(ShapeError):
        dls_joint_velocity(np.eye(5), np.zeros(6))
    with pytest.raises(ParameterError, match="damping_max"):
        dls_joint_velocity(J, np.zeros(6), damping_max=0.0)
    with pytest.raises(ParameterError, match="sigma_threshold"):
        dls_joint_velocity(J, np.zeros(6), sigma_threshold=-1.0)


# --- limit_joint_velocity --------------------------------------------------------------------


def test_speed_scaling_keeps_direction() -> None:
    q = np.zeros(6)
    qdot = np.array([10.0, 1.0, -2.0, 0.5, 0.0, 3.0])
    out = limit_joint_velocity(q, qdot, Q_MIN, Q_MAX, 1e-3, 0.01, QDOT_MAX)
    assert np.all(np.abs(out) <= QDOT_MAX + 1e-12)
    np.testing.assert_allclose(out / np.linalg.norm(out), qdot / np.linalg.norm(qdot))
    np.testing.assert_array_equal(limit_joint_velocity(q, 0.1 * qdot, Q_MIN, Q_MAX, 1e-3, 0.01, 10.0), 0.1 * qdot)


def test_position_limits_hold_for_the_next_step() -> None:
    rng = np.random.default_rng(0)
    dt, margin = 1e-3, math.radians(1.0)
    lo, hi = Q_MIN + margin, Q_MAX - margin
    for _ in range(200):
        q = rng.uniform(lo, hi)
        j = rng.integers(0, 6)
        q[j] = hi[j] - rng.uniform(0, 1e-3)  # right at the limit
        qdot = rng.uniform(-1, 1, 6) * QDOT_MAX * 2
        out = limit_joint_velocity(q, qdot, Q_MIN, Q_MAX, dt, margin, QDOT_MAX)
        q1 = q + dt * out
        assert np.all(q1 >= lo - 1e-12) and np.all(q1 <= hi + 1e-12)
        assert np.all(np.abs(out) <= QDOT_MAX + 1e-12)


def test_outside_joint_may_only_move_back() -> None:
    q = np.zeros(6)
    q[1] = Q_MAX[1] + 0.1  # beyond the limit
    out = limit_joint_velocity(q, np.full(6, 0.5), Q_MIN, Q_MAX, 1e-3, 0.0, QDOT_MAX)
    assert out[1] == 0.0 and out[0] == pytest.approx(0.5)
    out = limit_joint_velocity(q, np.full(6, -0.5), Q_MIN, Q_MAX, 1e-3, 0.0, QDOT_MAX)
    assert out[1] == pytest.approx(-0.5)  # moving back in is allowed, never forced


def test_limit_nan_and_validation() -> None:
    q = np.zeros(6)
    out = limit_joint_velocity(q, np.array([np.nan, 1.0, 0, 0, 0, 0]), Q_MIN, Q_MAX, 1e-3, 0.0, QDOT_MAX)
    np.testing.assert_array_equal(out, [0.0, 1.0, 0, 0, 0, 0])
    with pytest.raises(ParameterError, match="dt"):
        limit_joint_velocity(q, q, Q_MIN, Q_MAX, 0.0, 0.0, QDOT_MAX)
    with pytest.raises(ParameterError, match="margin_rad"):
        limit_joint_velocity(q, q, Q_MIN, Q_MAX, 1e-3, -0.1, QDOT_MAX)
    with pytest.raises(ParameterError, match="q_min"):
        limit_joint_velocity(q, q, Q_MIN, Q_MAX, 1e-3, 10.0, QDOT_MAX)
    with pytest.raises(ParameterError, match="qdot_max"):
        limit_joint_velocity(q, q, Q_MIN, Q_MAX, 1e-3, 0.0, 0.0)
    with pytest.raises(ShapeError, match="qdot"):
        limit_joint_velocity(q, np.zeros(5), Q_MIN, Q_MAX, 1e-3, 0.0, QDOT_MAX)
