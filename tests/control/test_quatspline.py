"""Tests of the cumulative cubic B-spline quaternion curve (seed 000, eq. 2 and Appendices A, B)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import BSpline

from control import bspline as bs
from control import quatspline as qs
from control.errors import ParameterError, ShapeError
from control.rotations import exp_so3, left_jacobian_so3_batch, log_so3, quat_multiply, quat_to_matrix
from tests.control.hostile import hostile_quats, hostile_rotvecs

ROTVECS = hostile_rotvecs()
QUATS = hostile_quats()


# --- helpers ----------------------------------------------------------------------------------


def _quat_of_rotvec(rv: np.ndarray) -> np.ndarray:
    return qs.quat_exp(0.5 * np.asarray(rv, dtype=float))


def _rot_diff(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """World rotation vectors (S, 3) ``log(R(qa) R(qb)ᵀ)`` of two batches of quaternions."""
    return np.array([log_so3(quat_to_matrix(a) @ quat_to_matrix(b).T) for a, b in zip(qa, qb, strict=True)])


def _random_quats(n: int, seed: int, step_rad: float = 1.2) -> np.ndarray:
    """n unit quaternions, consecutive ones about ``step_rad`` apart, with random signs."""
    rng = np.random.default_rng(seed)
    q = [_quat_of_rotvec(rng.normal(size=3))]
    for _ in range(n - 1):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        q.append(quat_multiply(_quat_of_rotvec(step_rad * rng.uniform(0.2, 1.0) * axis), q[-1]))
    signs = rng.choice([-1.0, 1.0], size=n)
    return np.array(q) * signs[:, None]


def _hostile_sets(n: int) -> dict[str, np.ndarray]:
    """Control-quaternion sets that stress exp/log: tiny steps, w ≈ −1, antipodal signs, steps near π."""
    rng = np.random.default_rng(11)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    tiny = np.array([_quat_of_rotvec(a * axis) for a in np.geomspace(1e-12, 1e-6, n)])
    near_minus_one = -np.array([_quat_of_rotvec(rng.normal(scale=1e-7, size=3)) for _ in range(n)])
    base = _quat_of_rotvec(np.array([0.4, 0.1, -0.3]))
    antipodal = np.array([base * (-1.0) ** i for i in range(n)])
    rel = [_quat_of_rotvec(np.zeros(3))]
    for i in range(1, n):
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        rel.append(quat_multiply(_quat_of_rotvec((math.pi - 1e-3) * ax), rel[-1]) * (-1.0) ** i)
    exact_pi = [base]
    for i in range(1, n):
        # relative rotation of exactly π (w = 0 in p_{i−1}⁻¹ p_i): both arcs are as short
        exact_pi.append(
            quat_multiply(exact_pi[-1], np.array([0.0, 0.0, 0.0, 1.0]) if i % 2 else np.array([0.0, 1.0, 0.0, 0.0]))
        )
    return {
        "tiny_steps": tiny,
        "step_exactly_pi": np.array(exact_pi),
        "w_near_minus_one": near_minus_one,
        "antipodal_signs": antipodal,
        "steps_near_pi": np.array(rel),
        "random": _random_quats(n, 3),
    }


def _samples(params: bs.BSplineParams, count: int = 60, seed: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    interior = params.knots[4 : params.n_control_points]
    return np.concatenate([[0.0, 1.0], interior, rng.uniform(0.0, 1.0, count)])


def _away_from_knots(params: bs.BSplineParams, u: np.ndarray, margin: float) -> np.ndarray:
    d = np.min(np.abs(u[:, None] - params.knots[None, 3 : params.n_control_points + 1]), axis=1)
    return u[d > margin]


def _reference_curve(params: bs.BSplineParams, p: np.ndarray, omega: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Eq. 2 as written: ``p_0 Π_{i=1}^{n−1} exp(ω_i B̃_i(u))`` with scipy's basis (no telescoping)."""
    n = params.n_control_points
    B = BSpline(params.knots, np.eye(n), 3)(u)
    Bt = np.cumsum(B[:, ::-1], axis=1)[:, ::-1]
    out = []
    for s in range(u.size):
        q = p[0]
        for i in range(1, n):
            q = quat_multiply(q, qs.quat_exp(omega[i] * Bt[s, i]))
        out.append(q)
    return np.array(out)


def _perturbed(p: np.ndarray, i: int, rotvec: np.ndarray) -> np.ndarray:
    """``p`` with ``p_i ← exp(δθ/2) ⊗ p_i`` (a world rotation of control point i, on the unit sphere)."""
    out = p.copy()
    out[i] = quat_multiply(_quat_of_rotvec(rotvec), p[i])
    return out


# --- Appendix A: exp and log ------------------------------------------------------------------


def test_quat_exp_is_the_half_angle_rotation() -> None:
    q = qs.quat_exp(0.5 * ROTVECS)
    assert q.shape == (ROTVECS.shape[0], 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=4e-16)
    for rv, qi in zip(ROTVECS, q, strict=True):
        np.testing.assert_allclose(quat_to_matrix(qi), exp_so3(rv), rtol=0, atol=2e-15)
    np.testing.assert_array_equal(qs.quat_exp(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])
    # batching over any leading shape
    assert qs.quat_exp(np.zeros((2, 5, 3))).shape == (2, 5, 4)


def test_quat_log_inverts_exp_for_both_signs() -> None:
    for q in QUATS:
        v = qs.quat_log(q)
        assert np.linalg.norm(v) <= math.pi + 1e-15
        np.testing.assert_allclose(qs.quat_exp(v), q, rtol=0, atol=1e-15)
    half = 0.5 * ROTVECS
    np.testing.assert_allclose(qs.quat_log(qs.quat_exp(half)), half, rtol=1e-14, atol=1e-300)
    np.testing.assert_array_equal(qs.quat_log(np.array([1.0, 0.0, 0.0, 0.0])), np.zeros(3))
    np.testing.assert_allclose(qs.quat_exp(qs.quat_log(np.array([-1.0, 0.0, 0.0, 0.0]))), [-1, 0, 0, 0], atol=2e-16)
    # near w = ±1 the atan2 form keeps every digit of tiny angles (arccos would not)
    for sign in (1.0, -1.0):
        q = sign * qs.quat_exp(np.array([1e-10, -2e-10, 3e-10]))
        np.testing.assert_allclose(qs.quat_exp(qs.quat_log(q)), q, rtol=0, atol=2e-16)
    with pytest.raises(ShapeError):
        qs.quat_log(np.zeros(3))


def test_quat_exp_jacobian_matches_finite_differences() -> None:
    h = 1e-6
    samples = np.concatenate([0.5 * ROTVECS[::2], [[0.0, 0.0, 0.0], [5e-3, -5e-3, 2e-3], [1.0, 2.0, -0.5]]])
    E = qs.quat_exp_jacobian(samples)
    assert E.shape == (samples.shape[0], 4, 3)
    for v, Ev in zip(samples, E, strict=True):
        fd = np.stack([(qs.quat_exp(v + h * e) - qs.quat_exp(v - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(Ev, fd, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qs.quat_exp_jacobian(np.zeros(3)), np.vstack([np.zeros(3), np.eye(3)]), atol=0)
    # both sides of the Taylor switch agree (up to the O(1) slope times the 2e-12 step between them)
    axis = np.array([0.6, 0.0, 0.8])
    below, above = qs.quat_exp_jacobian(np.array([(1e-2 - 1e-12) * axis, (1e-2 + 1e-12) * axis]))
    np.testing.assert_allclose(below, above, rtol=0, atol=4e-12)


def test_quat_log_jacobian_matches_finite_differences_on_the_sphere() -> None:
    h = 1e-6
    # sign-aligned quaternions (w ≥ 0) as the spline uses them, including w ≈ 1 and w ≈ 0
    samples = [q if q[0] >= 0 else -q for q in QUATS[::2]]
    samples += [qs.quat_exp(np.array([3e-3, 1e-3, -4e-3])), qs.quat_exp(np.array([0.0, 0.0, 1e-2 + 1e-9]))]
    for rho in samples:
        if rho[0] < 1e-6:
            continue  # at w = 0 exactly the log is continuous but its arc may flip under the step
        L = qs.quat_log_jacobian(rho)
        for xi in np.eye(3):
            # a tangent curve through ρ on S³: ρ(t) = ρ ⊗ exp(t ξ), dρ/dt = ρ ⊗ (0, ξ)
            fd = (
                qs.quat_log(quat_multiply(rho, qs.quat_exp(h * xi)))
                - qs.quat_log(quat_multiply(rho, qs.quat_exp(-h * xi)))
            ) / (2 * h)
            d_rho = quat_multiply(rho, np.concatenate([[0.0], xi]))
            np.testing.assert_allclose(L @ d_rho, fd, rtol=0, atol=2e-9)
    np.testing.assert_allclose(qs.quat_log_jacobian(np.array([1.0, 0, 0, 0])), np.hstack([np.zeros((3, 1)), np.eye(3)]))
    # both sides of the series switch at ‖v‖ = 1e-2 agree (to the slope times the 2e-12 step)
    below, above = qs.quat_log_jacobian(
        qs.quat_exp(np.array([[0.0, 0.6, 0.8]]) * np.array([[1e-2 - 1e-12], [1e-2 + 1e-12]]))
    )
    np.testing.assert_allclose(below, above, rtol=0, atol=4e-12)


def test_left_jacobian_of_so3() -> None:
    """``Exp(φ + dφ) = Exp(J_l(φ) dφ) Exp(φ)``, checked by finite differences, and ``J_l⁻¹``."""
    h = 1e-6
    phis = np.concatenate([ROTVECS, [[5e-3, 0.0, -8e-3]]])  # angles in [0, π]
    Jl = left_jacobian_so3_batch(phis)
    Jinv = left_jacobian_so3_batch(phis, inverse=True)
    for phi, J, Ji in zip(phis, Jl, Jinv, strict=True):
        R = exp_so3(phi)
        fd = np.stack(
            [log_so3(exp_so3(phi + h * e) @ R.T) - log_so3(exp_so3(phi - h * e) @ R.T) for e in np.eye(3)], axis=1
        ) / (2 * h)
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-9)
        np.testing.assert_allclose(J @ Ji, np.eye(3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(J @ phi, phi, rtol=0, atol=1e-15)
    # finite at θ = π (J_l⁻¹ of the relative rotations may be evaluated there) and continuous at the switch
    assert np.all(np.isfinite(left_jacobian_so3_batch(np.array([math.pi, 0.0, 0.0]), inverse=True)))
    axis = np.array([[0.0, 0.6, 0.8]])
    for inverse in (False, True):
        below, above = left_jacobian_so3_batch(axis * np.array([[1e-2 - 1e-12], [1e-2 + 1e-12]]), inverse=inverse)
        np.testing.assert_allclose(below, above, rtol=0, atol=4e-12)


def test_quat_rate_matrix_is_the_world_propagation_rule() -> None:
    rng = np.random.default_rng(4)
    h = 1e-6
    for q in QUATS[::5]:
        w = rng.normal(size=3)
        M = qs.quat_rate_matrix(q)
        np.testing.assert_allclose(M @ w, 0.5 * quat_multiply(np.concatenate([[0.0], w]), q), rtol=0, atol=1e-15)
        fd = (quat_multiply(_quat_of_rotvec(h * w), q) - quat_multiply(_quat_of_rotvec(-h * w), q)) / (2 * h)
        np.testing.assert_allclose(M @ w, fd, rtol=0, atol=1e-9)


# --- the curve --------------------------------------------------------------------------------


def test_input_validation() -> None:
    params = bs.BSplineParams(6)
    P = _random_quats(6, 0)
    u = np.linspace(0.0, 1.0, 4)
    with pytest.raises(ShapeError, match=r"\(6, 4\)"):
        qs.orientation(params, P[:5], u)
    for bad in (np.zeros(4), np.array([np.nan, 0.0, 0.0, 1.0]), np.array([np.inf, 0.0, 0.0, 0.0])):
        P2 = P.copy()
        P2[3] = bad
        with pytest.raises(ParameterError, match="control quaternion 3"):
            qs.orientation(params, P2, u)
    with pytest.raises(ParameterError, match=r"\[0, 1\]"):
        qs.orientation(params, P, np.array([1.5]))
    with pytest.raises(ShapeError):
        qs.orientation(bs.BSplineParams(7), qs.prepare_control_quaternions(params, P), u)


def test_prepare_aligns_signs_and_normalises() -> None:
    params = bs.BSplineParams(8)
    P = _random_quats(8, 5)
    cp = qs.prepare_control_quaternions(params, 3.0 * P)
    np.testing.assert_allclose(np.linalg.norm(cp.p, axis=1), 1.0, atol=3e-16)
    np.testing.assert_allclose(cp.p[0], P[0] / np.linalg.norm(P[0]), rtol=0, atol=2e-16)
    assert np.all(np.einsum("ij,ij->i", cp.p[:-1], cp.p[1:]) >= 0.0)
    for i in range(8):
        assert abs(abs(cp.p[i] @ P[i]) - 1.0) < 1e-15  # same rotation
    np.testing.assert_array_equal(cp.omega[0], 0.0)
    assert np.all(cp.angle <= math.pi / 2 + 1e-15)
    for i in range(1, 8):
        np.testing.assert_allclose(
            qs.quat_exp(cp.omega[i]), quat_multiply(cp.p[i - 1] * [1, -1, -1, -1], cp.p[i]), atol=1e-15
        )
    # a prepared set and a raw one give the same curve
    u = _samples(params)
    np.testing.assert_array_equal(qs.orientation(params, cp, u), qs.orientation(params, 3.0 * P, u))


def test_cumulative_basis() -> None:
    for n in (4, 6, 10):
        params = bs.BSplineParams(n)
        u = _samples(params)
        Bt = qs.cumulative_basis_matrix(params, u)
        B = BSpline(params.knots, np.eye(n), 3)(u)
        np.testing.assert_allclose(Bt, np.cumsum(B[:, ::-1], axis=1)[:, ::-1], rtol=0, atol=1e-15)
        np.testing.assert_allclose(Bt[:, 0], 1.0, atol=1e-15)
        assert np.all(np.diff(Bt, axis=1) <= 1e-15)  # B̃_0 ≥ B̃_1 ≥ ... ≥ 0
        us = np.linspace(0.0, 1.0, 501)
        assert np.all(np.diff(qs.cumulative_basis_matrix(params, us), axis=0) >= -1e-15)  # non-decreasing in u
        np.testing.assert_allclose(qs.cumulative_basis_matrix(params, u, 1)[:, 0], 0.0, atol=1e-12)
    # the uniform cubic segment of references.md §4 on a span far from the clamped ends (n = 10, k = 6)
    params = bs.BSplineParams(10)
    t = params.knots
    s = np.linspace(0.0, 0.999, 7)
    u = t[6] + s * (t[7] - t[6])
    Bt = qs.cumulative_basis_matrix(params, u)[:, 4:7]
    ref = np.stack([(5 + 3 * s - 3 * s**2 + s**3) / 6, (1 + 3 * s + 3 * s**2 - 2 * s**3) / 6, s**3 / 6], axis=1)
    np.testing.assert_allclose(Bt, ref, rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", (4, 5, 8, 12))
def test_end_points_and_unit_norm(n: int) -> None:
    params = bs.BSplineParams(n)
    u = np.concatenate([_samples(params, 300), np.linspace(0.0, 1.0, 1001)])
    for name, P in _hostile_sets(n).items():
        cp = qs.prepare_control_quaternions(params, P)
        q = qs.orientation(params, P, u)
        assert np.all(np.isfinite(q)), name
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=3e-16, err_msg=name)
        ends = qs.orientation(params, P, np.array([0.0, 1.0]))
        np.testing.assert_allclose(ends[0], cp.p[0], rtol=0, atol=2e-16, err_msg=name)
        np.testing.assert_allclose(ends[1], cp.p[-1], rtol=0, atol=1e-15, err_msg=name)
        assert abs(abs(ends[1] @ P[-1]) - 1.0) < 1e-15  # the last control rotation, either sign


@pytest.mark.parametrize("n", (4, 7, 10))
def test_telescoped_form_equals_eq_2(n: int) -> None:
    params = bs.BSplineParams(n)
    u = _samples(params, 100)
    for name, P in _hostile_sets(n).items():
        cp = qs.prepare_control_quaternions(params, P)
        ref = _reference_curve(params, cp.p, cp.omega, u)
        np.testing.assert_allclose(qs.orientation(params, cp, u), ref, rtol=0, atol=2e-15 * n, err_msg=name)


def test_two_distinct_control_quaternions_give_slerp() -> None:
    params = bs.BSplineParams(4)
    qa = _quat_of_rotvec(np.array([0.2, -0.4, 0.1]))
    for qb in (_quat_of_rotvec(np.array([1.5, 0.3, -0.9])), -_quat_of_rotvec(np.array([-0.7, 2.0, 0.4]))):
        q = qs.orientation(params, np.array([qa, qa, qb, qb]), np.linspace(0.0, 1.0, 41))
        s = qs.cumulative_basis_matrix(params, np.linspace(0.0, 1.0, 41))[:, 2]
        qb_aligned = qb if qa @ qb >= 0 else -qb
        theta = math.acos(qa @ qb_aligned)
        slerp = (np.sin((1 - s) * theta)[:, None] * qa + np.sin(s * theta)[:, None] * qb_aligned) / math.sin(theta)
        np.testing.assert_allclose(q, slerp, rtol=0, atol=1e-15)
        assert np.all(np.diff(s) >= 0.0)  # monotone along the shorter great arc


def test_control_points_on_one_geodesic_stay_on_it() -> None:
    # p_i = q_a exp(c_i a): η(u) = q_a exp(γ_c(u) a) with γ_c = Σ c_i B_i the scalar spline of the c_i
    params = bs.BSplineParams(7)
    qa = _quat_of_rotvec(np.array([0.3, 0.2, -0.1]))
    a = np.array([1.0, -2.0, 2.0]) / 3.0
    c = np.array([0.0, 0.4, 1.2, 0.9, 1.9, 2.8, 3.5])  # steps below π/2
    P = np.array([quat_multiply(qa, qs.quat_exp(ci * a)) for ci in c])
    u = np.linspace(0.0, 1.0, 201)
    gamma = bs.design_matrix(params, u) @ c
    ref = np.array([quat_multiply(qa, qs.quat_exp(g * a)) for g in gamma])
    np.testing.assert_allclose(qs.orientation(params, P, u), ref, rtol=0, atol=2e-15)


def test_antipodal_signs_are_the_same_rotation() -> None:
    params = bs.BSplineParams(6)
    P = _hostile_sets(6)["antipodal_signs"]
    u = _samples(params)
    ev = qs.orientation_derivatives(params, P, u)
    np.testing.assert_allclose(ev.q, np.broadcast_to(P[0], ev.q.shape), rtol=0, atol=1e-16)
    np.testing.assert_array_equal(ev.omega_world, 0.0)
    np.testing.assert_array_equal(ev.alpha_world, 0.0)


# --- derivatives in u -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["random", "tiny_steps", "w_near_minus_one", "steps_near_pi"])
def test_u_derivatives_match_finite_differences(name: str) -> None:
    n = 8
    params = bs.BSplineParams(n)
    P = _hostile_sets(n)[name]
    cp = qs.prepare_control_quaternions(params, P)
    h = 1e-5
    u = _away_from_knots(params, np.random.default_rng(7).uniform(2 * h, 1 - 2 * h, 80), 2 * h)
    ev = qs.orientation_derivatives(params, cp, u)
    plus = qs.orientation_derivatives(params, cp, u + h)
    minus = qs.orientation_derivatives(params, cp, u - h)
    scale_w = np.abs(ev.omega_world).max()
    scale_a = np.abs(ev.alpha_world).max()
    # tolerances: O(h²) truncation relative to the scale, plus the rounding of unit quaternions
    # (~1e-16) divided by 2h (for the tiny-step sets the rates themselves are ~1e-6)
    floor = 1e-10
    # Ω against the world rotation between neighbouring samples; dη/du and d²η/du² componentwise
    np.testing.assert_allclose(
        _rot_diff(plus.q, minus.q) / (2 * h), ev.omega_world, rtol=0, atol=1e-8 * scale_w + floor
    )
    np.testing.assert_allclose((plus.q - minus.q) / (2 * h), ev.dq_du, rtol=0, atol=1e-8 * scale_w + floor)
    np.testing.assert_allclose(
        (plus.omega_world - minus.omega_world) / (2 * h), ev.alpha_world, rtol=0, atol=1e-7 * scale_a + floor
    )
    np.testing.assert_allclose(
        (plus.dq_du - minus.dq_du) / (2 * h), ev.d2q_du2, rtol=0, atol=1e-7 * (scale_a + scale_w**2) + floor
    )
    np.testing.assert_array_equal(ev.q, qs.orientation(params, cp, u))
    # dη/du is tangent to the sphere
    np.testing.assert_allclose(np.einsum("si,si->s", ev.q, ev.dq_du), 0.0, atol=1e-14 * scale_w)


def test_body_rate_recursion_of_references() -> None:
    # references.md §4: ω_i = A_iᵀ ω_{i−1} + β̇_i δ_i, body frame; must equal R(η)ᵀ Ω
    params = bs.BSplineParams(9)
    cp = qs.prepare_control_quaternions(params, _random_quats(9, 8))
    u = _samples(params)
    ev = qs.orientation_derivatives(params, cp, u)
    Bt = qs.cumulative_basis_matrix(params, u)
    dBt = qs.cumulative_basis_matrix(params, u, 1)
    for s in range(u.size):
        w_body = np.zeros(3)
        for i in range(1, 9):
            delta = 2.0 * cp.omega[i]
            w_body = exp_so3(Bt[s, i] * delta).T @ w_body + dBt[s, i] * delta
        np.testing.assert_allclose(quat_to_matrix(ev.q[s]) @ w_body, ev.omega_world[s], rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", (5, 8))
def test_c1_and_c2_continuity_across_knots(n: int) -> None:
    params = bs.BSplineParams(n)
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 9))
    eps = 1e-10
    scale = qs.orientation_derivatives(params, cp, np.linspace(0.0, 1.0, 401))
    sw, sa = np.abs(scale.omega_world).max(), np.abs(scale.alpha_world).max()
    for tk in params.knots[4:n]:
        left, right = (qs.orientation_derivatives(params, cp, np.array([x])) for x in (tk - eps, tk + eps))
        np.testing.assert_allclose(left.q, right.q, rtol=0, atol=2 * eps * sw)
        np.testing.assert_allclose(left.omega_world, right.omega_world, rtol=0, atol=1e-7 * sw)  # C¹
        np.testing.assert_allclose(left.alpha_world, right.alpha_world, rtol=0, atol=1e-6 * sa)  # C²
        np.testing.assert_allclose(left.d2q_du2, right.d2q_du2, rtol=0, atol=1e-6 * (sa + sw**2))


# --- derivatives with respect to the control points --------------------------------------------


@pytest.mark.parametrize("name", ["random", "tiny_steps", "w_near_minus_one", "antipodal_signs", "steps_near_pi"])
def test_control_point_jacobians_match_finite_differences_on_the_manifold(name: str) -> None:
    n = 7
    params = bs.BSplineParams(n)
    cp = qs.prepare_control_quaternions(params, _hostile_sets(n)[name])
    u = _samples(params, 25)
    D = qs.rotation_design_matrix(params, cp, u)
    assert D.shape == (3 * u.size, 3 * n)
    h = 1e-6
    for i in range(n):
        for a, e in enumerate(np.eye(3)):
            plus = qs.orientation(params, _perturbed(cp.p, i, h * e), u)
            minus = qs.orientation(params, _perturbed(cp.p, i, -h * e), u)
            fd = _rot_diff(plus, minus) / (2 * h)  # (S, 3): world rotation of η(u) per rad of δθ_i
            # central differences: O(h²) truncation plus ~1e-16/h rounding
            np.testing.assert_allclose(D[:, 3 * i + a], fd.ravel(), rtol=0, atol=5e-9, err_msg=f"{name} i={i} a={a}")


def test_jacobian_structure() -> None:
    n = 8
    params = bs.BSplineParams(n)
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 10))
    u = _samples(params)
    jac = qs.orientation_jacobians(params, cp, u)
    assert jac.J.shape == (u.size, 4, 3, 3)
    np.testing.assert_array_equal(jac.first, bs.find_span(params, u) - 3)
    np.testing.assert_array_equal(jac.q, qs.orientation(params, cp, u))
    # rotating every control point by ε rotates the curve by ε
    np.testing.assert_allclose(jac.J.sum(axis=1), np.broadcast_to(np.eye(3), (u.size, 3, 3)), rtol=0, atol=1e-14)
    D = qs.rotation_design_matrix(params, cp, u).reshape(u.size, 3, n, 3)
    np.testing.assert_allclose(D[0].transpose(1, 0, 2), np.stack([np.eye(3)] + [np.zeros((3, 3))] * (n - 1)), atol=0)
    np.testing.assert_allclose(
        D[1].transpose(1, 0, 2), np.stack([np.zeros((3, 3))] * (n - 1) + [np.eye(3)]), atol=1e-15
    )
    # D is zero outside the four control points of each sample
    for s in range(u.size):
        outside = np.setdiff1d(np.arange(n), jac.first[s] + np.arange(4))
        assert np.all(D[s][:, outside] == 0.0)


def test_quaternion_component_jacobian_and_corrected_appendix_b() -> None:
    """``∂η/∂δθ_i = M_QP(η) J_i`` and the seed's Appendix B chain rule (corrected) give the same."""
    n = 6
    params = bs.BSplineParams(n)
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 12))
    p, omega = cp.p, cp.omega
    u = np.array([0.0, 0.13, 0.37, 0.5, 0.81, 1.0])
    jac = qs.orientation_jacobians(params, cp, u)
    Bt = qs.cumulative_basis_matrix(params, u)
    C = np.diag([1.0, -1.0, -1.0, -1.0])

    def Lm(a: np.ndarray) -> np.ndarray:  # L(a) b = a ⊗ b
        return np.stack([quat_multiply(a, e) for e in np.eye(4)], axis=1)

    def Rm(b: np.ndarray) -> np.ndarray:  # R(b) a = a ⊗ b
        return np.stack([quat_multiply(e, b) for e in np.eye(4)], axis=1)

    h = 1e-6
    for s, us in enumerate(u):
        f = [qs.quat_exp(omega[j] * Bt[s, j]) for j in range(n)]  # f_0 unused

        def prefix(j: int, f: list[np.ndarray] = f) -> np.ndarray:  # η_j = p_0 Π_{l ≤ j} f_l
            q = p[0]
            for ll in range(1, j + 1):
                q = quat_multiply(q, f[ll])
            return q

        def suffix(j: int, f: list[np.ndarray] = f) -> np.ndarray:  # σ_j = Π_{l ≥ j} f_l
            q = np.array([1.0, 0.0, 0.0, 0.0])
            for ll in range(j, n):
                q = quat_multiply(q, f[ll])
            return q

        rho = [np.full(4, np.nan)] + [quat_multiply(C @ p[j - 1], p[j]) for j in range(1, n)]  # ρ_0 unused
        for i in range(n):
            dEta = np.zeros((4, 4))  # ∂η/∂p_i (4, 4), ambient
            if i == 0:
                dEta += Rm(suffix(1))
            if i >= 1:
                dEta += (
                    Lm(prefix(i - 1))
                    @ Rm(suffix(i + 1))
                    * Bt[s, i]
                    @ qs.quat_exp_jacobian(omega[i] * Bt[s, i])
                    @ qs.quat_log_jacobian(rho[i])
                    @ Lm(C @ p[i - 1])
                )
            if i <= n - 2:
                dEta += (
                    Lm(prefix(i))
                    @ Rm(suffix(i + 2))
                    * Bt[s, i + 1]
                    @ qs.quat_exp_jacobian(omega[i + 1] * Bt[s, i + 1])
                    @ qs.quat_log_jacobian(rho[i + 1])
                    @ Rm(p[i + 1])
                    @ C
                )
            # a tangent perturbation dp_i = M_QP(p_i) δθ_i
            appendix_b = dEta @ qs.quat_rate_matrix(p[i])
            r = i - jac.first[s]
            J_i = jac.J[s, r] if 0 <= r < 4 else np.zeros((3, 3))
            intrinsic = qs.quat_rate_matrix(jac.q[s]) @ J_i
            np.testing.assert_allclose(appendix_b, intrinsic, rtol=0, atol=1e-12, err_msg=f"u={us} i={i}")
            # and against finite differences of the components (4, 3)
            fd = np.stack(
                [
                    (
                        qs.orientation(params, _perturbed(p, i, h * e), np.array([us]))[0]
                        - qs.orientation(params, _perturbed(p, i, -h * e), np.array([us]))[0]
                    )
                    / (2 * h)
                    for e in np.eye(3)
                ],
                axis=1,
            )
            np.testing.assert_allclose(intrinsic, fd, rtol=0, atol=1e-9)


# --- local support ----------------------------------------------------------------------------


@pytest.mark.parametrize("n", (4, 6, 9))
def test_local_support_when_a_control_quaternion_moves(n: int) -> None:
    params = bs.BSplineParams(n)
    t = params.knots
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 13))
    u = np.unique(np.concatenate([np.linspace(0.0, 1.0, 1001), t]))
    q = qs.orientation(params, cp.p, u)
    for i in range(n):
        q2 = qs.orientation(params, _perturbed(cp.p, i, np.array([0.05, -0.1, 0.07])), u)
        changed = np.any(q2 != q, axis=1)
        inside = (u >= t[i]) & (u <= t[i + 4])
        # η moves only on the support of B_i, bit for bit elsewhere (before t_i and after t_{i+4})
        assert not np.any(changed & ~inside), i
        assert np.all(changed[(u > t[i]) & (u < t[i + 4])]), i


def test_cumulative_locality_when_one_omega_moves() -> None:
    # with the ω parametrisation (one ω_i changed, the others kept) the change runs to u = 1
    n = 7
    params = bs.BSplineParams(n)
    t = params.knots
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 14))
    u = np.linspace(0.0, 1.0, 301)
    base = _reference_curve(params, cp.p, cp.omega, u)
    for i in range(1, n):
        omega2 = cp.omega.copy()
        omega2[i] = omega2[i] + (0.05, 0.02, -0.03)
        moved = _rot_diff(_reference_curve(params, cp.p, omega2, u), base)
        angle = np.linalg.norm(moved, axis=1)
        assert np.all(angle[u <= t[i]] < 1e-14), i
        assert np.all(angle[u > t[i] + 0.02] > 1e-9), i  # B̃_i grows like (u − t_i)³
        rigid = u >= t[i + 3]  # B̃_i ≡ 1 there: the change is one fixed world rotation
        if np.count_nonzero(rigid) > 1:
            np.testing.assert_allclose(moved[rigid], np.broadcast_to(moved[rigid][0], moved[rigid].shape), atol=1e-12)


@pytest.mark.parametrize("n", (5, 8))
def test_first_free_control_point_keeps_the_current_orientation(n: int) -> None:
    params = bs.BSplineParams(n)
    t = params.knots
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 15))
    rng = np.random.default_rng(16)
    u_grid = np.linspace(0.0, 1.0, 801)
    for u_c in np.concatenate([[0.0], t[4:n], rng.uniform(0.0, 1.0, 10)]):
        f = bs.first_free_control_point(params, float(u_c))
        k = f - 1
        P2 = cp.p.copy()
        for i in range(f, n):
            P2 = _perturbed(P2, i, rng.normal(scale=0.3, size=3))
        past = np.concatenate([u_grid[u_grid < t[k + 1]], [u_c]])
        np.testing.assert_array_equal(qs.orientation(params, P2, past), qs.orientation(params, cp.p, past))
        ev2 = qs.orientation_derivatives(params, P2, np.array([u_c]))
        ev = qs.orientation_derivatives(params, cp.p, np.array([u_c]))
        np.testing.assert_array_equal(ev2.omega_world, ev.omega_world)
        np.testing.assert_array_equal(ev2.alpha_world, ev.alpha_world)


def test_corrector_step_through_the_rotational_design_matrix() -> None:
    """Map desired sample rotations back to control-point angular velocities by pseudo-inverse."""
    n = 8
    params = bs.BSplineParams(n)
    cp = qs.prepare_control_quaternions(params, _random_quats(n, 17))
    u_c = 0.3
    f = bs.first_free_control_point(params, u_c)
    u = np.linspace(u_c, 1.0, 50)
    D = qs.rotation_design_matrix(params, cp, u)
    rng = np.random.default_rng(18)
    phi_dot = np.zeros((u.size, 3))
    tail = u > params.knots[f + 1]
    phi_dot[tail] = rng.normal(size=3)  # rad/s: turn the far part of the trajectory
    w = np.linalg.pinv(D[:, 3 * f :]) @ phi_dot.ravel()  # (3 (n − f),) rad/s of p_f .. p_{n−1}
    dt = 1e-6
    P2 = cp.p.copy()
    for j, i in enumerate(range(f, n)):
        P2 = _perturbed(P2, i, w[3 * j : 3 * j + 3] * dt)
    moved = _rot_diff(qs.orientation(params, P2, u), qs.orientation(params, cp.p, u))
    # first order: the samples turn by D ω dt (the least-squares fit of the request)
    np.testing.assert_allclose(moved.ravel(), (D[:, 3 * f :] @ w) * dt, rtol=0, atol=1e-11)
    # and the current pose does not move at all
    np.testing.assert_array_equal(
        qs.orientation(params, P2, np.array([u_c])), qs.orientation(params, cp.p, np.array([u_c]))
    )
