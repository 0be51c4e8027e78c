"""The planned trajectory of seed 000's shared control and how the operator and the corrector edit it (eq. 1-7).

This module owns the trajectory of planning-based shared control with integral haptic cues
(seed 000, ``shared/seeds/000_80c938c3b46de820.txt``, §III-A to C): its parameters
(:class:`IntegralParams`, which also carry the corrector's and the cue's settings), the immutable
:class:`Trajectory` (position control points of a clamped cubic B-spline, :mod:`control.bspline`,
and quaternion control points of the Kim-Kim-Shin spline on the same knots,
:mod:`control.quatspline`; eq. 1-2), the initial plan to the pre-grasp pose, the operator's
edits ``λ`` (eq. 6-7, derived below), the merge rule that integrates the human's and the
corrector's control-point velocities (eq. 3-5), the robot's progress ``u`` along it and the
tick's reference ``γ(u)``, ``η(u)``. The corrector that keeps the *future* trajectory away from
joint limits and singularities and the integral cue the operator feels are
:mod:`control.corrector` (eq. 8-12, 16), their cost :mod:`control.plan_cost` (§IV), the cue's
rendering :mod:`control.pspm` (eq. 15-17).

Notation (as in :mod:`control`, all vectors in the world frame W)
------------------------------------------------------------------
- ``n`` control points, ``X`` (n, 3) m and ``P`` (n, 4) wxyz (world-from-gripper), one knot vector
  (:class:`control.bspline.BSplineParams`); the robot is at ``u ∈ [0, 1]`` on span ``k``.
- ``f = k + 1`` (:func:`control.bspline.first_free_control_point`): control points ``i ≥ f`` are
  *free*. Moving them never changes ``γ``, ``η`` on ``[0, t_{k+1})`` (local support), so the
  current pose, velocity and acceleration never jump. ``n_f = n − f`` free points.
- ``O`` (3,) m: the object's centre (``p_o``). ``s_i = (O − x_i)/d_i``, ``d_i = ‖O − x_i‖``.
- Human command ``λ`` (3,) and ``λ_u`` (seed 000 §III-B, eq. 14); control-point velocities
  ``ẋ_i`` (3,) m/s and angular velocities ``ω_i`` (3,) rad/s (world).
- Samples of the future trajectory ``u_s = linspace(u, 1, S)`` (:func:`sample_trajectory`);
  ``q_s`` (S, 6) rad their IK; ``J_s`` (S, 6, 6) the world-aligned TCP Jacobians
  (``[ṗ; ω] = J q̇``) (:mod:`control.corrector`).

Trajectory and merge rule (eq. 1-5)
-----------------------------------
:func:`initial_plan` places the control points at the Greville abscissae
``ξ_i = (t_{i+1} + t_{i+2} + t_{i+3})/3`` of a straight segment from the current gripper pose to
the pre-grasp pose (:func:`pregrasp_pose`), ``x_i = p_0 + ξ_i (p_f − p_0)`` (linear precision of
B-splines: ``γ(u) = p_0 + u (p_f − p_0)`` exactly) and ``p_i = slerp(q_0, q_f, ξ_i)``.
Eq. 3 (``x(t) = x(t_0) + ∫ẋ_H + ∫ẋ_A``) is integrated by Euler, each integral kept
(:attr:`Trajectory.integrals` ``[0]``, ``[1]``). Eq. 4-5 (``p = p(t_0) p_H p_A``,
``p_H = exp(½∫ω_H)``) are integrated exactly per step in the world frame,
``p_i ← exp(ω_A dt/2) ⊗ exp(ω_H dt/2) ⊗ p_i`` (:func:`merge_step`). *Departures:* the text
composes on the right (body frame) while its propagation rule ``ṗ = M_QP(p) ω`` (Appendix B) is
the world-frame one, and ``exp(½∫ω)`` is the rotation only for a fixed axis; the incremental
product is the exact integral of ``ṗ = ½ (0, ω) ⊗ p`` for a piecewise-constant ω. The rotation
vectors ``∫ω_H dt``, ``∫ω_A dt`` are kept as diagnostics (``integrals[2]``, ``integrals[3]``).

Human input (eq. 6-7, derived; the extraction of eq. 7 is garbled)
-------------------------------------------------------------------
Eq. 6: ``[ẋ_H,i; ω_H,i] = k_H,i Q_i λ`` with ``Q_i = [m_1,i m_2,i m_3,i]`` (6, 3), for ``i ≥ f``
only, ``K_H = (k_H,0 = 0, ..., k_H,n−1 = 1)`` (default ``k_H,i = i/(n − 1)``). The stated
meaning: ``m_1``, ``m_2`` move the control point over the sphere centred at the object while
keeping its approach direction on the line of sight, ``m_3`` turns it about ``s_i``. With a
tangent velocity ``ẋ ⊥ s`` the line of sight turns at ``ṡ = −(I − s sᵀ) ẋ / d = −ẋ/d``; the
angular velocity that carries a frame with it is ``ω = s × ṡ = (ẋ × s)/d`` (then
``ω × s = ṡ``: an approach axis ``z_i = s_i`` stays on the line of sight to first order, and a
misaligned one keeps its angle to it). Hence, with ``e_x``, ``e_y`` the object frame's axes::

    m_1,i = [ l_1 ; (l_1 × s_i)/d_i ],  l_1 = s_i × e_y,
    m_2,i = [ l_2 ; (l_2 × s_i)/d_i ],  l_2 = e_x × s_i,
    m_3,i = [ 0 ; s_i ].

``l ⊥ s`` (so ``d`` is kept to first order, :func:`motion_directions` is tested against finite
differences). *Choices:* the console knows the object's centre only (not its orientation), so
the object frame ``F_O`` is the world-aligned frame at ``O`` (``e_x``, ``e_y`` = world x, y); the
signs of ``l_1``, ``l_2`` are the opposite of the printed ``−[s]× e_y`` and ``[s]× e_x`` so that,
for a gripper above the object (``s ≈ −z``), ``λ_1 > 0`` moves the trajectory toward ``+x`` and
``λ_2 > 0`` toward ``+y`` (the printed signs depend on the unknown ``F_O`` convention).
``l_1`` vanishes where ``s ∥ e_y`` and ``l_2`` where ``s ∥ e_x`` (gripper level with the object);
``d_i`` is floored at ``min_distance_m``. The text's ``Q_i`` is 7 × 3 (quaternion rates); here the
angular rows are angular velocities (``ṗ_i = M_QP(p_i) ω_i``; same information, 3 not 4 rows).
``λ_u`` moves along the trajectory, ``u̇ = k_u λ_u``, ``u`` clamped to [0, 1]
(:func:`advance_u`; the text gives no law). Eq. 10's assumption ``u̇ = 0`` during a correction is
not enforced (the corrector is a continuous gradient flow).

Tick kernels: the 1 ms tick uses compiled kernels (:mod:`control.integral_kernel`, numba) of the
same maths, each tested equal to its scalar Python there, which is tested equal to the numpy
reference: :func:`reference` (``γ(u)``, ``η(u)`` and their ``u``-derivatives from the four local
control points) and :func:`tick_step` (eq. 6-7 then 3-5 on the free rows);
:func:`control.plan_cost.tick_cost` is the cost's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from control.bspline import BSplineParams, de_boor_cox_derivatives, position
from control.errors import ParameterError, ShapeError
from control.lazy import integral_kernel
from control.params import check_count, check_positive, tunable
from control.quatspline import QuatControlPoints, orientation
from control.rotations import (
    cross_batch,
    matrix_to_quat,
    quat_from_rotvec_batch,
    quat_multiply_batch,
    quat_normalize_batch,
    quat_to_matrix_batch,
)

__all__ = [
    "COS_HALF_MAX",
    "IntegralParams",
    "MAX_NEIGHBOUR_ROTATION_RAD",
    "Reference",
    "ReferenceTable",
    "Trajectory",
    "accumulate_integrals",
    "advance_u",
    "first_free",
    "greville_abscissae",
    "guard_neighbours",
    "human_velocities",
    "initial_plan",
    "merge_step",
    "motion_directions",
    "pregrasp_pose",
    "readonly",
    "reference",
    "sample_trajectory",
    "stacked_Q",
    "tick_step",
]

FloatArray = npt.NDArray[np.float64]

_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class IntegralParams:
    """Plan, human mapping, corrector and cue of seed 000 (module docstring for the equations).

    Plan: ``n_control_points`` (≥ 5, so that a plan starting at ``u = 0`` has free points),
    ``pregrasp_distance_m`` (> 0, m, the final distance ``r`` from the object, §III-B).
    Human (eq. 6): ``k_H`` (n,) gains with ``k_H,0 = 0`` and ``k_H,n−1 = 1``, each in [0, 1]
    (None: ``i/(n − 1)``); ``k_u_per_s`` (> 0): ``u̇ = k_u λ_u``; ``min_distance_m`` (> 0, m): floor of
    ``d_i`` in eq. 7.
    Corrector (eq. 9-12): ``n_samples`` S (≥ 2); ``k_A_pos_m2_per_s``, ``k_A_rot_rad2_per_s``
    (> 0): steepest-descent gains on the pose gradient (1/m, 1/rad) giving m/s, rad/s;
    ``max_cp_speed_m_per_s``, ``max_cp_rate_rad_per_s`` (> 0): common cap of the autonomous
    control-point velocities; ``jpinv_damping`` (> 0): μ of ``J^{−T} ≈ (J Jᵀ + μ² I)⁻¹ J``;
    ``design_damping`` (> 0): relative Tikhonov damping of the design-matrix pseudo-inverses.
    Cue (eq. 16): ``k_tau_N`` (> 0; N per m/s of λ₁, λ₂ and per rad/s of λ₃), ``cue_damping``
    (> 0, of ``Q†``), ``max_cue_N`` (> 0).
    IK: ``ik_tol_m``, ``ik_tol_rad`` (> 0; 0.1 mm and 1 mrad by default: a warm start converges in
    one Newton step and ``q_s`` is within about 1e-3 rad, far below the 20° cost band),
    ``ik_iters`` (≥ 1, batched Newton iterations from the warm start), ``ik_iters_continuation``
    (≥ 1, per block or sample when continuing from a neighbour), ``ik_damping`` (> 0),
    ``ik_max_step_rad`` (> 0).

    ``pregrasp_distance_m``, ``k_u_per_s``, ``k_A_pos_m2_per_s``, ``k_A_rot_rad2_per_s`` and
    ``k_tau_N`` are live-tunable (mode ``integral``, names ``integral_*``; :func:`control.params.tunable`).
    """

    n_control_points: int = 8
    pregrasp_distance_m: float = tunable(
        0.15,
        name="integral_pregrasp_distance_m",
        lo=0.05,
        hi=0.4,
        unit="m",
        doc="distance of the final pre-grasp pose (the next plan)",
    )
    k_H: tuple[float, ...] | None = None
    k_u_per_s: float = tunable(
        0.3, name="integral_k_u_per_s", lo=0.01, hi=2.0, unit="1/s per rad", doc="u̇ = k_u λ_u (motion along the plan)"
    )
    min_distance_m: float = 0.02
    n_samples: int = 50
    k_A_pos_m2_per_s: float = tunable(
        0.05,
        name="integral_k_A_pos_m2_per_s",
        lo=1e-4,
        hi=1.0,
        unit="m²/s",
        doc="corrector gain k_A on the position gradient (eq. 9-12)",
    )
    k_A_rot_rad2_per_s: float = tunable(
        0.2,
        name="integral_k_A_rot_rad2_per_s",
        lo=1e-3,
        hi=5.0,
        unit="rad²/s",
        doc="corrector gain k_A on the orientation gradient (eq. 9-12)",
    )
    max_cp_speed_m_per_s: float = 0.3
    max_cp_rate_rad_per_s: float = 1.5
    jpinv_damping: float = 0.02
    design_damping: float = 1e-6
    k_tau_N: float = tunable(
        100.0, name="integral_k_tau_N", lo=1.0, hi=1000.0, unit="N per (m/s)", doc="integral cue gain K_τ (eq. 16)"
    )
    cue_damping: float = 1e-3
    max_cue_N: float = 20.0
    ik_tol_m: float = 1e-4
    ik_tol_rad: float = 1e-3
    ik_iters: int = 4
    ik_iters_continuation: int = 15
    ik_damping: float = 1e-4
    ik_max_step_rad: float = 0.4

    spline: BSplineParams = field(init=False, repr=False, compare=False)
    gains: FloatArray = field(init=False, repr=False, compare=False)  # (n,) k_H

    def __post_init__(self) -> None:
        n = check_count("n_control_points", self.n_control_points, 5)
        check_count("n_samples", self.n_samples, 2)
        check_count("ik_iters", self.ik_iters, 1)
        check_count("ik_iters_continuation", self.ik_iters_continuation, 1)
        for name in (
            "pregrasp_distance_m",
            "k_u_per_s",
            "min_distance_m",
            "k_A_pos_m2_per_s",
            "k_A_rot_rad2_per_s",
            "max_cp_speed_m_per_s",
            "max_cp_rate_rad_per_s",
            "jpinv_damping",
            "design_damping",
            "k_tau_N",
            "cue_damping",
            "max_cue_N",
            "ik_tol_m",
            "ik_tol_rad",
            "ik_damping",
            "ik_max_step_rad",
        ):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        if self.k_H is None:
            gains = np.arange(n, dtype=np.float64) / (n - 1)
        else:
            try:
                gains = np.asarray(self.k_H, dtype=np.float64)
            except (TypeError, ValueError):
                raise ParameterError(f"k_H must be {n} floats in [0, 1], got {self.k_H!r}") from None
            if gains.shape != (n,) or not (np.isfinite(gains).all() and (gains >= 0).all() and (gains <= 1).all()):
                raise ParameterError(f"k_H must be {n} floats in [0, 1] (one per control point), got {self.k_H!r}")
            if gains[0] != 0.0 or gains[-1] != 1.0:
                raise ParameterError(f"k_H must start at 0 and end at 1 (seed 000, eq. 6), got {self.k_H!r}")
            object.__setattr__(self, "k_H", tuple(float(g) for g in gains))
        gains = gains.copy()
        gains.setflags(write=False)
        object.__setattr__(self, "gains", gains)
        object.__setattr__(self, "spline", BSplineParams(n))


# --------------------------------------------------------------------------- trajectory and plan


def _rotation_between(a: FloatArray, b: FloatArray, fallback_axis: FloatArray) -> FloatArray:
    """Smallest rotation (3, 3) taking the unit vector ``a`` (3,) to ``b`` (3,).

    Antiparallel vectors: the rotation by π about ``fallback_axis`` projected orthogonal to ``a``.
    """
    c = float(a @ b)
    v = np.cross(a, b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0.0:
            return np.eye(3)
        axis = fallback_axis - (fallback_axis @ a) * a
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            axis = np.cross(a, _EX if abs(a[0]) < 0.9 else _EY)
            norm = float(np.linalg.norm(axis))
        axis = axis / norm
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K * ((1.0 - c) / (s * s))


class Trajectory(NamedTuple):
    """The planned trajectory (immutable; :func:`merge_step` returns a new one).

    ``X`` (n, 3) m and ``P`` (n, 4) wxyz: control points (seed 000, eq. 1-2) on ``spline``'s knots;
    ``u`` ∈ [0, 1]: where the robot is; ``plan_id``: which plan (a re-plan gets a new id);
    ``integrals`` (4, n, 3): the separately integrated contributions since the plan,
    ``[∫ẋ_H dt, ∫ẋ_A dt]`` (m, eq. 3) and ``[∫ω_H dt, ∫ω_A dt]`` (rad, eq. 5's exponents; diagnostics:
    the orientations themselves are integrated exactly, :func:`merge_step`).
    """

    spline: BSplineParams
    X: FloatArray
    P: FloatArray
    u: float
    plan_id: int
    integrals: FloatArray


def readonly(a: FloatArray) -> FloatArray:
    """``a`` made read-only (returned: the immutable results of this module and :mod:`control.corrector`)."""
    a.setflags(write=False)
    return a


def pregrasp_pose(
    p_start: npt.ArrayLike, R_start: npt.ArrayLike, p_o: npt.ArrayLike, distance_m: float
) -> tuple[FloatArray, FloatArray]:
    """Final pre-grasp pose ``(p_f (3,), R_f (3, 3))`` at ``distance_m`` from the object (seed 000 §III-B, Fig. 6).

    On the line from the object's centre ``O`` to the gripper's start ``p_start`` (so from above
    and in front when the gripper starts above the table), ``p_f = O + r d̂``,
    ``d̂ = (p_start − O)/‖p_start − O‖``, with the approach axis toward the object,
    ``z_f = −d̂``; ``R_f = Rot(z_start → z_f) R_start`` (the smallest turn: the roll about the
    approach axis is the start's). A start at the object itself uses ``d̂ = −z_start``.
    """
    p0 = np.asarray(p_start, dtype=np.float64)
    R0 = np.asarray(R_start, dtype=np.float64)
    O = np.asarray(p_o, dtype=np.float64)
    if p0.shape != (3,) or R0.shape != (3, 3) or O.shape != (3,):
        raise ShapeError(f"p_start (3,), R_start (3, 3), p_o (3,) expected, got {p0.shape}, {R0.shape}, {O.shape}")
    r = check_positive("distance_m", distance_m)
    d = p0 - O
    nd = float(np.linalg.norm(d))
    d_hat = -R0[:, 2] if nd < 1e-9 else d / nd
    z_f = -d_hat
    R_f = _rotation_between(R0[:, 2], z_f, R0[:, 0]) @ R0
    return O + r * d_hat, R_f


def greville_abscissae(spline: BSplineParams) -> FloatArray:
    """``ξ_i = (t_{i+1} + t_{i+2} + t_{i+3})/3`` (n,): control points at ``x(ξ_i)`` reproduce a line exactly."""
    t = spline.knots
    n = spline.n_control_points
    xi: FloatArray = (t[1 : n + 1] + t[2 : n + 2] + t[3 : n + 3]) / 3.0
    return xi


def initial_plan(
    params: IntegralParams,
    p_start: npt.ArrayLike,
    R_start: npt.ArrayLike,
    p_final: npt.ArrayLike,
    R_final: npt.ArrayLike,
    *,
    plan_id: int = 0,
) -> Trajectory:
    """The initial trajectory ``γ_0``, ``η_0`` from the current pose to the pre-grasp pose (seed 000 §III-B).

    ``x_i = p_0 + ξ_i (p_f − p_0)`` at the Greville abscissae (so ``γ_0(u) = p_0 + u (p_f − p_0)``)
    and ``p_i = q_0 ⊗ exp(ξ_i log(q_0⁻¹ q_f))`` (slerp, shorter arc); ``u = 0``. ``γ(0)``,
    ``η(0)`` are the start pose exactly, ``γ(1)``, ``η(1)`` the final one.
    """
    spline = params.spline
    p0 = np.asarray(p_start, dtype=np.float64)
    pf = np.asarray(p_final, dtype=np.float64)
    R0 = np.asarray(R_start, dtype=np.float64)
    Rf = np.asarray(R_final, dtype=np.float64)
    if p0.shape != (3,) or pf.shape != (3,) or R0.shape != (3, 3) or Rf.shape != (3, 3):
        raise ShapeError("p_start, p_final must be (3,) and R_start, R_final (3, 3)")
    xi = greville_abscissae(spline)
    X = p0 + xi[:, None] * (pf - p0)
    q0 = matrix_to_quat(R0)
    qf = matrix_to_quat(Rf)
    if float(q0 @ qf) < 0.0:
        qf = -qf
    rel = quat_multiply_batch(np.array([q0[0], -q0[1], -q0[2], -q0[3]]), qf)  # q0⁻¹ qf, w ≥ 0
    nv = float(np.linalg.norm(rel[1:]))
    theta = (2.0 * math.atan2(nv, float(rel[0])) / nv) * rel[1:] if nv > 0.0 else np.zeros(3)  # rotation vector
    P = quat_multiply_batch(q0[None], quat_from_rotvec_batch(xi[:, None] * theta[None]))
    P[0], P[-1] = q0, qf
    n = spline.n_control_points
    return Trajectory(
        spline=spline,
        X=readonly(X),
        P=readonly(P),
        u=0.0,
        plan_id=int(plan_id),
        integrals=readonly(np.zeros((4, n, 3))),
    )


def sample_trajectory(
    traj: Trajectory, u_samples: npt.ArrayLike, cp: QuatControlPoints | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``γ(u_s)`` (S, 3) m, ``η(u_s)`` (S, 4) wxyz (w ≥ 0) and their rotation matrices (S, 3, 3).

    ``cp``: ``traj.P`` already prepared (:func:`control.quatspline.prepare_control_quaternions`).
    """
    us = np.asarray(u_samples, dtype=np.float64)
    pos = position(traj.spline, traj.X, us)
    eta = quat_normalize_batch(orientation(traj.spline, traj.P if cp is None else cp, us), w_nonnegative=True)
    return pos, eta, quat_to_matrix_batch(eta)


def first_free(spline: BSplineParams, u: float) -> int:
    """First free control point ``k + 1`` for ``u`` in span ``k`` (= :func:`control.bspline.first_free_control_point`).

    A float kernel for the tick: ``k = 3 + #{interior knots ≤ u}`` computed from ``⌊u m⌋`` and
    corrected against the knot values, so it agrees with the library's ``searchsorted`` bit for bit.
    """
    t = spline.knots
    m = spline.n_spans
    uu = min(max(float(u), 0.0), 1.0)
    j = min(int(uu * m), m - 1)
    while j < m - 1 and t[4 + j] <= uu:
        j += 1
    while j > 0 and t[3 + j] > uu:
        j -= 1
    return 4 + j


def motion_directions(X: npt.ArrayLike, p_o: npt.ArrayLike, *, min_distance_m: float = 0.02) -> FloatArray:
    """``Q_i = [m_1,i m_2,i m_3,i]`` (N, 6, 3) of the control points ``X`` (N, 3) m (seed 000, eq. 7, derived).

    Rows ``[linear (m/s); angular (rad/s)]`` in W per unit of ``λ``: with ``s = (O − x)/d``,
    ``l_1 = s × e_y``, ``l_2 = e_x × s``: ``m_1 = [l_1; (l_1 × s)/d]``, ``m_2 = [l_2; (l_2 × s)/d]``,
    ``m_3 = [0; s]`` (module docstring: orbit on the sphere about O keeping the line of sight,
    and roll about it). ``d`` is floored at ``min_distance_m``.
    """
    Xa = np.asarray(X, dtype=np.float64)
    O = np.asarray(p_o, dtype=np.float64)
    if Xa.ndim != 2 or Xa.shape[1] != 3 or O.shape != (3,):
        raise ShapeError(f"X must be (N, 3) and p_o (3,), got {Xa.shape} and {O.shape}")
    Ps = O - Xa
    d = np.sqrt(np.einsum("ij,ij->i", Ps, Ps))
    s = Ps / np.maximum(d, 1e-12)[:, None]
    d_eff = np.maximum(d, min_distance_m)
    l1 = cross_batch(s, _EY[None])
    l2 = cross_batch(_EX[None], s)
    Q = np.zeros((Xa.shape[0], 6, 3))
    Q[:, :3, 0] = l1
    Q[:, 3:, 0] = cross_batch(l1, s) / d_eff[:, None]
    Q[:, :3, 1] = l2
    Q[:, 3:, 1] = cross_batch(l2, s) / d_eff[:, None]
    Q[:, 3:, 2] = s
    return Q


def human_velocities(
    params: IntegralParams, X: npt.ArrayLike, p_o: npt.ArrayLike, lam: npt.ArrayLike, first: int
) -> tuple[FloatArray, FloatArray]:
    """``ẋ_H`` (n, 3) m/s and ``ω_H`` (n, 3) rad/s of eq. 6: ``[ẋ_H,i; ω_H,i] = k_H,i Q_i λ`` for ``i ≥ first``.

    ``lam`` (3,): ``λ`` (m/s for λ₁, λ₂; rad/s for λ₃); ``first``: the first free control point
    (rows before it are 0: the current pose never moves).
    """
    Xa = np.asarray(X, dtype=np.float64)
    la = np.asarray(lam, dtype=np.float64)
    n = params.n_control_points
    if Xa.shape != (n, 3) or la.shape != (3,):
        raise ShapeError(f"X must be ({n}, 3) and lam (3,), got {Xa.shape} and {la.shape}")
    xdot = np.zeros((n, 3))
    omega = np.zeros((n, 3))
    if first >= n:
        return xdot, omega
    Q = motion_directions(Xa[first:], p_o, min_distance_m=params.min_distance_m)
    v = params.gains[first:, None] * (Q @ la)
    xdot[first:] = v[:, :3]
    omega[first:] = v[:, 3:]
    return xdot, omega


def stacked_Q(params: IntegralParams, X: npt.ArrayLike, p_o: npt.ArrayLike, first: int) -> FloatArray:
    """``Q`` (6 n_f, 3): ``k_H,i Q_i`` stacked over the free control points ``i ≥ first`` (eq. 6, 16)."""
    Xa = np.asarray(X, dtype=np.float64)
    n = params.n_control_points
    if first >= n:
        return np.zeros((0, 3))
    Q = motion_directions(Xa[first:], p_o, min_distance_m=params.min_distance_m)
    out: FloatArray = (params.gains[first:, None, None] * Q).reshape(-1, 3)
    return out


def accumulate_integrals(integrals: FloatArray, f: int, dt: float, rates: FloatArray) -> FloatArray:
    out = integrals.copy()
    out[:, f:] += dt * rates
    return out


MAX_NEIGHBOUR_ROTATION_RAD = math.radians(150.0)
COS_HALF_MAX = math.cos(MAX_NEIGHBOUR_ROTATION_RAD / 2.0)


def guard_neighbours(P_old: FloatArray, P_new: FloatArray, first: int) -> FloatArray:
    """Keep consecutive control rotations below 150° apart and their signs aligned (in place).

    The cumulative quaternion spline takes the shorter arc between neighbours
    (``control.quatspline.prepare_control_quaternions`` flips ``p_i`` when ``p_{i−1}·p_i < 0``):
    when two neighbours drift to 180° apart that choice flips and the orientation curve jumps
    (seen: 0.23° of one control point turned η(0.95) by 152° and drove the IK beyond a joint
    limit). So a control point whose update would take it beyond 150° from its predecessor keeps
    its previous rotation, and each stored quaternion is sign-aligned with its predecessor (the
    same rotation), so the flip never toggles.
    """
    for i in range(max(first, 1), len(P_new)):
        d = float(P_new[i - 1] @ P_new[i])
        if abs(d) < COS_HALF_MAX:
            P_new[i] = P_old[i]
            d = float(P_new[i - 1] @ P_new[i])
        if d < 0.0:
            P_new[i] = -P_new[i]
    return P_new


def merge_step(
    traj: Trajectory,
    first: int,
    xdot_H: npt.ArrayLike,
    omega_H: npt.ArrayLike,
    xdot_A: npt.ArrayLike,
    omega_A: npt.ArrayLike,
    dt: float,
) -> Trajectory:
    """One step ``dt`` (s) of the merge rule (seed 000, eq. 3-5) on the control points ``i ≥ first``.

    ``x_i ← x_i + dt ẋ_H,i + dt ẋ_A,i`` (eq. 3, Euler; ``integrals`` accumulates the four
    integrals) and ``p_i ← exp(ω_A,i dt/2) ⊗ exp(ω_H,i dt/2) ⊗ p_i`` (eq. 4-5, world frame, left
    increments; renormalised). Velocities (n, 3) m/s and rad/s; rows ``i < first`` are ignored, so
    the trajectory up to the end of the current span (and the current pose) is unchanged bit for bit.
    """
    n = traj.spline.n_control_points
    arrs = [np.asarray(a, dtype=np.float64) for a in (xdot_H, omega_H, xdot_A, omega_A)]
    if any(a.shape != (n, 3) for a in arrs):
        raise ShapeError(f"velocities must have shape ({n}, 3), got {[a.shape for a in arrs]}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ParameterError(f"dt must be finite and > 0 s, got {dt!r}")
    f = max(int(first), 1)
    if f >= n:
        return traj
    vH, wH, vA, wA = (a[f:] for a in arrs)
    X = traj.X.copy()
    X[f:] += dt * vH + dt * vA
    P = traj.P.copy()
    q = quat_from_rotvec_batch(wH * dt)
    q = quat_multiply_batch(quat_from_rotvec_batch(wA * dt), quat_multiply_batch(q, P[f:]))
    P[f:] = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    P = guard_neighbours(traj.P, P, f)

    return traj._replace(
        X=readonly(X),
        P=readonly(P),
        integrals=readonly(accumulate_integrals(traj.integrals, f, dt, np.stack((vH, vA, wH, wA)))),
    )


def tick_step(
    params: IntegralParams,
    traj: Trajectory,
    first: int,
    lam: tuple[float, float, float] | list[float],
    p_o: npt.ArrayLike,
    xdot_A: npt.ArrayLike | None,
    omega_A: npt.ArrayLike | None,
    dt: float,
) -> Trajectory:
    """:func:`human_velocities` then :func:`merge_step` in one compiled kernel (the 1 ms tick's path).

    The same maths (eq. 6-7 with the derived ``Q_i``, then eq. 3-5) on the free rows ``i ≥ first``
    only: :func:`control.integral_kernel.tick_step`, tested equal to its scalar Python
    (:func:`control.integral_kernel.tick_step_reference`), which is tested equal to the two
    reference functions.
    ``lam`` (3,) the human command; ``xdot_A``, ``omega_A`` (n, 3) the autonomous velocities or None.
    """
    n = traj.spline.n_control_points
    f = max(int(first), 1)
    if f >= n:
        return traj
    zero = np.zeros((n, 3))  # no autonomous velocity
    vA = zero if xdot_A is None else np.asarray(xdot_A, dtype=np.float64)
    wA = zero if omega_A is None else np.asarray(omega_A, dtype=np.float64)
    X, P, integrals = integral_kernel().tick_step(
        traj.X, traj.P, traj.integrals, params.gains, f, np.asarray(p_o, dtype=np.float64),
        np.asarray(lam, dtype=np.float64), vA, wA, float(dt), params.min_distance_m, COS_HALF_MAX,
    )  # fmt: skip
    return traj._replace(X=readonly(X), P=readonly(P), integrals=readonly(integrals))


def advance_u(u: float, lambda_u: float, k_u_per_s: float, dt: float) -> float:
    """``u ← clip(u + k_u λ_u dt, 0, 1)`` (seed 000 §III-B: forward and backward along the trajectory)."""
    return min(1.0, max(0.0, float(u) + float(k_u_per_s) * float(lambda_u) * float(dt)))


# --------------------------------------------------------------------------- tick-side reference


@dataclass(frozen=True, eq=False)
class ReferenceTable:
    """Per-span Taylor coefficients of the local basis, for :func:`reference` (Python floats).

    ``coef[j][r] = (c_0, c_1, c_2, c_3)`` with ``N_r(u) = Σ_d c_d (u − t_k)^d`` on span
    ``k = 3 + j`` (``c_d = N_r^{(d)}(t_k)/d!`` from :func:`control.bspline.de_boor_cox_derivatives`,
    exact: each ``N_r`` is one cubic on its span).
    """

    spline: BSplineParams
    coef: tuple[tuple[tuple[float, float, float, float], ...], ...] = field(init=False, repr=False)
    starts: tuple[float, ...] = field(init=False, repr=False)
    coef_array: FloatArray = field(init=False, repr=False)  # (m, 4, 4): ``coef`` for the kernel
    starts_array: FloatArray = field(init=False, repr=False)  # (m,)

    def __post_init__(self) -> None:
        t = self.spline.knots
        spans = np.arange(3, self.spline.n_control_points)
        ders = de_boor_cox_derivatives(t, spans, t[spans], 3)  # (4, m, 4)
        fact = np.array([1.0, 1.0, 2.0, 6.0])[:, None, None]
        c = ders / fact
        coef = tuple(
            tuple((float(c[0, j, r]), float(c[1, j, r]), float(c[2, j, r]), float(c[3, j, r])) for r in range(4))
            for j in range(spans.size)
        )
        object.__setattr__(self, "coef", coef)
        object.__setattr__(self, "starts", tuple(float(x) for x in t[spans]))
        object.__setattr__(self, "coef_array", readonly(np.ascontiguousarray(np.transpose(c, (1, 2, 0)))))
        object.__setattr__(self, "starts_array", readonly(np.array(t[spans], dtype=np.float64)))


class Reference(NamedTuple):
    """The trajectory at one ``u`` (:func:`reference`): ``p`` (3,) m, ``wxyz`` (4,), ``dp_du`` (3,) m,
    ``omega_du`` (3,) rad (world angular velocity per unit ``u``: ``ω = Ω u̇``), ``first_free`` int."""

    p: FloatArray
    wxyz: FloatArray
    dp_du: FloatArray
    omega_du: FloatArray
    first_free: int


def reference(table: ReferenceTable, X: npt.ArrayLike, P: npt.ArrayLike, u: float) -> Reference:
    """``γ(u)``, ``η(u)``, ``γ'(u)``, ``Ω(u)`` from the four local control points: the compiled
    :func:`control.integral_kernel.reference`, tested equal to its scalar Python
    (:func:`control.integral_kernel.reference_py`, whose docstring gives the maths)."""
    sp = table.spline
    p, wxyz, dp, om, f = integral_kernel().reference(
        table.coef_array, table.starts_array, sp.knots, sp.n_spans,
        np.asarray(X, dtype=np.float64), np.asarray(P, dtype=np.float64), float(u),
    )  # fmt: skip
    return Reference(p=p, wxyz=wxyz, dp_du=dp, omega_du=om, first_free=int(f))
