"""Behavioural and unit tests of the virtual haptic master (seed 001, eq. 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.errors import ParameterError, ShapeError
from control.master import MasterParams, MasterState, hand_wrench, saturate_wrench, step, wall_wrench
from control.rotations import exp_so3, log_so3

DT = 1e-3
P = MasterParams()


def _run(params: MasterParams, state: MasterState, p_hand, R_hand, tau, n: int) -> MasterState:
    for _ in range(n):
        state = step(params, state, tau, hand_wrench(params, state, p_hand, R_hand), DT)
    return state


def _kinetic(params: MasterParams, s: MasterState) -> float:
    w_b = s.R.T @ s.v[3:]
    return 0.5 * params.mass_kg * float(s.v[:3] @ s.v[:3]) + 0.5 * float(w_b @ (params._inertia * w_b))


# --- saturate_wrench -------------------------------------------------------------------------


def test_saturate_scales_force_and_torque_independently() -> None:
    tau = np.array([60.0, 0.0, 80.0, 0.0, 1.0, 0.0])  # |f| = 100 N, |m| = 1 N·m
    out = saturate_wrench(tau, 30.0, 3.0)
    np.testing.assert_allclose(out[:3], tau[:3] * 0.3)
    np.testing.assert_allclose(out[3:], tau[3:])
    out = saturate_wrench(np.array([1.0, 2.0, 2.0, 0.0, 40.0, 30.0]), 30.0, 3.0)
    np.testing.assert_allclose(out[:3], [1.0, 2.0, 2.0])
    np.testing.assert_allclose(np.linalg.norm(out[3:]), 3.0)
    np.testing.assert_allclose(out[3:] / 3.0, [0.0, 0.8, 0.6])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_saturate_non_finite_gives_zero(bad: float) -> None:
    tau = np.array([1.0, 2.0, bad, 0.0, 0.0, 0.1])
    np.testing.assert_array_equal(saturate_wrench(tau, 30.0, 3.0), np.zeros(6))


# --- hand wrench and equilibrium -------------------------------------------------------------


def test_hand_wrench_is_spring_damper_toward_hand() -> None:
    s = MasterState(p=np.zeros(3), R=np.eye(3), v=np.array([0.1, 0, 0, 0, 0, 0.2]))
    R_hand = exp_so3([0.0, 0.0, 0.1])
    w = hand_wrench(P, s, np.array([0.01, 0.0, 0.0]), R_hand)
    np.testing.assert_allclose(w[:3], [300 * 0.01 - 15 * 0.1, 0, 0])
    np.testing.assert_allclose(w[3:], [0, 0, 10 * 0.1 - 0.3 * 0.2], atol=1e-15)
    # Moving hand: damping acts on the relative velocity.
    w2 = hand_wrench(P, s, np.zeros(3), np.eye(3), v_hand=s.v)
    np.testing.assert_allclose(w2, np.zeros(6), atol=1e-15)


def test_hand_wrench_capped_and_nan_safe() -> None:
    s = MasterState.at_rest(P)
    w = hand_wrench(P, s, np.array([10.0, 0.0, 0.0]), exp_so3([3.0, 0.0, 0.0]))
    assert np.linalg.norm(w[:3]) == pytest.approx(P.hand_max_force_N)
    assert np.linalg.norm(w[3:]) == pytest.approx(P.hand_max_torque_Nm)
    np.testing.assert_array_equal(hand_wrench(P, s, np.array([np.nan, 0, 0]), np.eye(3)), np.zeros(6))
    np.testing.assert_array_equal(hand_wrench(P, s, np.zeros(3), np.full((3, 3), np.inf)), np.zeros(6))


def test_equilibrium_offset_is_feedback_over_hand_stiffness() -> None:
    """Under a constant cue the handle is pulled off the hand by τ / K_hand."""
    p_hand = np.array([0.05, -0.02, 0.03])
    R_hand = exp_so3([0.2, -0.1, 0.3])
    F = np.array([6.0, -9.0, 12.0])  # 16.2 N < 30 N
    Mq = np.array([0.5, 0.0, -1.0])  # 1.1 N·m < 3 N·m
    s = MasterState(p=p_hand.copy(), R=R_hand.copy(), v=np.zeros(6))
    s = _run(P, s, p_hand, R_hand, np.concatenate([F, Mq]), 4000)
    np.testing.assert_allclose(s.p - p_hand, F / P.hand_stiffness_N_per_m, atol=1e-6)
    # K_r log(R_hand R_mᵀ) + m = 0  ⇒  R_m = exp(m / K_r) R_hand.
    np.testing.assert_allclose(log_so3(s.R @ R_hand.T), Mq / P.hand_rot_stiffness_Nm_per_rad, atol=1e-6)
    np.testing.assert_allclose(s.v, np.zeros(6), atol=1e-6)


def test_feedback_is_saturated_at_device_limits() -> None:
    p_hand = np.zeros(3)
    s = MasterState.at_rest(P)
    s = _run(P, s, p_hand, np.eye(3), np.array([0.0, 0.0, 500.0, 50.0, 0.0, 0.0]), 4000)
    np.testing.assert_allclose(s.p, [0.0, 0.0, P.max_force_N / P.hand_stiffness_N_per_m], atol=1e-6)
    np.testing.assert_allclose(log_so3(s.R), [P.max_torque_Nm / P.hand_rot_stiffness_Nm_per_rad, 0, 0], atol=1e-6)


def test_handle_follows_moving_hand() -> None:
    s = MasterState.at_rest(P)
    t = np.arange(2000) * DT
    for ti in t:
        p_hand = np.array([0.05 * math.sin(2 * ti), 0.0, 0.0])
        v_hand = np.array([0.1 * math.cos(2 * ti), 0, 0, 0, 0, 0])
        s = step(P, s, np.zeros(6), hand_wrench(P, s, p_hand, np.eye(3), v_hand), DT)
    assert abs(s.p[0] - 0.05 * math.sin(2 * t[-1])) < 2e-3


# --- workspace -------------------------------------------------------------------------------


def test_workspace_box_and_tilt_hold() -> None:
    params = MasterParams(workspace_center_m=(0.1, 0.0, 0.2), workspace_half_extents_m=(0.1, 0.15, 0.2))
    s = MasterState.at_rest(params)
    p_hand = np.array([2.0, -3.0, 5.0])  # far outside
    R_hand = exp_so3([0.0, 2.5, 0.0])  # beyond 60° tilt
    push = np.array([20.0, -20.0, 0.0, 0.0, 3.0, 0.0])  # the cue pushes outward too
    lo = np.array(params.workspace_center_m) - np.array(params.workspace_half_extents_m)
    hi = np.array(params.workspace_center_m) + np.array(params.workspace_half_extents_m)
    worst_p, worst_r = 0.0, 0.0
    for _ in range(3000):
        s = step(params, s, push, hand_wrench(params, s, p_hand, R_hand), DT)
        worst_p = max(worst_p, float(np.max(s.p - hi)), float(np.max(lo - s.p)))
        worst_r = max(worst_r, float(np.linalg.norm(log_so3(s.R))) - params.max_tilt_rad)
    # Never beyond the hard end stops, even at the impact.
    assert 0.0 < worst_p <= params.wall_hard_stop_m + 1e-12
    assert 0.0 < worst_r <= params.wall_hard_stop_rad + 1e-9
    # Settled against the walls: the spring walls balance the pushes (hand cap + device cap).
    assert np.linalg.norm(s.v) < 1e-3
    pen = np.maximum(s.p - hi, lo - s.p)
    f_out = np.array([params.hand_max_force_N, params.hand_max_force_N, params.hand_max_force_N]) + params.max_force_N
    assert np.all(pen <= f_out / params.wall_stiffness_N_per_m)
    tilt = float(np.linalg.norm(log_so3(s.R))) - params.max_tilt_rad
    assert tilt <= (params.hand_max_torque_Nm + params.max_torque_Nm) / params.wall_rot_stiffness_Nm_per_rad + 1e-9


def test_wall_never_pulls() -> None:
    p_out = np.array([0.25, 0.0, 0.0])  # 5 cm beyond +x wall
    s = MasterState(p=p_out, R=np.eye(3), v=np.array([-20.0, 0, 0, 0, 0, 0]))  # moving back in, fast
    w = wall_wrench(P, s)
    assert w[0] == 0.0  # would be +, i.e. pulling outward, without the clip
    s_in = MasterState(p=p_out, R=np.eye(3), v=np.zeros(6))
    assert wall_wrench(P, s_in)[0] == pytest.approx(-P.wall_stiffness_N_per_m * 0.05)
    np.testing.assert_array_equal(wall_wrench(P, MasterState.at_rest(P)), np.zeros(6))


# --- energy ----------------------------------------------------------------------------------


@pytest.mark.parametrize("inertia", [(0.005, 0.005, 0.005), (0.003, 0.006, 0.009)])
def test_free_motion_decays_monotonically(inertia: tuple[float, float, float]) -> None:
    params = MasterParams(inertia_kgm2=inertia, max_tilt_rad=3.0)  # stay clear of the walls
    s = MasterState(p=np.zeros(3), R=np.eye(3), v=np.array([0.1, -0.2, 0.05, 3.0, -2.0, 4.0]))
    e = [_kinetic(params, s)]
    for _ in range(2000):
        s = step(params, s, np.zeros(6), np.zeros(6), DT)
        e.append(_kinetic(params, s))
    de = np.diff(e)
    assert np.all(de <= 1e-15 * e[0])
    assert e[-1] < 1e-3 * e[0]


def test_no_energy_generated_without_damping() -> None:
    """Undamped, torque-free tumbling of an asymmetric handle keeps its kinetic energy."""
    params = MasterParams(
        inertia_kgm2=(0.003, 0.006, 0.009), damping_Ns_per_m=0.0, rot_damping_Nms_per_rad=0.0, max_tilt_rad=3.0
    )
    s = MasterState(p=np.zeros(3), R=np.eye(3), v=np.array([0.0, 0.0, 0.0, 3.0, -2.0, 4.0]))
    e0 = _kinetic(params, s)
    for _ in range(300):
        s = step(params, s, np.zeros(6), np.zeros(6), DT)
        assert _kinetic(params, s) <= e0 * (1 + 1e-12)


def test_hand_spring_energy_never_increases() -> None:
    params = MasterParams(inertia_kgm2=(0.004, 0.006, 0.008))
    s = MasterState(p=np.array([0.05, 0.0, 0.0]), R=exp_so3([0.3, 0.2, 0.1]), v=np.array([0.1, -0.2, 0, 3, -2, 4.0]))

    def energy(s: MasterState) -> float:
        pe = 0.5 * params.hand_stiffness_N_per_m * float(s.p @ s.p)
        pe += 0.5 * params.hand_rot_stiffness_Nm_per_rad * float(np.sum(log_so3(s.R) ** 2))
        return _kinetic(params, s) + pe

    e = [energy(s)]
    for _ in range(1500):
        s = step(params, s, np.zeros(6), hand_wrench(params, s, np.zeros(3), np.eye(3)), DT)
        e.append(energy(s))
    assert max(e[1:]) < e[0]
    assert e[-1] < 1e-6 * e[0]


# --- robustness ------------------------------------------------------------------------------


def test_nan_never_propagates() -> None:
    s = MasterState.at_rest(P)
    for tau, tau_h in (
        (np.full(6, np.nan), np.zeros(6)),
        (np.zeros(6), np.array([np.inf, 0, 0, 0, 0, 0])),
        (np.array([np.nan, 1, 1, 1, 1, 1]), np.array([0, 0, np.nan, 0, 0, 0])),
    ):
        s = step(P, s, tau, tau_h, DT)
        assert np.isfinite(s.p).all() and np.isfinite(s.R).all() and np.isfinite(s.v).all()
    broken = MasterState(p=np.array([np.nan, 0, 0]), R=np.eye(3), v=np.array([0, 0, 0, np.inf, 0, 0]))
    s = step(P, broken, np.zeros(6), np.zeros(6), DT)
    assert np.isfinite(s.p).all() and np.isfinite(s.R).all() and np.isfinite(s.v).all()
    np.testing.assert_array_equal(s.v, np.zeros(6))


def test_stable_at_the_largest_allowed_dt() -> None:
    s = MasterState.at_rest(P)
    p_hand = np.array([1.0, 0.0, 0.0])
    dt = P.max_stable_dt_s
    for _ in range(2000):
        s = step(P, s, np.zeros(6), hand_wrench(P, s, p_hand, exp_so3([2.0, 0, 0])), dt)
    assert np.linalg.norm(s.v) < 1e-3
    assert s.p[0] < 0.2 + 0.01


def test_dt_and_shape_validation() -> None:
    s = MasterState.at_rest(P)
    for dt in (0.0, -1e-3, math.nan, 1.0):
        with pytest.raises(ParameterError, match="dt"):
            step(P, s, np.zeros(6), np.zeros(6), dt)
    with pytest.raises(ShapeError):
        step(P, s, np.zeros(5), np.zeros(6), DT)
    with pytest.raises(ShapeError):
        MasterState(p=np.zeros(2), R=np.eye(3), v=np.zeros(6))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass_kg", 0.0),
        ("inertia_kgm2", (0.1, 0.0, 0.1)),
        ("hand_stiffness_N_per_m", -1.0),
        ("max_force_N", math.inf),
        ("workspace_half_extents_m", (0.1, 0.1)),
        ("max_tilt_rad", 4.0),
        ("rest_orientation_wxyz", (0.0, 0.0, 0.0, 0.0)),
    ],
)
def test_params_validation_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        MasterParams(**{field: value})  # type: ignore[arg-type]


def test_params_are_frozen_and_hashable() -> None:
    with pytest.raises(AttributeError):
        P.mass_kg = 1.0  # type: ignore[misc]
    assert hash(MasterParams()) == hash(MasterParams())
    assert MasterParams() == MasterParams()
    assert P.max_stable_dt_s > 2e-3
