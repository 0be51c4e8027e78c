"""Seed 003's trajectory distribution, cues and information gain (control/learned.py), against
hand-worked values, closed forms and Monte Carlo estimates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import learned as L
from control.errors import ParameterError
from control.rotations import exp_so3
from control.tank import stiffness_tank

RNG = np.random.default_rng(3)


def test_locality_weights_eq_8() -> None:
    S = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    w = L.locality_weights(S, np.zeros(3), h=0.01)
    assert w == pytest.approx([1.0, math.exp(-0.01 / 0.01), math.exp(-0.04 / 0.01)])
    with pytest.raises(ParameterError):
        L.locality_weights(S, np.zeros(3), h=0.0)


def test_lwr_recovers_a_linear_dependence_on_the_context_eq_9() -> None:
    """x(t) = A_t s + a_t exactly: with uniform weights and a tiny ridge, the fit gives A_t, a_t back."""
    N, T, k, d = 12, 5, 3, 6
    S = RNG.normal(size=(N, k))
    A = RNG.normal(size=(T, d, k))
    a = RNG.normal(size=(T, d))
    X = np.einsum("tdk,nk->ntd", A, S) + a[None]
    fit = L.lwr_fit(S, X, np.ones(N), ridge=1e-12)
    np.testing.assert_allclose(fit.A, A, atol=1e-8)
    np.testing.assert_allclose(fit.a, a, atol=1e-8)
    s_test = RNG.normal(size=k)
    np.testing.assert_allclose(fit.mean(s_test), np.einsum("tdk,k->td", A, s_test) + a, atol=1e-8)
    # noise-free linear data: the residual covariance (eq. 10) is the floor only
    np.testing.assert_allclose(fit.cov, np.broadcast_to(L.SIGMA_FLOOR * np.eye(d), (T, d, d)), atol=1e-8)


def test_one_context_predicts_the_weighted_mean_of_the_demonstrations() -> None:
    """Identical contexts make SᵀWS singular; centred, the bias unpenalised: A_t = 0, the weighted mean."""
    N, T, d = 4, 3, 6
    S = np.tile([0.5, -0.1, 0.02], (N, 1))
    X = RNG.normal(size=(N, T, d))
    w = np.array([1.0, 2.0, 3.0, 4.0])
    fit = L.lwr_fit(S, X, w, ridge=1e-3)
    np.testing.assert_allclose(fit.A, 0.0, atol=1e-12)
    mean = np.einsum("n,ntd->td", w, X) / w.sum()
    np.testing.assert_allclose(fit.mean(np.array([9.0, 9.0, 9.0])), mean, atol=1e-12)


def test_eq_10_covariance_by_hand() -> None:
    """Two demonstrations, one context, weights 1 and 3, at one time step: means x̄ = (1·0 + 3·4)/4 = 3
    (first coordinate; second 0); Σ = (1·(0−3)² + 3·(4−3)²)/4 = 3 on the first axis, + the floor."""
    S = np.zeros((2, 1))
    X = np.array([[[0.0, 0.0]], [[4.0, 0.0]]])
    fit = L.lwr_fit(S, X, np.array([1.0, 3.0]), ridge=1e-6)
    np.testing.assert_allclose(fit.mean(np.zeros(1))[0], [3.0, 0.0])
    np.testing.assert_allclose(fit.cov[0], np.diag([3.0, 0.0]) + L.SIGMA_FLOOR * np.eye(2), atol=1e-12)


def test_stiffness_eq_13_on_a_diagonal_and_a_rotated_covariance() -> None:
    sig = np.array([0.0, 1e-4, 4e-4])
    K = L.stiffness(np.diag(sig), k0=500.0, alpha=5e3)
    np.testing.assert_allclose(K, np.diag(500.0 * np.exp(-5e3 * sig)), atol=1e-9)
    R = exp_so3([0.3, -0.5, 0.9])
    K_rot = L.stiffness(R @ np.diag(sig) @ R.T, k0=500.0, alpha=5e3)
    np.testing.assert_allclose(K_rot, R @ np.diag(500.0 * np.exp(-5e3 * sig)) @ R.T, atol=1e-9)
    # the stiffness of each principal axis, whatever order the eigenvalues come in
    w, V = np.linalg.eigh(K_rot)
    assert sorted(w) == pytest.approx(sorted(500.0 * np.exp(-5e3 * sig)))
    # batched over t
    batch = L.stiffness(np.stack([np.diag(sig), R @ np.diag(sig) @ R.T]), k0=500.0, alpha=5e3)
    np.testing.assert_allclose(batch[1], K_rot, atol=1e-9)


def test_damping_eq_14_corrected_is_critical() -> None:
    """B = 2 M^½ (M^-½ K M^-½)^½ M^½: for M = m I, B = 2√m K^½; a 1-D mass on that spring and damper
    does not overshoot, and with 0.8 B it does."""
    m, k = 0.5, 500.0
    B = L.damping(np.diag([k, 4 * k, 0.0]), m)
    np.testing.assert_allclose(B, np.diag([2 * math.sqrt(m * k), 2 * math.sqrt(m * 4 * k), 0.0]), atol=1e-9)
    R = exp_so3([0.2, 0.4, -0.1])
    K = R @ np.diag([k, 2 * k, 3 * k]) @ R.T
    Bk = L.damping(K, m)
    np.testing.assert_allclose(Bk @ Bk, 4 * m * K, atol=1e-9)  # (2√m K^½)² = 4 m K

    def overshoot(b: float) -> float:
        x, v, dt, lowest = 1.0, 0.0, 1e-5, 1.0
        for _ in range(20_000):
            a = (-k * x - b * v) / m
            v += a * dt
            x += v * dt
            lowest = min(lowest, x)
        return -lowest

    b = float(L.damping(np.array([[k]]), m)[0, 0])
    assert overshoot(b) < 1e-6
    assert overshoot(0.8 * b) > 1e-3


def test_kl_against_the_closed_form_and_monte_carlo() -> None:
    mu0, mu1 = np.array([0.0, 1.0]), np.array([0.5, 0.0])
    S0 = np.array([[2.0, 0.3], [0.3, 1.0]])
    S1 = np.array([[1.0, -0.2], [-0.2, 0.5]])
    kl = L.kl_gaussian(mu1, S1, mu0, S0)  # D_KL(N1 || N0)
    inv0 = np.linalg.inv(S0)
    d = mu0 - mu1
    closed = 0.5 * (np.log(np.linalg.det(S0) / np.linalg.det(S1)) - 2 + np.trace(inv0 @ S1) + d @ inv0 @ d)
    assert kl == pytest.approx(closed, rel=1e-12)
    # Monte Carlo: E_{x ~ N1}[log N1(x) − log N0(x)]
    x = RNG.multivariate_normal(mu1, S1, size=400_000)

    def logpdf(x: np.ndarray, mu: np.ndarray, S: np.ndarray) -> np.ndarray:
        r = x - mu
        return -0.5 * (np.einsum("ni,ij,nj->n", r, np.linalg.inv(S), r) + np.log(np.linalg.det(2 * np.pi * S)))

    mc = float(np.mean(logpdf(x, mu1, S1) - logpdf(x, mu0, S0)))
    assert mc == pytest.approx(kl, abs=0.01)
    assert L.kl_gaussian(mu0, S0, mu0, S0) == pytest.approx(0.0, abs=1e-12)


def test_information_gain_eq_16() -> None:
    """Σ over t of D_KL(N_D' ‖ N_D) of the joint [s; x(t)]: 0 for no new data, larger for a demonstration
    unlike the others than for one like them."""
    N, T, k, d = 10, 4, 3, 2
    S = RNG.normal(size=(N, k)) * 0.05
    X = RNG.normal(size=(N, T, d)) * 0.01
    like = (S[:1] + 1e-3, X[:1] + 1e-3)
    unlike = (S[:1] + 0.5, X[:1] + 0.5)
    i_like = L.information_gain(S, X, *like)
    i_unlike = L.information_gain(S, X, *unlike)
    assert 0.0 < i_like < i_unlike
    assert L.information_gain(S, X, S[:0], X[:0]) == 0.0
    # by hand: one time step, the joint Gaussians of D and D' (ML covariance + floor), their KL
    mu_d, cov_d = L.joint_gaussian(S, X)
    S2, X2 = np.vstack([S, unlike[0]]), np.concatenate([X, unlike[1]])
    mu_n, cov_n = L.joint_gaussian(S2, X2)
    by_hand = sum(L.kl_gaussian(mu_n[t], cov_n[t], mu_d[t], cov_d[t]) for t in range(T))
    assert i_unlike == pytest.approx(by_hand, rel=1e-12)
    Z = np.concatenate([np.broadcast_to(S[:, None, :], (N, T, k)), X], axis=2)
    np.testing.assert_allclose(mu_d, Z.mean(axis=0))
    np.testing.assert_allclose(cov_d[0], np.cov(Z[:, 0].T, bias=True) + L.SIGMA_FLOOR * np.eye(k + d), atol=1e-15)


def test_resampling_a_demonstration_to_T_steps() -> None:
    t = np.array([0.0, 0.5, 2.0])
    x = np.array([[0.0, 1.0], [1.0, 1.0], [4.0, -2.0]])
    out = L.resample(t, x, 5)  # at 0, 0.5, 1, 1.5, 2
    np.testing.assert_allclose(out, [[0, 1], [1, 1], [2, 0], [3, -1], [4, -2]])
    with pytest.raises(ParameterError):
        L.resample(t[:1], x[:1], 5)


def test_pose_features_are_the_position_and_the_world_rotation_vector_from_rest() -> None:
    R_rest = exp_so3([np.pi, 0.0, 0.0])
    R = exp_so3([0.0, 0.0, 0.3]) @ R_rest
    f = L.pose_features(np.array([0.1, 0.2, 0.3]), R, R_rest)
    np.testing.assert_allclose(f, [0.1, 0.2, 0.3, 0.0, 0.0, 0.3], atol=1e-12)


def _pumped(tank: bool) -> tuple[float, float, float]:
    """A 1-D mass on the learned spring and damper, its stiffness switched between 100 and 900 N/m
    in step with the motion (stiff at the turning points, soft at the crossings): parametric pumping.
    Returns (start energy, end energy, the most the mass + spring ever held) over 3 s."""
    m, b, dt = 0.5, 0.5, 1e-4
    x, v, k, E = 0.05, 0.0, 100.0, 0.0
    e_prev = x
    start = 0.5 * k * x * x
    peak = start
    for _ in range(30_000):
        k_des = 900.0 if abs(v) < 0.3 * np.sqrt(900.0 / m) * 0.05 else 100.0
        if tank:
            K, E = stiffness_tank(np.array([[k]]), np.array([[k_des]]), [x], [e_prev], np.array([[b]]), dt, E, 1.0)
            k = float(K[0, 0])
        else:
            k = k_des
        e_prev = x
        a = (-k * x - b * v) / m
        v += a * dt
        x += v * dt
        peak = max(peak, 0.5 * m * v * v + 0.5 * k * x * x)
    return start, 0.5 * m * v * v + 0.5 * k * x * x, peak


def test_a_varying_stiffness_through_the_tank_injects_no_energy() -> None:
    start, end, peak = _pumped(tank=False)
    assert peak > 5 * start  # without the tank, switching the stiffness pumps the mass up
    start, end, peak = _pumped(tank=True)
    assert peak <= start * 1.001 and end < start  # with it, never more than it started with


def test_the_tank_by_hand() -> None:
    K0, K1 = np.diag([100.0, 100.0, 100.0]), np.diag([500.0, 100.0, 100.0])
    e = np.array([0.01, 0.0, 0.0])
    # the jump stores ½ · 400 · 0.01² = 0.02 J; the tank holds 0.005 J and the damper adds nothing
    K, E = stiffness_tank(K0, K1, e, e, np.eye(3), 1e-3, 0.005, 1.0)
    np.testing.assert_allclose(K, K0 + 0.25 * (K1 - K0))
    assert E == 0.0
    # the damper dissipated ≥ ‖Δe‖²_B/dt = 1 · 0.001² / 1e-3 = 0.001 J; with 0.03 J the whole jump is paid
    K, E = stiffness_tank(K0, K1, e, e - [0.001, 0, 0], np.eye(3), 1e-3, 0.03, 1.0)
    np.testing.assert_allclose(K, K1)
    assert E == pytest.approx(0.03 + 0.001 - 0.02)
    # softening gives the energy back to the tank (capped at E_max)
    K, E = stiffness_tank(K1, K0, e, e, np.eye(3), 1e-3, 0.0, 0.015)
    np.testing.assert_allclose(K, K0)
    assert E == pytest.approx(0.015)


def _table(N: int = 8, T: int = 20, spread: float = 0.0) -> tuple[L.LearnedTable, np.ndarray]:
    R_rest = exp_so3([np.pi, 0.0, 0.0])
    S = np.tile([0.5, 0.0, 0.05], (N, 1))
    u = np.linspace(0.0, 1.0, T)
    path = np.stack([0.3 + 0.2 * u, 0.1 * u, 0.4 - 0.3 * u, 0 * u, 0 * u, 0.2 * u], axis=1)
    X = path[None] + spread * RNG.normal(size=(N, T, 6))
    table = L.tabulate(S, X, np.full(N, 2.0), S[0], L.LearnedParams(T=T), 0.5, [0.01, 0.01, 0.01])
    return table, R_rest


def test_zero_cue_on_the_mean_path_at_its_speed_and_a_pull_toward_it_off_it() -> None:
    table, R_rest = _table()
    i = 7
    x_d = table.mean[i]
    R_d = exp_so3(x_d[3:]) @ R_rest
    np.testing.assert_allclose(L.impedance_cue(table, i, x_d[:3], R_d, table.v_d[i], R_rest), 0.0, atol=1e-9)
    # identical demonstrations: the floor variance, nearly the full stiffness K_p0 on every axis
    np.testing.assert_allclose(table.K_p[i], 500.0 * np.exp(-5e3 * L.SIGMA_FLOOR) * np.eye(3), rtol=1e-9)
    # 1 cm off in +x, at rest on the path's speed: pulled back in −x by K_p · 1 cm
    tau = L.impedance_cue(table, i, x_d[:3] + [0.01, 0, 0], R_d, table.v_d[i], R_rest)
    k = 500.0 * np.exp(-5e3 * L.SIGMA_FLOOR)
    np.testing.assert_allclose(tau[:3], [-k * 0.01, 0, 0], atol=1e-9)
    # turned 0.1 rad about +z from the path: a torque about −z, K_phi · 0.1
    tau = L.impedance_cue(table, i, x_d[:3], exp_so3([0, 0, 0.1]) @ R_d, table.v_d[i], R_rest)
    np.testing.assert_allclose(tau[3:], [0, 0, -5.0 * np.exp(-100.0 * L.SIGMA_FLOOR) * 0.1], atol=1e-9)
    # moving slower than the path: the damper pushes along it
    tau = L.impedance_cue(table, i, x_d[:3], R_d, np.zeros(6), R_rest)
    assert float(tau[:3] @ table.v_d[i, :3]) > 0


def test_the_table_is_stiff_where_the_demonstrations_agree_and_soft_where_they_vary() -> None:
    tight, _ = _table(spread=0.001)
    loose, _ = _table(spread=0.02)
    assert np.trace(tight.K_p[5]) > 2 * np.trace(loose.K_p[5])
    assert tight.duration_s == pytest.approx(2.0)
    np.testing.assert_allclose(tight.v_d[5, :3], np.array([0.2, 0.1, -0.3]) / 2.0, rtol=0.05)


def test_the_phase_advances_with_time_scaled_by_the_mean_duration_and_holds_at_the_end() -> None:
    assert L.phase_index(0.0, 2.0, 200) == 0
    assert L.phase_index(1.0, 2.0, 200) == 100  # round(99.5)
    assert L.phase_index(5.0, 2.0, 200) == 199
    with pytest.raises(ParameterError):
        L.LearnedParams(K_p0=-1.0)


def test_projection_onto_the_mean_path_is_nearest_and_never_goes_back() -> None:
    from control.learned import project_phase

    T = 101
    mean = np.stack([np.linspace(0.0, 1.0, T), np.zeros(T), np.zeros(T)], axis=1)  # 1 m along x
    assert project_phase(mean, [0.403, 0.05, 0.0], 0, T) == 40  # the nearest step
    assert project_phase(mean, [0.403, 0.0, 0.0], 60, 5) == 60  # behind: the phase holds
    assert project_phase(mean, [0.9, 0.0, 0.0], 10, 5) == 15  # ahead: at most the window
    i = 0
    for x in np.linspace(0.0, 0.5, 200):  # following the path
        i = project_phase(mean, [x, 0.0, 0.0], i, 5)
    assert i == 50
