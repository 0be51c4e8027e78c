"""Tests of the damped-least-squares inverse kinematics (control/ik.py)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control.errors import ParameterError, ShapeError
from control.ik import IkParams, solve_ik, solve_ik_batch
from tests.control.viper_model import Q_MAX_DEG, Q_MIN_DEG, Q_REST_DEG, build_viper

MODEL, _, TCP = build_viper()
DATA = MODEL.createData()
Q_MIN = np.deg2rad(np.array(Q_MIN_DEG))
Q_MAX = np.deg2rad(np.array(Q_MAX_DEG))
Q_REST = np.deg2rad(np.array(Q_REST_DEG))


def _fk(q: np.ndarray) -> pin.SE3:
    pin.framesForwardKinematics(MODEL, DATA, q)
    return DATA.oMf[TCP].copy()


def _solve(T: pin.SE3, q0: np.ndarray, **kw: object):  # type: ignore[no-untyped-def]
    return solve_ik(MODEL, DATA, TCP, T.translation, T.rotation, q0, q_min=Q_MIN, q_max=Q_MAX, **kw)  # type: ignore[arg-type]


def test_reaches_fk_poses_of_random_q_from_a_different_start() -> None:
    rng = np.random.default_rng(7)
    margin = 0.1
    for _ in range(60):
        q_true = rng.uniform(Q_MIN + margin, Q_MAX - margin)
        T = _fk(q_true)
        q0 = np.clip(q_true + rng.normal(0.0, 0.4, 6), Q_MIN, Q_MAX)
        res = _solve(T, q0, params=IkParams(n_restarts=5))
        assert res.success, (q_true, res)
        assert res.err_pos_m < 1e-4 and res.err_rot_rad < 1e-3
        T_res = _fk(res.q)
        assert np.linalg.norm(T_res.translation - T.translation) < 1e-4
        assert np.linalg.norm(pin.log3(T_res.rotation.T @ T.rotation)) < 1e-3
        assert np.all(res.q >= Q_MIN) and np.all(res.q <= Q_MAX)


def test_reaches_top_down_poses_over_the_table_from_rest() -> None:
    R_down = np.diag([-1.0, 1.0, -1.0])  # TCP z pointing down
    for x in (0.35, 0.5, 0.65):
        for y in (-0.25, 0.0, 0.25):
            for yaw in (-1.0, 0.0, 1.2):
                c, s = math.cos(yaw), math.sin(yaw)
                R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_down
                res = _solve(pin.SE3(R, np.array([x, y, 0.1])), Q_REST)
                assert res.success, (x, y, yaw, res)
                assert res.iterations < 60


def test_unreachable_target_reports_failure() -> None:
    T = pin.SE3(np.eye(3), np.array([2.0, 0.0, 0.5]))  # the arm reaches about 1 m
    res = _solve(T, Q_REST)
    assert not res.success
    assert res.err_pos_m > 0.9
    assert np.all(res.q >= Q_MIN) and np.all(res.q <= Q_MAX)
    assert np.all(np.isfinite(res.q))


def test_joint_limits_are_respected() -> None:
    # tight limits around the rest pose; targets from configurations outside them
    lo, hi = Q_REST - 0.3, Q_REST + 0.3
    rng = np.random.default_rng(3)
    for _ in range(20):
        q_out = Q_REST + rng.choice([-1.0, 1.0], 6) * rng.uniform(0.5, 0.9, 6)
        T = _fk(q_out)
        res = solve_ik(MODEL, DATA, TCP, T.translation, T.rotation, Q_REST, q_min=lo, q_max=hi)
        assert np.all(res.q >= lo - 1e-12) and np.all(res.q <= hi + 1e-12)
        if res.success:  # another branch inside the limits may exist; then it must be exact
            assert np.linalg.norm(_fk(res.q).translation - T.translation) < 1e-4
    # a target reachable only with joint 1 beyond its limit fails but stays at the limit
    q_t = Q_REST.copy()
    q_t[0] = 0.6
    T = _fk(q_t)
    lo1, hi1 = Q_MIN.copy(), Q_MAX.copy()
    hi1[0] = 0.4
    res = solve_ik(MODEL, DATA, TCP, T.translation, T.rotation, Q_REST, q_min=lo1, q_max=hi1)
    assert res.q[0] <= 0.4 + 1e-12


def test_limits_clamp_the_start() -> None:
    q0 = Q_MAX + 1.0  # outside: clamped, never returned outside
    T = _fk(Q_REST)
    res = _solve(T, q0, params=IkParams(n_restarts=3))
    assert np.all(res.q <= Q_MAX)


def test_batch_warm_start_follows_a_path_with_fewer_iterations() -> None:
    R_down = np.diag([-1.0, 1.0, -1.0])
    P = np.array([[0.5 + 0.01 * k, -0.1 + 0.01 * k, 0.15] for k in range(20)])
    # the path in reverse order relative to the start: far from the rest pose first
    Rs = np.repeat(R_down[None], len(P), axis=0)
    warm = solve_ik_batch(MODEL, DATA, TCP, P, Rs, Q_REST, q_min=Q_MIN, q_max=Q_MAX, warm_start=True)
    cold = solve_ik_batch(MODEL, DATA, TCP, P, Rs, Q_REST, q_min=Q_MIN, q_max=Q_MAX, warm_start=False)
    assert warm.success.all() and cold.success.all()
    assert warm.q.shape == (20, 6) and warm.err_pos_m.shape == (20,)
    assert warm.iterations.sum() < cold.iterations.sum()
    # consecutive solutions stay on one branch
    assert np.max(np.abs(np.diff(warm.q, axis=0))) < 0.2


def test_overrides_of_the_tolerances() -> None:
    T = _fk(Q_REST + 0.3)
    tight = _solve(T, Q_REST)
    loose = _solve(T, Q_REST, tol_m=1e-2, tol_rad=1e-1)
    assert tight.success and loose.success
    assert loose.iterations <= tight.iterations
    capped = _solve(T, Q_REST, max_iter=1)
    assert capped.iterations <= 1


def test_invalid_inputs_raise_typed_errors() -> None:
    T = _fk(Q_REST)
    with pytest.raises(ShapeError, match=r"\(3,\)"):
        solve_ik(MODEL, DATA, TCP, np.zeros(2), T.rotation, Q_REST, q_min=Q_MIN, q_max=Q_MAX)
    with pytest.raises(ShapeError):
        solve_ik(MODEL, DATA, TCP, T.translation, T.rotation, np.zeros(5), q_min=Q_MIN, q_max=Q_MAX)
    with pytest.raises(ParameterError, match="rotation"):
        solve_ik(MODEL, DATA, TCP, T.translation, 2.0 * np.eye(3), Q_REST, q_min=Q_MIN, q_max=Q_MAX)
    with pytest.raises(ParameterError, match="finite"):
        solve_ik(MODEL, DATA, TCP, np.array([np.nan, 0, 0]), T.rotation, Q_REST, q_min=Q_MIN, q_max=Q_MAX)
    with pytest.raises(ParameterError, match="q_max must exceed"):
        solve_ik(MODEL, DATA, TCP, T.translation, T.rotation, Q_REST, q_min=Q_MAX, q_max=Q_MIN)
    with pytest.raises(ParameterError, match="frame_id"):
        solve_ik(MODEL, DATA, 10_000, T.translation, T.rotation, Q_REST, q_min=Q_MIN, q_max=Q_MAX)
    with pytest.raises(ShapeError):
        solve_ik_batch(MODEL, DATA, TCP, np.zeros((3, 3)), np.zeros((2, 3, 3)), Q_REST, q_min=Q_MIN, q_max=Q_MAX)
    for bad in ({"tol_m": 0.0}, {"max_iter": 0}, {"damping_err": -1.0}, {"n_restarts": -1}, {"tol_rad": math.inf}):
        with pytest.raises(ParameterError):
            IkParams(**bad)  # type: ignore[arg-type]
