"""Tests of condition SF (seed 001, eq. 20-25): J_p by finite differences, null space, convergence."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control.errors import ParameterError, ShapeError
from control.rotations import exp_so3, log_so3, quat_to_matrix
from control.shared_fixed import (
    SFParams,
    jacobian_p,
    lambda_to_master,
    line_of_sight,
    master_to_lambda,
    null_space_basis,
    pinv_jacobian_p,
    sf_twist,
)
from tests.control.hostile import hostile_quats

PARAMS = SFParams()
E_X, E_Y, E_Z = np.eye(3)
R_S = exp_so3([0.3, -0.5, 1.0])
P_S = np.array([0.1, 0.2, 0.3])
P_O = np.array([0.4, 0.0, 0.1])
STILL = np.zeros(4)


def _body_step(p_s: np.ndarray, R_s: np.ndarray, twist_s: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact SE(3) motion under a constant twist ``[v; ω]`` expressed in S (body twist)."""
    M = pin.SE3(R_s, p_s) * pin.exp6(pin.Motion(twist_s[:3] * dt, twist_s[3:] * dt))
    return M.translation.copy(), M.rotation.copy()


def _world_step(p_s: np.ndarray, R_s: np.ndarray, twist_w: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The console's integration of a world-frame twist at the TCP."""
    return p_s + dt * twist_w[:3], exp_so3(dt * twist_w[3:]) @ R_s


def _pose_facing(p_o: np.ndarray, d: float, phi: float, roll: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A gripper at distance d from p_o whose z_s makes the angle phi with the line of sight."""
    R_s = exp_so3([0.2, -0.4, 0.9]) @ exp_so3([0.0, 0.0, roll])
    p_dir = R_s @ (exp_so3([phi, 0.0, 0.0]) @ E_Z)  # p in S is e_z tilted by phi about x_s
    return p_o - d * p_dir, R_s


# --- parameters and inputs ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k_per_s": -1.0}, "k_per_s"),
        ({"k_per_s": math.nan}, "k_per_s"),
        ({"d_min_m": 0.0}, "d_min_m"),
        ({"length_scale_m": -1.0}, "length_scale_m"),
        ({"scale_translation": math.inf}, "scale_translation"),
        ({"scale_rotation": True}, "scale_rotation"),
    ],
)
def test_params_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        SFParams(**kwargs)


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: sf_twist(PARAMS, np.zeros(2), R_S, P_O, STILL), ShapeError, "p_s"),
        (lambda: sf_twist(PARAMS, P_S, np.eye(4), P_O, STILL), ShapeError, "R_s"),
        (lambda: sf_twist(PARAMS, P_S, R_S, P_O, np.zeros(3)), ShapeError, "lam"),
        (lambda: sf_twist(PARAMS, P_S, R_S, [math.nan, 0, 0], STILL), ParameterError, "p_o"),
        (lambda: jacobian_p([1.0, 1.0, 0.0], 0.2), ParameterError, "unit vector"),
        (lambda: jacobian_p(E_Z, 0.0), ParameterError, r"d must be finite and in \(0, inf\)"),
        (lambda: null_space_basis(E_Z, -1.0), ParameterError, "d must be"),
        (lambda: pinv_jacobian_p(E_Z, 0.2, 0.0), ParameterError, "length_scale_m"),
        (lambda: master_to_lambda(PARAMS, R_S, np.zeros(3)), ShapeError, "v_m"),
        (lambda: lambda_to_master(PARAMS, R_S, [0, 0, math.inf, 0]), ParameterError, "lam"),
    ],
)
def test_bad_inputs_raise_clear_errors(call, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        call()


def test_line_of_sight_is_eq20() -> None:
    p, d = line_of_sight(P_S, R_S, P_O)
    s_p_o = R_S.T @ (P_O - P_S)
    assert d == pytest.approx(np.linalg.norm(P_O - P_S), abs=1e-15)
    np.testing.assert_allclose(p, s_p_o / np.linalg.norm(s_p_o), atol=1e-15)
    p0, d0 = line_of_sight(P_S, R_S, P_S)  # object centre at the TCP: p := e_z
    np.testing.assert_array_equal(p0, E_Z)
    assert d0 == 0.0


# --- eq. 22: J_p against finite differences ----------------------------------------------------


def _poses(n_random: int = 20):
    rng = np.random.default_rng(0)
    for q in hostile_quats(seed=1, n_random=n_random)[::3]:
        R_s = quat_to_matrix(q)
        p_s = rng.normal(scale=0.3, size=3)
        p_o = p_s + rng.normal(scale=0.3, size=3)
        yield p_s, R_s, p_o


def test_jacobian_matches_finite_differences_of_a_body_twist() -> None:
    """ṗ = J_p v_s with v_s = [v; ω] in S (p_s ← p_s + R_s v h, R_s ← R_s exp(ω h)): eq. 22 as printed."""
    h = 1e-6
    for p_s, R_s, p_o in _poses():
        p, d = line_of_sight(p_s, R_s, p_o)
        J = jacobian_p(p, d)
        fd = np.zeros((3, 6))
        for k in range(6):
            e = np.zeros(6)
            e[k] = 1.0
            plus = line_of_sight(*_body_step(p_s, R_s, e, h), p_o)[0]
            minus = line_of_sight(*_body_step(p_s, R_s, e, -h), p_o)[0]
            fd[:, k] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(J, fd, atol=1e-7 * max(1.0, 1.0 / d))


def test_world_twists_need_the_rotation_to_S_first() -> None:
    """A world twist v_W changes p by J_p blockdiag(R_sᵀ, R_sᵀ) v_W (not by J_p v_W)."""
    h = 1e-6
    p, d = line_of_sight(P_S, R_S, P_O)
    J = jacobian_p(p, d)
    v_w = np.array([0.1, -0.2, 0.05, 0.3, 0.1, -0.4])
    plus = line_of_sight(*_world_step(P_S, R_S, v_w, h), P_O)[0]
    minus = line_of_sight(*_world_step(P_S, R_S, v_w, -h), P_O)[0]
    fd = (plus - minus) / (2 * h)
    np.testing.assert_allclose(fd, J @ np.concatenate((R_S.T @ v_w[:3], R_S.T @ v_w[3:])), atol=1e-8)
    assert np.linalg.norm(fd - J @ v_w) > 0.05


def test_pseudo_inverse_closed_form() -> None:
    rng = np.random.default_rng(2)
    for p_s, R_s, p_o in _poses():
        p, d = line_of_sight(p_s, R_s, p_o)
        J = jacobian_p(p, d)
        P_p = np.eye(3) - np.outer(p, p)
        np.testing.assert_allclose(pinv_jacobian_p(p, d), np.linalg.pinv(J), atol=1e-12)
        for L in (0.05, 0.3, 2.0):
            Jw = pinv_jacobian_p(p, d, L)
            np.testing.assert_allclose(J @ Jw, P_p, atol=1e-12)
            # Weighted minimum norm: W⁻¹ Jᵀ (J W⁻¹ Jᵀ)†, metric ‖v‖²/L² + ‖ω‖².
            W_inv = np.diag([L * L] * 3 + [1.0] * 3)
            np.testing.assert_allclose(Jw, W_inv @ J.T @ np.linalg.pinv(J @ W_inv @ J.T), atol=1e-10)
        e = rng.normal(size=3)
        x = pinv_jacobian_p(p, d) @ e
        np.testing.assert_allclose(J @ x, P_p @ e, atol=1e-12)


# --- eq. 24: the null space --------------------------------------------------------------------


def test_null_space_basis_is_in_the_null_space_and_has_rank_4() -> None:
    for p_s, R_s, p_o in _poses():
        p, d = line_of_sight(p_s, R_s, p_o)
        N = null_space_basis(p, d)
        J = jacobian_p(p, d)
        np.testing.assert_allclose(J @ N, np.zeros((3, 4)), atol=1e-12 / min(d, 1.0))
        if min(np.linalg.norm(np.cross(p, E_X)), np.linalg.norm(np.cross(p, E_Y))) > 1e-3:
            assert np.linalg.matrix_rank(N, tol=1e-9) == 4
    # The printed basis degenerates where the object is 90° off sideways.
    assert np.linalg.norm(null_space_basis(E_Y, 0.2)[:, 2]) < 1e-15
    assert np.linalg.norm(null_space_basis(E_X, 0.2)[:, 3]) < 1e-15


def test_null_space_when_aligned() -> None:
    d = 0.25
    N = null_space_basis(E_Z, d)
    np.testing.assert_allclose(N[:, 0], [0, 0, 1, 0, 0, 0])  # approach along z_s
    np.testing.assert_allclose(N[:, 1], [0, 0, 0, 0, 0, 1])  # roll about z_s
    np.testing.assert_allclose(N[:, 2], [1, 0, 0, 0, -1 / d, 0])  # along +x_s turning about −y_s
    np.testing.assert_allclose(N[:, 3], [0, 1, 0, 1 / d, 0, 0])  # along +y_s turning about +x_s


@pytest.mark.parametrize("phi", [0.0, 0.4])
def test_each_null_space_direction_moves_as_documented(phi: float) -> None:
    """Integrating n_i alone (k = 0): p stays put; n1 changes d, n2 spins about p, n3/n4 orbit at constant d."""
    params = SFParams(k_per_s=0.0)
    d_start = 0.3
    dt, steps = 1e-3, 500
    for i in range(4):
        lam = np.zeros(4)
        lam[i] = 0.1 if i != 1 else 0.5
        p_s, R_s = _pose_facing(P_O, d_start, phi)
        p0, _ = line_of_sight(p_s, R_s, P_O)
        x_s0, y_s0 = R_s[:, 0].copy(), R_s[:, 1].copy()
        first = sf_twist(params, p_s, R_s, P_O, lam)
        for _ in range(steps):
            res = sf_twist(params, p_s, R_s, P_O, lam)
            p_s, R_s = _body_step(p_s, R_s, res.twist_s, dt)
        p1, d1 = line_of_sight(p_s, R_s, P_O)
        t = dt * steps
        np.testing.assert_allclose(p1, p0, atol=1e-10)  # the line of sight is kept
        if i == 0:
            assert d1 == pytest.approx(d_start - 0.1 * t, abs=1e-12)  # toward the object
        elif i == 1:
            assert d1 == pytest.approx(d_start, abs=1e-12)
            np.testing.assert_allclose(p_s, _pose_facing(P_O, d_start, phi)[0], atol=1e-12)  # spins in place
            assert np.linalg.norm(first.twist[3:]) == pytest.approx(0.5)
            np.testing.assert_allclose(first.twist[3:] / 0.5, _pose_facing(P_O, d_start, phi)[1] @ p0, atol=1e-12)
        else:
            assert d1 == pytest.approx(d_start, abs=1e-12)  # on the sphere about the object
            if phi == 0.0:
                along = x_s0 if i == 2 else y_s0
                np.testing.assert_allclose(first.twist[:3], 0.1 * along, atol=1e-14)
                turn = -y_s0 if i == 2 else x_s0
                np.testing.assert_allclose(first.twist[3:], 0.1 / d_start * turn, atol=1e-14)
                # Arc length 0.1 t on the sphere of radius d: turned by 0.1 t / d.
                assert np.linalg.norm(log_so3(R_s.T @ _pose_facing(P_O, d_start, phi)[1])) == pytest.approx(
                    0.1 * t / d_start, abs=1e-10
                )


# --- eq. 23 and 25: the primary task -----------------------------------------------------------


@pytest.mark.parametrize("length_scale_m", [1.0, 0.1])
def test_primary_task_converges_exponentially(length_scale_m: float) -> None:
    """Λ = 0 from φ0 = 1.2 rad: tan(φ/2) = tan(φ0/2) e^{−kt} and d constant."""
    params = SFParams(k_per_s=2.0, length_scale_m=length_scale_m)
    d_start, phi0 = 0.3, 1.2
    p_s, R_s = _pose_facing(P_O, d_start, phi0)
    dt = 1e-3
    checks = {500: None, 1000: None, 2000: None, 3000: None}
    for step in range(1, 3001):
        res = sf_twist(params, p_s, R_s, P_O, STILL)
        p_s, R_s = _world_step(p_s, R_s, res.twist, dt)
        if step in checks:
            phi = sf_twist(params, p_s, R_s, P_O, STILL).alignment_rad
            t = step * dt
            expected = 2 * math.atan(math.tan(phi0 / 2) * math.exp(-2.0 * t))
            # Forward Euler's (1 − k dt)ⁿ vs e^{−kt}: relative error about k² dt t / 2.
            assert phi == pytest.approx(expected, rel=2.0**2 * dt * t / 2 + 1e-3)
    assert line_of_sight(p_s, R_s, P_O)[1] == pytest.approx(d_start, rel=1e-3)
    assert sf_twist(params, p_s, R_s, P_O, STILL).alignment_rad < 0.01


def test_primary_task_is_zero_when_aligned_and_operator_commands_do_not_disturb_the_pointing() -> None:
    p_s, R_s = _pose_facing(P_O, 0.3, 0.0)
    res = sf_twist(PARAMS, p_s, R_s, P_O, STILL)
    np.testing.assert_allclose(res.twist, np.zeros(6), atol=1e-15)
    assert res.alignment_rad == pytest.approx(0.0, abs=1e-7)
    # From a misaligned start with the operator orbiting and approaching, the pointing still converges.
    p_s, R_s = _pose_facing(P_O, 0.3, 0.8)
    lam = np.array([0.02, 0.3, 0.05, -0.04])
    for _ in range(3000):
        res = sf_twist(PARAMS, p_s, R_s, P_O, lam)
        J = jacobian_p(res.p, res.d_eff)
        assert np.linalg.norm(J @ (res.twist_s - res.primary_s)) < 1e-12  # J_p N Λ = 0
        p_s, R_s = _world_step(p_s, R_s, res.twist, 1e-3)
    assert sf_twist(PARAMS, p_s, R_s, P_O, lam).alignment_rad < 0.01


def test_twist_is_the_world_frame_image_of_u_A() -> None:
    lam = np.array([0.1, -0.2, 0.03, 0.04])
    res = sf_twist(PARAMS, P_S, R_S, P_O, lam)
    p, d = line_of_sight(P_S, R_S, P_O)
    u_a = PARAMS.k_per_s * np.linalg.pinv(jacobian_p(p, d)) @ (E_Z - p) + null_space_basis(p, d) @ lam  # eq. 25
    np.testing.assert_allclose(res.twist_s, u_a, atol=1e-14)
    np.testing.assert_allclose(res.twist, np.concatenate((R_S @ u_a[:3], R_S @ u_a[3:])), atol=1e-14)
    assert not res.clamped


def test_float_kernel_equals_the_matrices_of_eq22_to_eq25() -> None:
    rng = np.random.default_rng(4)
    for params in (PARAMS, SFParams(k_per_s=3.0, length_scale_m=0.2, d_min_m=0.05)):
        for p_s, R_s, p_o in _poses():
            for scale in (1.0, 0.1, 1e-3):  # includes d < d_min
                p_o_k = p_s + scale * (p_o - p_s)
                lam = rng.normal(size=4)
                res = sf_twist(params, p_s, R_s, p_o_k, lam)
                p, d = line_of_sight(p_s, R_s, p_o_k)
                de = max(d, params.d_min_m)
                assert res.d == pytest.approx(d, abs=1e-15) and res.d_eff == pytest.approx(de, abs=1e-15)
                assert res.clamped == (d < params.d_min_m)
                primary = params.k_per_s * min(1.0, d / de) * pinv_jacobian_p(p, de, params.length_scale_m) @ (E_Z - p)
                u_a = primary + null_space_basis(p, de) @ lam
                np.testing.assert_allclose(res.p, p, atol=1e-15)
                np.testing.assert_allclose(res.primary_s, primary, atol=1e-14)
                np.testing.assert_allclose(res.twist_s, u_a, atol=1e-13)
                np.testing.assert_allclose(res.twist, np.concatenate((R_s @ u_a[:3], R_s @ u_a[3:])), atol=1e-13)
                z = np.clip(p[2], -1.0, 1.0)
                assert res.alignment_rad == pytest.approx(math.acos(z), abs=1e-7)


def test_near_the_object_the_output_stays_bounded() -> None:
    params = SFParams(k_per_s=2.0, d_min_m=0.03)
    lam = np.array([0.05, 0.2, 0.05, 0.05])
    for d in (0.0, 1e-15, 1e-9, 1e-4, 0.01, 0.029, 0.031):
        p_s, R_s = _pose_facing(P_O, d, 1.0) if d > 0 else (P_O.copy(), R_S)
        res = sf_twist(params, p_s, R_s, P_O, lam)
        assert np.isfinite(res.twist).all()
        assert res.clamped == (d < 0.03)
        # Operator part: at most |λ| (1 + 1/d_min) per column; primary: at most k.
        assert np.linalg.norm(res.twist) <= 2.0 + np.abs(lam).sum() * (1 + 1 / 0.03)
        if d > 0:
            # The primary's true effect on p (with the true d) stays bounded by k ‖P_p e_z‖.
            p, _ = line_of_sight(p_s, R_s, P_O)
            p_dot = jacobian_p(p, d) @ res.primary_s
            assert np.linalg.norm(p_dot) <= 2.0 * np.linalg.norm(np.cross(p, E_Z)) * (1 + 1e-9)
    res = sf_twist(params, P_O, R_S, P_O, lam)  # object centre at the TCP
    np.testing.assert_array_equal(res.p, E_Z)
    np.testing.assert_array_equal(res.primary_s, np.zeros(6))


# --- the master mapping ------------------------------------------------------------------------


def test_master_mapping_table() -> None:
    params = SFParams(scale_translation=2.0, scale_rotation=1.0)
    x_s, y_s, z_s = R_S.T
    m = master_to_lambda(params, R_S, np.concatenate((0.1 * z_s, np.zeros(3))))
    np.testing.assert_allclose(m.lam, [0.2, 0, 0, 0], atol=1e-15)
    m = master_to_lambda(params, R_S, np.concatenate((np.zeros(3), 0.3 * z_s)))
    np.testing.assert_allclose(m.lam, [0, 0.3, 0, 0], atol=1e-15)
    m = master_to_lambda(params, R_S, np.concatenate((0.1 * x_s - 0.05 * y_s, np.zeros(3))))
    np.testing.assert_allclose(m.lam, [0, 0, 0.2, -0.1], atol=1e-15)
    # The blocked directions: rotations about x_s and y_s drive nothing.
    np.testing.assert_allclose(m.blocked.T @ m.blocked, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(m.A @ m.blocked, np.zeros((4, 2)), atol=1e-15)
    np.testing.assert_allclose(m.blocked[3:], np.column_stack((x_s, y_s)), atol=1e-15)
    np.testing.assert_allclose(
        master_to_lambda(params, R_S, np.concatenate((np.zeros(3), x_s + y_s))).lam, 0, atol=1e-15
    )


def test_master_mapping_round_trip() -> None:
    rng = np.random.default_rng(3)
    params = SFParams(scale_translation=2.0, scale_rotation=0.5)
    for q in hostile_quats(seed=3, n_random=10):
        R_s = quat_to_matrix(q)
        lam = rng.normal(size=4)
        v_m = lambda_to_master(params, R_s, lam)
        m = master_to_lambda(params, R_s, v_m)
        np.testing.assert_allclose(m.lam, lam, atol=1e-13)
        np.testing.assert_allclose(m.blocked.T @ v_m, np.zeros(2), atol=1e-13)  # no blocked component
        # Any master twist = its free part (round-trips) + its blocked part (ignored).
        v = rng.normal(size=6)
        free = lambda_to_master(params, R_s, master_to_lambda(params, R_s, v).lam)
        np.testing.assert_allclose(free + m.blocked @ (m.blocked.T @ v), v, atol=1e-13)


def test_moving_the_master_along_x_s_slides_the_gripper_along_x_s_around_the_object() -> None:
    params = SFParams(scale_translation=2.0)
    p_s, R_s = _pose_facing(P_O, 0.3, 0.0)
    v_m = np.concatenate((0.05 * R_s[:, 0], np.zeros(3)))
    res = sf_twist(params, p_s, R_s, P_O, master_to_lambda(params, R_s, v_m).lam)
    np.testing.assert_allclose(res.twist[:3], 2.0 * v_m[:3], atol=1e-14)  # like teleop, scale s_t
    np.testing.assert_allclose(res.twist[3:], -2.0 * 0.05 / 0.3 * R_s[:, 1], atol=1e-14)  # and turning
