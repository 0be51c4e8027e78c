"""The constraint cost of the planned trajectory: joint limits and singularity (seed 000 §IV).

This module owns the cost ``H(q) = H_JL + H_S`` that the autonomous corrector of seed 000
(:mod:`control.corrector`) keeps low along the future trajectory, and its gradient ``∂H/∂q``:
:class:`IntegralCostParams`, the batched :func:`cost_and_gradient` / :func:`cost_from_det` and
their terms :func:`joint_limit_cost`, :func:`singularity_cost`, and the float kernels of one
configuration :func:`tick_cost` (the 1 ms tick's ``H``) and :func:`joint_limit_penalty` (also
the camera arm's joint-limit task). Seed 000 is ``shared/seeds/000_80c938c3b46de820.txt``; the
cost is its §IV ("Experiments"), not seed 001's eq. 4-10, which :mod:`control.constraints` owns.
Notation as in :mod:`control`; ``q`` (S, 6) rad, ``det J`` m³.

``H = H_JL + H_S``. Joint limits, quadratic penalty inside ``q_th`` of a limit:
``H_JL = k_JL Σ_i h_i``, ``h_i = (q_i − (q_max,i − q_th))²`` above ``q_max,i − q_th``,
``(q_min,i + q_th − q_i)²`` below ``q_min,i + q_th``, 0 otherwise; defined beyond the limits too
(the IK of a sample does not clip), ``∂h_i/∂q_i = 2 (q_i − q_max,i + q_th)`` resp.
``−2 (q_min,i + q_th − q_i)``. Singularity: the printed ``k_S/det(J)`` for ``det(J) ≤ ε`` is
negative for ``det J < 0`` (the Viper's ``det J`` is about −0.07 m³ at rest) and jumps from
``k_S/ε`` to 0 at ε. Here, with ``a = |det J|``::

    H_S = k_S (1/a − 1/ε)                          for a_c ≤ a < ε,
    H_S = H_S(a_c) − k_S/a_c² (a − a_c)             for a < a_c   (tangent: finite, H_S(0) = h_S,max),
    H_S = 0                                         for a ≥ ε,

continuous at ε and C¹ at ``a_c = 2 k_S/(h_S,max + k_S/ε)``. ``∂H_S/∂q = H_S'(a) sign(det J)
∂det J/∂q`` (sign(0) := +1), with the exact ``∂det J/∂q`` of
:func:`control.arm_kinematics.det_and_gradient` (joint-screw brackets and Jacobi's formula).
Tested against finite differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from control.arm_kinematics import Kinematics, det_and_gradient_batch
from control.dls import VIPER_Q_MAX_RAD, VIPER_Q_MIN_RAD
from control.errors import ParameterError, ShapeError
from control.params import check_positive, tunable

__all__ = [
    "CostEval",
    "IntegralCostParams",
    "cost_and_gradient",
    "cost_from_det",
    "joint_limit_cost",
    "joint_limit_penalty",
    "singularity_cost",
    "tick_cost",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class IntegralCostParams:
    """Constraint cost ``H = H_JL + H_S`` of seed 000 §IV (module docstring).

    - ``k_JL_per_rad2`` (> 0, 1/rad²) and ``q_th_rad`` (> 0, rad, less than half of every joint
      range): quadratic joint-limit penalty. Defaults: ``H_JL`` = 0.30 at 10° inside the 20° band,
      1.22 at the limit.
    - ``q_min_rad``, ``q_max_rad`` (6,) rad: joint limits (default: Viper s850 software limits).
    - ``k_S_m3`` (> 0, m³), ``eps_m3`` (> 0, m³): ``H_S = k_S (1/|det J| − 1/ε)`` below ε;
      ``h_S_max`` (> k_S/ε): its value at ``det J = 0`` (tangent continuation below ``a_c``).
      Defaults: ε = 0.02 m³ (|q5| < 16° around the Viper's rest pose, where ``det J ≈ −0.071 sin q5``
      m³), ``H_S`` = 0.1 at ε/2, 0.9 at ε/10, 5 at the singularity.
    - ``a_c_m3`` (derived): ``2 k_S/(h_S,max + k_S/ε)``, where the tangent continuation starts.

    ``k_JL_per_rad2``, ``q_th_rad``, ``k_S_m3`` and ``eps_m3`` are live-tunable (mode
    ``integral``, names ``integral_*``; :func:`control.params.tunable`).
    """

    k_JL_per_rad2: float = tunable(
        10.0, name="integral_k_JL_per_rad2", lo=0.1, hi=100.0, unit="1/rad²", doc="joint-limit penalty gain k_JL (§IV)"
    )
    q_th_rad: float = tunable(
        math.radians(20.0),
        name="integral_q_th_rad",
        lo=0.05,
        hi=0.8,
        unit="rad",
        doc="joint-limit threshold q_th of H_JL (§IV)",
    )
    q_min_rad: tuple[float, float, float, float, float, float] = VIPER_Q_MIN_RAD
    q_max_rad: tuple[float, float, float, float, float, float] = VIPER_Q_MAX_RAD
    k_S_m3: float = tunable(
        0.002, name="integral_k_S_m3", lo=1e-4, hi=0.02, unit="m³", doc="singularity penalty gain k_S of H_S (§IV)"
    )
    eps_m3: float = tunable(
        0.02, name="integral_eps_m3", lo=1e-3, hi=0.1, unit="m³", doc="threshold ε of H_S on |det J| (§IV)"
    )
    h_S_max: float = 5.0

    a_c_m3: float = field(init=False, repr=False, compare=False)
    _lo: FloatArray = field(init=False, repr=False, compare=False)  # q_min + q_th
    _hi: FloatArray = field(init=False, repr=False, compare=False)  # q_max − q_th

    def __post_init__(self) -> None:
        for name in ("k_JL_per_rad2", "q_th_rad", "k_S_m3", "eps_m3", "h_S_max"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        lims = []
        for name in ("q_min_rad", "q_max_rad"):
            value = getattr(self, name)
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise ParameterError(f"{name} must be 6 finite floats (rad), got {value!r}") from None
            if arr.shape != (6,) or not np.isfinite(arr).all():
                raise ParameterError(f"{name} must be 6 finite floats (rad), got {value!r}")
            object.__setattr__(self, name, tuple(float(x) for x in arr))
            lims.append(arr)
        lo, hi = lims
        if not np.all(hi - lo > 2.0 * self.q_th_rad):
            raise ParameterError(
                f"every joint range q_max_rad - q_min_rad must exceed 2 * q_th_rad = {2 * self.q_th_rad:.6g} rad"
            )
        if not self.h_S_max > self.k_S_m3 / self.eps_m3:
            raise ParameterError(
                f"h_S_max must exceed k_S_m3 / eps_m3 = {self.k_S_m3 / self.eps_m3:.6g}, got {self.h_S_max!r}"
            )
        object.__setattr__(self, "a_c_m3", 2.0 * self.k_S_m3 / (self.h_S_max + self.k_S_m3 / self.eps_m3))
        for name, arr in (("_lo", lo + self.q_th_rad), ("_hi", hi - self.q_th_rad)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


class CostEval(NamedTuple):
    """``H`` (S,), ``H_JL`` (S,), ``H_S`` (S,), ``dH_dq`` (S, 6) 1/rad and ``det_J`` (S,) m³."""

    H: FloatArray
    H_JL: FloatArray
    H_S: FloatArray
    dH_dq: FloatArray
    det_J: FloatArray


def joint_limit_cost(params: IntegralCostParams, q: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``H_JL`` (S,) and ``∂H_JL/∂q`` (S, 6) 1/rad at ``q`` (S, 6) rad (seed 000 §IV, quadratic penalty).

    ``H_JL = k_JL Σ_i (max(q_i − (q_max,i − q_th), 0)² + max(q_min,i + q_th − q_i, 0)²)``.
    """
    qa = np.asarray(q, dtype=np.float64)
    if qa.ndim != 2 or qa.shape[1] != 6:
        raise ShapeError(f"q must have shape (S, 6), got {qa.shape}")
    a = np.maximum(qa - params._hi, 0.0)
    b = np.maximum(params._lo - qa, 0.0)
    k = params.k_JL_per_rad2
    return k * np.einsum("si,si->s", a, a) + k * np.einsum("si,si->s", b, b), 2.0 * k * (a - b)


def singularity_cost(params: IntegralCostParams, det_J: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``H_S`` (S,) and ``dH_S/d det J`` (S,) 1/m³ of ``det_J`` (S,) m³ (module docstring).

    ``k_S (1/|d| − 1/ε)`` for ``a_c ≤ |d| < ε``, its tangent below ``a_c`` (``h_S,max`` at 0), 0
    from ε on. Non-finite ``det_J`` gives ``(h_S,max, 0)``.
    """
    d = np.asarray(det_J, dtype=np.float64)
    a = np.abs(d)
    finite = np.isfinite(d)
    kS, eps, ac = params.k_S_m3, params.eps_m3, params.a_c_m3
    inner = a >= ac
    a_safe = np.where(inner, a, ac)
    h_in = kS * (1.0 / a_safe - 1.0 / eps)
    dh_in = -kS / (a_safe * a_safe)
    h_tan = kS * (1.0 / ac - 1.0 / eps) - kS / (ac * ac) * (a - ac)
    h = np.where(inner, h_in, h_tan)
    dh_da = np.where(inner, dh_in, -kS / (ac * ac))
    active = finite & (a < eps)
    sign = np.where(d < 0.0, -1.0, 1.0)
    H = np.where(active, h, np.where(finite, 0.0, params.h_S_max))
    dH = np.where(active, dh_da * sign, 0.0)
    return H, dH


def cost_from_det(
    params: IntegralCostParams, q: npt.ArrayLike, det_J: npt.ArrayLike, ddet_dq: npt.ArrayLike
) -> CostEval:
    """``H = H_JL + H_S`` and ``∂H/∂q`` at ``q`` (S, 6) from ``det J`` (S,) and ``∂det J/∂q`` (S, 6) (§IV)."""
    qa = np.asarray(q, dtype=np.float64)
    d = np.asarray(det_J, dtype=np.float64)
    g_det = np.asarray(ddet_dq, dtype=np.float64)
    if qa.ndim != 2 or d.shape != (qa.shape[0],) or g_det.shape != qa.shape:
        raise ShapeError(f"q (S, 6), det_J (S,), ddet_dq (S, 6) expected, got {qa.shape}, {d.shape}, {g_det.shape}")
    H_JL, g_JL = joint_limit_cost(params, qa)
    H_S, dH_ddet = singularity_cost(params, d)
    return CostEval(H=H_JL + H_S, H_JL=H_JL, H_S=H_S, dH_dq=g_JL + dH_ddet[:, None] * g_det, det_J=d)


def joint_limit_penalty(
    q: npt.ArrayLike, q_min: npt.ArrayLike, q_max: npt.ArrayLike, q_th_rad: float, k_JL: float
) -> tuple[float, list[float]]:
    """``H_JL`` and ``∂H_JL/∂q`` (6 floats, 1/rad) at one ``q`` (6,) rad: seed 000 §IV's quadratic penalty.

    ``H_JL = k_JL Σ_i h_i``, ``h_i = (q_i − (q_max,i − q_th))²`` above ``q_max,i − q_th``,
    ``(q_min,i + q_th − q_i)²`` below ``q_min,i + q_th``, 0 between; ``∂H_JL/∂q_i = 2 k_JL`` times
    the signed excess. ``q_min``, ``q_max`` (6,) rad, ``q_th_rad`` > 0, ``k_JL`` > 0 (unchecked: a
    float kernel, of :func:`tick_cost` and of the camera arm's secondary task,
    :func:`control.ibvs.camera_arm_qdot`, which uses ``k_JL = ½``). A NaN joint adds nothing.
    """
    ql = np.asarray(q, dtype=np.float64).tolist()
    lo = np.asarray(q_min, dtype=np.float64).tolist()
    hi = np.asarray(q_max, dtype=np.float64).tolist()
    k = float(k_JL)
    H = 0.0
    g = [0.0] * 6
    for i in range(6):
        a = ql[i] - (hi[i] - q_th_rad)
        b = (lo[i] + q_th_rad) - ql[i]
        if a > 0.0:
            H += k * a * a
            g[i] = 2.0 * k * a
        elif b > 0.0:
            H += k * b * b
            g[i] = -2.0 * k * b
    return H, g


def tick_cost(
    params: IntegralCostParams, q: npt.ArrayLike, det_J: float, ddet_dq: npt.ArrayLike
) -> tuple[float, float, FloatArray]:
    """``(H_JL, H_S, ∂H/∂q (6,))`` at one ``q`` (6,) rad: :func:`cost_from_det` as a float kernel (the tick)."""
    H_JL, g = joint_limit_penalty(q, params.q_min_rad, params.q_max_rad, params.q_th_rad, params.k_JL_per_rad2)
    gd = np.asarray(ddet_dq, dtype=np.float64).tolist()
    d = float(det_J)
    H_S = 0.0
    if not math.isfinite(d):
        H_S = params.h_S_max
    else:
        a = abs(d)
        if a < params.eps_m3:
            kS, ac = params.k_S_m3, params.a_c_m3
            if a >= ac:
                H_S, dh = kS * (1.0 / a - 1.0 / params.eps_m3), -kS / (a * a)
            else:
                H_S = kS * (1.0 / ac - 1.0 / params.eps_m3) - kS / (ac * ac) * (a - ac)
                dh = -kS / (ac * ac)
            dh = -dh if d < 0.0 else dh
            for i in range(6):
                g[i] += dh * gd[i]
    return H_JL, H_S, np.array(g)


def cost_and_gradient(params: IntegralCostParams, k: Kinematics) -> CostEval:
    """``H``, its terms and ``∂H/∂q`` at the configurations of ``k`` (S samples).

    ``k`` from :func:`control.arm_kinematics.forward_kinematics`. ``∂det J/∂q``
    (:func:`control.arm_kinematics.det_and_gradient_batch`) is computed only where
    ``|det J| < ε`` (elsewhere ``H_S`` and its gradient are 0), which spares it on most samples.
    """
    det = np.linalg.det(k.J_w)
    grad = np.zeros_like(k.q)
    active = ~(np.abs(det) >= params.eps_m3)  # also NaN
    if bool(active.any()):
        det_a, grad_a = det_and_gradient_batch(k.J_w[active])
        det[active] = det_a
        grad[active] = grad_a
    return cost_from_det(params, k.q, det, grad)
