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
from control.dls import _dls_reference, dls_joint_velocity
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
