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

The tick's slave command is the three in one call, :func:`slave_joint_velocity` with its
:class:`SlaveLimits`: the DLS, :func:`block_deeper` (above a cost ``H_block`` the slave may not
move further up the cost ``H`` of seed 001 eq. 4-6) and the limits, computed by one compiled
kernel (:func:`control.kernels.slave_qdot`; :func:`_slave_reference` is the composition of the
reference functions it is tested against).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.linalg import blas, lapack

from control.errors import ParameterError, ShapeError
from control.lazy import kernels

__all__ = [
    "VIPER_QDOT_MAX_RAD_S",
    "VIPER_Q_MAX_RAD",
    "VIPER_Q_MIN_RAD",
    "SlaveLimits",
    "block_deeper",
    "dls_damping",
    "dls_joint_velocity",
    "limit_joint_velocity",
    "slave_joint_velocity",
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
    k = kernels()  # numba: loaded on first use (control.lazy)
    out: FloatArray = k.dls_qdot(Ja, va, float(damping_max), float(sigma_threshold))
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


def block_deeper(qdot: npt.ArrayLike, H: float, dH_dq: npt.ArrayLike | None, H_block: float) -> FloatArray:
    """Slave-side safety: above ``H_block`` the slave may not move further up the cost ``H``.

    The component of ``q̇`` (6,) along ``∂H/∂q`` (6,) is removed when it would increase ``H``
    (``g·q̇ > 0``); motion that lowers ``H`` or keeps it level is untouched. The operator still
    feels the cue; this only stops a hand that overpowers the device (the hand's 60 N beat the
    device's 30 N) from driving the arm into a joint limit or through a singularity, where the
    cue direction flips and the coupled loop chatters.
    """
    qd = np.asarray(qdot, dtype=np.float64)
    if dH_dq is None or H <= H_block:
        return qd
    g = np.asarray(dH_dq, dtype=np.float64)
    g2 = float(g @ g)
    gq = float(g @ qd)
    if gq <= 0.0 or g2 <= 0.0 or not np.isfinite(g2):
        return qd
    out: FloatArray = qd - (gq / g2) * g
    return out


@dataclass(frozen=True)
class SlaveLimits:
    """What bounds the slave's joint command in :func:`slave_joint_velocity` (units in the names).

    ``q_min_rad`` / ``q_max_rad`` (6,) joint limits, kept ``margin_rad`` away from; ``qdot_max_rad_s``
    (6,) speed limits; ``dt_s`` the tick; ``H_block`` the cost above which the slave may not move
    further up ``H`` (:func:`block_deeper`); ``damping_max`` and ``sigma_threshold`` the DLS
    schedule (:func:`dls_damping`).
    """

    q_min_rad: tuple[float, ...] = VIPER_Q_MIN_RAD
    q_max_rad: tuple[float, ...] = VIPER_Q_MAX_RAD
    qdot_max_rad_s: tuple[float, ...] = VIPER_QDOT_MAX_RAD_S
    margin_rad: float = math.radians(0.5)
    dt_s: float = 1e-3
    H_block: float = 0.3
    damping_max: float = 0.05
    sigma_threshold: float = 0.05
    # Derived (not init, not compared): the kernel's arrays, the margin inside the limits.
    _lo: FloatArray = field(init=False, repr=False, compare=False)
    _hi: FloatArray = field(init=False, repr=False, compare=False)
    _vmax: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo, hi, vmax = (np.array(x, dtype=np.float64) for x in (self.q_min_rad, self.q_max_rad, self.qdot_max_rad_s))
        if lo.shape != (6,) or hi.shape != (6,) or vmax.shape != (6,):
            raise ShapeError(
                f"q_min_rad, q_max_rad and qdot_max_rad_s need 6 values each, got {lo.shape}, {hi.shape}, {vmax.shape}"
            )
        if not (self.margin_rad >= 0.0 and math.isfinite(self.margin_rad)):
            raise ParameterError(f"margin_rad must be finite and in [0, inf), got {self.margin_rad!r}")
        if not np.all(lo + self.margin_rad < hi - self.margin_rad):
            raise ParameterError("q_min_rad + margin_rad must be < q_max_rad - margin_rad for every joint")
        if not np.all(vmax > 0.0) or not np.all(np.isfinite(vmax)):
            raise ParameterError(f"qdot_max_rad_s must be finite and > 0 for every joint, got {self.qdot_max_rad_s!r}")
        for name in ("dt_s", "damping_max", "sigma_threshold"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {value!r}")
        if math.isnan(self.H_block):
            raise ParameterError("H_block must be a number (inf: never block)")
        for name, arr in (("_lo", lo + self.margin_rad), ("_hi", hi - self.margin_rad), ("_vmax", vmax)):
            object.__setattr__(self, name, arr)


_ZERO6 = np.zeros(6)  # the gradient when there is none
_ZERO6.setflags(write=False)


def slave_joint_velocity(
    limits: SlaveLimits,
    J: npt.ArrayLike,
    v_s: npt.ArrayLike,
    H: float,
    dH_dq: npt.ArrayLike | None,
    q: npt.ArrayLike,
) -> FloatArray:
    """The slave's joint velocities ``q̇`` (6,) rad/s for the twist ``v_s`` (6,) at joints ``q`` (6,) rad.

    ``limit_joint_velocity(q, block_deeper(dls_joint_velocity(J, v_s), H, dH_dq, H_block), …)``
    with the limits and the DLS schedule of ``limits``; ``J`` (6, 6) world-aligned, ``H`` the
    constraint cost and ``dH_dq`` (6,) its gradient (``None``: no block). One compiled kernel
    (:func:`control.kernels.slave_qdot`); :func:`_slave_reference` is its reference.
    """
    Ja = np.asarray(J, dtype=np.float64)
    va = np.asarray(v_s, dtype=np.float64)
    qa = np.asarray(q, dtype=np.float64)
    g = _ZERO6 if dH_dq is None else np.asarray(dH_dq, dtype=np.float64)
    if Ja.shape != (6, 6) or va.shape != (6,) or qa.shape != (6,) or g.shape != (6,):
        raise ShapeError(
            f"J must be (6, 6), v_s, q and dH_dq (6,), got {Ja.shape}, {va.shape}, {qa.shape} and {g.shape}"
        )
    k = kernels()  # numba: loaded on first use (control.lazy)
    out: FloatArray = k.slave_qdot(
        Ja,
        va,
        g,
        -math.inf if dH_dq is None else float(H),
        limits.H_block,
        qa,
        limits._lo,
        limits._hi,
        limits._vmax,
        limits.dt_s,
        limits.damping_max,
        limits.sigma_threshold,
    )
    return out


def _slave_reference(
    limits: SlaveLimits, J: FloatArray, v_s: FloatArray, H: float, dH_dq: FloatArray | None, q: FloatArray
) -> FloatArray:
    """:func:`slave_joint_velocity` composed of the reference functions: the reference of ``kernels.slave_qdot``."""
    qdot = _dls_reference(
        np.asarray(J, dtype=np.float64), np.asarray(v_s, dtype=np.float64), limits.damping_max, limits.sigma_threshold
    )
    qdot = block_deeper(qdot, H, dH_dq, limits.H_block)
    return limit_joint_velocity(
        q, qdot, limits.q_min_rad, limits.q_max_rad, limits.dt_s, limits.margin_rad, limits.qdot_max_rad_s
    )
