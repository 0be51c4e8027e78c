"""Tests of the integral cue, the soft spring and PSPM (seed 000, eq. 14-17; Lee & Huang 2010)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.errors import ParameterError, ShapeError
from control.master import MasterParams, MasterState, saturate_wrench, step
from control.pspm import (
    ChannelParams,
    MasterSimParams,
    PspmParams,
    PspmSimResult,
    PspmState,
    _van_loan,
    human_command,
    integral_cue,
    pspm_update,
    render_force,
    set_position,
    simulate_pspm,
    spring_energy,
)

DT = 1e-3
P1 = PspmParams(K_M_N_per_m=(100.0,), B_M_Ns_per_m=(5.0,))
SIM = MasterSimParams.from_master(MasterParams())
PSI_MAX = 0.3  # 30 N / 100 N/m: the set position of a saturated cue
OMEGA_N = math.sqrt(100.0 / 0.5)  # the 0.5 kg handle on the 100 N/m soft spring, rad/s
TOL_J = 1e-9


def _state(psi: list[float], E: float, y_prev: list[float]) -> PspmState:
    return PspmState(psi=np.array(psi), E=E, y_prev=np.array(y_prev))


# --- parameters -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"K_M_N_per_m": (0.0, 1.0, 1.0)},
        {"K_M_N_per_m": (math.nan, 1.0, 1.0)},
        {"K_M_N_per_m": ()},
        {"K_M_N_per_m": (1.0, 1.0)},  # length differs from B_M
        {"B_M_Ns_per_m": (-1.0, 1.0, 1.0)},
        {"E_max_J": -1.0},
        {"E_max_J": math.inf},
        {"E_init_J": 6.0},  # > E_max
        {"max_jump_J": 0.0},
        {"max_jump_J": math.nan},
        {"harvest": "trapezoid"},
    ],
)
def test_params_are_validated(kwargs: dict[str, object]) -> None:
    with pytest.raises(ParameterError):
        PspmParams(**kwargs)  # type: ignore[arg-type]


def test_params_messages_list_choices_and_axes() -> None:
    with pytest.raises(ParameterError, match="position"):
        PspmParams(harvest="trapezoid")  # type: ignore[arg-type]
    p = PspmParams(K_M_N_per_m=(1, 2, 3, 4), B_M_Ns_per_m=(0, 0, 0, 0))  # type: ignore[arg-type]
    assert p.n_axes == 4 and p.K_M_N_per_m == (1.0, 2.0, 3.0, 4.0)


def test_update_checks_shapes_dt_and_finiteness() -> None:
    s = PspmState.initial(P1)
    with pytest.raises(ShapeError):
        pspm_update(P1, s, np.zeros(3), np.zeros(1), np.zeros(1), DT)
    with pytest.raises(ShapeError):
        pspm_update(PspmParams(), s, np.zeros(3), np.zeros(3), np.zeros(3), DT)
    for bad_dt in (0.0, -1e-3, math.nan):
        with pytest.raises(ParameterError):
            pspm_update(P1, s, np.zeros(1), np.zeros(1), np.zeros(1), bad_dt)
    with pytest.raises(ParameterError):
        pspm_update(P1, s, np.zeros(1), np.array([math.nan]), np.zeros(1), DT)
    with pytest.raises(ParameterError):
        PspmState(psi=np.zeros(1), E=-1.0, y_prev=np.zeros(1))
    with pytest.raises(ShapeError):
        PspmState(psi=np.zeros(2), E=0.0, y_prev=np.zeros(1))


# --- eq. 15 / 17: set position and rendering ----------------------------------------------------


def test_set_position_and_render_force_are_eq_15() -> None:
    p = PspmParams(K_M_N_per_m=(100.0, 200.0, 50.0), B_M_Ns_per_m=(5.0, 1.0, 0.0))
    f = np.array([10.0, -20.0, 5.0])
    y = np.array([0.01, 0.02, -0.03])
    v = np.array([0.1, -0.2, 0.3])
    psi = set_position(p, f)
    np.testing.assert_allclose(psi, [0.1, -0.1, 0.1])
    # eq. 15: τ = −B ẏ − K y + f, the same as eq. 17 with ψ = K⁻¹ f
    np.testing.assert_allclose(render_force(p, psi, y, v), -p._B * v - p._K * y + f, atol=1e-14)
    np.testing.assert_allclose(render_force(p, psi, y, v), [10 - 1 - 0.5, -20 - 4 + 0.2, 5 + 1.5], atol=1e-14)
    assert spring_energy(p, psi, y) == pytest.approx(0.5 * (100 * 0.09**2 + 200 * 0.12**2 + 50 * 0.13**2))


# --- PSPM update: hand-worked values -------------------------------------------------------------


def test_full_tank_renders_the_desired_set_position() -> None:
    s = PspmState.initial(P1)  # E = 5 J, ψ̄ = 0, y = 0
    s2, f = pspm_update(P1, s, np.array([0.2]), np.zeros(1), np.zeros(1), DT)
    np.testing.assert_array_equal(s2.psi, [0.2])
    np.testing.assert_allclose(f, [20.0])
    assert s2.E == pytest.approx(5.0 - 0.5 * 100 * 0.2**2)  # 5 − 2 J


def test_low_tank_scales_the_stretch() -> None:
    # ½·100·0.2² = 2 J wanted, 0.5 J available: s = √(0.5/2) = 0.5 → ψ̄ = 0.1, tank emptied.
    s2, f = pspm_update(P1, _state([0.0], 0.5, [0.0]), np.array([0.2]), np.zeros(1), np.zeros(1), DT)
    np.testing.assert_allclose(s2.psi, [0.1])
    np.testing.assert_allclose(f, [10.0])
    assert s2.E == pytest.approx(0.0, abs=1e-15)
    # The damping harvest: y moved 1 cm in 1 ms with B = 5 → D = 5·1e-4/1e-3 = 0.5 J extra.
    s3, _ = pspm_update(P1, _state([0.0], 0.5, [-0.01]), np.array([0.2]), np.zeros(1), np.zeros(1), DT)
    np.testing.assert_allclose(s3.psi, [0.2 * math.sqrt(1.0 / 2.0)])
    # harvest="velocity": D = dt ẏ B ẏ = 1e-3 · 5 · 10² = 0.5 J as well
    pv = PspmParams(K_M_N_per_m=(100.0,), B_M_Ns_per_m=(5.0,), harvest="velocity")
    s4, _ = pspm_update(pv, _state([0.0], 0.5, [0.0]), np.array([0.2]), np.zeros(1), np.array([10.0]), DT)
    np.testing.assert_allclose(s4.psi, s3.psi)


def test_a_held_set_position_costs_nothing() -> None:
    rng = np.random.default_rng(0)
    p = PspmParams()
    s = _state([0.05, -0.1, 0.02], 0.0, [0.0, 0.0, 0.0])
    for _ in range(50):
        y = rng.uniform(-0.2, 0.2, 3)
        s2, f = pspm_update(p, s, s.psi, y, rng.normal(size=3), DT)
        np.testing.assert_array_equal(s2.psi, s.psi)
        np.testing.assert_allclose(f, p._K * (s.psi - y))
        assert s2.E >= 0.0
        s = s2


def test_non_finite_desired_is_ignored() -> None:
    s = _state([0.05], 1.0, [0.0])
    s2, _ = pspm_update(P1, s, np.array([math.nan]), np.zeros(1), np.zeros(1), DT)
    np.testing.assert_array_equal(s2.psi, [0.05])


def test_releasing_spring_energy_refills_the_tank_up_to_the_cap() -> None:
    # ψ̄ = 0.2 at y = 0 stores 2 J; moving ψ̄ to y gives them back.
    s2, f = pspm_update(P1, _state([0.2], 1.0, [0.0]), np.zeros(1), np.zeros(1), np.zeros(1), DT)
    np.testing.assert_array_equal(s2.psi, [0.0])
    assert s2.E == pytest.approx(3.0)
    s3, _ = pspm_update(P1, _state([0.2], 4.0, [0.0]), np.zeros(1), np.zeros(1), np.zeros(1), DT)
    assert s3.E == P1.E_max_J  # 6 J capped at 5


def test_max_jump_limits_one_update() -> None:
    p = PspmParams(K_M_N_per_m=(100.0,), B_M_Ns_per_m=(5.0,), max_jump_J=0.5)
    s2, _ = pspm_update(p, PspmState.initial(p), np.array([0.2]), np.zeros(1), np.zeros(1), DT)
    np.testing.assert_allclose(s2.psi, [0.1])  # as with a 0.5 J tank
    assert s2.E == pytest.approx(4.5)


def test_modulation_keeps_the_force_direction_and_is_the_closest_feasible_point() -> None:
    rng = np.random.default_rng(1)
    p = PspmParams(K_M_N_per_m=(100.0, 400.0, 25.0), B_M_Ns_per_m=(5.0, 5.0, 5.0))
    K = p._K
    for _ in range(200):
        psi_prev, y, psi_d = rng.uniform(-0.3, 0.3, (3, 3))
        E = rng.uniform(0.0, 1.0)
        s2, f = pspm_update(p, _state(psi_prev.tolist(), E, y.tolist()), psi_d, y, np.zeros(3), DT)
        # spring force = s · desired spring force, s ∈ [0, 1]
        f_des = K * (psi_d - y)
        scale = float(f @ f_des) / float(f_des @ f_des)
        assert -1e-12 <= scale <= 1.0 + 1e-12
        np.testing.assert_allclose(f, scale * f_des, atol=1e-10)
        # feasible: the jump is within the tank
        dP = spring_energy(p, s2.psi, y) - spring_energy(p, psi_prev, y)
        assert dP <= E + 1e-12
        # closest in the K-metric: no random feasible point is closer to ψ_d
        r2 = float((y - psi_prev) @ (K * (y - psi_prev))) + 2.0 * E
        cand = y + rng.normal(size=(500, 3)) / np.sqrt(K) * math.sqrt(r2) * rng.uniform(0, 1, (500, 1))
        feasible = np.einsum("ij,j,ij->i", cand - y, K, cand - y) <= r2
        d_best = float((s2.psi - psi_d) @ (K * (s2.psi - psi_d)))
        d_cand = np.einsum("ij,j,ij->i", cand - psi_d, K, cand - psi_d)[feasible]
        assert (d_cand >= d_best - 1e-12).all()


def test_set_position_never_moves_away_from_a_constant_target() -> None:
    rng = np.random.default_rng(2)
    p = PspmParams(K_M_N_per_m=(100.0, 300.0, 50.0), B_M_Ns_per_m=(5.0, 5.0, 5.0), E_init_J=0.05)
    psi_d = np.array([0.2, -0.1, 0.15])
    s = PspmState.initial(p)
    dist = math.inf
    for _ in range(300):
        y = s.y_prev + rng.normal(scale=0.003, size=3)
        s, _ = pspm_update(p, s, psi_d, y, np.zeros(3), DT)
        d = float((s.psi - psi_d) @ (p._K * (s.psi - psi_d)))
        assert d <= dist + 1e-15
        dist = d
    assert dist < 1e-20  # the random motion harvested enough to get there


# --- eq. 16: integral cue, eq. 14: human command ----------------------------------------------


# Two control points' worth of rows, hand-worked: λ₁ moves row 0, λ₂ row 1 (twice as fast),
# λ₃ rows 2 and 3 together.
Q_HAND = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])


def test_integral_cue_hand_worked() -> None:
    # Π = [3, 4, 1, 3]: λ = (3, 2, 2) in least squares, residual (0, 0, −1, 1) ⊥ span(Q).
    Pi = np.array([3.0, 4.0, 1.0, 3.0])
    np.testing.assert_allclose(integral_cue(2.0, Q_HAND, Pi, damping=0.0), [-6.0, -4.0, -4.0], atol=1e-14)
    np.testing.assert_allclose(
        integral_cue(np.array([1.0, 2.0, 3.0]), Q_HAND, Pi, damping=0.0), [-3.0, -4.0, -6.0], atol=1e-14
    )
    K = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(integral_cue(K, Q_HAND, Pi, damping=0.0), [-5.0, -2.0, 2.0], atol=1e-14)
    # the default small damping changes it by O(μ²/σ²)
    np.testing.assert_allclose(integral_cue(2.0, Q_HAND, Pi), [-6.0, -4.0, -4.0], rtol=1e-5)


def test_integral_cue_in_span_and_orthogonal() -> None:
    rng = np.random.default_rng(3)
    Q = rng.normal(size=(14, 3))  # 2 control points × 7 rows
    c = np.array([0.3, -1.2, 0.7])
    np.testing.assert_allclose(integral_cue(5.0, Q, Q @ c, damping=0.0), -5.0 * c, atol=1e-12)
    U = np.linalg.svd(Q)[0]
    ortho = U[:, 3:] @ rng.normal(size=11)  # in the orthogonal complement of span(Q)
    np.testing.assert_allclose(integral_cue(5.0, Q, ortho, damping=0.0), np.zeros(3), atol=1e-13)
    np.testing.assert_allclose(integral_cue(5.0, Q, ortho), np.zeros(3), atol=1e-13)


def test_integral_cue_rank_deficient_is_min_norm_or_damped() -> None:
    Q = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])  # m₁ = m₂
    Pi = np.array([2.0, 3.0, 0.0])
    np.testing.assert_allclose(integral_cue(1.0, Q, Pi, damping=0.0), [-1.0, -1.0, -3.0], atol=1e-14)
    mu = 0.1
    lam = np.linalg.solve(Q.T @ Q + mu**2 * np.eye(3), Q.T @ Pi)
    np.testing.assert_allclose(integral_cue(1.0, Q, Pi, damping=mu), -lam, atol=1e-14)
    # near rank loss the damped gain stays ≤ 1/(2μ) per unit of Π
    Qn = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-9]])
    f = integral_cue(1.0, Qn, np.array([0.0, 0.0, 1.0]), damping=mu)
    assert np.linalg.norm(f) <= 1.0 / (2.0 * mu)


def test_integral_cue_errors_and_non_finite() -> None:
    with pytest.raises(ShapeError):
        integral_cue(1.0, np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ShapeError):
        integral_cue(np.ones(2), Q_HAND, np.zeros(4))
    with pytest.raises(ParameterError):
        integral_cue(math.inf, Q_HAND, np.zeros(4))
    with pytest.raises(ParameterError):
        integral_cue(1.0, Q_HAND, np.zeros(4), damping=-1.0)
    np.testing.assert_array_equal(integral_cue(1.0, Q_HAND, np.array([1.0, math.nan, 0.0, 0.0])), np.zeros(3))
    np.testing.assert_array_equal(integral_cue(1.0, np.zeros((4, 3)), np.ones(4)), np.zeros(3))


def test_human_command() -> None:
    y = np.array([0.05, -0.02, 0.001])
    np.testing.assert_allclose(human_command(2.0, y), [0.1, -0.04, 0.002])
    np.testing.assert_allclose(human_command(np.array([1.0, 2.0, 3.0]), y), [0.05, -0.04, 0.003])
    # continuous dead zone: 5 mm subtracted from |y|, zero inside
    np.testing.assert_allclose(human_command(2.0, y, dead_zone_m=0.005), [0.09, -0.03, 0.0])
    np.testing.assert_allclose(human_command(1.0, np.array([0.005 + 1e-9]), dead_zone_m=0.005), [1e-9], rtol=1e-6)
    np.testing.assert_array_equal(human_command(1.0, np.array([math.nan, 0.1])), [0.0, 0.0])
    with pytest.raises(ParameterError):
        human_command(-1.0, y)
    with pytest.raises(ParameterError):
        human_command(1.0, y, dead_zone_m=-0.1)
    with pytest.raises(ShapeError):
        human_command(np.eye(3), y)


# --- the simulation helper is exact ------------------------------------------------------------


def test_van_loan_matches_quadrature() -> None:
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0, 0.0, 0.0], [-800.0, -22.0, 200.0, 600.0], [0.0] * 4, [0.0] * 4])
    Qm = np.zeros((4, 4))
    Qm[1, 2] = Qm[2, 1] = 50.0
    Qm[1, 0] = Qm[0, 1] = -50.0
    h = 1e-3
    z0 = np.array([0.01, 0.3, 0.1, -0.02])
    n = 2000  # composite Simpson over z(s) = e^{As} z0, propagated by one exact sub-step
    F = expm(A * (h / n))
    zs = [z0]
    for _ in range(n):
        zs.append(F @ zs[-1])
    Z = np.array(zs)
    g = np.einsum("si,ij,sj->s", Z, Qm, Z)
    quad = h / (3 * n) * float(g[0] + g[-1] + 4 * g[1:-1:2].sum() + 2 * g[2:-1:2].sum())
    assert float(z0 @ _van_loan(A, Qm, h) @ z0) == pytest.approx(quad, rel=1e-10)


def _relay(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
    """ψ_d = ψ_max along the (received) velocity: in phase with ẏ, the worst pump."""
    n = math.sqrt(float(v @ v))
    return PSI_MAX * v / n if n > 0.0 else np.full(v.shape, PSI_MAX / math.sqrt(v.size))


def _resonant(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Open-loop ψ_d = ψ_max sin(ω_n t): at resonance the spring force is in phase with ẏ."""
    return np.full(y.shape, PSI_MAX * math.sin(OMEGA_N * t))


def _delayed_wall(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A stiff constraint cue (3000 N/m beyond 2 cm, saturated at 30 N) on the received y, as ψ = f / K_M."""
    f = np.maximum(-3000.0 * np.maximum(y - 0.02, 0.0), -30.0)
    return f / 100.0


SCENARIOS = {
    # name: (corrector, hand target (None = free hand), initial velocity)
    "relay": (_relay, None, 0.01),
    "resonant": (_resonant, None, 0.0),
    "wall": (_delayed_wall, 0.1, 0.0),
}
# (one-way delay s, loss rate, corrector period s): 1 kHz cues, and 30 Hz ones (the camera rate)
CHANNELS = [
    (0.01, 0.3, 0.0),
    (0.05, 0.0, 0.0),
    (0.05, 0.3, 0.0),
    (0.2, 0.3, 0.0),
    (0.1, 0.3, 1.0 / 30.0),
]


def _run(
    name: str, delay: float, loss: float, modulate: bool, duration: float = 3.0, period: float = 0.0
) -> PspmSimResult:
    corr, hand, v0 = SCENARIOS[name]
    return simulate_pspm(
        P1,
        SIM,
        ChannelParams(delay_s=delay, loss_rate=loss, seed=7, period_s=period),
        corr,
        duration,
        modulate=modulate,
        hand_target=None if hand is None else np.array([hand]),
        ydot0=np.array([v0]),
    )


def test_simulation_energy_books_balance() -> None:
    for modulate in (True, False):
        r = _run("wall", 0.05, 0.3, modulate)
        # exact integration: ΔKE = spring − damper − device + hand, at every tick
        rhs = r.spring_work_J - r.damper_dissipation_J - r.device_dissipation_J + r.hand_work_J
        np.testing.assert_allclose(r.kinetic_J - r.kinetic_J[0], rhs, atol=1e-10)
        # the Van Loan spring work equals the potential drops (ψ̄ held on each step)
        dW = np.diff(r.spring_work_J)
        drop = 0.5 * 100.0 * ((r.y[:-1, 0] - r.psi[:, 0]) ** 2 - (r.y[1:, 0] - r.psi[:, 0]) ** 2)
        np.testing.assert_allclose(dW, drop, atol=1e-12)
        # tank bookkeeping: W + P + E + X = P₀ + E₀ + H
        lhs = r.spring_work_J + r.spring_energy_J + r.tank_J + r.discarded_J
        np.testing.assert_allclose(lhs, r.P0_J + r.E_init_J + r.harvested_J, atol=1e-10)


def test_simulation_is_deterministic_and_seeded() -> None:
    a = simulate_pspm(P1, SIM, ChannelParams(0.05, 0.3, seed=1), _relay, 0.5, ydot0=np.array([0.01]))
    b = simulate_pspm(P1, SIM, ChannelParams(0.05, 0.3, seed=1), _relay, 0.5, ydot0=np.array([0.01]))
    c = simulate_pspm(P1, SIM, ChannelParams(0.05, 0.3, seed=2), _relay, 0.5, ydot0=np.array([0.01]))
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.psi_desired, c.psi_desired)


# --- passivity: PSPM never generates energy; the raw set position does ---------------------------


@pytest.mark.parametrize("name", sorted(SCENARIOS))
@pytest.mark.parametrize(("delay", "loss", "period"), CHANNELS)
def test_pspm_is_passive_and_the_raw_cue_is_not(name: str, delay: float, loss: float, period: float) -> None:
    r = _run(name, delay, loss, modulate=True, period=period)
    # the spring never gives more than E₀ + P₀ + what the damping put in the tank ...
    assert (r.spring_work_J - r.harvested_J <= r.E_init_J + r.P0_J + TOL_J).all()
    assert r.generated_J <= TOL_J
    # ... the tank only holds what the damping really dissipated (Cauchy–Schwarz, one step late) ...
    assert (r.harvested_J[1:] <= r.damper_dissipation_J[:-1] + TOL_J).all()
    assert (r.tank_J >= 0.0).all() and (r.tank_J <= P1.E_max_J).all()
    # ... so the whole eq. 17 controller gives the handle at most E₀ + P₀.
    assert r.controller_output_J <= r.E_init_J + r.P0_J + TOL_J
    # Without PSPM the same scenario generates energy, steadily (> 1 J/s over the last 2 s).
    raw = _run(name, delay, loss, modulate=False, period=period)
    net = raw.spring_work_J - raw.harvested_J
    assert net[-1] - net[1000] > 2.0
    assert raw.spring_work_J[-1] - raw.damper_dissipation_J[-1] > 4.0


def test_oracle_pump_without_delay() -> None:
    # ψ_d from the current ẏ (no channel at all): the strongest pump.
    r = _run("relay", 0.0, 0.0, modulate=True, duration=5.0)
    raw = _run("relay", 0.0, 0.0, modulate=False, duration=5.0)
    assert r.generated_J <= TOL_J and r.controller_output_J <= r.E_init_J + TOL_J
    assert raw.generated_J > 100.0  # ≈ 136 J in 5 s


def test_three_axes_share_one_tank() -> None:
    p3 = PspmParams()
    kw = {"ydot0": np.array([0.01, 0.02, -0.01])}
    r = simulate_pspm(p3, SIM, ChannelParams(0.05, 0.3, seed=4), _relay, 3.0, **kw)  # type: ignore[arg-type]
    raw = simulate_pspm(p3, SIM, ChannelParams(0.05, 0.3, seed=4), _relay, 3.0, modulate=False, **kw)  # type: ignore[arg-type]
    assert r.generated_J <= TOL_J and raw.generated_J > 10.0
    assert np.linalg.norm(r.y, axis=1).max() <= PSI_MAX + math.sqrt(2.0 * (r.kinetic_J[0] + 5.0) / 100.0)


# --- boundedness -------------------------------------------------------------------------------


@pytest.mark.parametrize(("delay", "loss"), [(0.0, 0.0), (0.05, 0.3), (0.2, 0.3)])
def test_free_handle_stays_bounded(delay: float, loss: float) -> None:
    # V = ½mẏ² + P(y, ψ̄) and V + E never exceed V₀ + E₀, so |y − ψ̄_k| ≤ ρ = √(2(V₀ + E₀)/K);
    # in 1-D ψ̄_k stays between ψ̄_{k−1} and ψ_d (convex feasible set), so |ψ̄_k| ≤ ψ_max and
    # |y| ≤ ψ_max + ρ.
    r = _run("relay", delay, loss, modulate=True, duration=6.0)
    V = r.kinetic_J + r.spring_energy_J
    V0E0 = V[0] + r.E_init_J
    assert (V + r.tank_J <= V0E0 + TOL_J).all()
    assert (np.abs(r.psi) <= PSI_MAX + 1e-12).all()
    assert np.abs(r.y).max() <= PSI_MAX + math.sqrt(2.0 * V0E0 / 100.0)
    assert np.abs(r.ydot).max() <= math.sqrt(2.0 * V0E0 / SIM.mass_kg)


def test_held_handle_stays_bounded() -> None:
    # With a passive hand holding toward h: ½K_h |y − h|² ≤ V₀ + E₀ as well.
    for name in ("wall", "resonant"):
        corr = SCENARIOS[name][0]
        h = np.array([0.1])
        r = simulate_pspm(P1, SIM, ChannelParams(0.2, 0.3, seed=5), corr, 4.0, hand_target=h)
        hand_pot = 0.5 * SIM.hand_stiffness_N_per_m * (r.y[:, 0] - h[0]) ** 2
        V = r.kinetic_J + r.spring_energy_J + hand_pot
        assert (V + r.tank_J <= V[0] + r.E_init_J + TOL_J).all()
        assert np.abs(r.y[:, 0] - h[0]).max() <= math.sqrt(2.0 * (V[0] + r.E_init_J) / SIM.hand_stiffness_N_per_m)


# --- legitimate static cues are kept -----------------------------------------------------------


def test_static_cue_through_a_bad_channel_is_rendered_and_held() -> None:
    f = 20.0  # N
    psi_d = f / 100.0

    def cue(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.array([psi_d])

    r = simulate_pspm(P1, SIM, ChannelParams(0.2, 0.3, seed=6), cue, 3.0, hand_target=np.zeros(1))
    arrived = int(np.argmax(r.psi_desired[:, 0] == psi_d))
    assert 200 <= arrived <= 210  # 200 ms delay, then the first packet not lost
    np.testing.assert_array_equal(r.psi[arrived:, 0], psi_d)  # full tank: rendered at once, then held
    # the handle comes to rest at (K_M ψ + K_h h)/(K_M + K_h) and the spring holds the cue for free
    y_eq = 100.0 * psi_d / (100.0 + 300.0)
    assert r.y[-1, 0] == pytest.approx(y_eq, abs=1e-6)
    assert 100.0 * (psi_d - r.y[-1, 0]) == pytest.approx(f * 300.0 / 400.0, abs=1e-3)
    assert r.tank_J[-1] == pytest.approx(r.tank_J[-500], abs=1e-9)


def test_reached_cue_is_held_whatever_the_hand_does() -> None:
    p = PspmParams(K_M_N_per_m=(100.0,), B_M_Ns_per_m=(5.0,), E_init_J=2.5)

    def cue(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.array([0.2])

    def wiggle(t: float) -> np.ndarray:
        return np.array([0.1 * math.sin(7.0 * t) + 0.05 * math.sin(23.0 * t)])

    r = simulate_pspm(p, SIM, ChannelParams(), cue, 3.0, hand_target=wiggle)
    np.testing.assert_array_equal(r.psi[:, 0], 0.2)


def test_small_tank_free_handle_converges() -> None:
    # 0.5 J cannot pay the 2 J jump at once; the handle follows the partial set position and
    # every step gets cheaper, so ψ̄ reaches ψ_d.
    p = PspmParams(K_M_N_per_m=(100.0,), B_M_Ns_per_m=(5.0,), E_init_J=0.5)

    def cue(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.array([0.2])

    r = simulate_pspm(p, SIM, ChannelParams(0.05, 0.3, seed=8), cue, 3.0)
    assert r.psi[60, 0] < 0.2  # not at once
    assert np.diff(np.abs(r.psi[:, 0] - 0.2)).max() <= 1e-15  # never away from it
    assert r.psi[-1, 0] == 0.2 and r.y[-1, 0] == pytest.approx(0.2, abs=1e-4)


def test_empty_tank_and_still_handle_cannot_start_a_cue() -> None:
    # The known price of PSPM: no stored energy and no motion to harvest → the spring stays put.
    p = PspmParams(K_M_N_per_m=(100.0,), B_M_Ns_per_m=(5.0,), E_init_J=0.0)

    def cue(t: float, y: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.array([0.2])

    r = simulate_pspm(p, SIM, ChannelParams(), cue, 1.0, hand_target=np.zeros(1))
    np.testing.assert_array_equal(r.psi[:, 0], 0.0)


# --- with the console's discrete master ------------------------------------------------------


def test_with_the_discrete_virtual_master() -> None:
    # control.master.step (semi-implicit Euler, force held over the tick, 30 N saturation,
    # workspace walls), free hand, under the same pump at half amplitude: the sampled local loop
    # is outside the theorem, but its energy error stays small.
    mp = MasterParams()
    p = PspmParams()
    out = {}
    for modulate in (True, False):
        s = MasterState(p=np.zeros(3), R=np.eye(3), v=np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))
        st = PspmState.initial(p, s.p)
        work = 0.0
        peak = 0.0
        for _ in range(3000):
            y, v = s.p.copy(), s.v[:3].copy()
            psi_d = 0.5 * _relay(0.0, y, v)
            if modulate:
                st, f_s = pspm_update(p, st, psi_d, y, v, DT)
            else:
                f_s = p._K * (psi_d - y)
            tau = np.concatenate([f_s - p._B * v, np.zeros(3)])
            s2 = step(mp, s, tau, np.zeros(6), DT)
            work += float(saturate_wrench(tau, mp.max_force_N, mp.max_torque_Nm)[:3] @ (s2.p - s.p))
            peak = max(peak, work)
            s = s2
        out[modulate] = peak
    assert out[True] <= 1.1 * p.E_init_J
    assert out[False] > 3.0 * p.E_init_J
