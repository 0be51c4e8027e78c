"""SO(3) helpers on rotation matrices, rotation vectors and (w, x, y, z) quaternions.

Conventions (see :mod:`control`): matrices are world-from-local, quaternions are
``(w, x, y, z)`` Hamilton quaternions of the same rotation, rotation vectors are ``θu`` (rad).
This is the only module that converts to and from scipy's ``(x, y, z, w)`` order.

Three layers, each public (the other modules use them; nothing here is copied elsewhere):

- Checked functions of one rotation (``exp_so3``, ``log_so3``, ``quat_to_matrix``, ...). They
  run in the 1 ms control tick, so they avoid ``scipy.spatial.transform.Rotation`` and
  small-array numpy calls: each unpacks its input into Python floats, evaluates a closed form and
  packs one output array (a few µs per call).
- Float kernels on row-major 9-tuples (:data:`Mat3Flat`: ``to_flat``, ``exp_flat``,
  ``log_flat``, ``mul_flat``, ``mul_abt_flat``, ``trace_abt_flat``), the closed forms the
  checked functions wrap, which the other tick modules chain without building an array per
  intermediate rotation (a 3×3 numpy product alone costs about a microsecond).
- Batched kernels on ``(..., 3)``, ``(..., 4)`` and ``(..., 3, 3)`` arrays (names ending in
  ``_batch``: products, conjugates, normalisation, matrices, exponential and logarithm of
  quaternions and rotations, cross products, skew matrices, the left Jacobian of SO(3)) for the
  planning code that evaluates many samples at once (:mod:`control.quatspline`,
  :mod:`control.trajectory`, :mod:`control.arm_kinematics`). They broadcast leading shapes and do
  not validate (inner numeric code: the public entry points of those modules check shapes).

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
    "Mat3Flat",
    "cross_batch",
    "exp_flat",
    "exp_so3",
    "homogeneous",
    "left_jacobian_so3_batch",
    "log_flat",
    "log_so3",
    "log_so3_batch",
    "matrix_to_quat_batch",
    "matrix_to_quat",
    "mul_abt_flat",
    "mul_flat",
    "quat_conjugate_batch",
    "quat_flat",
    "quat_from_rotvec_batch",
    "quat_multiply",
    "quat_multiply_batch",
    "quat_normalize",
    "quat_normalize_batch",
    "quat_to_matrix",
    "quat_to_matrix_batch",
    "skew",
    "skew_batch",
    "to_flat",
    "trace_abt_flat",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

FloatArray = npt.NDArray[np.float64]
#: A 3×3 matrix as 9 Python floats in row-major order (the float kernels' currency).
Mat3Flat = tuple[float, ...] | list[float]

_SMALL_ANGLE_RAD = 1e-4
_NAN9: Mat3Flat = (math.nan,) * 9
_SMALL_LEFT_JACOBIAN_RAD = 1e-2  # below it the left Jacobian's coefficients use their Taylor series
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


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


def quat_flat(m: Mat3Flat) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)``, ``w ≥ 0``, of a row-major rotation 9-tuple (Shepperd)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
    tr = r00 + r11 + r22
    # 4 w², 4 x², 4 y² or 4 z² (whichever is largest), clamped at 0 like max(·, 0.0) would be
    if tr >= r00 and tr >= r11 and tr >= r22:
        s2 = 1.0 + tr
        s = 2.0 * math.sqrt(0.0 if s2 < 0.0 else s2)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s2 = 1.0 + r00 - r11 - r22
        s = 2.0 * math.sqrt(0.0 if s2 < 0.0 else s2)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s2 = 1.0 + r11 - r00 - r22
        s = 2.0 * math.sqrt(0.0 if s2 < 0.0 else s2)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s2 = 1.0 + r22 - r00 - r11
        s = 2.0 * math.sqrt(0.0 if s2 < 0.0 else s2)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def to_flat(R: FloatArray) -> list[float]:
    """The 9 floats of a (3, 3) array, row-major."""
    out: list[float] = R.ravel().tolist()
    return out


def mul_flat(a: Mat3Flat, b: Mat3Flat) -> Mat3Flat:
    """``a b`` of two row-major 9-tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6,
        a0 * b1 + a1 * b4 + a2 * b7,
        a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6,
        a3 * b1 + a4 * b4 + a5 * b7,
        a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6,
        a6 * b1 + a7 * b4 + a8 * b7,
        a6 * b2 + a7 * b5 + a8 * b8,
    )


def mul_abt_flat(a: Mat3Flat, b: Mat3Flat) -> Mat3Flat:
    """``a bᵀ`` of two row-major 9-tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b1 + a2 * b2,
        a0 * b3 + a1 * b4 + a2 * b5,
        a0 * b6 + a1 * b7 + a2 * b8,
        a3 * b0 + a4 * b1 + a5 * b2,
        a3 * b3 + a4 * b4 + a5 * b5,
        a3 * b6 + a4 * b7 + a5 * b8,
        a6 * b0 + a7 * b1 + a8 * b2,
        a6 * b3 + a7 * b4 + a8 * b5,
        a6 * b6 + a7 * b7 + a8 * b8,
    )


def trace_abt_flat(a: Mat3Flat, b: Mat3Flat) -> float:
    """``tr(a bᵀ)``, the sum of the elementwise products (for rotations: ``1 + 2 cos θ`` of ``a bᵀ``)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3 + a4 * b4 + a5 * b5 + a6 * b6 + a7 * b7 + a8 * b8


def exp_flat(x: float, y: float, z: float) -> Mat3Flat:
    """Row-major 9-tuple of ``exp_so3((x, y, z))`` (Rodrigues); nine NaN for a non-finite input."""
    t2 = x * x + y * y + z * z
    if not math.isfinite(t2):
        return _NAN9
    if t2 < _SMALL_ANGLE_RAD * _SMALL_ANGLE_RAD:
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return (
        1.0 - b * (y * y + z * z),
        bxy - a * z,
        bxz + a * y,
        bxy + a * z,
        1.0 - b * (x * x + z * z),
        byz - a * x,
        bxz - a * y,
        byz + a * x,
        1.0 - b * (x * x + y * y),
    )


def log_flat(m: Mat3Flat) -> tuple[float, float, float]:
    """``log_so3`` of a row-major rotation 9-tuple: ``θu = 2 atan2(‖v‖, w) v/‖v‖`` from the quaternion."""
    w, x, y, z = quat_flat(m)
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        # θ = 2 atan2(n, w) ≈ 2 n / w (1 − n²/(3w²)); w ≈ 1 here.
        f = 2.0 / w
    else:
        f = 2.0 * math.atan2(n, w) / n
    return f * x, f * y, f * z


def matrix_to_quat(R: npt.ArrayLike) -> FloatArray:
    """Unit quaternion (4,) ``(w, x, y, z)`` with ``w ≥ 0`` of the rotation matrix ``R`` (3, 3).

    Shepperd's method (branch on the largest of the trace and the diagonal), so it is accurate
    for every rotation including angles near π; ``R`` is assumed orthonormal.
    """
    return np.array(quat_flat(to_flat(_mat3(R, "R"))))


def exp_so3(rotvec: npt.ArrayLike) -> FloatArray:
    """Rotation matrix (3, 3) ``exp([θu]×)`` of the rotation vector ``rotvec`` (3,) rad (Rodrigues).

    ``exp_so3(ω dt) @ R`` advances ``R`` by a world-frame angular velocity ``ω`` (rad/s) over ``dt``.
    A non-finite ``rotvec`` gives an all-NaN matrix (no exception in the tick).
    """
    x, y, z = _vec(rotvec, 3, "rotvec").tolist()
    return np.array(exp_flat(x, y, z)).reshape(3, 3)


def log_so3(R: npt.ArrayLike) -> FloatArray:
    """Rotation vector (3,) ``θu`` rad, ``θ ∈ [0, π]``, of the rotation matrix ``R`` (3, 3).

    Inverse of :func:`exp_so3`. At exactly θ = π the sign of ``u`` is arbitrary (both are valid).
    """
    return np.array(log_flat(to_flat(_mat3(R, "R"))))


def wxyz_to_xyzw(q: npt.ArrayLike) -> FloatArray:
    """Reorder a quaternion (4,) from ``(w, x, y, z)`` to scipy's / Pinocchio's ``(x, y, z, w)``."""
    w, x, y, z = _vec(q, 4, "q").tolist()
    return np.array([x, y, z, w])


def xyzw_to_wxyz(q: npt.ArrayLike) -> FloatArray:
    """Reorder a quaternion (4,) from scipy's / Pinocchio's ``(x, y, z, w)`` to ``(w, x, y, z)``."""
    x, y, z, w = _vec(q, 4, "q").tolist()
    return np.array([w, x, y, z])


def homogeneous(R: npt.ArrayLike, t: npt.ArrayLike) -> FloatArray:
    """The (4, 4) homogeneous transform ``[[R, t], [0, 1]]`` of a rotation ``R`` (3, 3) and a translation ``t`` (3,).

    ``T_ab = homogeneous(R_ab, t_ab)`` maps frame-b coordinates to frame-a ones (``p_a = R_ab p_b + t_ab``).
    """
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


# --------------------------------------------------------------------------- batched kernels
# (..., k) arrays with broadcast leading shapes; no validation (the callers check their inputs).


def cross_batch(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross products ``a × b`` of (..., 3) arrays (faster than ``np.cross`` on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def skew_batch(v: FloatArray) -> FloatArray:
    """Cross-product matrices ``[v]×`` (..., 3, 3) of ``v`` (..., 3) (:func:`skew` of each)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1], out[..., 0, 2] = -z, y
    out[..., 1, 0], out[..., 1, 2] = z, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


def quat_multiply_batch(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton products ``a ⊗ b`` of (..., 4) wxyz arrays (:func:`quat_multiply` of each)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_conjugate_batch(q: FloatArray) -> FloatArray:
    """Conjugates ``(w, −x, −y, −z)`` (..., 4) of (..., 4) wxyz arrays (the inverses of unit ones)."""
    out = q.copy()
    out[..., 1:] *= -1.0
    return out


def quat_normalize_batch(q: FloatArray, *, w_nonnegative: bool = False) -> FloatArray:
    """Unit quaternions (..., 4) ``q/‖q‖``; with ``w_nonnegative`` the sign with ``w ≥ 0`` (same rotations).

    Non-zero ``q`` assumed (:func:`quat_normalize` checks one quaternion).
    """
    out: FloatArray = q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]
    if w_nonnegative:
        out = np.where(out[..., :1] < 0.0, -out, out)
    return out


def quat_to_matrix_batch(q: FloatArray) -> FloatArray:
    """Rotation matrices (..., 3, 3) world-from-local of (..., 4) wxyz quaternions (normalised inside).

    ``R = I + s [[−(y² + z²), xy − wz, xz + wy], ...]`` with ``s = 2/‖q‖²`` (the formula of
    :func:`quat_to_matrix`, grouped for arrays).
    """
    n2 = np.einsum("...i,...i->...", q, q)
    s = 2.0 / n2
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = 1.0 - s * (y * y + z * z)
    out[..., 0, 1] = s * (x * y - w * z)
    out[..., 0, 2] = s * (x * z + w * y)
    out[..., 1, 0] = s * (x * y + w * z)
    out[..., 1, 1] = 1.0 - s * (x * x + z * z)
    out[..., 1, 2] = s * (y * z - w * x)
    out[..., 2, 0] = s * (x * z - w * y)
    out[..., 2, 1] = s * (y * z + w * x)
    out[..., 2, 2] = 1.0 - s * (x * x + y * y)
    return out


def quat_from_rotvec_batch(theta: FloatArray) -> FloatArray:
    """Unit quaternions (..., 4) of the rotations by the rotation vectors ``theta`` (..., 3) rad.

    ``(cos(‖θ‖/2), sin(‖θ‖/2) θ/‖θ‖)``, i.e. ``exp(θ/2)`` of seed 000's Appendix A
    (:func:`control.quatspline.quat_exp` of half the rotation vector); ``sin(‖θ‖/2)/‖θ‖`` is
    exact in floating point for every ``‖θ‖ > 0`` (no Taylor branch needed) and ½ at 0.
    ``quat_to_matrix(quat_from_rotvec_batch(θ)) == exp_so3(θ)``.
    """
    a = np.sqrt(np.einsum("...i,...i->...", theta, theta))
    half = 0.5 * a
    pos = a > 0.0
    k = np.where(pos, np.sin(half) / np.where(pos, a, 1.0), 0.5)
    out = np.empty((*theta.shape[:-1], 4))
    out[..., 0] = np.cos(half)
    out[..., 1:] = k[..., None] * theta
    return out


def matrix_to_quat_batch(R: FloatArray) -> FloatArray:
    """Unit quaternions (..., 4) ``(w, x, y, z)`` with ``w ≥ 0`` of rotation matrices (..., 3, 3):
    :func:`matrix_to_quat` of each, by the same branch (Shepperd's: the largest of the trace and
    the diagonal), all four candidates computed and the branch's one picked."""
    Ra = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = Ra[..., 0, 0], Ra[..., 0, 1], Ra[..., 0, 2]
    m10, m11, m12 = Ra[..., 1, 0], Ra[..., 1, 1], Ra[..., 1, 2]
    m20, m21, m22 = Ra[..., 2, 0], Ra[..., 2, 1], Ra[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack(
        [
            np.stack([1.0 + tr, m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            np.stack([m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21], -1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22], -1),
        ],
        -2,
    )  # (..., 4 branches, 4)
    k = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize_batch(q, w_nonnegative=True)


def log_so3_batch(R: FloatArray) -> FloatArray:
    """Rotation vectors ``θu`` (..., 3) rad of rotations (..., 3, 3) at angles below π.

    ``w = vee(R − Rᵀ)/2 = sin θ u`` and ``cos θ = (tr R − 1)/2``, so ``θu = atan2(‖w‖, cos θ) w/‖w‖``;
    exact for every θ < π (the direction is lost only at π itself, where :func:`log_so3` is the
    one to use). Meant for small rotations: IK errors and finite differences.
    """
    w = 0.5 * np.stack((R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]), axis=-1)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    s = np.sqrt(np.einsum("...i,...i->...", w, w))
    theta = np.arctan2(s, c)
    small = s < 1e-12
    k = np.where(small, 1.0, theta / np.where(small, 1.0, s))
    out: FloatArray = k[..., None] * w
    return out


def left_jacobian_so3_batch(phi: FloatArray, inverse: bool = False) -> FloatArray:
    """Left Jacobians of SO(3) ``J_l(φ)`` (or their inverses), (..., 3, 3) of ``φ`` (..., 3) rad.

    ``Exp(φ + dφ) = Exp(J_l(φ) dφ) Exp(φ)`` to first order, with ``θ = ‖φ‖``, ``K = [φ]×``,
    ``K² = φ φᵀ − θ² I``::

        J_l(φ)   = I + (1 − cos θ)/θ² K + (θ − sin θ)/θ³ K²,
        J_l(φ)⁻¹ = I − ½ K + (1/θ² − cot(θ/2)/(2θ)) K²        (finite up to θ = π: cot(π/2) = 0).

    Taylor coefficients below ``θ = 1e-2``: ``½ − θ²/24 + θ⁴/720``, ``1/6 − θ²/120 + θ⁴/5040`` and
    ``1/12 + θ²/720 + θ⁴/30240``. ``J_l(φ) φ = φ``; ``J_r(φ) = J_l(−φ) = J_l(φ)ᵀ``.
    """
    t2 = np.einsum("...i,...i->...", phi, phi)
    t = np.sqrt(t2)
    small = t < _SMALL_LEFT_JACOBIAN_RAD
    ts = np.where(small, 1.0, t)
    K = skew_batch(phi)
    K2 = phi[..., :, None] * phi[..., None, :] - t2[..., None, None] * _EYE3
    if inverse:
        a = np.full_like(t, -0.5)
        b = np.where(small, 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0, 1.0 / ts**2 - 0.5 / (ts * np.tan(0.5 * ts)))
    else:
        half = np.sin(0.5 * ts)
        a = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 2.0 * half * half / ts**2)
        b = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - np.sin(ts)) / ts**3)
    out: FloatArray = _EYE3 + a[..., None, None] * K + b[..., None, None] * K2
    return out
