"""Cumulative cubic B-spline quaternion curve ``η(p, u)`` (seed 000, eq. 2 and Appendices A, B).

Seed 000 (``shared/seeds/000_80c938c3b46de820.txt``, §III-A) represents the gripper orientation by
the curve of Kim, Kim & Shin (SIGGRAPH 1995; ``shared/notes/references.md`` §4) on the knots of the
position spline :mod:`control.bspline`.

Notation
--------
- ``n`` control quaternions ``p_i`` (4,) ``(w, x, y, z)``, unit, world-from-gripper, stacked as
  ``P`` (n, 4); ``R_i`` the same rotations as matrices. Knots ``t`` (n + 4,), spans ``k`` and the
  local basis ``N_r = B_{k−3+r}`` as in :mod:`control.bspline` (:class:`~control.bspline.BSplineParams`).
- Appendix A, ``exp : R³ → S³`` and ``log : S³ → R³``::

      exp(v) = (cos‖v‖, sin‖v‖ v/‖v‖),   exp(0) = (1, 0);
      log(p) = arccos(w) v/‖v‖   for p = (w, v),   log(±1) = 0 / (π, 0, 0).

  ``exp(v)`` is the rotation by ``2‖v‖`` about ``v``: ``v`` is *half* a rotation vector,
  ``quat_to_matrix(exp(v)) = exp_so3(2 v)``. ``log`` is computed as ``atan2(‖v‖, w) v/‖v‖``
  (exact inverse of ``exp`` for any sign of ``w``; ``arccos`` would lose half the digits at
  ``w ≈ ±1``).
- Shorter arc: ``p`` and ``−p`` are the same rotation but not the same arc. The control quaternions
  are *sign-aligned* in order (``p_0`` keeps its sign; ``p_i ← −p_i`` whenever
  ``p_{i−1}·p_i < 0``), so that ``ρ_i = p_{i−1}⁻¹ p_i`` has ``w = p_{i−1}·p_i ≥ 0``,
  ``ω_i = log(ρ_i)`` has ``‖ω_i‖ ≤ π/2`` and the spline turns the shorter way (≤ π) between
  consecutive control rotations. At exactly π (``w = 0``) both ways are as short; the given sign
  is kept. Antipodal equal rotations (``p_i = −p_{i−1}``) give ``ω_i = 0``.
- Cumulative basis ``B̃_i(u) = Σ_{j ≥ i} B_j(u)``; ``B̃_0 ≡ 1`` (partition of unity). On span ``k``:
  ``B̃_i = 1`` for ``i ≤ k − 3``, ``B̃_i = 0`` for ``i > k`` and, for ``j = 1, 2, 3``,
  ``β_j := B̃_{k−3+j} = Σ_{r=j}^{3} N_r``.

Curve (seed 000, eq. 2; the seed's ``p_0^{B̃_0(u)}`` is ``p_0`` since ``B̃_0 ≡ 1``)::

    η(u) = p_0 ⊗ Π_{i=1}^{n−1} exp(ω_i B̃_i(u)),   ω_i = log(p_{i−1}⁻¹ p_i)   (rad, half-angle).

Since ``exp(ω_i) = p_{i−1}⁻¹ p_i``, the product telescopes on span ``k``::

    η(u) = p_{k−3} ⊗ exp(ω_{k−2} β_1(u)) ⊗ exp(ω_{k−1} β_2(u)) ⊗ exp(ω_k β_3(u)),

which is what is evaluated (three exponentials per sample, whatever ``n``). Consequences:

- ``η(0) = p_0``, ``η(1) = p_{n−1}`` (its aligned sign), ``‖η‖ = 1`` (renormalised once).
- ``η`` is C² in ``u``: it inherits the continuity of the cubic ``B̃_i`` (Kim et al.; the seed
  states C¹).
- Local support. ``η(u)`` on span ``k`` depends on ``p_{k−3}, ..., p_k`` only, so moving ``p_i``
  changes ``η`` only on ``(t_i, t_{i+4})``, the support of ``B_i`` — although it changes both ``ω_i``
  and ``ω_{i+1}`` and although ``B̃_i``, ``B̃_{i+1}`` are non-zero up to ``u = 1``: beyond
  ``t_{i+4}`` those two factors enter as ``exp(ω_i) exp(ω_{i+1}) = p_{i−1}⁻¹ p_{i+1}``, which does
  not depend on ``p_i``. The cumulative form is local in this sense only: changing one ``ω_i``
  alone (the other ``ω`` kept) rotates the whole curve beyond ``t_i``. In particular
  :func:`control.bspline.first_free_control_point` holds for ``p`` as for ``x``.

Derivatives in ``u`` (world frame). With ``q_0 = p_{k−3}``, ``q_j = q_{j−1} ⊗ e_j``,
``e_j = exp(ω_{k−3+j} β_j)``, ``q_3 = η``: ``de_j/du = (0, β_j' ω_{k−3+j}) ⊗ e_j``, hence, with the
world axes ``a_j = R(q_{j−1}) ω_{k−3+j}`` (``= R(q_j) ω_{k−3+j}``, fixed in the frame ``q_{j−1}``)::

    Ω(u) = Σ_j 2 β_j'(u) a_j                                  (3,) rad per unit u, world frame,
    dη/du = ½ (0, Ω) ⊗ η,
    Ω'(u) = Σ_j 2 (β_j'' a_j + β_j' Ω_{j−1} × a_j),   Ω_{j−1} = Σ_{l<j} 2 β_l' a_l,
    d²η/du² = ½ (0, Ω') ⊗ η − ¼ ‖Ω‖² η.

In time: ``ω = Ω u̇`` (rad/s), ``ω̇ = Ω' u̇² + Ω ü``. The body-frame rate is ``R(η)ᵀ Ω``
(references.md §4 gives its recursion; both are tested against finite differences).

Derivative with respect to the control points (derived here; Appendix B of the seed is garbled,
see :func:`orientation_jacobians`). A world-frame rotation ``δθ_i`` (3,) rad of control point
``i``, ``p_i ← exp(δθ_i/2) ⊗ p_i`` (``R_i ← exp_so3(δθ_i) R_i``), rotates the curve by
``η(u) ← exp(δφ/2) ⊗ η(u)`` with ``δφ(u) = Σ_i J_i(u) δθ_i``: ``J_i(u)`` (3, 3) is non-zero only
for ``k − 3 ≤ i ≤ k``, ``Σ_i J_i(u) = I`` and ``∂η/∂δθ_i = M_QP(η) J_i(u)`` (4, 3) with
``M_QP`` of :func:`quat_rate_matrix`. For the corrector (seed 000, eq. 11-12), control-point
angular velocities ``ω_i`` (3,) rad/s in W move the samples at the rate
``φ̇(u_s) = Σ_i J_i(u_s) ω_i`` (:func:`rotation_design_matrix` stacks the ``J_i(u_s)``), and
``p_i ← exp(ω_i dt/2) ⊗ p_i`` integrates them.

Departures from the seed's text. Eq. 4-5 compose the control-point increments on the right
(``p(t) = p(t_0) p_H p_A``), i.e. in each control point's own frame, while Appendix B's propagation
rule ``ṗ = M_QP(p) ω`` is the world-frame one (``ṗ = ½ (0, ω) ⊗ p``). Here every angular velocity
is in W and increments are on the left, as everywhere in :mod:`control`; a body-frame rate is
``R(p_i)ᵀ ω_i``. The seed's ``ω_A = log(ṗ_A)`` (a log of a velocity) is replaced by solving
``φ̇ = Σ_i J_i ω_i`` for the ``ω_i`` directly.

The batched quaternion and SO(3) kernels (products, conjugates, matrices, cross products, skew
matrices, the left Jacobian of SO(3)) are :mod:`control.rotations`'s ``*_batch`` functions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from control.bspline import BSplineParams, basis_functions, design_matrix
from control.errors import ParameterError, ShapeError
from control.rotations import (
    cross_batch,
    left_jacobian_so3_batch,
    quat_conjugate_batch,
    quat_from_rotvec_batch,
    quat_multiply_batch,
    quat_normalize_batch,
    quat_to_matrix_batch,
    skew_batch,
)

__all__ = [
    "OrientationJacobians",
    "QuatControlPoints",
    "QuatSplineEval",
    "cumulative_basis_matrix",
    "orientation",
    "orientation_derivatives",
    "orientation_jacobians",
    "prepare_control_quaternions",
    "quat_exp",
    "quat_exp_jacobian",
    "quat_log",
    "quat_log_jacobian",
    "quat_rate_matrix",
    "rotation_design_matrix",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

_EYE3 = np.eye(3)
_J123 = np.arange(1, 4)  # local cumulative factors j = 1, 2, 3
_SMALL = 1e-2  # rad: below it the Jacobian coefficients use their Taylor series


def _last_dim(a: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise ShapeError(f"{name} must have shape (..., {n}), got {arr.shape}")
    return arr


def quat_exp(v: npt.ArrayLike) -> FloatArray:
    """Quaternion exponential (seed 000, Appendix A): (..., 4) ``(cos‖v‖, sin‖v‖ v/‖v‖)`` of ``v`` (..., 3).

    ``v`` in rad is half a rotation vector: ``quat_to_matrix(quat_exp(v)) == exp_so3(2 v)``, and
    ``quat_exp(v)`` is :func:`control.rotations.quat_from_rotvec_batch` of ``2 v``.
    ``exp(0) = (1, 0, 0, 0)``; ``sin θ/θ`` is exact in floating point for every ``θ > 0``.
    """
    return quat_from_rotvec_batch(2.0 * _last_dim(v, 3, "v"))


def quat_log(q: npt.ArrayLike) -> FloatArray:
    """Quaternion logarithm (seed 000, Appendix A): (..., 3) ``arccos(w) v/‖v‖`` of unit ``q`` (..., 4).

    Computed as ``atan2(‖v‖, w) v/‖v‖`` (its norm is in [0, π]; ``quat_exp(quat_log(q)) == q`` for
    either sign of ``q``, so no arc is chosen here — see :func:`prepare_control_quaternions`).
    ``log(1) = 0``; ``log(−1) = (π, 0, 0)`` (any axis would do). ``‖q‖`` is assumed 1.
    """
    qa = _last_dim(q, 4, "q")
    w = qa[..., 0]
    v = qa[..., 1:]
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    pos = n > 0.0
    f = np.where(pos, np.arctan2(n, w) / np.where(pos, n, 1.0), 0.0)
    out = f[..., None] * v
    minus_one = ~pos & (w < 0.0)
    if np.any(minus_one):
        out[minus_one] = (math.pi, 0.0, 0.0)
    return out


def quat_exp_jacobian(v: npt.ArrayLike) -> FloatArray:
    """``∂exp(v)/∂v`` (..., 4, 3) of :func:`quat_exp` at ``v`` (..., 3) (seed 000, Appendix B, corrected).

    With ``θ = ‖v‖``, ``s = sin θ``, ``c = cos θ``::

        ∂w/∂v = −(s/θ) vᵀ,
        ∂(s/θ · v)/∂v = (s/θ) I + ((c θ − s)/θ³) v vᵀ       (d(s/θ)/dθ = c/θ − s/θ²).

    The seed's matrix has the same ``(c/θ² − s/θ³) v_a v_b`` terms, but its extraction shows the
    diagonal term as ``s/‖v‖³`` (twice) and ``s/‖v‖²``; it is ``s/θ``. ``(cθ − s)/θ³`` uses
    ``−1/3 + θ²/30 − θ⁴/840`` below ``θ = 1e-2``; at ``v = 0`` the Jacobian is ``[0; I]``.
    """
    va = _last_dim(v, 3, "v")
    t2 = np.einsum("...i,...i->...", va, va)
    t = np.sqrt(t2)
    small = t < _SMALL
    ts = np.where(small, 1.0, t)
    sinc = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(ts) / ts)
    g = np.where(small, -1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0, (ts * np.cos(ts) - np.sin(ts)) / ts**3)
    out = np.empty((*va.shape[:-1], 4, 3))
    out[..., 0, :] = -sinc[..., None] * va
    out[..., 1:, :] = sinc[..., None, None] * _EYE3 + g[..., None, None] * va[..., :, None] * va[..., None, :]
    return out


def quat_log_jacobian(q: npt.ArrayLike) -> FloatArray:
    """``∂log(ρ)/∂ρ`` (..., 3, 4) of :func:`quat_log` at unit ``ρ = (w, v)`` (..., 4), ``w > −1`` (Appendix B).

    With ``n = ‖v‖`` and ``a = arccos w = atan2(n, w)``, eliminating ``n = √(1 − w²)`` as in the
    seed (the dependence of ``log`` on ``‖v‖`` is carried by ``w``)::

        ∂log/∂w = v (a w − n)/n³ = v (−1/n² + a w/n³),     ∂log/∂v = (a/n) I.

    The seed prints ``‖v‖^{3/2}`` for ``‖v‖³`` (extraction). This is not the ambient gradient of
    ``a(w) v/‖v‖`` on R⁴ but it differs from it by ``(a/n³) v (w dw + vᵀ dv)``, which vanishes for
    every tangent ``dρ`` of S³ (``w dw + v·dv = 0``): on the sphere both give ``d log``. Below
    ``n = 1e-2`` (``w > 0``) the series ``(a w − n)/n³ = −1/3 − 2n²/15 − 8n⁴/105`` is used; at
    ``ρ = 1`` the Jacobian is ``[0, I]``. It diverges as ``ρ → −1`` (no derivative there); the
    spline only needs it at sign-aligned ``ρ`` (``w ≥ 0``).
    """
    qa = _last_dim(q, 4, "q")
    w = qa[..., 0]
    v = qa[..., 1:]
    n2 = np.einsum("...i,...i->...", v, v)
    n = np.sqrt(n2)
    small = (n < _SMALL) & (w > 0.0)
    ns = np.where(small, 1.0, n)
    a = np.arctan2(ns, w)
    col_w = np.where(small, -1.0 / 3.0 - 2.0 * n2 / 15.0 - 8.0 * n2 * n2 / 105.0, (a * w - ns) / ns**3)
    # a/n = atan2(n, w)/n has no cancellation: exact for every n > 0, and 1/w at n = 0
    pos = n > 0.0
    diag = np.where(pos, np.arctan2(n, w) / np.where(pos, n, 1.0), 1.0 / w)
    out = np.zeros((*qa.shape[:-1], 3, 4))
    out[..., :, 0] = col_w[..., None] * v
    out[..., :, 1:] = diag[..., None, None] * _EYE3
    return out


def quat_rate_matrix(q: npt.ArrayLike) -> FloatArray:
    """``M_QP(q)`` (..., 4, 3) of ``q = (w, v)`` (..., 4): ``q̇ = M_QP(q) ω`` for ``ω`` in W (Appendix B).

    ``M_QP = ½ [−vᵀ; w I − [v]×]``, the matrix of ``q̇ = ½ (0, ω) ⊗ q`` (the quaternion propagation
    rule of the seed's Appendix B, after its reference [22], for a world-frame ``ω``). Also
    ``∂η/∂δθ_i = M_QP(η) J_i`` for the Jacobians of :func:`orientation_jacobians`.
    """
    qa = _last_dim(q, 4, "q")
    w = qa[..., 0]
    v = qa[..., 1:]
    out = np.empty((*qa.shape[:-1], 4, 3))
    out[..., 0, :] = -0.5 * v
    out[..., 1:, :] = 0.5 * (w[..., None, None] * _EYE3 - skew_batch(v))
    return out


class QuatControlPoints(NamedTuple):
    """Control quaternions prepared for the spline (:func:`prepare_control_quaternions`).

    - ``p`` (n, 4): unit, sign-aligned (``p_{i−1}·p_i ≥ 0``; ``p_0`` as given);
    - ``omega`` (n, 3) rad: ``ω_i = log(p_{i−1}⁻¹ p_i)`` (half the rotation vector of
      ``R_{i−1}ᵀ R_i``), ``ω_0 = 0``;
    - ``angle`` (n,) rad: ``‖ω_i‖ ∈ [0, π/2]``; ``axis`` (n, 3): ``ω_i/‖ω_i‖`` (0 where ``ω_i = 0``).
    """

    p: FloatArray
    omega: FloatArray
    angle: FloatArray
    axis: FloatArray


def prepare_control_quaternions(params: BSplineParams, P: npt.ArrayLike) -> QuatControlPoints:
    """Normalise and sign-align the control quaternions ``P`` (n, 4) and compute ``ω_i`` (seed 000, eq. 2).

    ``p_i ← p_i/‖p_i‖``; then, from ``i = 1`` on, ``p_i ← −p_i`` if ``p_{i−1}·p_i < 0`` (the shorter
    arc, module docstring); ``ω_i = log(p_{i−1}⁻¹ p_i)`` (Appendix A). Every function of this module
    accepts either ``P`` or the result, which saves this step when several are called with the same
    control points. Raises :class:`ParameterError` for a zero or non-finite quaternion.
    """
    Pa = np.asarray(P, dtype=np.float64)
    n = params.n_control_points
    if Pa.shape != (n, 4):
        raise ShapeError(f"control quaternions P must have shape ({n}, 4) (n_control_points, wxyz), got {Pa.shape}")
    # float kernel over the n rows (n is small: a few µs against ~50 µs of small-array numpy calls)
    p: list[tuple[float, float, float, float]] = []
    omega: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)]
    angle: list[float] = [0.0]
    axis: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)]
    pw = px = py = pz = 0.0
    for i, (w, x, y, z) in enumerate(Pa.tolist()):
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (norm > 0.0 and math.isfinite(norm)):
            raise ParameterError(f"control quaternion {i} must be finite and non-zero, got {Pa[i].tolist()}")
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        if i > 0:
            # ρ = p_{i−1}⁻¹ ⊗ p_i = conj(p_{i−1}) ⊗ p_i; its w is the dot product
            rw = pw * w + px * x + py * y + pz * z
            if rw < 0.0:  # shorter arc: flip p_i
                w, x, y, z, rw = -w, -x, -y, -z, -rw
            rx = pw * x - px * w - py * z + pz * y
            ry = pw * y + px * z - py * w - pz * x
            rz = pw * z - px * y + py * x - pz * w
            nv = math.sqrt(rx * rx + ry * ry + rz * rz)
            if nv > 0.0:
                a = math.atan2(nv, rw)  # ω_i = log(ρ) = atan2(‖v‖, w) v/‖v‖, ‖ω_i‖ ≤ π/2
                ux, uy, uz = rx / nv, ry / nv, rz / nv
                omega.append((a * ux, a * uy, a * uz))
                angle.append(a)
                axis.append((ux, uy, uz))
            else:
                omega.append((0.0, 0.0, 0.0))
                angle.append(0.0)
                axis.append((0.0, 0.0, 0.0))
        p.append((w, x, y, z))
        pw, px, py, pz = w, x, y, z
    return QuatControlPoints(p=np.array(p), omega=np.array(omega), angle=np.array(angle), axis=np.array(axis))


def _prepared(params: BSplineParams, P: npt.ArrayLike | QuatControlPoints) -> QuatControlPoints:
    if isinstance(P, QuatControlPoints):
        if P.p.shape != (params.n_control_points, 4):
            raise ShapeError(f"prepared control points have {P.p.shape[0]} rows, params say {params.n_control_points}")
        return P
    return prepare_control_quaternions(params, P)


def cumulative_basis_matrix(params: BSplineParams, u: npt.ArrayLike, order: int = 0) -> FloatArray:
    """Cumulative basis ``B̃^{(ν)}(u)`` (S, n): ``B̃_i(u) = Σ_{j≥i} B_j(u)`` (Kim et al.; seed 000, eq. 2).

    ``B̃_0 ≡ 1`` (its derivatives 0); each ``B̃_i`` rises from 0 at ``t_i`` to 1 at ``t_{i+3}``
    (non-decreasing, C²). ``order`` ≤ 2 gives the ``u``-derivative.
    """
    B = design_matrix(params, u, order)
    out: FloatArray = np.cumsum(B[:, ::-1], axis=1)[:, ::-1]
    return out


class _Local(NamedTuple):
    first: IntArray  # (S,) k − 3
    idx: IntArray  # (S, 3) k − 2, k − 1, k
    beta: FloatArray  # (order + 1, S, 3): β_j and its u-derivatives
    Q: FloatArray  # (S, 4, 4): q_0 = p_{k−3}, q_1, q_2, q_3 = η (unnormalised)


def _local(params: BSplineParams, cp: QuatControlPoints, u: npt.ArrayLike, order: int) -> _Local:
    lb = basis_functions(params, u, order)
    N = lb.values  # (order + 1, S, 4)
    beta = np.cumsum(N[..., :0:-1], axis=-1)[..., ::-1]  # β_j = Σ_{r ≥ j} N_r, j = 1..3
    first = lb.first
    idx = first[:, None] + _J123
    half = cp.angle[idx] * beta[0]  # (S, 3): ‖ω_{k−3+j}‖ β_j
    e = np.empty((*half.shape, 4))
    e[..., 0] = np.cos(half)
    e[..., 1:] = np.sin(half)[..., None] * cp.axis[idx]
    Q = np.empty((first.shape[0], 4, 4))
    Q[:, 0] = cp.p[first]
    for j in range(3):
        Q[:, j + 1] = quat_multiply_batch(Q[:, j], e[:, j])
    return _Local(first=first, idx=idx, beta=beta, Q=Q)


def orientation(params: BSplineParams, P: npt.ArrayLike | QuatControlPoints, u: npt.ArrayLike) -> FloatArray:
    """Orientations ``η(p, u)`` (S, 4) ``(w, x, y, z)`` at ``u`` (S,) for control quaternions ``P`` (n, 4).

    Seed 000, eq. 2, evaluated in its telescoped form on the span ``k`` of each sample
    (module docstring): ``η = p_{k−3} ⊗ Π_{j=1}^{3} exp(ω_{k−3+j} β_j(u))``, renormalised.
    The sign follows the aligned control quaternions (``η(0) = p_0``).
    """
    cp = _prepared(params, P)
    return quat_normalize_batch(_local(params, cp, u, 0).Q[:, 3])


class QuatSplineEval(NamedTuple):
    """Orientation curve and its ``u``-derivatives at ``S`` samples (:func:`orientation_derivatives`).

    ``q`` (S, 4): ``η(u)``; ``dq_du``, ``d2q_du2`` (S, 4): ``dη/du = ½ (0, Ω) ⊗ η`` and
    ``d²η/du² = ½ (0, Ω') ⊗ η − ¼ ‖Ω‖² η``; ``omega_world`` (S, 3): ``Ω(u)`` in W, rad per unit
    ``u``; ``alpha_world`` (S, 3): ``Ω'(u) = dΩ/du`` in W, rad per unit ``u²``.
    """

    q: FloatArray
    dq_du: FloatArray
    d2q_du2: FloatArray
    omega_world: FloatArray
    alpha_world: FloatArray


def _pure(v: FloatArray) -> FloatArray:
    out = np.zeros((*v.shape[:-1], 4))
    out[..., 1:] = v
    return out


def orientation_derivatives(
    params: BSplineParams, P: npt.ArrayLike | QuatControlPoints, u: npt.ArrayLike
) -> QuatSplineEval:
    """``η``, ``dη/du``, ``d²η/du²`` and the world angular velocity/acceleration in ``u`` at ``u`` (S,).

    With ``a_j = R(q_{j−1}) ω_{k−3+j}`` (module docstring)::

        Ω  = Σ_j 2 β_j' a_j,                      dη/du   = ½ (0, Ω) ⊗ η,
        Ω' = Σ_j 2 (β_j'' a_j + β_j' Ω_{j−1} × a_j),  d²η/du² = ½ (0, Ω') ⊗ η − ¼ ‖Ω‖² η.

    ``R(q) a`` is ``q ⊗ (0, a) ⊗ q̄``. In time multiply ``Ω`` by ``u̇`` (rad/s). All are continuous in
    ``u`` (the curve is C²).
    """
    cp = _prepared(params, P)
    loc = _local(params, cp, u, 2)
    beta1, beta2 = loc.beta[1], loc.beta[2]
    Qprev = loc.Q[:, :3]
    # (S, 3, 3) world axes a_j = q_{j−1} ⊗ (0, ω) ⊗ q̄_{j−1}
    a = quat_multiply_batch(quat_multiply_batch(Qprev, _pure(cp.omega[loc.idx])), quat_conjugate_batch(Qprev))[..., 1:]
    terms = 2.0 * beta1[..., None] * a  # 2 β_j' a_j
    partial = np.cumsum(terms, axis=1)  # Ω_j
    Omega = partial[:, 2]
    alpha = np.einsum("sj,sjd->sd", 2.0 * beta2, a)
    alpha += cross_batch(partial[:, 0], terms[:, 1]) + cross_batch(partial[:, 1], terms[:, 2])
    q = quat_normalize_batch(loc.Q[:, 3])
    dq = 0.5 * quat_multiply_batch(_pure(Omega), q)
    d2q = 0.5 * quat_multiply_batch(_pure(alpha), q) - 0.25 * np.einsum("si,si->s", Omega, Omega)[:, None] * q
    return QuatSplineEval(q=q, dq_du=dq, d2q_du2=d2q, omega_world=Omega, alpha_world=alpha)


class OrientationJacobians(NamedTuple):
    """Rotational Jacobians of ``η(u_s)`` with respect to its four control points (:func:`orientation_jacobians`).

    ``first`` (S,) int: ``k − 3``; ``J`` (S, 4, 3, 3): ``J[s, r] = J_{first_s + r}(u_s)``, the
    world rotation of ``η(u_s)`` per world rotation of ``p_{first_s + r}`` (rad/rad); every other
    ``J_i(u_s)`` is 0. ``q`` (S, 4): ``η(u_s)`` (for ``∂η/∂δθ_i = M_QP(η) J_i``).
    """

    first: IntArray
    J: FloatArray
    q: FloatArray


def orientation_jacobians(
    params: BSplineParams, P: npt.ArrayLike | QuatControlPoints, u: npt.ArrayLike
) -> OrientationJacobians:
    """``J_i(u)`` (3, 3): how a world rotation ``δθ_i`` of ``p_i`` rotates ``η(u)`` (seed 000, Appendix B).

    Perturbation (world, on the left): ``p_i ← exp(δθ_i/2) ⊗ p_i``; response
    ``η(u) ← exp(δφ/2) ⊗ η(u)``, ``δφ = Σ_i J_i(u) δθ_i``. Derivation, in the rotation-matrix form
    ``R(u) = R_0 Π_j Exp(B̃_j δ_j)`` of eq. 2 (``Exp = exp_so3``, ``δ_j = 2 ω_j = Log(R_{j−1}ᵀ R_j)``,
    ``‖δ_j‖ ≤ π`` after sign alignment) and ``J_l`` the left Jacobian of SO(3)
    (``Exp(φ + dφ) = Exp(J_l(φ) dφ) Exp(φ)``, :func:`control.rotations.left_jacobian_so3_batch`):

    1. The relative rotations. ``R_{j−1}ᵀ Exp(ε_j) R_j = Exp(R_{j−1}ᵀ ε_j) Exp(δ_j)``, so
       ``dδ_j = J_l(δ_j)⁻¹ R_{j−1}ᵀ ε_j``; likewise ``R_{j−1} ← Exp(ε_{j−1}) R_{j−1}`` gives
       ``−J_l(δ_j)⁻¹ R_{j−1}ᵀ ε_{j−1}``. Hence ``dδ_j = G_j (ε_j − ε_{j−1})``,
       ``G_j = J_l(δ_j)⁻¹ R_{j−1}ᵀ``: only ``δ_i`` and ``δ_{i+1}`` depend on ``p_i``.
    2. One factor. With ``P_{j−1}(u) = R_0 Π_{l<j} Exp(B̃_l δ_l)``,
       ``Exp(B̃_j (δ_j + dδ_j)) = Exp(B̃_j J_l(B̃_j δ_j) dδ_j) Exp(B̃_j δ_j)``, so ``R(u)`` turns by the
       world rotation ``K_j(u) dδ_j``, ``K_j(u) = B̃_j(u) P_{j−1}(u) J_l(B̃_j(u) δ_j)``; ``R_0`` itself
       contributes ``ε_0``.
    3. Sum: ``δφ(u) = ε_0 + Σ_{j=1}^{n−1} K_j G_j (ε_j − ε_{j−1})``, i.e.
       ``J_i(u) = [i = 0] I + K_i G_i − K_{i+1} G_{i+1}`` (``K_0 G_0 := 0``, ``K_n := 0``).
    4. On span ``k``, ``K_j G_j = I`` for ``j ≤ k − 3`` (``B̃_j = 1``, ``P_{j−1} = R_{j−1}``) and 0 for
       ``j > k``. With ``C_j = K_{k−3+j} G_{k−3+j}`` (``P_{k−3+j−1} = R(q_{j−1})``)::

           J_{k−3} = I − C_1,  J_{k−2} = C_1 − C_2,  J_{k−1} = C_2 − C_3,  J_k = C_3,

       all others 0; ``Σ_i J_i = I`` (rotating every control point by ``ε`` rotates the curve by
       ``ε``); ``J(0) = [I, 0, 0, 0]``, ``J(1) = [0, 0, 0, I]``.

    The seed's Appendix B states the same chain rule on the 4 components of ``p_i`` (its garbled
    extraction, corrected)::

        ∂η/∂p_i = L(η_{i−1}) R(σ_{i+1}) B̃_i E(B̃_i ω_i) Λ(ρ_i) L(p_{i−1}⁻¹)
                + L(η_i) R(σ_{i+2}) B̃_{i+1} E(B̃_{i+1} ω_{i+1}) Λ(ρ_{i+1}) R(p_{i+1}) C

    with ``η_j = p_0 Π_{l≤j} exp(ω_l B̃_l)``, ``σ_j = Π_{l≥j} exp(ω_l B̃_l)``, ``L(a) b = R(b) a = a ⊗ b``
    (4 × 4 product matrices), ``C = diag(1, −1, −1, −1)`` (``p⁻¹ = C p``), ``E`` =
    :func:`quat_exp_jacobian`, ``Λ`` = :func:`quat_log_jacobian`, plus ``R(σ_1)`` for ``i = 0``. In
    the extraction the factors ``B̃_i``, ``B̃_{i+1}`` (chain rule through ``exp(ω B̃)``) and the
    ``i = 0`` term are missing, ``d_1 = ∂ρ_i/∂p_i`` reads ``[1, 0]ᵀ`` (it is ``L(p_{i−1}⁻¹)``) and
    ``d_2 = ∂ρ_{i+1}/∂p_i`` reads ``−p_i⁻¹ ℝ{p_i}`` (it is ``R(p_{i+1}) C``; on S³ the same as the
    quaternion-calculus ``d(p⁻¹) = −p⁻¹ dp p⁻¹``). On a tangent ``dp_i = ½ (0, δθ_i) ⊗ p_i`` it equals
    ``M_QP(η) J_i δθ_i`` (tested); a free 4-vector ``dp_i`` would leave the unit sphere, which is why
    the intrinsic 3 × 3 form is used.

    At a relative rotation of exactly π between consecutive control points ``Log`` is not
    differentiable (the arc flips); ``J_l(δ)⁻¹`` stays finite there and this returns the derivative
    of the arc the current alignment selects.
    """
    cp = _prepared(params, P)
    loc = _local(params, cp, u, 0)
    # G_i = J_l(δ_i)⁻¹ R_{i−1}ᵀ, i = 1..n−1 (row 0 unused)
    G = np.zeros((params.n_control_points, 3, 3))
    G[1:] = left_jacobian_so3_batch(2.0 * cp.omega[1:], inverse=True) @ quat_to_matrix_batch(cp.p[:-1]).swapaxes(-1, -2)
    beta = loc.beta[0]  # (S, 3)
    Rprev = quat_to_matrix_batch(quat_normalize_batch(loc.Q[:, :3]))  # (S, 3, 3, 3): R(q_{j−1}) = P_{k−3+j−1}(u)
    Jl = left_jacobian_so3_batch(2.0 * beta[..., None] * cp.omega[loc.idx])
    C = beta[..., None, None] * (Rprev @ Jl @ G[loc.idx])  # (S, 3, 3, 3): C_j
    J = np.empty((loc.first.shape[0], 4, 3, 3))
    J[:, 0] = _EYE3 - C[:, 0]
    J[:, 1:3] = C[:, :2] - C[:, 1:]
    J[:, 3] = C[:, 2]
    return OrientationJacobians(first=loc.first, J=J, q=quat_normalize_batch(loc.Q[:, 3]))


def rotation_design_matrix(params: BSplineParams, P: npt.ArrayLike | QuatControlPoints, u: npt.ArrayLike) -> FloatArray:
    """Rotational design matrix ``D`` (3S, 3n): ``D[3s:3s+3, 3i:3i+3] = J_i(u_s)`` (:func:`orientation_jacobians`).

    Control-point angular velocities ``ω_i`` (3,) rad/s in W, stacked as ``ω = vec`` (3n,), turn the
    samples at ``φ̇ = D ω`` (3S,) rad/s in W (at fixed ``u``, ``u̇ = 0`` as in seed 000 eq. 10). A
    corrector that wants the sample rates ``φ̇_d`` takes ``ω = pinv(D[:, 3f:]) φ̇_d`` over the free
    control points ``i ≥ f`` (:func:`control.bspline.first_free_control_point`) and integrates
    ``p_i ← exp(ω_i dt/2) ⊗ p_i``. Per control point, ``D[:, 3i:3i+3]`` (3S, 3) is its "S × 3"
    block; rows of samples outside ``(t_i, t_{i+4})`` are 0 there.
    """
    jac = orientation_jacobians(params, P, u)
    S = jac.first.shape[0]
    n = params.n_control_points
    D = np.zeros((S, n, 3, 3))
    D[np.arange(S)[:, None], jac.first[:, None] + np.arange(4)] = jac.J
    out: FloatArray = D.transpose(0, 2, 1, 3).reshape(3 * S, 3 * n)
    return out
