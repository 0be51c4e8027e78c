"""Tests of the grasp guidance (seed 001, eq. 11-18): hand-worked branches, Fig. 6, Fig. 7, continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from control.errors import ParameterError, ShapeError
from control.guidance import GuidanceParams, GuidanceVariant, guidance_wrench
from control.rotations import exp_so3, log_so3, quat_to_matrix
from tests.control.hostile import hostile_quats, hostile_rotvecs

PAPER = GuidanceParams()
CONT = GuidanceParams(variant="continuous")
DEG = math.pi / 180.0
R_S = exp_so3([0.4, -1.1, 2.0])  # a generic gripper orientation: exercises the S→W rotation
P_S = np.array([0.3, -0.1, 0.25])
E_X = np.array([1.0, 0.0, 0.0])


def _one(params: GuidanceParams, d_m: float, theta_rad: float, p_s=P_S, R_s=R_S, direction=None, axis_s=None):
    """Single candidate at distance d along ``direction`` (W) and angle θ about ``axis_s`` (S)."""
    direction = np.array([0.6, -0.8, 0.0]) if direction is None else np.asarray(direction, float)
    axis_s = np.array([0.0, 0.6, 0.8]) if axis_s is None else np.asarray(axis_s, float)
    p_i = p_s + d_m * direction
    R_i = R_s @ exp_so3(theta_rad * axis_s)
    return guidance_wrench(params, p_s, R_s, p_i[None], R_i[None]), direction, R_s @ axis_s


def _x_candidates(xs):
    P = np.array([[x, 0.0, 0.0] for x in xs])
    R = np.repeat(np.eye(3)[None], len(xs), axis=0)
    return P, R


def _fx(params: GuidanceParams, x: float, xs=(0.0, 0.03)) -> float:
    """Fig. 7: the x component of τ_g,p with the gripper at (x, 0, 0), identity orientations."""
    P, R = _x_candidates(xs)
    return float(guidance_wrench(params, np.array([x, 0.0, 0.0]), np.eye(3), P, R).tau_g[0])


# --- parameters and input checks ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rho_p_N": -1.0}, "rho_p_N"),
        ({"rho_theta_Nm": math.nan}, "rho_theta_Nm"),
        ({"mu_m_per_rad": -0.1}, "mu_m_per_rad"),
        ({"d0_m": 0.0}, "d0_m"),
        ({"d0_m": 0.08}, "d0_m must be below dmax_m"),
        ({"dmax_m": math.inf}, "dmax_m"),
        ({"theta0_rad": 3.0, "theta_max_rad": 2.0}, "theta0_rad must be below"),
        ({"theta_max_rad": 3.2}, "theta_max_rad must be in"),
        ({"variant": "smooth"}, "'paper', 'continuous'"),
        ({"fade": "yes"}, "fade must be a bool"),
        ({"d0_m": True}, "d0_m"),
    ],
)
def test_params_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        GuidanceParams(**kwargs)


def test_params_accept_the_limits_and_report_peaks() -> None:
    p = GuidanceParams(rho_p_N=0.0, rho_theta_Nm=0.0, mu_m_per_rad=0.0, theta_max_rad=math.pi)
    assert p.fade_distance_m == p.d0_m
    assert PAPER.peak_force_N == pytest.approx(4.0 * (1 - 5 / 70))
    assert PAPER.peak_torque_Nm == pytest.approx(0.3 * (1 - 5 / 170))
    assert PAPER.fade_distance_m == pytest.approx(0.005 + 0.05 * 5 * DEG)
    assert GuidanceParams() == GuidanceParams() and hash(GuidanceParams()) == hash(GuidanceParams())


def test_no_candidates_gives_zero_wrench_and_no_closest() -> None:
    for P, R in ((np.zeros((0, 3)), np.zeros((0, 3, 3))), ([], [])):
        res = guidance_wrench(PAPER, P_S, R_S, P, R)
        np.testing.assert_array_equal(res.tau_g, np.zeros(6))
        assert res.closest == -1
        assert res.distances.shape == res.d.shape == res.theta.shape == res.weights.shape == (0,)
        assert res.tau_i.shape == (0, 6)


@pytest.mark.parametrize(
    ("args", "exc", "match"),
    [
        ((np.zeros(2), np.eye(3), np.zeros((1, 3)), np.eye(3)[None]), ShapeError, "p_s"),
        ((np.zeros(3), np.eye(4), np.zeros((1, 3)), np.eye(3)[None]), ShapeError, "R_s"),
        ((np.zeros(3), np.eye(3), np.zeros((3,)), np.eye(3)[None]), ShapeError, r"P must have shape \(N, 3\)"),
        ((np.zeros(3), np.eye(3), np.zeros((2, 3)), np.eye(3)[None]), ShapeError, "to match P"),
        ((np.zeros(3), np.eye(3), np.zeros((1, 3)), np.eye(3)), ShapeError, "R must have shape"),
        ((np.array([0, math.nan, 0]), np.eye(3), np.zeros((1, 3)), np.eye(3)[None]), ParameterError, "p_s"),
        ((np.zeros(3), np.full((3, 3), math.inf), np.zeros((1, 3)), np.eye(3)[None]), ParameterError, "R_s"),
        ((np.zeros(3), np.eye(3), np.array([[0, 0, math.inf]]), np.eye(3)[None]), ParameterError, "P must be"),
        ((np.zeros(3), np.eye(3), np.zeros((1, 3)), np.full((1, 3, 3), math.nan)), ParameterError, "R must be"),
    ],
)
def test_bad_inputs_raise_clear_errors(args: tuple, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        guidance_wrench(PAPER, *args)


# --- eq. 13-14: each branch, hand-worked ---------------------------------------------------------
# Defaults: ρ_p = 4 N, ρ_θ = 0.3 N·m, d0 = 5 mm, dmax = 70 mm, θ0 = 5°, θmax = 170°.
# k_p,0(2 mm) = 2/5 − 2/70 = 0.3714286, k_p(35 mm) = 0.5, k_r,0(2°) = 2/5 − 2/170 = 0.3882353,
# k_r(85°) = 0.5; continuous cross factors k_r(2°) = 0.9882353, k_p(2 mm) = 0.9714286.
BRANCHES = [
    # d (mm), θ (deg), |τ_p| paper (N), |τ_θ| paper (N·m), |τ_p| continuous, |τ_θ| continuous
    (2.0, 2.0, 4 * 0.3714286, 0.3 * 0.3882353, 4 * 0.3714286 * 0.9882353, 0.3 * 0.3882353 * 0.9714286),
    (2.0, 85.0, 4 * 0.3714286 * 0.5, 0.3 * 0.5, 4 * 0.3714286 * 0.5, 0.3 * 0.5 * 0.9714286),
    (35.0, 2.0, 4 * 0.5, 0.3 * 0.3882353 * 0.5, 4 * 0.5 * 0.9882353, 0.3 * 0.3882353 * 0.5),
    (35.0, 85.0, 4 * 0.25, 0.3 * 0.25, 4 * 0.25, 0.3 * 0.25),
    (80.0, 2.0, 0.0, 0.0, 0.0, 0.0),  # d > dmax
    (2.0, 175.0, 0.0, 0.0, 0.0, 0.0),  # θ > θmax
    (80.0, 175.0, 0.0, 0.0, 0.0, 0.0),
]


@pytest.mark.parametrize(("d_mm", "th_deg", "fp", "tp", "fc", "tc"), BRANCHES)
def test_each_branch_of_eq13_eq14_by_hand(d_mm, th_deg, fp, tp, fc, tc) -> None:
    for params, f_exp, t_exp in ((PAPER, fp, tp), (CONT, fc, tc)):
        res, direction, axis_w = _one(params, d_mm * 1e-3, th_deg * DEG)
        np.testing.assert_allclose(res.tau_i[0, :3], f_exp * direction, atol=2e-6)
        np.testing.assert_allclose(res.tau_i[0, 3:], t_exp * axis_w, atol=2e-7)
        np.testing.assert_allclose(res.tau_g, res.tau_i[0], atol=1e-15)  # one candidate: no fade
        assert res.d[0] == pytest.approx(d_mm * 1e-3, abs=1e-15)
        assert res.theta[0] == pytest.approx(th_deg * DEG, abs=1e-14)
        assert res.distances[0] == pytest.approx(d_mm * 1e-3 + 0.05 * th_deg * DEG)
        assert res.closest == 0


def test_zero_distance_and_zero_angle_give_zero_and_no_nan() -> None:
    for params in (PAPER, CONT):
        res, _, _ = _one(params, 0.0, 0.0)  # R_i R_sᵀ = I up to rounding: θ ~ 1e-16
        np.testing.assert_allclose(res.tau_g, np.zeros(6), atol=1e-15)
        res, _, axis_w = _one(params, 0.0, 30 * DEG)  # on the position, rotated: torque only
        np.testing.assert_array_equal(res.tau_g[:3], np.zeros(3))
        assert np.linalg.norm(res.tau_g[3:]) > 0.1


# --- Fig. 6 profiles -------------------------------------------------------------------------------


@pytest.mark.parametrize("params", [PAPER, CONT], ids=["paper", "continuous"])
def test_fig6a_linear_profile(params: GuidanceParams) -> None:
    d = np.linspace(0.0, 0.1, 2001)  # 0.05 mm steps; d0 and dmax are samples
    mag = np.array([np.linalg.norm(_one(params, x, 0.0)[0].tau_g[:3]) for x in d])
    peak = 4.0 * (1.0 - 0.005 / 0.07)
    assert d[mag.argmax()] == pytest.approx(0.005)
    assert mag.max() == pytest.approx(peak, rel=1e-12)
    inner, outer = d <= 0.005, (d >= 0.005) & (d <= 0.07)
    np.testing.assert_allclose(mag[inner], peak * d[inner] / 0.005, atol=1e-12)  # linear rise
    np.testing.assert_allclose(mag[outer], 4.0 * (1.0 - d[outer] / 0.07), atol=1e-12)  # linear fall
    np.testing.assert_array_equal(mag[d >= 0.07], 0.0)


@pytest.mark.parametrize("params", [PAPER, CONT], ids=["paper", "continuous"])
def test_fig6_angular_profile(params: GuidanceParams) -> None:
    th = np.linspace(0.0, math.pi, 3601)  # 0.05° steps; 5° and 170° are samples
    mag = np.array([np.linalg.norm(_one(params, 0.0, t)[0].tau_g[3:]) for t in th])
    peak = 0.3 * (1.0 - 5.0 / 170.0)
    assert th[mag.argmax()] == pytest.approx(5 * DEG)
    assert mag.max() == pytest.approx(peak, rel=1e-12)
    inner, outer = th <= 5 * DEG, (th >= 5 * DEG) & (th <= 170 * DEG)
    np.testing.assert_allclose(mag[inner], peak * th[inner] / (5 * DEG), atol=1e-12)
    np.testing.assert_allclose(mag[outer], 0.3 * (1.0 - th[outer] / (170 * DEG)), atol=1e-12)
    np.testing.assert_array_equal(mag[th >= 170 * DEG], 0.0)


# --- the steps of eq. 13-14 as written, and the continuous variant ----------------------------


def test_paper_steps_have_the_documented_size_and_continuous_has_none() -> None:
    eps = 1e-10
    # Force at θ crossing θ0 (d = 35 mm): drops by ρ_p f_p(d) θ0/θmax = 4 · 0.5 · 5/170.
    below, _, _ = _one(PAPER, 0.035, 5 * DEG - eps)
    above, _, _ = _one(PAPER, 0.035, 5 * DEG + eps)
    step = np.linalg.norm(below.tau_g[:3]) - np.linalg.norm(above.tau_g[:3])
    assert step == pytest.approx(4 * 0.5 * 5 / 170, rel=1e-6)
    # Torque at d crossing d0 (θ = 85°): drops by ρ_θ f_r(θ) d0/dmax = 0.3 · 0.5 · 5/70.
    below, _, _ = _one(PAPER, 0.005 - eps, 85 * DEG)
    above, _, _ = _one(PAPER, 0.005 + eps, 85 * DEG)
    step = np.linalg.norm(below.tau_g[3:]) - np.linalg.norm(above.tau_g[3:])
    assert step == pytest.approx(0.3 * 0.5 * 5 / 70, rel=1e-6)
    # The largest steps (at the peaks) are the documented 0.109 N and 0.0208 N·m.
    b, _, _ = _one(PAPER, 0.005, 5 * DEG - eps)
    a, _, _ = _one(PAPER, 0.005, 5 * DEG + eps)
    assert np.linalg.norm(b.tau_g[:3] - a.tau_g[:3]) == pytest.approx(0.109244, abs=1e-6)
    b, _, _ = _one(PAPER, 0.005 - eps, 5 * DEG)
    a, _, _ = _one(PAPER, 0.005 + eps, 5 * DEG)
    assert np.linalg.norm(b.tau_g[3:] - a.tau_g[3:]) == pytest.approx(0.020798, abs=1e-6)
    for d, th in ((0.035, 5 * DEG), (0.005, 85 * DEG), (0.005, 5 * DEG)):
        for dd, dt in ((eps, 0.0), (0.0, eps)):
            lo, _, _ = _one(CONT, d - dd, th - dt)
            hi, _, _ = _one(CONT, d + dd, th + dt)
            assert np.linalg.norm(lo.tau_g - hi.tau_g) < 1e-6


# --- eq. 15-18 with several candidates ---------------------------------------------------------


def _random_candidates(rng: np.random.Generator, n: int, spread_m: float, spread_rad: float):
    P = P_S + rng.normal(scale=spread_m, size=(n, 3))
    R = np.array([exp_so3(rng.normal(scale=spread_rad, size=3)) @ R_S for _ in range(n)])
    return P, R


def test_vectorised_sum_equals_single_candidates_and_eq18_weights() -> None:
    rng = np.random.default_rng(4)
    for params in (GuidanceParams(fade=False), PAPER):
        P, R = _random_candidates(rng, 12, 0.03, 0.5)
        P[3] = P_S + [0.002, 0.0, -0.001]  # one candidate inside D0
        R[3] = exp_so3([0.01, 0.0, 0.02]) @ R_S
        res = guidance_wrench(params, P_S, R_S, P, R)
        singles = np.array([guidance_wrench(params, P_S, R_S, P[i : i + 1], R[i : i + 1]).tau_g for i in range(12)])
        np.testing.assert_allclose(res.tau_i, singles, atol=1e-15)
        np.testing.assert_allclose(res.distances, res.d + 0.05 * res.theta, atol=1e-16)
        assert res.closest == int(np.argmin(res.distances)) == 3
        D0 = params.fade_distance_m
        if params.fade:
            expected = singles[3] + res.distances[3] / D0 * (singles.sum(axis=0) - singles[3])  # eq. 18
        else:
            expected = singles.sum(axis=0)  # eq. 15
        np.testing.assert_allclose(res.tau_g, expected, atol=1e-14)
        np.testing.assert_allclose(res.tau_g, res.weights @ res.tau_i, atol=1e-15)


def test_continuous_fade_equals_eq18_for_separated_candidates() -> None:
    rng = np.random.default_rng(5)
    P, R = _x_candidates([0.0, 0.03, -0.025, 0.05])
    faded = 0
    for _ in range(200):
        p_s = rng.uniform(-0.006, 0.006, size=3)
        R_s = exp_so3(rng.normal(scale=0.03, size=3))
        a = guidance_wrench(PAPER, p_s, R_s, P, R)
        b = guidance_wrench(CONT, p_s, R_s, P, R)
        np.testing.assert_array_equal(a.weights, b.weights)
        faded += bool(a.weights.min() < 1.0)
    assert faded > 20


def test_guidance_is_zero_on_every_candidate_with_the_fade() -> None:
    rng = np.random.default_rng(6)
    P, R = _random_candidates(rng, 8, 0.02, 0.4)
    for params in (PAPER, CONT):
        for i in range(8):
            res = guidance_wrench(params, P[i], R[i], P, R)
            assert res.closest == i
            np.testing.assert_allclose(res.tau_g, np.zeros(6), atol=1e-15)
    res = guidance_wrench(GuidanceParams(fade=False), P[0], R[0], P, R)  # eq. 15: biased
    assert np.linalg.norm(res.tau_g[:3]) > 0.1


# --- Fig. 7 ----------------------------------------------------------------------------------------


def _zeros(f, lo: float, hi: float, n: int = 4001) -> list[float]:
    """Sign changes of f on [lo, hi] (refined by brentq) and isolated exact zeros; plateaus of 0 skipped."""
    xs = np.linspace(lo, hi, n)
    fs = np.array([f(x) for x in xs])
    out = []
    for k in range(1, n - 1):
        if fs[k] == 0.0 and fs[k - 1] * fs[k + 1] < 0.0:
            out.append(float(xs[k]))
    for k in range(n - 1):
        if fs[k] * fs[k + 1] < 0.0:
            out.append(float(brentq(f, xs[k], xs[k + 1], xtol=1e-15)))
    return sorted(out)


@pytest.mark.parametrize("variant", ["paper", "continuous"])
def test_fig7b_sum_shifts_the_zeros_toward_the_other_candidate(variant: GuidanceVariant) -> None:
    """Eq. 15 with p2 − p1 = 30 mm (> d0): zeros at x* = d0 (1 − s/dmax)/(1 − 2 d0/dmax), not at p1, p2.

    The text says the shift "happens only when grasping poses are closer than d0"; the equations
    shift it whenever s < dmax (module docstring).
    """
    params = GuidanceParams(variant=variant, fade=False)
    s = 0.03
    x_star = 0.005 * (1 - s / 0.07) / (1 - 2 * 0.005 / 0.07)
    assert x_star == pytest.approx(0.0033333, abs=1e-7)
    zeros = _zeros(lambda x: _fx(params, x), -0.1, 0.1)
    # Stable zeros near each candidate (shifted), and the repeller at the midpoint.
    np.testing.assert_allclose(zeros, [x_star, s / 2, s - x_star], atol=1e-12)
    assert _fx(params, 0.0) == pytest.approx(4 * (1 - 0.03 / 0.07))  # pulled toward p2 on p1
    assert _fx(params, s) == pytest.approx(-4 * (1 - 0.03 / 0.07))
    # A closer pair (s < 2 d0): one zero, at the midpoint; neither candidate is an equilibrium.
    close = (0.0, 0.008)
    zeros = _zeros(lambda x: _fx(params, x, close), -0.1, 0.1)
    np.testing.assert_allclose(zeros, [0.004], atol=1e-12)
    # A pair farther than dmax: the zeros are on the candidates.
    far = (0.0, 0.08)
    assert _fx(params, 0.0, far) == 0.0 and _fx(params, 0.08, far) == 0.0


@pytest.mark.parametrize("variant", ["paper", "continuous"])
@pytest.mark.parametrize("xs", [(0.0, 0.03), (0.0, 0.008), (0.0, 0.012)])
def test_fig7c_fade_centres_the_zeros_on_the_candidates(variant: GuidanceVariant, xs: tuple[float, float]) -> None:
    params = GuidanceParams(variant=variant)
    for x in xs:
        assert _fx(params, x, xs) == 0.0
        assert _fx(params, x - 1e-4, xs) > 0.0 > _fx(params, x + 1e-4, xs)  # attractive
    if xs == (0.0, 0.03):
        zeros = _zeros(lambda x: _fx(params, x, xs), -0.1, 0.1)
        np.testing.assert_allclose(zeros, [0.0, 0.015, 0.03], atol=1e-12)


def _max_jump(values: np.ndarray) -> float:
    return float(np.abs(np.diff(values, axis=0)).max())


def _bound_1d(params: GuidanceParams, h: float, n: int) -> float:
    """Lipschitz bound × step for the 1-D sweep: n slopes ρ_p a_p, plus the fade's ρ_p/D0 + ρ_p a_p."""
    a_p = 1 / params.d0_m - 1 / params.dmax_m
    return (n * params.rho_p_N * a_p + params.rho_p_N / params.fade_distance_m + params.rho_p_N * a_p) * h


@pytest.mark.parametrize("variant", ["paper", "continuous"])
@pytest.mark.parametrize("fade", [False, True])
def test_fig7_sweep_is_continuous_when_switching_candidates(variant: GuidanceVariant, fade: bool) -> None:
    params = GuidanceParams(variant=variant, fade=fade)
    xs = np.linspace(-0.1, 0.1, 10001)
    h = float(xs[1] - xs[0])
    F = np.array([_fx(params, x) for x in xs])
    assert _max_jump(F) <= _bound_1d(params, h, 2)
    closest = np.array(
        [guidance_wrench(params, np.array([x, 0, 0]), np.eye(3), *_x_candidates((0, 0.03))).closest for x in xs[::50]]
    )
    assert set(closest.tolist()) == {0, 1}  # the closest candidate switched on the way


def test_eq18_jumps_when_two_candidates_are_within_2_D0_and_continuous_does_not() -> None:
    xs = np.linspace(-0.02, 0.03, 10001)
    h = float(xs[1] - xs[0])
    close = (0.0, 0.008)  # 8 mm < 2 D0 = 18.7 mm
    paper = np.array([_fx(PAPER, x, close) for x in xs])
    cont = np.array([_fx(CONT, x, close) for x in xs])
    k = int(np.abs(np.diff(paper)).argmax())
    assert xs[k] == pytest.approx(0.004, abs=2 * h)  # at the tie (the midpoint)
    # Jump (1 − D/D0)(τ_1 − τ_2) with D = 4 mm: 2 (1 − D/D0) ρ_p k_p,0(4 mm).
    D0 = PAPER.fade_distance_m
    expected = 2 * (1 - 0.004 / D0) * 4 * (1 / 0.005 - 1 / 0.07) * 0.004
    assert abs(paper[k + 1] - paper[k]) == pytest.approx(expected, rel=1e-2)
    assert _max_jump(cont) <= _bound_1d(CONT, h, 2)


def test_continuous_fade_between_two_very_close_candidates() -> None:
    """s = 8 mm < 2 d0: attraction near each candidate, exact cancellation on [s − d0, d0] (docstring)."""
    close = (0.0, 0.008)
    for x in np.linspace(0.003, 0.005, 21):
        assert abs(_fx(CONT, x, close)) < 1e-15
    for x in (0.0005, 0.001, 0.002, 0.0029):
        assert _fx(CONT, x, close) < -1e-3 and _fx(CONT, 0.008 - x, close) > 1e-3
    # eq. 18 as written flips sign at the midpoint instead.
    assert _fx(PAPER, 0.004 - 1e-9, close) < -1.0 and _fx(PAPER, 0.004 + 1e-9, close) > 1.0


def test_6d_sweep_continuity() -> None:
    """A path in SE(3) through a cluster of candidates, the closest switching several times.

    Continuous variant: every sample-to-sample change is within a Lipschitz bound, and bisecting
    the largest ones shows they vanish with the interval. Paper variant: the changes beyond the
    bound are where some candidate's d crosses d0 or θ crosses θ0, and they tend to the
    documented step sizes (≤ 0.109 N + 0.0208 N·m per candidate) under bisection.
    """
    rng = np.random.default_rng(7)
    n_c = 6
    a, b = np.array([-0.05, 0.01, 0.0]), np.array([0.06, -0.01, 0.02])
    R_a, w = exp_so3([0.3, -0.2, 0.1]), np.array([0.6, 0.9, -0.4])
    s_c = np.linspace(0.15, 0.85, n_c)
    P = a + s_c[:, None] * (b - a) + rng.normal(scale=0.002, size=(n_c, 3))
    R = np.array([exp_so3(rng.normal(scale=0.04, size=3)) @ exp_so3(s * w) @ R_a for s in s_c])

    def at(params: GuidanceParams, s: float):
        return guidance_wrench(params, a + s * (b - a), exp_so3(s * w) @ R_a, P, R)

    def limit_jump(params: GuidanceParams, s0: float, s1: float, iters: int = 40) -> float:
        f0, f1 = at(params, s0).tau_g, at(params, s1).tau_g
        for _ in range(iters):
            m = 0.5 * (s0 + s1)
            fm = at(params, m).tau_g
            if np.linalg.norm(fm - f0) >= np.linalg.norm(f1 - fm):
                s1, f1 = m, fm
            else:
                s0, f0 = m, fm
        return float(np.linalg.norm(f1 - f0))

    steps = 10000
    ss = np.linspace(0.0, 1.0, steps + 1)
    dp, dth = np.linalg.norm(b - a) / steps, np.linalg.norm(w) / steps
    rp, rt = PAPER.rho_p_N, PAPER.rho_theta_Nm
    d0, dmax, th0, thmax, D0 = 0.005, 0.07, 5 * DEG, 170 * DEG, PAPER.fade_distance_m
    per_step = n_c * ((2 * rp / d0 + rt / dmax) * dp + (rp / thmax + 2 * rt / th0) * dth)
    bound = 1.5 * (per_step + 2 * n_c * (rp + rt) * (dp + 0.05 * dth) / D0)
    for params in (CONT, PAPER):
        res = [at(params, s) for s in ss]
        tau = np.array([r.tau_g for r in res])
        assert np.isfinite(tau).all()
        assert len({r.closest for r in res}) >= 4  # the closest candidate switched several times
        assert min(float(r.distances.min()) for r in res) < D0  # and the fade was active
        jumps = np.linalg.norm(np.diff(tau, axis=0), axis=1)
        dist = np.array([r.d for r in res])
        theta = np.array([r.theta for r in res])
        crossed = (np.diff(np.sign(dist - d0), axis=0) != 0).any(axis=1)
        crossed |= (np.diff(np.sign(theta - th0), axis=0) != 0).any(axis=1)
        assert crossed.sum() >= 6
        if params.variant == "continuous":
            assert jumps.max() <= bound
            for k in np.argsort(jumps)[-10:]:
                assert limit_jump(params, ss[k], ss[k + 1]) < 1e-8
        else:
            assert (jumps[~crossed] <= bound).all()
            for k in np.argsort(np.where(crossed, -1.0, jumps))[-5:]:  # largest non-crossing ones
                assert limit_jump(params, ss[k], ss[k + 1]) < 1e-8
            limits = [limit_jump(params, ss[k], ss[k + 1]) for k in np.flatnonzero(crossed)]
            assert max(limits) > 1e-3  # the steps are there...
            assert max(limits) <= 0.109244 + 0.020798 + 1e-9  # ...no larger than documented


# --- directions and hostile rotations --------------------------------------------------------------


def test_torque_turns_the_gripper_toward_the_candidate_and_force_moves_it_closer() -> None:
    rng = np.random.default_rng(8)
    eps = 1e-3
    for params in (PAPER, CONT):
        for rv in hostile_rotvecs(seed=8, n_random=40):
            th = float(np.linalg.norm(rv))
            if not 10 * eps < th < params.theta_max_rad:
                continue
            R_i = exp_so3(rv) @ R_S  # world-frame relative rotation
            p_i = P_S + rng.normal(scale=0.02, size=3)
            res = guidance_wrench(params, P_S, R_S, p_i[None], R_i[None])
            tau = res.tau_g
            assert res.theta[0] == pytest.approx(th, abs=1e-9)
            R_new = exp_so3(eps * tau[3:] / np.linalg.norm(tau[3:])) @ R_S
            assert np.linalg.norm(log_so3(R_new.T @ R_i)) == pytest.approx(th - eps, abs=1e-9)
            if np.linalg.norm(tau[:3]) > 0:
                p_new = P_S + eps * 1e-2 * tau[:3] / np.linalg.norm(tau[:3])
                assert np.linalg.norm(p_i - p_new) < res.d[0]


def test_hostile_rotations_give_finite_results_and_the_right_angles() -> None:
    params = GuidanceParams(theta_max_rad=math.pi)
    rvs = hostile_rotvecs(seed=9)
    for q in hostile_quats(seed=9, n_random=10):
        R_s = quat_to_matrix(q)
        R = np.array([R_s @ exp_so3(rv) for rv in rvs])  # ˢR_i = exp(rv)
        P = np.repeat(P_S[None] + 0.01 * E_X, len(rvs), axis=0)
        for prm in (PAPER, CONT, params):
            res = guidance_wrench(prm, P_S, R_s, P, R)
            assert np.isfinite(res.tau_g).all() and np.isfinite(res.tau_i).all()
            np.testing.assert_allclose(res.theta, np.linalg.norm(rvs, axis=1), atol=2e-8)
            torque = np.linalg.norm(res.tau_i[:, 3:], axis=1)
            assert (torque[res.theta >= prm.theta_max_rad] == 0.0).all()
            assert (torque <= prm.rho_theta_Nm + 1e-15).all()
            small = res.theta < 1e-6
            assert (torque[small] <= prm.rho_theta_Nm * (1 / prm.theta0_rad) * 1e-6).all()
            # Direction R_s ˢu (the S axis mapped to W), where the axis is defined (not at θ ≈ π).
            nz = (torque > 0) & (res.theta > 1e-9) & (res.theta < math.pi - 1e-6)
            axes_w = (R_s @ (rvs[nz] / np.linalg.norm(rvs[nz], axis=1)[:, None]).T).T
            np.testing.assert_allclose(res.tau_i[nz, 3:] / torque[nz, None], axes_w, atol=1e-6)


def test_near_pi_with_theta_max_pi_the_torque_vanishes_continuously() -> None:
    params = GuidanceParams(theta_max_rad=math.pi, variant="continuous")
    for gap in (1e-3, 1e-6, 1e-9, 0.0):
        res, _, _ = _one(params, 0.0, math.pi - gap)
        assert np.linalg.norm(res.tau_g[3:]) <= 0.3 * gap / math.pi * (1 + 1e-6) + 1e-15


def test_many_candidates_match_a_loop() -> None:
    rng = np.random.default_rng(10)
    P, R = _random_candidates(rng, 300, 0.04, 1.5)
    res = guidance_wrench(CONT, P_S, R_S, P, R)
    for i in range(0, 300, 37):
        single = guidance_wrench(CONT, P_S, R_S, P[i : i + 1], R[i : i + 1])
        np.testing.assert_allclose(res.tau_i[i], single.tau_g, atol=1e-15)
        rv = log_so3(R_S.T @ R[i])
        assert res.theta[i] == pytest.approx(np.linalg.norm(rv), abs=1e-12)


def test_trusted_entry_gives_the_same_result() -> None:
    from control.guidance import guidance_wrench_trusted

    rng = np.random.default_rng(11)
    from control.rotations import exp_so3

    P = rng.normal(scale=0.03, size=(7, 3))
    R = np.array([exp_so3(rng.normal(scale=0.5, size=3)) for _ in range(7)])
    p_s, R_s = rng.normal(scale=0.02, size=3), exp_so3(rng.normal(scale=0.3, size=3))
    for variant in ("paper", "continuous"):
        params = GuidanceParams(variant=variant)
        a = guidance_wrench(params, p_s, R_s, P, R)
        b = guidance_wrench_trusted(params, p_s, R_s, P, R)
        np.testing.assert_array_equal(a.tau_g, b.tau_g)
        assert a.closest == b.closest
