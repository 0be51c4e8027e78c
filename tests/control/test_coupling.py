"""Tests of the master/slave coupling and clutch (seed 001, eq. 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.coupling import CouplingParams, anchor, clutch_update, desired_slave_pose, slave_twist
from control.errors import ParameterError, ShapeError
from control.rotations import exp_so3, log_so3

DT = 1e-3
R_M0 = exp_so3([0.1, -0.2, 0.3])
R_S0 = exp_so3([2.5, 0.4, -1.0])  # far from R_M0: exercises the world-frame composition
P_M0 = np.array([0.05, -0.02, 0.1])
P_S0 = np.array([0.5, 0.1, 0.4])
STILL = np.zeros(6)


def _integrate(params, anc, p_m, R_m, v_m, p_s, R_s, n):
    for _ in range(n):
        v_s = slave_twist(params, anc, p_m, R_m, v_m, p_s, R_s)
        p_s = p_s + DT * v_s[:3]
        R_s = exp_so3(DT * v_s[3:]) @ R_s
    return p_s, R_s


def test_zero_twist_at_anchor_when_still() -> None:
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    v = slave_twist(CouplingParams(), anc, P_M0, R_M0, STILL, P_S0, R_S0)
    np.testing.assert_allclose(v, np.zeros(6), atol=1e-15)


@pytest.mark.parametrize("s_t", [1.0, 2.0, 0.5])
def test_translation_tracking_converges_with_scale(s_t: float) -> None:
    params = CouplingParams(gain_lambda_per_s=10.0, scale_translation=s_t)
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    dp = np.array([0.03, -0.01, 0.02])
    p_s, R_s = _integrate(params, anc, P_M0 + dp, R_M0, STILL, P_S0, R_S0, 1500)
    # e^{-λ t} = e^{-15} ≈ 3e-7 of the initial error remains.
    np.testing.assert_allclose(p_s, P_S0 + s_t * dp, atol=1e-7)
    np.testing.assert_allclose(R_s, R_S0, atol=1e-12)


@pytest.mark.parametrize("s_r", [1.0, 0.5])
def test_rotation_tracking_converges_in_world_frame(s_r: float) -> None:
    params = CouplingParams(gain_lambda_per_s=10.0, scale_rotation=s_r)
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    phi = np.array([0.4, -0.3, 0.6])  # master turned by exp(φ) in W since the anchor
    R_m = exp_so3(phi) @ R_M0
    p_s, R_s = _integrate(params, anc, P_M0, R_m, STILL, P_S0, R_S0, 1500)
    np.testing.assert_allclose(log_so3(R_s @ (exp_so3(s_r * phi) @ R_S0).T), np.zeros(3), atol=1e-6)
    np.testing.assert_allclose(p_s, P_S0, atol=1e-12)


@pytest.mark.parametrize("s_r", [1.0, 0.5, 2.0])
def test_feed_forward_alone_tracks_a_fixed_axis_rotation(s_r: float) -> None:
    """With λ = 0 the world-frame feed-forward s_r ω_m keeps the slave on R_sd exactly."""
    params = CouplingParams(gain_lambda_per_s=0.0, scale_rotation=s_r, scale_translation=2.0)
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    omega = np.array([0.3, -0.6, 0.2])
    pdot = np.array([0.01, 0.02, -0.03])
    p_s, R_s = P_S0.copy(), R_S0.copy()
    for k in range(1000):
        t = k * DT
        R_m = exp_so3(omega * t) @ R_M0
        p_m = P_M0 + pdot * t
        v_s = slave_twist(params, anc, p_m, R_m, np.concatenate([pdot, omega]), p_s, R_s)
        p_s = p_s + DT * v_s[:3]
        R_s = exp_so3(DT * v_s[3:]) @ R_s
    t = 1000 * DT
    np.testing.assert_allclose(R_s, exp_so3(s_r * omega * t) @ R_S0, atol=1e-12)
    np.testing.assert_allclose(p_s, P_S0 + 2.0 * pdot * t, atol=1e-12)


def test_paper_composition_matches_only_when_anchors_align() -> None:
    """ˢR_s,d = ˢ⁰R_sᵀ ᵐ⁰R_m gives R_sd = R_s0 R_m0ᵀ R_m, equal to Δ R_s0 iff R_s0 = R_m0."""
    R_m = exp_so3([0.4, -0.3, 0.6]) @ R_M0
    delta = R_m @ R_M0.T
    paper = R_S0 @ R_M0.T @ R_m
    assert np.abs(paper - delta @ R_S0).max() > 0.1
    paper_aligned = R_M0 @ R_M0.T @ R_m
    np.testing.assert_allclose(paper_aligned, delta @ R_M0, atol=1e-14)


def test_world_error_is_slave_error_rotated_by_R_s() -> None:
    """The paper's θu lives in S: R_s ˢθu = e_R (world), not R_sᵀ ˢθu."""
    params = CouplingParams(gain_lambda_per_s=1.0, scale_rotation=1.0)
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    R_m = exp_so3([0.2, 0.1, -0.3]) @ R_M0
    R_s = exp_so3([0.05, 0.02, 0.01]) @ R_S0
    R_sd = R_m @ R_M0.T @ R_S0
    theta_u_s = log_so3(R_s.T @ R_sd)
    v = slave_twist(params, anc, P_M0, R_m, STILL, P_S0, R_s)
    np.testing.assert_allclose(v[3:], R_s @ theta_u_s, atol=1e-12)


def test_clutch_decouples_and_reanchors_without_jump() -> None:
    params = CouplingParams()
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    # Pressed: zero twist whatever the master does.
    p_m, R_m = P_M0 + np.array([0.1, 0.0, 0.0]), exp_so3([0.0, 0.5, 0.0]) @ R_M0
    v_m = np.array([0.2, 0.0, 0.0, 0.0, 1.0, 0.0])
    anc = clutch_update(True, False, anc, p_m, R_m, P_S0, R_S0)
    np.testing.assert_array_equal(slave_twist(params, anc, p_m, R_m, v_m, P_S0, R_S0, clutch_engaged=True), 0.0)
    # Held: anchor kept.
    assert clutch_update(True, True, anc, p_m, R_m, P_S0, R_S0) is anc
    # Released with the master still: the slave does not move.
    new = clutch_update(False, True, anc, p_m, R_m, P_S0, R_S0)
    assert new is not anc
    np.testing.assert_allclose(slave_twist(params, new, p_m, R_m, STILL, P_S0, R_S0), np.zeros(6), atol=1e-15)
    # Afterwards only motion since the release counts.
    dp = np.array([0.0, 0.01, 0.0])
    v = slave_twist(params, new, p_m + dp, R_m, STILL, P_S0, R_S0)
    np.testing.assert_allclose(v[:3], params.gain_lambda_per_s * params.scale_translation * dp)
    # Not engaged before nor now: unchanged.
    assert clutch_update(False, False, new, P_M0, R_M0, P_S0, R_S0) is new


def test_anchor_copies_its_inputs() -> None:
    p = P_M0.copy()
    anc = anchor(p, R_M0, P_S0, R_S0)
    p[0] = 99.0
    assert anc.p_m0[0] == P_M0[0]


def test_validation() -> None:
    for kw in ({"gain_lambda_per_s": -1.0}, {"scale_translation": 0.0}, {"scale_rotation": math.nan}):
        name = next(iter(kw))
        with pytest.raises(ParameterError, match=name):
            CouplingParams(**kw)
    anc = anchor(P_M0, R_M0, P_S0, R_S0)
    with pytest.raises(ShapeError, match="v_m"):
        slave_twist(CouplingParams(), anc, P_M0, R_M0, np.zeros(3), P_S0, R_S0)


@pytest.mark.parametrize(("s_t", "s_r"), [(1.0, 1.0), (2.0, 0.5)])
def test_desired_pose_is_where_the_twist_has_no_error(s_t: float, s_r: float) -> None:
    rng = np.random.default_rng(3)
    params = CouplingParams(scale_translation=s_t, scale_rotation=s_r)
    a = anchor(rng.normal(size=3), exp_so3(rng.normal(size=3)), rng.normal(size=3), exp_so3(rng.normal(size=3)))
    p_m, R_m, v_m = rng.normal(size=3), exp_so3(rng.normal(size=3)), rng.normal(size=6)
    p_sd, R_sd = desired_slave_pose(params, a, p_m, R_m)
    v = slave_twist(params, a, p_m, R_m, v_m, p_sd, R_sd)
    np.testing.assert_allclose(v, np.r_[s_t * v_m[:3], s_r * v_m[3:]], atol=1e-9)  # feed-forward only
    np.testing.assert_allclose(R_sd @ R_sd.T, np.eye(3), atol=1e-12)
