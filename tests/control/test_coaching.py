"""Seed 004 §3: the path frame, the gains, speed and path adaptation, coaching (eq. 19-30)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import coaching as C
from control.errors import ParameterError
from control.lazy import kernels
from control.quatspline import quat_exp
from control.rotations import exp_so3


def _helix(r: float = 0.1, c: float = 0.05, n: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    th = np.linspace(0.0, 4.0, n)
    dp = np.stack([-r * np.sin(th), r * np.cos(th), c * np.ones(n)], 1)
    ddp = np.stack([-r * np.cos(th), -r * np.sin(th), np.zeros(n)], 1)
    return th, dp, ddp


def test_the_frenet_frame_of_a_helix_is_its_closed_form() -> None:
    r, c = 0.1, 0.05
    th, dp, ddp = _helix(r, c)
    R = C.frenet_frames(dp, ddp)
    L = math.hypot(r, c)
    t = np.stack([-r * np.sin(th), r * np.cos(th), np.full_like(th, c)], 1) / L
    n = np.stack([-np.cos(th), -np.sin(th), np.zeros_like(th)], 1)
    b = np.stack([c * np.sin(th), -c * np.cos(th), np.full_like(th, r)], 1) / L
    np.testing.assert_allclose(R[:, :, 0], t, atol=1e-12)
    np.testing.assert_allclose(R[:, :, 1], n, atol=1e-12)
    np.testing.assert_allclose(R[:, :, 2], b, atol=1e-12)


def test_the_frame_is_held_on_a_straight_segment_and_at_rest() -> None:
    _, dp, ddp = _helix()
    dp, ddp = dp.copy(), ddp.copy()
    ddp[100:150] = 0.0  # straight: ṗ × p̈ = 0
    dp[:10] = 0.0  # at rest at the start: the first valid frame ahead
    R = C.frenet_frames(dp, ddp)
    np.testing.assert_allclose(R[100:150], np.broadcast_to(R[99], (50, 3, 3)))
    np.testing.assert_allclose(R[:10], np.broadcast_to(R[10], (10, 3, 3)))
    line = C.frenet_frames(np.tile([0.1, 0.0, 0.0], (5, 1)), np.zeros((5, 3)))
    np.testing.assert_allclose(line[:, :, 0], np.tile([1.0, 0.0, 0.0], (5, 1)))
    for Rk in line:
        np.testing.assert_allclose(Rk.T @ Rk, np.eye(3), atol=1e-12)


def test_eq_24_gains_on_a_hand_worked_covariance() -> None:
    R = exp_so3([0.3, -0.2, 0.5])[None]
    Sigma = R @ np.diag([1e-5, 4e-5, 9e-6]) @ R.transpose(0, 2, 1)
    var = C.path_variances(R, Sigma)
    np.testing.assert_allclose(var, [[4e-5, 9e-6]], rtol=1e-12)
    k = C.across_stiffness(var, 1e-3, 5e-7, 1.0)
    np.testing.assert_allclose(k, [[1e-3 / 4.05e-5, 1e-3 / 9.5e-6]])  # 24.69 and 105.26 N/m
    K = C.path_stiffness(R, np.concatenate([[50.0], k[0]]))[0]
    np.testing.assert_allclose(R[0].T @ K @ R[0], np.diag([50.0, 1e-3 / 4.05e-5, 1e-3 / 9.5e-6]), atol=1e-9)
    D = C.path_damping(R, np.array([50.0, 100.0, 400.0]), 0.5)[0]
    np.testing.assert_allclose(R[0].T @ D @ R[0], np.diag([10.0, 2 * math.sqrt(50), 2 * math.sqrt(200)]), atol=1e-9)


def test_the_projector_frame_gives_eq_24_where_n_and_b_are_eigenvectors() -> None:
    _, dp, ddp = _helix()
    R = C.frenet_frames(dp, ddp)
    lam = np.stack([np.full(len(R), 2e-5), np.linspace(1e-6, 5e-5, len(R)), np.full(len(R), 1e-5)], 1)
    Sigma = np.einsum("tij,tj,tkj->tik", R, lam, R)
    Rp, var = C.projector_frames(R, Sigma)
    k_f = C.across_stiffness(C.path_variances(R, Sigma), 1e-3, 5e-7, 1.0)
    k_p = C.across_stiffness(var, 1e-3, 5e-7, 1.0)
    K_f = C.path_stiffness(R, np.concatenate([np.full((len(R), 1), 50.0), k_f], 1))
    K_p = C.path_stiffness(Rp, np.concatenate([np.full((len(R), 1), 50.0), k_p], 1))
    np.testing.assert_allclose(K_p, K_f, rtol=1e-9, atol=1e-9)
    # a correlated Σ across the path: eq. 24 ignores Σ_yz, the projector does not
    S2 = Sigma.copy()
    nb = np.einsum("ti,tj->tij", R[:, :, 1], R[:, :, 2])
    S2[:] += 1.5e-5 * (nb + np.swapaxes(nb, 1, 2))
    Rp2, var2 = C.projector_frames(R, S2)
    A = np.einsum("tji,tjk,tkl->til", Rp2, S2, Rp2)
    np.testing.assert_allclose(A[:, 1, 2], 0.0, atol=1e-15)


def test_rho_runs_from_rho_min_to_one() -> None:
    r = C.rho([0.0, 0.07, 10.0], v0=0.07, rho_min=0.05, gamma3=0.01)
    assert r[0] == pytest.approx(0.05, abs=1e-5)
    assert r[1] == pytest.approx(0.525)
    assert r[2] == pytest.approx(1.0)


def test_eq_27_speeds_up_when_the_handle_leads_and_slows_when_it_lags() -> None:
    t = np.array([1.0, 0.0, 0.0])
    lead = C.tangential_error(t, [0.0, 0, 0], [0.01, 0.0, 0.0])
    lag = C.tangential_error(t, [0.0, 0, 0], [-0.01, 0.02, 0.0])
    assert lead == pytest.approx(-0.01) and lag == pytest.approx(0.01)
    assert C.speed_step(0.0, lead, 100.0, 1e-3, 0.2, 5.0) < 0.0  # ν < 1: faster
    assert C.speed_step(0.0, lag, 100.0, 1e-3, 0.2, 5.0) > 0.0
    assert C.speed_step(math.log(5.0), 1.0, 100.0, 1.0, 0.2, 5.0) == pytest.approx(math.log(5.0))
    np.testing.assert_allclose(C.update_nu([1.0, 2.0], [3.0, 1.0], 0.5), [2.0, 1.5])


def test_eq_19_22_converge_to_a_repeated_demonstration() -> None:
    T = 50
    p_l = np.zeros((T, 3))
    p_m = np.tile([0.01, -0.02, 0.005], (T, 1))
    S = C.initial_covariance(T, 1e-5)
    q_l = np.tile([1.0, 0, 0, 0], (T, 1))
    q_m = np.tile(quat_exp(np.array([[0.0, 0.1, 0.0]]))[0], (T, 1))
    Sq = C.initial_covariance(T, 1e-3)
    for _ in range(40):
        p_l, S = C.update_path(p_l, S, p_m, 0.4)
        q_l, Sq = C.update_orientation(q_l, Sq, q_m, 0.4)
    np.testing.assert_allclose(p_l, p_m, atol=1e-9)
    assert np.abs(S).max() < 1e-12 and np.abs(Sq).max() < 1e-10
    np.testing.assert_allclose(np.abs(np.einsum("ti,ti->t", q_l, q_m)), 1.0, atol=1e-12)
    # one step by hand: ζ = 1 copies the measurement and zeroes Σ; ζ = 0 changes nothing
    p1, S1 = C.update_path(np.zeros((1, 3)), np.eye(3)[None] * 2.0, np.ones((1, 3)), 1.0)
    np.testing.assert_allclose(p1, 1.0) and np.testing.assert_allclose(S1, 0.0)
    p0, S0 = C.update_path(np.zeros((1, 3)), np.eye(3)[None] * 2.0, np.ones((1, 3)), 0.25)
    np.testing.assert_allclose(p0, 0.25)
    np.testing.assert_allclose(S0[0], 0.75 * (2.0 * np.eye(3) + 0.25 * np.ones((3, 3))))


def test_eq_30_thresholds() -> None:
    z = C.zeta_of_error([0.0, 0.019, 0.02, 0.03, 0.04, 0.1], 0.4, 0.8, 0.02)
    np.testing.assert_allclose(z, [0.4, 0.4, 0.4, 0.6, 0.8, 0.8])


def test_a_varying_stiffness_through_the_tank_injects_no_energy() -> None:
    """A 1-D handle on the path's spring whose stiffness jumps up and down with ρ: the energy of
    handle and spring never exceeds what it started with plus the tank's content."""
    m, dt, tank = 0.5, 1e-3, 0.5
    p, v = 0.03, 0.0  # 3 cm off the reference, at rest
    K_prev, e_prev, E = np.zeros((6, 6)), np.zeros(6), tank
    E0 = tank
    I3 = np.eye(3)
    peak = 0.0
    for k in range(4000):
        k_now = 2000.0 if (k // 200) % 2 else 20.0  # ρ switching
        K6 = np.zeros((6, 6))
        K6[:3, :3] = k_now * I3
        B6 = np.zeros((6, 6))
        B6[:3, :3] = 0.05 * 2 * math.sqrt(m * k_now) * I3  # lightly damped
        tau, K_prev, e_prev, E = kernels().tank_cue(
            np.zeros(3), np.eye(3), np.zeros(6), K6, B6, 1.0, K_prev, e_prev, E, tank,
            np.array([p, 0, 0]), np.eye(3), np.array([v, 0, 0, 0, 0, 0]), dt,
        )  # fmt: skip
        v += tau[0] / m * dt
        p += v * dt
        energy = 0.5 * m * v * v + 0.5 * K_prev[0, 0] * p * p
        peak = max(peak, energy)
    assert peak <= E0 + 1e-3  # without the tank: ½·2000·0.03² = 0.9 J at the first jump
    assert K_prev[0, 0] > 0.0


def test_params_are_checked() -> None:
    assert C.CoachingParams(k_init=5000.0).s0 == 0.0  # above k_o/ε: Σ_1 = 0, the largest stiffness
    with pytest.raises(ParameterError, match="zeta"):
        C.CoachingParams(zeta_min=0.9, zeta_max=0.5)
    prm = C.CoachingParams()
    assert prm.k_o / (prm.s0 + prm.eps) == pytest.approx(prm.k_init)
    assert prm.k_q_o / (prm.s0_q + C.EPS_Q_RAD2) == pytest.approx(prm.k_q_init)


def test_a_cycle_changes_the_path_only_where_it_was_coached() -> None:
    t = np.linspace(0.0, 2.0, 201)
    u = t / 2.0
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    P = np.stack([0.4 * mj, 0.05 * np.sin(np.pi * mj), 0.0 * mj], 1) + np.array([0.3, 0.0, 0.3])
    Q = np.tile([0.0, 0.0, 1.0, 0.0], (len(t), 1))
    prm = C.CoachingParams()
    tab = C.first_table([(t, P, Q)], prm, T=400)
    zone = (tab.t > 0.8) & (tab.t < 1.2)
    bump = np.where(zone, 0.03 * np.sin(np.pi * (tab.t - 0.8) / 0.4), 0.0)
    p_m = tab.p + bump[:, None] * np.array([0.0, 0.0, 1.0])
    zeta = np.where(zone, 0.8, 0.4)
    cyc = C.Cycle(t=tab.t, p_m=p_m, q_m=tab.q, nu=np.ones(len(tab.t)), zeta=zeta)
    new = C.learn_cycle(tab, cyc)
    d = new.p - tab.p
    inside = (tab.t > 0.9) & (tab.t < 1.1)
    np.testing.assert_allclose(d[inside, 2], 0.8 * bump[inside], atol=2e-3)
    outside = (tab.t < 0.6) | (tab.t > 1.4)
    assert np.abs(d[outside]).max() < 3e-3
    # more variance along the change (less stiff where coached), less across it (eq. 20's 1 − ζ)
    assert (new.var[inside].max(axis=1) > 5 * tab.var[inside].max(axis=1)).all()


def _phase_loop(T_d: float, lam: float = 2000.0, v: float = 0.1, seconds: float = 3.0) -> np.ndarray:
    """A straight path run at ``v`` nominal (m/s) and a handle that moves at 1.5 v: ν over time."""
    dt, t_ref, ln_nu, x_h = 1e-3, 0.0, 0.0, 0.0
    out = []
    for _ in range(int(seconds / dt)):
        nu = math.exp(ln_nu)
        e = v * t_ref - x_h  # tᵀ(p_l − p_m) on a line
        de = v / nu - 1.5 * v
        ln_nu = C.speed_step(ln_nu, e, lam, dt, 0.2, 5.0, T_d, de)
        t_ref += dt / math.exp(ln_nu)
        x_h += 1.5 * v * dt
        out.append(math.exp(ln_nu))
    return np.array(out)


def test_eq_27_alone_oscillates_and_its_damped_form_settles_at_the_operators_speed() -> None:
    raw = _phase_loop(0.0)
    damped = _phase_loop(2.0 / math.sqrt(2000.0 * 0.1))
    late = slice(2000, None)
    assert raw[late].max() - raw[late].min() > 0.2  # still swinging after 2 s
    np.testing.assert_allclose(damped[late], 1.0 / 1.5, rtol=0.01)  # ν = v/v_h: the operator's speed
    assert damped.min() > 0.6  # no undershoot past the bound (critically damped)


@pytest.mark.parametrize(
    ("speed_gains", "coaching", "advance"),
    [(False, False, True), (True, False, True), (False, True, False), (False, True, True)],
)
def test_the_compiled_cycle_tick_matches_the_reference(speed_gains: bool, coaching: bool, advance: bool) -> None:
    from control.coaching_kernel import cycle_tick as compiled

    t = np.linspace(0.0, 2.0, 201)
    u_ = t / 2.0
    mj = 10 * u_**3 - 15 * u_**4 + 6 * u_**5
    P = np.stack([0.4 * mj, 0.05 * np.sin(np.pi * mj), 0.02 * mj], 1) + np.array([0.3, 0.0, 0.3])
    Q = quat_exp(np.stack([0.0 * mj, 0.2 * mj, 0.1 * mj], 1))
    prm = C.CoachingParams()
    tab = C.first_table([(t, P, Q)], prm, T=300)
    packed = C.pack(prm, 0.5, 0.005)
    rng = np.random.default_rng(3)
    for k in range(60):
        tp = float(rng.uniform(0.0, 2.2)) if k else 0.0  # also past the end and at the start
        A = rng.normal(size=(6, 6))
        args = (
            tp, float(rng.normal(scale=0.5)), packed, speed_gains, coaching, advance, float(rng.uniform(0, 1)),
            (k % 3 != 0) * (A @ A.T * 30.0), rng.normal(scale=0.01, size=6), float(rng.uniform(0, 0.5)), 0.5,
            tab.p[min(len(tab.p) - 1, int(tp / 2.2 * 300))] + rng.normal(scale=0.03 if k % 2 else 1e-9, size=3),
            exp_so3(rng.normal(scale=0.3, size=3)) @ tab.R_ref[0], rng.normal(size=6), 1e-3,
        )  # fmt: skip
        ref = C.cycle_tick(tab, *args)
        got = compiled(
            tab.p, tab.dp, tab.nu_l, tab.frame, tab.var, tab.var_q, tab.R_ref, tab.omega, tab.duration, *args
        )
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("first_steps", [0.5, 2.0, 5.0])
def test_a_cycle_whose_first_sample_comes_late_moves_the_whole_path_evenly(first_steps: float) -> None:
    """A cycle starts at t' = 0: its first sample's values hold back to it (a ζ = 0 before it
    was a step the refitted DMP had to jump, bending the path the wrong way at its start)."""
    t = np.linspace(0.0, 1.0, 101)
    u = t.copy()
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    P = np.stack([0.3 * mj, 0.05 * np.sin(np.pi * mj), 0.0 * mj], 1) + np.array([0.3, 0.0, 0.3])
    Q = np.tile([0.0, 0.0, 1.0, 0.0], (len(t), 1))
    tab = C.first_table([(t, P, Q)], C.CoachingParams(), T=400)
    step = tab.t[1] - tab.t[0]
    ts = np.linspace(first_steps * step, tab.duration, 800)
    p_m = np.stack([np.interp(ts, tab.t, tab.p[:, j]) for j in range(3)], 1) + [0.0, 0.0, 0.01]
    cyc = C.Cycle(t=ts, p_m=p_m, q_m=np.tile(tab.q[0], (len(ts), 1)), nu=np.ones(len(ts)), zeta=np.full(len(ts), 0.4))
    new = C.learn_cycle(tab, cyc)
    np.testing.assert_allclose(new.p[:, 2] - tab.p[:, 2], 0.004, atol=3e-4)


def test_the_psd_clip_keeps_definite_matrices_and_clips_the_others() -> None:
    from control.coaching import _clip_psd

    rng = np.random.default_rng(21)
    A = rng.normal(size=(300, 3, 3))
    sm = A @ np.swapaxes(A, 1, 2)  # positive (semi)definite
    sm[::3] -= 2.0 * np.eye(3)  # a third indefinite or negative
    sm[1::7] = np.outer([1.0, 2.0, 0.0], [1.0, 2.0, 0.0])  # singular: semidefinite, not definite
    lam, V = np.linalg.eigh(sm)
    want = np.einsum("tij,tj,tkj->tik", V, np.maximum(lam, 0.0), V)
    got = _clip_psd(sm)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.linalg.eigvalsh(got).min() > -1e-12
    definite = np.linalg.eigvalsh(sm).min(axis=1) > 1e-9
    assert definite.sum() > 100 and np.array_equal(got[definite], sm[definite])  # kept as they are
