"""SO(3) helpers on rotation matrices, rotation vectors and (w, x, y, z) quaternions.

Conventions (see :mod:`control`): matrices are world-from-local, quaternions are
``(w, x, y, z)`` Hamilton quaternions of the same rotation, rotation vectors are ``θu`` (rad).
This is the only module that converts to and from scipy's ``(x, y, z, w)`` order.

The functions run in the 1 ms control tick, so they avoid ``scipy.spatial.transform.Rotation``
and small-array numpy calls: each unpacks its input into Python floats, evaluates a closed form
and packs one output array (a few µs per call).

- ``exp_so3``: Rodrigues, ``R = I + (sin θ/θ)[u]× θ + ((1 − cos θ)/θ²)([θu]×)²``, with Taylor
  coefficients for θ < 1e-4 rad.
- ``log_so3``: through the quaternion (Shepperd's branch on the largest of trace and diagonal),
  ``θu = 2 atan2(‖v‖, w) v/‖v‖`` with ``w ≥ 0``; well conditioned near 0 and near π (an
  ``arccos`` of the trace would lose half the digits near both).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError

__all__ = [
    "exp_so3",
    "log_so3",
    "matrix_to_quat",
    "quat_multiply",
    "quat_normalize",
    "quat_to_matrix",
    "skew",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

FloatArray = npt.NDArray[np.float64]

_SMALL_ANGLE_RAD = 1e-4


def _vec(a: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def _mat3(a: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (3, 3):
        raise ShapeError(f"{name} must have shape (3, 3), got {arr.shape}")
    return arr


def skew(v: npt.ArrayLike) -> FloatArray:
    """Cross-product matrix ``[v]×`` (3, 3) of ``v`` (3,): ``skew(a) @ b == cross(a, b)``."""
    x, y, z = _vec(v, 3, "v").tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_normalize(q: npt.ArrayLike) -> FloatArray:
    """Unit quaternion (4,) ``(w, x, y, z)`` of ``q`` (4,); raises if the norm is 0 or not finite."""
    w, x, y, z = _vec(q, 4, "q").tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ParameterError(f"quaternion norm must be finite and > 0, got {n}")
    return np.array([w / n, x / n, y / n, z / n])


def quat_multiply(q1: npt.ArrayLike, q2: npt.ArrayLike) -> FloatArray:
    """Hamilton product ``q1 ⊗ q2`` (4,) of two ``(w, x, y, z)`` quaternions (4,).

    As matrices: ``quat_to_matrix(q1 ⊗ q2) == quat_to_matrix(q1) @ quat_to_matrix(q2)``.
    """
    w1, x1, y1, z1 = _vec(q1, 4, "q1").tolist()
    w2, x2, y2, z2 = _vec(q2, 4, "q2").tolist()
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_to_matrix(q: npt.ArrayLike) -> FloatArray:
    """Rotation matrix (3, 3) world-from-local of the quaternion ``q`` (4,) ``(w, x, y, z)``.

    ``q`` need not be exactly unit: the formula divides by ``‖q‖²``, so the result is orthonormal
    for any non-zero ``q``; raises :class:`ParameterError` for a zero or non-finite ``q``.
    """
    w, x, y, z = _vec(q, 4, "q").tolist()
    n2 = w * w + x * x + y * y + z * z
    if not (n2 > 0.0 and math.isfinite(n2)):
        raise ParameterError(f"quaternion norm must be finite and > 0, got {math.sqrt(n2)}")
    s = 2.0 / n2
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    return np.array(
        [
            [1.0 - yy - zz, xy - wz, xz + wy],
            [xy + wz, 1.0 - xx - zz, yz - wx],
            [xz - wy, yz + wx, 1.0 - xx - yy],
        ]
    )


def _matrix_to_quat_floats(R: FloatArray) -> tuple[float, float, float, float]:
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    tr = r00 + r11 + r22
    if tr >= r00 and tr >= r11 and tr >= r22:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 0.0))
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 0.0))
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def matrix_to_quat(R: npt.ArrayLike) -> FloatArray:
    """Unit quaternion (4,) ``(w, x, y, z)`` with ``w ≥ 0`` of the rotation matrix ``R`` (3, 3).

    Shepperd's method (branch on the largest of the trace and the diagonal), so it is accurate
    for every rotation including angles near π; ``R`` is assumed orthonormal.
    """
    return np.array(_matrix_to_quat_floats(_mat3(R, "R")))


def exp_so3(rotvec: npt.ArrayLike) -> FloatArray:
    """Rotation matrix (3, 3) ``exp([θu]×)`` of the rotation vector ``rotvec`` (3,) rad (Rodrigues).

    ``exp_so3(ω dt) @ R`` advances ``R`` by a world-frame angular velocity ``ω`` (rad/s) over ``dt``.
    A non-finite ``rotvec`` gives an all-NaN matrix (no exception in the tick).
    """
    x, y, z = _vec(rotvec, 3, "rotvec").tolist()
    t2 = x * x + y * y + z * z
    if not math.isfinite(t2):
        return np.full((3, 3), math.nan)
    if t2 < _SMALL_ANGLE_RAD * _SMALL_ANGLE_RAD:
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array(
        [
            [1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y],
            [bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x],
            [bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def log_so3(R: npt.ArrayLike) -> FloatArray:
    """Rotation vector (3,) ``θu`` rad, ``θ ∈ [0, π]``, of the rotation matrix ``R`` (3, 3).

    Inverse of :func:`exp_so3`. At exactly θ = π the sign of ``u`` is arbitrary (both are valid).
    """
    w, x, y, z = _matrix_to_quat_floats(_mat3(R, "R"))
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        # θ = 2 atan2(n, w) ≈ 2 n / w (1 − n²/(3w²)); w ≈ 1 here.
        f = 2.0 / w
    else:
        f = 2.0 * math.atan2(n, w) / n
    return np.array([f * x, f * y, f * z])


def wxyz_to_xyzw(q: npt.ArrayLike) -> FloatArray:
    """Reorder a quaternion (4,) from ``(w, x, y, z)`` to scipy's / Pinocchio's ``(x, y, z, w)``."""
    w, x, y, z = _vec(q, 4, "q").tolist()
    return np.array([x, y, z, w])


def xyzw_to_wxyz(q: npt.ArrayLike) -> FloatArray:
    """Reorder a quaternion (4,) from scipy's / Pinocchio's ``(x, y, z, w)`` to ``(w, x, y, z)``."""
    x, y, z, w = _vec(q, 4, "q").tolist()
    return np.array([w, x, y, z])
