"""The compiled kernels (control.kernels) agree with their SciPy references, to rounding.

Inputs: the Viper s850's world Jacobians at random joint angles (regular, and within 1e-6 rad
and exactly at its wrist singularity q5 = 0), random matrices, and the hostile ones (NaN, inf,
overflowing entries, a zero column), where both sides must take the same fall-back.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control import kernels
from control.arm_kinematics import _det_and_gradient_cofactors, _det_and_gradient_reference, det_and_gradient
from control.constraints import ConstraintParams, _cue_reference, constraint_cue
from control.coupling import CouplingParams, _slave_twist_reference, anchor, slave_twist
from control.dls import SlaveLimits, _dls_reference, _slave_reference, dls_joint_velocity, slave_joint_velocity
from control.errors import ParameterError, ShapeError
from control.master import MasterParams, MasterState, _hand_wrench_reference, _step_reference, hand_wrench, step
from control.rotations import exp_so3, quat_multiply_batch
from tests.control.viper_model import build_viper

RNG_SEED = 20261217


def _viper_jacobians(n: int, *, wrist_q5: float | None = None) -> list[np.ndarray]:
    model, _, tcp = build_viper()
    data = model.createData()
    rng = np.random.default_rng(RNG_SEED)
    out = []
    for _ in range(n):
        q = rng.uniform(-math.pi, math.pi, 6)
        if wrist_q5 is not None:
            q[4] = wrist_q5
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        out.append(pin.getFrameJacobian(model, data, tcp, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy())
        out.append(pin.getFrameJacobian(model, data, tcp, pin.ReferenceFrame.WORLD).copy())
    return out


def _inputs() -> list[np.ndarray]:
    rng = np.random.default_rng(RNG_SEED + 1)
    mats = _viper_jacobians(40) + _viper_jacobians(10, wrist_q5=1e-6) + _viper_jacobians(10, wrist_q5=0.0)
    mats += [rng.normal(size=(6, 6)) for _ in range(40)]
    mats += [np.asfortranarray(m) for m in mats[:10]]  # Pinocchio's layout
    return mats


def _scale(a: np.ndarray) -> float:
    return float(np.max(np.abs(a))) + 1e-300


@pytest.mark.parametrize("damping_max,sigma_threshold", [(0.05, 0.05), (0.2, 0.5)])
def test_dls_kernel_matches_the_lapack_reference(damping_max: float, sigma_threshold: float) -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    for J in _inputs():
        v = rng.normal(size=6)
        ref = _dls_reference(np.asarray(J), v, damping_max, sigma_threshold)
        got = dls_joint_velocity(J, v, damping_max=damping_max, sigma_threshold=sigma_threshold)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * _scale(ref))


def test_cue_kernel_matches_the_lapack_reference() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    for params in (ConstraintParams(), ConstraintParams(max_force_N=0.5, max_torque_Nm=0.05)):
        for J in _inputs():
            g = rng.normal(size=6) * 10.0
            ref = _cue_reference(params, g, np.asarray(J))
            got = constraint_cue(params, g, J)
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * _scale(ref))


def test_det_kernel_matches_the_lapack_reference() -> None:
    for J in _inputs():
        det_ref, grad_ref = _det_and_gradient_reference(np.asarray(J))
        det, grad = det_and_gradient(J)
        scale = max(abs(det_ref), _scale(np.array(grad_ref)), 1e-12)
        assert abs(det - det_ref) <= 1e-10 * scale
        np.testing.assert_allclose(grad, grad_ref, rtol=0, atol=1e-10 * scale)


def test_hostile_inputs_take_the_same_fallbacks() -> None:
    params = ConstraintParams()
    v = np.ones(6)
    singular = np.random.default_rng(0).normal(size=(6, 6))
    singular[:, 2] = 0.0  # an exactly zero column: a zero pivot
    for bad in (np.nan, np.inf, 1e200):
        J = np.eye(6)
        J[1, 3] = bad
        np.testing.assert_array_equal(dls_joint_velocity(J, v), _dls_reference(J, v, 0.05, 0.05))
        np.testing.assert_array_equal(constraint_cue(params, v, J), _cue_reference(params, v, J))
        if not math.isfinite(bad):
            det, grad, ok = kernels.det_grad(J)
            assert not ok
    # rank-deficient J: the DLS falls back to damping, both sides alike
    np.testing.assert_allclose(dls_joint_velocity(singular, v), _dls_reference(singular, v, 0.05, 0.05), atol=1e-9)
    det, grad, ok = kernels.det_grad(singular)
    assert not ok
    assert det_and_gradient(singular) == _det_and_gradient_cofactors(singular)


def test_read_only_and_non_float64_inputs_are_taken() -> None:
    J = _viper_jacobians(1)[0]
    v = np.arange(6.0)
    ref_q, ref_c, ref_d = dls_joint_velocity(J, v), constraint_cue(ConstraintParams(), v, J), det_and_gradient(J)
    J_ro, v_ro = J.copy(), v.copy()
    J_ro.setflags(write=False)
    v_ro.setflags(write=False)
    np.testing.assert_array_equal(dls_joint_velocity(J_ro, v_ro), ref_q)
    np.testing.assert_array_equal(constraint_cue(ConstraintParams(), v_ro, J_ro), ref_c)
    assert det_and_gradient(J_ro) == ref_d
    assert det_and_gradient(np.eye(6, dtype=np.float32)) == det_and_gradient(np.eye(6))


def test_cholesky_refuses_what_is_not_positive_definite() -> None:
    A = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and -1
    x, ok = kernels.chol_solve6(A.copy(), np.ones(2))
    assert not ok and not x.any()
    S = np.array([[4.0, 2.0], [2.0, 3.0]])
    x, ok = kernels.chol_solve6(S.copy(), np.array([1.0, 2.0]))
    assert ok
    np.testing.assert_allclose(S @ x, [1.0, 2.0], atol=1e-14)


def _slave_cases() -> list[tuple[np.ndarray, np.ndarray, float, np.ndarray | None, np.ndarray]]:
    """(J, v_s, H, dH_dq, q): random twists and gradients, costs below and above the block, joints at
    and beyond their limits, fast twists that hit the speed limits."""
    rng = np.random.default_rng(RNG_SEED + 2)
    lim = SlaveLimits()
    lo, hi = np.array(lim.q_min_rad), np.array(lim.q_max_rad)
    cases = []
    for k, J in enumerate(_viper_jacobians(25) + _viper_jacobians(5, wrist_q5=0.0)):
        v = rng.normal(size=6) * (10.0 if k % 3 == 0 else 0.2)
        g = rng.normal(size=6)
        H = (0.1, 0.5, 5.0)[k % 3]
        q = rng.uniform(lo, hi)
        if k % 5 == 0:
            q[k % 6] = hi[k % 6] - 1e-4  # at the upper limit (inside the margin)
        if k % 7 == 0:
            q[(k + 1) % 6] = lo[(k + 1) % 6] - 0.01  # beyond the lower limit
        cases.append((J, v, H, g if k % 4 else None, q))
    return cases


def test_slave_kernel_matches_the_reference_composition() -> None:
    lim = SlaveLimits()
    for J, v, H, g, q in _slave_cases():
        got = slave_joint_velocity(lim, J, v, H, g, q)
        ref = _slave_reference(lim, J, v, H, g, q)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * _scale(ref))
        assert np.all(np.abs(got) <= np.array(lim.qdot_max_rad_s) * (1 + 1e-12))
        nxt = q + got * lim.dt_s  # the next step stays inside the limits (or does not move outward)
        assert np.all((nxt <= lim._hi + 1e-12) | (got <= 0.0)) and np.all((nxt >= lim._lo - 1e-12) | (got >= 0.0))


def test_slave_kernel_blocks_only_what_raises_the_cost() -> None:
    lim = SlaveLimits(H_block=0.3)
    J, q = np.eye(6), np.zeros(6)
    g = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    up, down = np.array([0.1, 0.1, 0, 0, 0, 0]), np.array([-0.1, 0.1, 0, 0, 0, 0])
    np.testing.assert_allclose(slave_joint_velocity(lim, J, up, 1.0, g, q), [0.0, 0.1, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(slave_joint_velocity(lim, J, down, 1.0, g, q), down, atol=1e-15)
    np.testing.assert_allclose(slave_joint_velocity(lim, J, up, 0.2, g, q), up, atol=1e-15)  # below the block
    np.testing.assert_allclose(slave_joint_velocity(lim, J, up, 1.0, None, q), up, atol=1e-15)  # no gradient


def test_slave_kernel_hostile_inputs() -> None:
    lim = SlaveLimits()
    J, q = _viper_jacobians(1)[0], np.zeros(6)
    for bad in (np.nan, np.inf):
        v = np.ones(6)
        v[2] = bad
        np.testing.assert_array_equal(slave_joint_velocity(lim, J, v, 0.0, None, q), np.zeros(6))
        np.testing.assert_array_equal(_slave_reference(lim, J, v, 0.0, None, q), np.zeros(6))
        g = np.ones(6)
        g[0] = bad  # a broken gradient never blocks (nor moves) more than the reference does
        np.testing.assert_allclose(
            slave_joint_velocity(lim, J, np.full(6, 0.1), 1.0, g, q),
            _slave_reference(lim, J, np.full(6, 0.1), 1.0, g, q),
        )
    ro = np.full(6, 0.1)
    ro.setflags(write=False)
    np.testing.assert_array_equal(
        slave_joint_velocity(lim, J, ro, 0.0, ro, ro),
        slave_joint_velocity(lim, J, ro.copy(), 0.0, ro.copy(), ro.copy()),
    )
    with pytest.raises(ShapeError):
        slave_joint_velocity(lim, J, np.zeros(5), 0.0, None, q)
    for bad_limits in (
        {"margin_rad": -1.0},
        {"margin_rad": 4.0},
        {"qdot_max_rad_s": (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)},
        {"dt_s": 0.0},
        {"H_block": math.nan},
    ):
        with pytest.raises(ParameterError):
            SlaveLimits(**bad_limits)  # type: ignore[arg-type]
    with pytest.raises(ShapeError):
        SlaveLimits(q_min_rad=(0.0,) * 5)


def _master_cases() -> list[tuple[MasterParams, MasterState, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(params, state, tau, tau_h, p_hand, R_hand): inside the workspace, in the spring walls, past the
    hard stops, tilted past the tilt wall and its stop, spinning with an anisotropic inertia, and
    with saturating and non-finite wrenches."""
    rng = np.random.default_rng(RNG_SEED + 3)
    params = [
        MasterParams(),
        MasterParams(
            inertia_kgm2=(0.004, 0.007, 0.01),
            workspace_center_m=(0.55, -0.15, 0.32),
            workspace_half_extents_m=(0.45, 0.62, 0.42),
            rest_orientation_wxyz=(0.0, 1.0, 0.0, 0.0),
            max_tilt_rad=math.radians(150.0),
        ),
    ]
    out = []
    for k in range(120):
        prm = params[k % 2]
        c, h = np.array(prm.workspace_center_m), np.array(prm.workspace_half_extents_m)
        reach = (0.5, 1.01, 1.03, 1.2)[k % 4]  # inside, in the wall, near and past the hard stop
        p = c + rng.uniform(-1, 1, 3) * h * reach
        tilt = (0.3, 1.0, 1.02, 1.3)[(k // 4) % 4] * (prm.max_tilt_rad + prm.wall_hard_stop_rad)
        axis = rng.normal(size=3)
        R = exp_so3(tilt * axis / np.linalg.norm(axis)) @ prm._R_rest
        v = rng.normal(size=6) * (0.2, 0.2, 0.2, 3.0, 3.0, 3.0)
        tau = rng.normal(size=6) * (40.0 if k % 3 == 0 else 5.0)
        tau_h = rng.normal(size=6) * 10.0
        if k % 17 == 0:
            tau[k % 6] = math.nan
        if k % 19 == 0:
            tau_h[(k + 2) % 6] = math.inf
        p_hand = p + rng.normal(size=3) * 0.05
        R_hand = exp_so3(rng.normal(size=3) * 0.5) @ R
        if k % 23 == 0:
            p_hand[1] = math.nan
        out.append((prm, MasterState(p=p, R=R, v=v), tau, tau_h, p_hand, R_hand))
    return out


def test_master_kernels_match_the_scalar_reference() -> None:
    dt = 1e-3
    for prm, st, tau, tau_h, p_hand, R_hand in _master_cases():
        np.testing.assert_allclose(
            hand_wrench(prm, st, p_hand, R_hand),
            _hand_wrench_reference(prm, st, p_hand, R_hand),
            rtol=1e-12,
            atol=1e-12,
        )
        got, ref = step(prm, st, tau, tau_h, dt), _step_reference(prm, st, tau, tau_h, dt)
        for a, b in ((got.p, ref.p), (got.R, ref.R), (got.v, ref.v)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_master_kernel_recovers_as_the_reference_does() -> None:
    prm = MasterParams()
    broken = MasterState(p=np.array([0.0, math.nan, 0.0]), R=np.eye(3), v=np.zeros(6))
    got, ref = (
        step(prm, broken, np.zeros(6), np.zeros(6), 1e-3),
        _step_reference(prm, broken, np.zeros(6), np.zeros(6), 1e-3),
    )
    for a, b in ((got.p, ref.p), (got.R, ref.R), (got.v, ref.v)):
        np.testing.assert_array_equal(a, b)
    ro = np.ones(6)
    ro.setflags(write=False)
    st = MasterState.at_rest(prm)
    np.testing.assert_array_equal(step(prm, st, ro, ro, 1e-3).v, _step_reference(prm, st, ro, ro, 1e-3).v)
    with pytest.raises(ShapeError):
        step(prm, st, np.zeros(5), np.zeros(6), 1e-3)


@pytest.mark.parametrize("st,sr", [(1.0, 1.0), (0.5, 2.0), (2.0, 0.3)])
def test_coupling_kernel_matches_the_scalar_reference(st: float, sr: float) -> None:
    rng = np.random.default_rng(RNG_SEED + 4)
    params = CouplingParams(scale_translation=st, scale_rotation=sr)
    for k in range(60):
        big = math.pi - 1e-6 if k % 10 == 0 else 1.0  # near-half-turn offsets too
        rot = [exp_so3(rng.normal(size=3) * big / math.sqrt(3)) for _ in range(4)]
        p = [rng.normal(size=3) for _ in range(4)]
        a = anchor(p[0], rot[0], p[1], rot[1])
        v_m = rng.normal(size=6)
        got = slave_twist(params, a, p[2], rot[2], v_m, p[3], rot[3])
        ref = _slave_twist_reference(params, a, p[2], rot[2], v_m, p[3], rot[3])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(slave_twist(params, a, p[2], rot[2], v_m, p[3], rot[3], clutch_engaged=True), 0.0)


def test_geom_quat_kernel_matches_the_batched_product() -> None:
    rng = np.random.default_rng(RNG_SEED + 5)
    xquat = rng.normal(size=(12, 4))
    xquat /= np.linalg.norm(xquat, axis=1, keepdims=True)
    xquat[0] = (1.0, 0.0, 0.0, 0.0)
    xquat[1] = (0.0, 1.0, 0.0, 0.0)  # a half turn: w = 0 in the product with the identity
    body = rng.integers(0, 12, size=40).astype(np.int64)
    body[:2] = (0, 1)
    local = rng.normal(size=(40, 4))
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    local[:2] = (1.0, 0.0, 0.0, 0.0)
    ref = quat_multiply_batch(xquat[body], local)
    ref *= np.sign(ref[:, :1] + (ref[:, :1] == 0.0))
    np.testing.assert_allclose(kernels.geom_quats(xquat, body, local), ref, rtol=0, atol=1e-15)
    assert kernels.geom_quats(xquat, body[:0], local[:0]).shape == (0, 4)


@pytest.mark.parametrize("fade", [0.0, 0.3, 1.0])
def test_tank_cue_kernel_matches_the_reference(fade: float) -> None:
    from control.learned import cue_step

    rng = np.random.default_rng(7)
    R_rest = exp_so3([0.0, math.pi, 0.0])
    for k in range(50):
        A = rng.normal(size=(6, 6))
        K_i = A @ A.T * 50.0
        B_i = np.diag(rng.uniform(1.0, 30.0, 6))
        K_prev = (k % 3 != 0) * (A @ A.T * 40.0)  # also from zero: a jump the tank must pay
        args = (
            rng.normal(scale=0.1, size=6), rng.normal(size=6), K_i, B_i, fade, K_prev,
            rng.normal(scale=0.01, size=6), float(rng.uniform(0.0, 0.5)), 0.5,
            rng.normal(scale=0.1, size=3), exp_so3(rng.normal(scale=0.3, size=3)) @ R_rest,
            rng.normal(size=6), R_rest, 1e-3,
        )  # fmt: skip
        ref = cue_step(*args)
        x_d = args[0]
        got = kernels.tank_cue(x_d[:3], exp_so3(x_d[3:]) @ R_rest, *args[1:12], args[13])
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
        assert 0.0 <= got[3] <= 0.5


def test_pose_rows_kernel_matches_matrix_to_quat() -> None:
    from control.rotations import matrix_to_quat

    rng = np.random.default_rng(9)
    hostile = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    Rs = hostile + [exp_so3(rng.normal(size=3) * s) for s in (0.1, 1.0, 3.0) for _ in range(20)]
    Rs += [exp_so3(rng.normal(size=3) / np.linalg.norm(rng.normal(size=3)) * (math.pi - 1e-9))]  # near π
    out = np.zeros(21).reshape(3, 7)
    for i in range(0, len(Rs) - 2, 3):
        ps = rng.normal(size=(3, 3))
        kernels.pose_rows(out, ps[0], Rs[i], ps[1], Rs[i + 1], ps[2], Rs[i + 2])
        for k in range(3):
            np.testing.assert_array_equal(out[k, :3], ps[k])
            np.testing.assert_allclose(out[k, 3:], matrix_to_quat(Rs[i + k]), rtol=0, atol=1e-15)
