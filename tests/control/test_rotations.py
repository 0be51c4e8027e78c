"""Property tests of control.rotations with hostile rotations (near 0, near π, w ≈ ±1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from control import rotations as rot
from control.errors import ParameterError, ShapeError
from tests.control.hostile import hostile_quats, hostile_rotvecs

ROTVECS = hostile_rotvecs()
QUATS = hostile_quats()


def _is_rotation(R: np.ndarray, tol: float = 1e-12) -> bool:
    return bool(np.allclose(R @ R.T, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1.0) < tol)


def test_exp_matches_scipy_and_is_a_rotation() -> None:
    for rv in ROTVECS:
        R = rot.exp_so3(rv)
        assert _is_rotation(R)
        np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-14)


def test_log_inverts_exp() -> None:
    for rv in ROTVECS:
        R = rot.exp_so3(rv)
        w = rot.log_so3(R)
        theta = float(np.linalg.norm(rv))
        assert np.linalg.norm(w) <= math.pi + 1e-15
        if theta < math.pi - 1e-6:
            # Near identity the matrix itself only holds ~1e-16 absolute: compare absolutely.
            np.testing.assert_allclose(w, rv, atol=1e-13, rtol=1e-12)
        else:
            # At θ ≈ π, ±u are both valid up to the rounding of R: compare through exp.
            np.testing.assert_allclose(rot.exp_so3(w), R, atol=1e-12)
            assert abs(np.linalg.norm(w) - theta) < 1e-9


def test_exp_log_roundtrip_on_matrices_near_pi() -> None:
    for rv in ROTVECS:
        R = rot.exp_so3(rv)
        np.testing.assert_allclose(rot.exp_so3(rot.log_so3(R)), R, atol=1e-13)


def test_log_is_continuous_through_small_angles() -> None:
    # No branch artefact at the 1e-12 / 1e-4 switch points.
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for a in (1e-13, 1e-12 * (1 - 1e-9), 1e-12 * (1 + 1e-9), 1e-4 * (1 - 1e-9), 1e-4 * (1 + 1e-9)):
        np.testing.assert_allclose(rot.log_so3(rot.exp_so3(a * axis)), a * axis, rtol=1e-6, atol=1e-18)


def test_lie_group_axioms() -> None:
    rng = np.random.default_rng(3)
    for rv in ROTVECS[::3]:
        R = rot.exp_so3(rv)
        np.testing.assert_allclose(rot.exp_so3(-rv), R.T, atol=1e-14)
        A = rot.exp_so3(rng.normal(size=3))
        # Adjoint: A exp(v) Aᵀ = exp(A v).
        np.testing.assert_allclose(A @ R @ A.T, rot.exp_so3(A @ rv), atol=1e-13)
        # Associativity of the product through the quaternion homomorphism.
        qa, qr = rot.matrix_to_quat(A), rot.matrix_to_quat(R)
        np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_multiply(qa, qr)), A @ R, atol=1e-13)


def test_left_increment_is_world_angular_velocity() -> None:
    # d/dt exp(t ω) R |_{t=0} = [ω]× R: the left increment integrates a world-frame ω.
    rng = np.random.default_rng(4)
    R = rot.exp_so3(rng.normal(size=3))
    omega = rng.normal(size=3)
    h = 1e-6
    dR = (rot.exp_so3(h * omega) @ R - rot.exp_so3(-h * omega) @ R) / (2 * h)
    np.testing.assert_allclose(dR, rot.skew(omega) @ R, atol=1e-8)


def test_quat_matrix_roundtrip_with_w_nonnegative() -> None:
    for q in QUATS:
        R = rot.quat_to_matrix(q)
        assert _is_rotation(R)
        ref = Rotation.from_quat(rot.wxyz_to_xyzw(q)).as_matrix()
        np.testing.assert_allclose(R, ref, atol=1e-14)
        q2 = rot.matrix_to_quat(R)
        assert q2[0] >= 0.0
        assert abs(np.linalg.norm(q2) - 1.0) < 1e-15
        # Same rotation: q2 = ±q (and exactly one sign when w ≠ 0).
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-13


def test_matrix_to_quat_matches_scipy() -> None:
    for rv in ROTVECS:
        R = rot.exp_so3(rv)
        ref = rot.xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())
        q = rot.matrix_to_quat(R)
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-14


def test_quat_multiply_identity_and_inverse() -> None:
    e = np.array([1.0, 0.0, 0.0, 0.0])
    for q in QUATS[::5]:
        np.testing.assert_allclose(rot.quat_multiply(e, q), q, atol=0)
        np.testing.assert_allclose(rot.quat_multiply(q, e), q, atol=0)
        conj = q * np.array([1.0, -1.0, -1.0, -1.0])
        np.testing.assert_allclose(rot.quat_multiply(q, conj), e, atol=1e-15)


def test_quat_normalize_and_non_unit_matrix() -> None:
    q = np.array([2.0, 0.0, 0.0, 2.0])
    np.testing.assert_allclose(rot.quat_normalize(q), q / np.linalg.norm(q))
    np.testing.assert_allclose(rot.quat_to_matrix(q), rot.quat_to_matrix(rot.quat_normalize(q)), atol=1e-15)
    for bad in (np.zeros(4), np.array([np.nan, 0, 0, 1.0]), np.array([np.inf, 0, 0, 0])):
        with pytest.raises(ParameterError):
            rot.quat_normalize(bad)
        with pytest.raises(ParameterError):
            rot.quat_to_matrix(bad)


def test_order_conversion_roundtrip() -> None:
    q = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(rot.wxyz_to_xyzw(q), [0.2, 0.3, 0.4, 0.1])
    np.testing.assert_array_equal(rot.xyzw_to_wxyz(rot.wxyz_to_xyzw(q)), q)


def test_skew_is_cross_product() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(2, 3))
    np.testing.assert_allclose(rot.skew(a) @ b, np.cross(a, b), atol=1e-15)
    np.testing.assert_array_equal(rot.skew(a), -rot.skew(a).T)


def test_non_finite_and_shapes() -> None:
    assert np.isnan(rot.exp_so3([np.inf, 0.0, 0.0])).all()
    assert np.isnan(rot.exp_so3([np.nan, 0.0, 0.0])).all()
    assert np.isnan(rot.log_so3(np.full((3, 3), np.nan))).all()
    with pytest.raises(ShapeError, match=r"\(3,\)"):
        rot.exp_so3(np.zeros(4))
    with pytest.raises(ShapeError, match=r"\(3, 3\)"):
        rot.log_so3(np.eye(4))


def test_matrix_to_quat_batch_is_matrix_to_quat_of_each() -> None:
    from control.rotations import exp_so3, matrix_to_quat, matrix_to_quat_batch

    rng = np.random.default_rng(11)
    Rs = [exp_so3(rng.normal(size=3) * 2.0) for _ in range(300)]
    Rs += [exp_so3([math.pi - 1e-9, 0.0, 0.0]), exp_so3([0.0, 0.0, math.pi - 1e-7]), np.eye(3), exp_so3([1e-12, 0, 0])]
    want = np.array([matrix_to_quat(R) for R in Rs])
    got = matrix_to_quat_batch(np.array(Rs))
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert matrix_to_quat_batch(np.array(Rs).reshape(-1, 2, 3, 3)).shape == (len(Rs) // 2, 2, 4)
