"""Seed 004 §2: the speed-scaled DMP (eq. 2-10) against hand-integrated references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from control import ssdmp as D
from control.errors import ParameterError
from control.quatspline import quat_exp, quat_log
from control.rotations import quat_conjugate_batch, quat_multiply_batch


def _demo(n: int = 301, dur: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, dur, n)
    u = t / dur
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    P = np.stack([0.3 * mj, 0.1 * np.sin(np.pi * mj), 0.05 * mj], 1) + np.array([0.4, 0.0, 0.3])
    Q = quat_exp(np.stack([0.1 * mj, 0.4 * mj, 0.2 * mj], 1))
    return t, P, Q


def _direct(dmp: D.SSDMP, nu: float, t_eval: np.ndarray) -> np.ndarray:
    """Eq. 2, 3, 6 (positions) with a constant ν, integrated by scipy at tight tolerance."""
    prm = dmp.params
    c, h = D.basis(prm.n_basis, prm.alpha_s)

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        p, z, s = x[:3], x[3:6], x[6]
        psi = np.exp(-h * (s - c) ** 2)
        fp = (psi @ dmp.w_p) / psi.sum() * s
        dz = (prm.alpha_z * (prm.beta_z * (dmp.g_p - p) - z) + fp) / (nu * dmp.tau)
        return np.concatenate([z / (nu * dmp.tau), dz, [-prm.alpha_s * s / (nu * dmp.tau)]])

    x0 = np.concatenate([dmp.p0, np.zeros(3), [1.0]])
    sol = solve_ivp(f, (0.0, t_eval[-1]), x0, t_eval=t_eval, rtol=1e-10, atol=1e-12)
    return sol.y[:3].T


def test_the_dmp_reproduces_its_demonstration_and_reaches_the_goal() -> None:
    t, P, Q = _demo()
    dmp = D.fit([(t, P, Q)])
    r = D.rollout(dmp, len(t), n_sub=4)
    assert dmp.tau == pytest.approx(2.0)
    assert np.abs(r.p - P).max() < 5e-4  # m
    assert np.linalg.norm(r.p[-1] - P[-1]) < 5e-4
    np.testing.assert_allclose(r.s[[0, -1]], [1.0, dmp.params.s_min])


def test_the_rollout_matches_the_ode_integrated_by_scipy() -> None:
    t, P, Q = _demo(201)
    dmp = D.fit([(t, P, Q)])
    r = D.rollout(dmp, 201, n_sub=8)
    ref = _direct(dmp, 1.0, r.t)
    assert np.abs(r.p - ref).max() < 2e-4


def test_a_constant_nu_of_two_runs_the_same_path_in_twice_the_time() -> None:
    t, P, Q = _demo(201)
    dmp = D.fit([(t, P, Q)])
    r = D.rollout(dmp, 201, n_sub=8)
    slow = _direct(dmp, 2.0, 2.0 * r.t)  # eq. 2-6 with ν = 2 at twice the nominal times
    assert np.abs(slow - _direct(dmp, 1.0, r.t)).max() < 1e-6
    assert np.abs(slow - r.p).max() < 2e-4


def test_the_quaternion_dmp_stays_unit_and_reaches_the_goal_orientation() -> None:
    t, P, Q = _demo()
    dmp = D.fit([(t, P, Q)])
    r = D.rollout(dmp, len(t), n_sub=4)
    np.testing.assert_allclose(np.linalg.norm(r.q, axis=1), 1.0, atol=1e-12)
    err = 2.0 * quat_log(quat_multiply_batch(Q[-1:], quat_conjugate_batch(r.q[-1:])))
    assert np.linalg.norm(err) < 2e-3  # rad
    dots = np.abs(np.einsum("ti,ti->t", r.q, Q))
    assert np.arccos(np.clip(dots, -1, 1)).max() * 2 < 5e-3


def test_the_compiled_rollout_matches_the_reference() -> None:
    t, P, Q = _demo(101, 1.5)
    dmp = D.fit([(t, P, Q)])
    a, b = D.rollout(dmp, 101, 3), D.rollout_compiled(dmp, 101, 3)
    for name in ("p", "dp", "ddp", "q", "omega", "s", "t"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-12)


def test_fit_from_two_demonstrations_is_their_mean_path() -> None:
    t, P, Q = _demo()
    off = np.array([0.0, 0.01, 0.0])
    dmp = D.fit([(t, P + off, Q), (t, P - off, Q)])
    r = D.rollout(dmp, len(t), n_sub=4)
    assert np.abs(r.p - P).max() < 5e-4


def test_nu_is_learned_by_regression_and_one_without_weights() -> None:
    prm = D.DMPParams()
    s = D.phase(np.linspace(0, 1, 400), 1.0, prm.alpha_s)
    nu = 1.0 + 0.8 * np.sin(np.pi * np.linspace(0, 1, 400)) ** 2
    v = D.fit_nu(prm, s, nu)
    t, P, Q = _demo()
    dmp = D.fit([(t, P, Q)])
    np.testing.assert_allclose(D.nu_of(dmp, s), 1.0)
    assert np.abs(D.nu_of(dmp.with_nu(v), s) - nu).max() < 0.02


def test_bad_demonstrations_are_refused() -> None:
    with pytest.raises(ParameterError):
        D.fit([])
    t, P, Q = _demo()
    with pytest.raises(ParameterError, match="increase"):
        D.fit([(t[::-1], P, Q)])
    with pytest.raises(ParameterError):
        D.fit([(t[:3], P[:3], Q[:3])])


def test_at_nu_one_the_dmp_agrees_with_movement_primitives() -> None:
    """A second check (the issue's): dfki-ric's ``movement_primitives`` CartesianDMP, fitted to the
    same demonstration with as many basis functions, reproduces it as ours does at ν ≡ 1 (its
    explicit Euler steps of 10 ms leave it within 3 mm of the demonstration, ours within 0.2 mm)."""
    mp_dmp = pytest.importorskip("movement_primitives.dmp")
    t, P, Q = _demo(201)
    ours = D.rollout(D.fit([(t, P, Q)]), len(t), n_sub=4)
    theirs = mp_dmp.CartesianDMP(execution_time=float(t[-1]), dt=float(t[1] - t[0]), n_weights_per_dim=40)
    theirs.imitate(t, np.hstack([P, Q]))  # positions and quaternions (w, x, y, z), as ours
    theirs.configure(start_y=np.hstack([P[0], Q[0]]), goal_y=np.hstack([P[-1], Q[-1]]))
    _, Y = theirs.open_loop()
    assert Y.shape == (len(t), 7)
    assert np.abs(Y[:, :3] - P).max() < 3e-3 and np.abs(ours.p - P).max() < 2e-4  # each reproduces the demo
    assert np.abs(ours.p - Y[:, :3]).max() < 3e-3  # m: and they agree
    angle = 2.0 * np.arccos(np.clip(np.abs(np.sum(ours.q * Y[:, 3:], axis=1)), 0.0, 1.0))
    assert angle.max() < 2e-3  # rad
    np.testing.assert_allclose(ours.p[-1], Y[-1, :3], atol=1e-3)  # both reach the goal
