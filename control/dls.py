"""Slave twist to joint velocities: damped least squares and joint position/velocity limits.

The slave of seed 001 is velocity-controlled at its end-effector (§3.2.1, eq. 3 gives ``v_s``).
The joint command is the damped-least-squares (DLS, singularity-robust) inverse

    q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v_s,

with ``J`` (6, 6) the world-aligned gripper Jacobian (``v_s = J q̇``) and a damping that is zero
away from singularities and grows as the smallest singular value ``σ_min`` of ``J`` drops
below a threshold ``ε`` (the schedule of Chiaverini, 1997; Nakamura & Hanafusa, 1986, schedule
the damping on the manipulability measure instead):

    λ² = 0                                  if σ_min ≥ ε,
    λ² = (1 − (σ_min/ε)²) λ_max²            otherwise.

Along a singular direction the DLS gain ``σ/(σ² + λ²)`` is at most ``1/(2λ)``, so joint speeds
stay bounded at the singularity, at the price of a tracking error there (the coupling's λ term
of eq. 3 takes it up once the arm leaves it). ``J``'s singular values mix units (the three
translational rows are in m/rad, the rotational ones dimensionless); for the Viper s850 at the
rest pose they span 1.8 to 0.19, and the defaults ``ε = 0.05``, ``λ_max = 0.05`` only act
within a few degrees of a singularity.

:func:`limit_joint_velocity` then enforces the joint limits of the next step (with a margin)
and the joint speed limits (Viper s850: 250/250/250/375/375/600 °/s). The Viper s850's limits
are declared here once: :data:`VIPER_QDOT_MAX_RAD_S`, :data:`VIPER_Q_MIN_RAD`, :data:`VIPER_Q_MAX_RAD`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.linalg import blas, lapack

from control.errors import ParameterError, ShapeError

__all__ = [
    "VIPER_QDOT_MAX_RAD_S",
    "VIPER_Q_MAX_RAD",
    "VIPER_Q_MIN_RAD",
    "dls_damping",
    "dls_joint_velocity",
    "limit_joint_velocity",
]

FloatArray = npt.NDArray[np.float64]

_Six = tuple[float, float, float, float, float, float]


def _deg6(values: tuple[float, ...]) -> _Six:
    a, b, c, d, e, f = (math.radians(v) for v in values)
    return (a, b, c, d, e, f)


#: Viper s850 joint speed limits (6,) rad/s: 250, 250, 250, 375, 375, 600 °/s.
VIPER_QDOT_MAX_RAD_S: tuple[float, ...] = tuple(math.radians(v) for v in (250.0, 250.0, 250.0, 375.0, 375.0, 600.0))
#: Viper s850 software joint limits (6,) rad: ±170°, −190..45°, −29..256°, ±190°, ±120°, ±360°
#: (the defaults of the constraint costs, :mod:`control.constraints` and :mod:`control.plan_cost`).
VIPER_Q_MIN_RAD: _Six = _deg6((-170.0, -190.0, -29.0, -190.0, -120.0, -360.0))
VIPER_Q_MAX_RAD: _Six = _deg6((170.0, 45.0, 256.0, 190.0, 120.0, 360.0))


def dls_damping(sigma_min: float, damping_max: float, sigma_threshold: float) -> float:
    """Squared damping ``λ²`` for the smallest singular value ``sigma_min`` (module docstring)."""
    if sigma_min >= sigma_threshold:
        return 0.0
    r = sigma_min / sigma_threshold
    return (1.0 - r * r) * damping_max * damping_max


def dls_joint_velocity(
    J: npt.ArrayLike,
    v: npt.ArrayLike,
    *,
    damping_max: float = 0.05,
    sigma_threshold: float = 0.05,
) -> FloatArray:
    """Joint velocities ``q̇`` (6,) rad/s realising the twist ``v`` (6,) ``[ṗ; ω]`` in W at best.

    ``q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v`` with ``J`` (6, 6) world-aligned (``v = J q̇``) and ``λ²`` from
    :func:`dls_damping` (``σ_min`` from the eigenvalues of ``J Jᵀ``). Exact inverse kinematics
    (``λ = 0``) away from singularities. A non-finite ``J`` or ``v`` gives ``q̇ = 0``.
    Computed by the compiled kernel :func:`control.kernels.dls_qdot`; :func:`_dls_reference`
    (BLAS ``dsyrk`` for the upper triangle of ``J Jᵀ``, LAPACK ``dsyevd`` and ``dposv``) is the
    reference it is tested against.
    """
    Ja = np.asarray(J, dtype=np.float64)
    va = np.asarray(v, dtype=np.float64)
    if Ja.shape != (6, 6) or va.shape != (6,):
        raise ShapeError(f"J must be (6, 6) and v (6,), got {Ja.shape} and {va.shape}")
    if not (damping_max > 0.0 and math.isfinite(damping_max)):
        raise ParameterError(f"damping_max must be finite and in (0, inf), got {damping_max!r}")
    if not (sigma_threshold > 0.0 and math.isfinite(sigma_threshold)):
        raise ParameterError(f"sigma_threshold must be finite and in (0, inf), got {sigma_threshold!r}")
    from control import kernels  # numba: loaded by the processes that tick (see control.kernels)

    # (the kernels' signatures take writable arrays: a read-only view is copied)
    Ja, va = np.require(Ja, requirements="W"), np.require(va, requirements="W")
    out: FloatArray = kernels.dls_qdot(Ja, va, float(damping_max), float(sigma_threshold))
    return out


def _dls_reference(Ja: FloatArray, va: FloatArray, damping_max: float, sigma_threshold: float) -> FloatArray:
    """:func:`dls_joint_velocity` by SciPy BLAS/LAPACK: the reference of ``kernels.dls_qdot``."""
    # upper triangle of J Jᵀ (the lower one stays 0), Fortran order; dsyrk of Jᵀ, transposed,
    # takes a C-ordered J without a copy
    A = blas.dsyrk(1.0, Ja.T, trans=1)
    flat = A.ravel(order="K")  # a view (A is contiguous)
    if not math.isfinite(sum(flat.tolist()) + sum(va.tolist())):
        return np.zeros(6)
    w, _, info = lapack.dsyevd(A, compute_v=0)
    sigma_min = math.sqrt(max(float(w[0]), 0.0)) if info == 0 else 0.0
    lam2 = dls_damping(sigma_min, damping_max, sigma_threshold)
    if lam2 > 0.0:
        flat[::7] += lam2  # A's diagonal
    _, y, info = lapack.dposv(A, va)
    if info != 0:  # numerically singular although σ_min ≥ ε: fall back to full damping
        flat[::7] += damping_max * damping_max
        _, y, info = lapack.dposv(A, va)
        if info != 0:
            return np.zeros(6)
    out: FloatArray = np.dot(Ja.T, y)
    return out


def limit_joint_velocity(
    q: npt.ArrayLike,
    qdot: npt.ArrayLike,
    q_min: npt.ArrayLike,
    q_max: npt.ArrayLike,
    dt: float,
    margin_rad: float,
    qdot_max: npt.ArrayLike,
) -> FloatArray:
    """Joint velocities (6,) rad/s within speed limits whose next step stays inside the limits.

    ``q`` (6,) rad, ``qdot`` (6,) rad/s, ``q_min``/``q_max`` (6,) rad, ``dt`` s,
    ``margin_rad`` ≥ 0 rad, ``qdot_max`` (6,) or scalar rad/s.

    1. Speed: the whole vector is scaled by ``min(1, min_i qdot_max_i/|q̇_i|)`` — a common
       factor keeps the direction of the end-effector motion.
    2. Position: each joint is clipped so that ``q_i + q̇_i dt`` stays in
       ``[q_min_i + margin, q_max_i − margin]`` — per joint, so that one joint reaching its
       limit stops alone instead of freezing the arm. A joint already outside that range may
       only move back toward it (never pushed: its bound is 0, not ``(q_lim − q)/dt``).

    Step 2 only shrinks components toward 0, so both limits hold on return. NaN in ``qdot``
    counts as 0.
    """
    vmax = np.asarray(qdot_max, dtype=np.float64)
    qa, qd, lo_a, hi_a = _vec6("q", q), _vec6("qdot", qdot), _vec6("q_min", q_min), _vec6("q_max", q_max)
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ParameterError(f"dt must be finite and in (0, inf) s, got {dt!r}")
    if not (margin_rad >= 0.0 and math.isfinite(margin_rad)):
        raise ParameterError(f"margin_rad must be finite and in [0, inf), got {margin_rad!r}")
    dt, margin_rad = float(dt), float(margin_rad)  # numpy scalars would make the loops slow
    if vmax.shape == ():
        vm = [float(vmax)] * 6
    elif vmax.shape == (6,):
        vm = vmax.tolist()
    else:
        raise ShapeError(f"qdot_max must be a scalar or have shape (6,), got {vmax.shape}")
    # The checks of qdot_max and of the margin sit in the loops below, in this order (the loops
    # have no other effect before a check fails).
    # 1. Speed: one common factor (NaN counts as 0).
    v = []
    scale = 1.0
    for x, m in zip(qd, vm, strict=True):
        if not m > 0.0:
            raise ParameterError(f"qdot_max must be > 0 for every joint, got {vm!r}")
        if not math.isfinite(x):
            x = 0.0
        v.append(x)
        if abs(x) * scale > m:
            scale = m / abs(x)
    # 2. Position: x clipped to [min(0, (lo − q)/dt), max(0, (hi − q)/dt)] per joint.
    inv_dt = 1.0 / dt
    out = []
    for qi, x, lo, hi in zip(qa, v, lo_a, hi_a, strict=True):
        lo += margin_rad
        hi -= margin_rad
        if not lo < hi:
            raise ParameterError("q_min + margin_rad must be < q_max - margin_rad for every joint")
        upper = (hi - qi) * inv_dt
        lower = (lo - qi) * inv_dt
        if not lower < 0.0:
            lower = 0.0
        if not upper > 0.0:
            upper = 0.0
        x *= scale
        if x < lower:
            x = lower
        if x > upper:
            x = upper
        out.append(x)
    return np.array(out)


def _vec6(name: str, a: npt.ArrayLike) -> list[float]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (6,):
        raise ShapeError(f"{name} must have shape (6,), got {arr.shape}")
    out: list[float] = arr.tolist()
    return out
