"""Planning-based shared control with integral haptic cues (seed 000, §III-A to D, §IV).

Seed 000 is ``shared/seeds/000_80c938c3b46de820.txt``. The operator and an autonomous corrector
both move the control points of the gripper's planned trajectory (position: clamped cubic
B-spline, :mod:`control.bspline`; orientation: Kim-Kim-Shin quaternion spline on the same knots,
:mod:`control.quatspline`); the robot follows the trajectory at the parameter ``u`` the operator
advances; the corrector keeps the *future* trajectory away from joint limits and singularities
and the operator feels its corrections as integral cues (PSPM, :mod:`control.pspm`).

Notation (as in :mod:`control`, all vectors in the world frame W)
------------------------------------------------------------------
- ``n`` control points, ``X`` (n, 3) m and ``P`` (n, 4) wxyz (world-from-gripper), one knot vector
  (:class:`control.bspline.BSplineParams`); the robot is at ``u ∈ [0, 1]`` on span ``k``.
- ``f = k + 1`` (:func:`control.bspline.first_free_control_point`): control points ``i ≥ f`` are
  *free*. Moving them never changes ``γ``, ``η`` on ``[0, t_{k+1})`` (local support), so the
  current pose, velocity and acceleration never jump. ``n_f = n − f`` free points.
- ``O`` (3,) m: the object's centre (``p_object``). ``s_i = (O − x_i)/d_i``, ``d_i = ‖O − x_i‖``.
- Human command ``λ`` (3,) and ``λ_u`` (seed 000 §III-B, eq. 14); control-point velocities
  ``ẋ_i`` (3,) m/s and angular velocities ``ω_i`` (3,) rad/s (world).
- Samples of the future trajectory ``u_s = linspace(u, 1, S)``; ``q_s`` (S, 6) rad their IK;
  ``J_s`` (S, 6, 6) the world-aligned TCP Jacobians (``[ṗ; ω] = J q̇``).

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

Cost (seed 000 §IV, eq. 18), :func:`cost_and_gradient`
------------------------------------------------------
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
∂det J/∂q`` (sign(0) := +1). ``∂det J/∂q`` is exact (:func:`det_and_gradient`): ``det J`` equals
the determinant of the world (spatial) Jacobian ``J_w`` whose columns are the joint screws
``ξ_i = [p_i × ω_i; ω_i]``; for a serial chain ``∂ξ_i/∂q_k = [ξ_k, ξ_i]`` (Lie bracket,
``[ω_k × v_i + v_k × ω_i; ω_k × ω_i]``) for ``k < i``, 0 otherwise, and Jacobi's formula
``d det = tr(adj(J_w) dJ_w)`` gives ``∂det/∂q_k = Σ_{i>k} adj(J_w)_i [ξ_k, ξ_i]
= ξ_kᵀ Σ_{i>k} s_i``, ``s_i = [ω_i × a_i; v_i × a_i + ω_i × b_i]`` with ``[a_i; b_i]`` row ``i`` of
``adj(J_w) = det(J_w) J_w⁻¹`` (batched LU; an SVD adjugate at an exactly singular ``J_w``).
Tested against finite differences and :func:`control.constraints.det_jacobian_and_gradient`.

Autonomous corrector (eq. 8-12), :func:`corrector_step`
--------------------------------------------------------
Eq. 8 (garbled) is the geometric Jacobian with the quaternion rate:
``[γ̇; η̇] = [J_P; M_QP(η) J_O] q̇``; in world-aligned form ``[γ̇; ω] = J q̇``.

1. Samples ``γ_s = γ(u_s)``, ``η_s = η(u_s)`` of the future trajectory (S uniform in
   ``[u, 1]``); ``q_s`` by damped Newton IK (:func:`solve_ik`) warm-started from the previous run
   (interpolated in ``u``) or, at a new plan and for samples that do not converge, by continuation
   from the neighbouring samples (``q_{−1}`` = the measured ``q``), which keeps every sample on
   the robot's IK branch. No joint clipping: a sample beyond a limit has a large ``H``.
2. ``g_s = ∂H/∂q(q_s)`` (S, 6).
3. Eq. 9 and the unnumbered mapping after it, ``ẋ_A = −∫ (∂γ/∂x)† (∂H/∂q (∂γ/∂q)†)ᵀ du``, and
   eq. 11-12 for η (garbled: ``ω_A = log(ṗ_A)`` takes the log of a velocity). Derived: since
   ``q_s`` is fixed by the whole pose, ``H(q(γ, φ))`` has the pose gradient
   ``w_s = J_s^{−T} g_s = (J_s J_sᵀ + μ² I)⁻¹ J_s g_s`` (damped; ``w_s[:3]`` in 1/m, ``w_s[3:]`` in
   1/rad, world); the text's separate ``J_P†`` and ``(M_QP J_O)†`` ignore that position and
   orientation share one ``q`` and are replaced by the full (damped) inverse. The steepest-descent
   sample rates are ``v_s = −k_A,p w_s[:3]`` (m/s) and ``φ̇_s = −k_A,r w_s[3:]`` (rad/s).
4. ``(∂γ/∂x)†`` and ``(∂η/∂p)†`` become the pseudo-inverses of the stacked design matrices over
   the samples, restricted to the free control points (the sum over samples is the ``∫ du``):
   ``Ẋ_A = argmin Σ_s ‖B(u_s) Ẋ − v_s‖²`` (:func:`control.bspline.design_matrix`) and
   ``ω_A = argmin Σ_s ‖D(u_s) ω − φ̇_s‖²`` (:func:`control.quatspline.rotation_design_matrix`,
   the world-frame ``∂η/∂δθ_i``: ``M_QP`` cancels, ``M_QP(η)ᵀ M_QP(η) = ¼ I``), both by
   Tikhonov-damped normal equations (relative damping ``design_damping``). The text applies the
   per-sample pseudo-inverse inside the integral; the stacked least squares is its Galerkin form
   (``BᵀB Ẋ = Bᵀ V ≈ ∫ Bᵀ(u) v(u) du``) and also fits the samples that share control points
   jointly. Each is a descent direction:
   ``d/dt Σ_s H_s = Σ_s w_sᵀ [γ̇_s; φ̇_s] = −k wᵀ B (BᵀB + μ²)⁻¹ Bᵀ w ≤ 0`` (tested against the finite
   difference of ``Σ_s H`` through re-solved IK). A single common factor caps the control-point
   speeds (keeps the descent). Samples on the current span only see frozen control points
   (their rows of ``B``, ``D`` are zero on the free columns): their cost is shown, not corrected.
5. ``Π = [..., ẋ_A,i, ω_A,i, ...]`` (6 n_f,) over the free points (the text's ``Π_i ∈ R⁷`` holds
   ``ṗ_A,i``; here ``ω_A,i``).

Integral cue (eq. 16)
---------------------
``Q`` (6 n_f, 3) stacks ``k_H,i Q_i`` over the free points and ``Q†Π`` is "the λ that would
produce Π" (damped least squares, :func:`control.pspm.integral_cue`). As printed,
``f = −K_τ Q†Π`` with a positive ``K_τ`` pushes the hand *along* the push that the corrector
undoes; seed 000 §IV-B states the behaviour: at the joint limit "the operator is forced to move
backwards along λ". So ``f = +k_τ Q†Π`` (``K_τ = −k_τ I`` passed to ``integral_cue``): when the
operator pushes λ₁ > 0 into a constraint and the corrector pulls the trajectory back
(``Q†Π ∝ −e₁``), the cue pushes the handle back (``f ∝ −e₁``). ``‖f‖`` is capped at ``max_cue_N``;
it is zero whenever ``H = 0`` along the whole future trajectory (``Π = 0``). The text says the
cue's intensity is "proportional to H"; with Π the gradient flow it is proportional to the
gradient of H along the future trajectory (zero with H, growing as the trajectory goes deeper).
The cue is rendered through PSPM on the master's λ axes (``ψ = K_M⁻¹ f``,
:func:`control.pspm.pspm_update`, by the mode).

Appendix B (garbled): ``∂γ/∂x_i = B_i(u) I_3`` is :func:`control.bspline.design_matrix`;
``∂η/∂p_i`` is used in its intrinsic world-frame form ``J_i(u)`` (3 × 3,
:func:`control.quatspline.orientation_jacobians`; derivation there).

Speed: the S samples are batched in numpy (forward kinematics of the 6R chain from the Pinocchio
model's joint placements, :class:`ArmKinematics`; 6 × 6 solves, determinants and the adjugate as
stacked LAPACK calls; ``∂det J/∂q`` only where ``|det J| < ε``; no design matrix when
``∂H/∂q = 0`` at every sample). ``bench/bench_corrector.py`` times :func:`corrector_step`. The 1 ms
tick uses float kernels of the same maths: :func:`reference` (``γ(u)``, ``η(u)`` and their
``u``-derivatives from the four local control points), :func:`tick_step` (eq. 6-7 then 3-5 on the
free rows) and :func:`tick_cost` (``H`` at one ``q``), each tested equal to its numpy reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from control.bspline import BSplineParams, de_boor_cox_derivatives, design_matrix, position
from control.errors import ParameterError, ShapeError
from control.params import tunable
from control.pspm import integral_cue
from control.quatspline import QuatControlPoints, orientation, prepare_control_quaternions, rotation_design_matrix
from control.rotations import matrix_to_quat, quat_multiply_batch

__all__ = [
    "ArmKinematics",
    "CorrectorResult",
    "CostEval",
    "IkSamples",
    "IntegralCostParams",
    "IntegralParams",
    "Kinematics",
    "Reference",
    "ReferenceTable",
    "Trajectory",
    "advance_u",
    "corrector_step",
    "cost_and_gradient",
    "cost_from_det",
    "det_and_gradient",
    "first_free",
    "forward_kinematics",
    "greville_abscissae",
    "human_velocities",
    "initial_plan",
    "joint_limit_cost",
    "merge_step",
    "motion_directions",
    "pose_gradient",
    "pregrasp_pose",
    "reference",
    "sample_trajectory",
    "singularity_cost",
    "solve_ik",
    "stacked_Q",
    "tick_cost",
    "tick_step",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_VIPER_Q_MIN_DEG = (-170.0, -190.0, -29.0, -190.0, -120.0, -360.0)
_VIPER_Q_MAX_DEG = (170.0, 45.0, 256.0, 190.0, 120.0, 360.0)
_EYE3 = np.eye(3)
_EYE6 = np.eye(6)
_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])


def _deg6(values: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
    a, b, c, d, e, f = (math.radians(v) for v in values)
    return (a, b, c, d, e, f)


def _positive(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a finite float > 0, got {value!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise ParameterError(f"{name} must be a finite float > 0, got {value!r}")
    return x


def _count(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < low:
        raise ParameterError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class IntegralCostParams:
    """Constraint cost ``H = H_JL + H_S`` of seed 000 §IV (eq. 18; module docstring).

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
    q_min_rad: tuple[float, float, float, float, float, float] = _deg6(_VIPER_Q_MIN_DEG)
    q_max_rad: tuple[float, float, float, float, float, float] = _deg6(_VIPER_Q_MAX_DEG)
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
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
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
        n = _count("n_control_points", self.n_control_points, 5)
        _count("n_samples", self.n_samples, 2)
        _count("ik_iters", self.ik_iters, 1)
        _count("ik_iters_continuation", self.ik_iters_continuation, 1)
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
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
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


# --------------------------------------------------------------------------- small batched helpers


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Batched cross product of (..., 3) arrays (faster than ``np.cross`` on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


_qmul = quat_multiply_batch


def _quat_to_matrix(q: FloatArray) -> FloatArray:
    """Batched rotation matrices (..., 3, 3) of (..., 4) wxyz quaternions (normalised inside)."""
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


def _exp_half(theta: FloatArray) -> FloatArray:
    """Unit quaternions (..., 4) of the rotations by the rotation vectors ``theta`` (..., 3) rad.

    ``exp(θ/2) = (cos(‖θ‖/2), sin(‖θ‖/2) θ/‖θ‖)`` (Appendix A's ``exp`` of half the rotation vector).
    """
    a = np.sqrt(np.einsum("...i,...i->...", theta, theta))
    half = 0.5 * a
    # sin(a/2)/a, with its Taylor series 1/2 − a²/48 near 0
    small = a < 1e-6
    k = np.where(small, 0.5 - a * a / 48.0, np.sin(half) / np.where(small, 1.0, a))
    out = np.empty((*theta.shape[:-1], 4))
    out[..., 0] = np.cos(half)
    out[..., 1:] = k[..., None] * theta
    return out


def _log_small(R: FloatArray) -> FloatArray:
    """Batched ``log_so3`` (..., 3) of rotations (..., 3, 3) at angles below π.

    ``w = vee(R − Rᵀ)/2 = sin θ u`` and ``cos θ = (tr R − 1)/2``, so ``θu = atan2(‖w‖, cos θ) w/‖w‖``;
    exact for every θ < π (the direction is lost only at π itself). Used for IK errors and
    finite differences, which are small rotations.
    """
    w = 0.5 * np.stack((R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]), axis=-1)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    s = np.sqrt(np.einsum("...i,...i->...", w, w))
    theta = np.arctan2(s, c)
    small = s < 1e-12
    k = np.where(small, 1.0, theta / np.where(small, 1.0, s))
    out: FloatArray = k[..., None] * w
    return out


def _unit_w_positive(q: FloatArray) -> FloatArray:
    out: FloatArray = q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]
    out = np.where(out[..., :1] < 0.0, -out, out)
    return out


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


# --------------------------------------------------------------------------- kinematics


@dataclass(frozen=True, eq=False)
class ArmKinematics:
    """The constants of a 6R chain for batched forward kinematics (from a Pinocchio model).

    ``placements_R`` (6, 3, 3), ``placements_p`` (6, 3) m: joint ``i``'s placement in its parent
    joint's frame (Pinocchio's ``jointPlacements``; joint 0's parent is W); ``axes`` (6, 3): the
    revolute axis in joint ``i``'s frame; ``tcp_R`` (3, 3), ``tcp_p`` (3,) m: the TCP frame in the
    last joint's frame. Build with :meth:`from_model`; immutable (Pinocchio's "model" role).
    """

    placements_R: FloatArray
    placements_p: FloatArray
    axes: FloatArray
    tcp_R: FloatArray
    tcp_p: FloatArray
    # precomputed per joint: A_i = R_i [a_i]×, C_i = R_i [a_i]×², R_i a_i (Rodrigues in the parent frame)
    _A: FloatArray = field(init=False, repr=False)
    _C: FloatArray = field(init=False, repr=False)
    _Ra: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        shapes = {"placements_R": (6, 3, 3), "placements_p": (6, 3), "axes": (6, 3), "tcp_R": (3, 3), "tcp_p": (3,)}
        for name, shape in shapes.items():
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != shape or not np.isfinite(arr).all():
                raise ShapeError(f"{name} must be a finite array of shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        norms = np.linalg.norm(self.axes, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-9):
            raise ParameterError(f"axes must be unit vectors, got norms {norms.tolist()}")
        K = np.zeros((6, 3, 3))
        a = self.axes
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        for name, arr in (
            ("_A", self.placements_R @ K),
            ("_C", self.placements_R @ K @ K),
            ("_Ra", np.einsum("ijk,ik->ij", self.placements_R, a)),
        ):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_model(cls, model: pin.Model, frame_id: int) -> ArmKinematics:
        """Read the chain of ``model`` (nq = nv = 6, six 1-DoF revolute joints in series) up to ``frame_id``.

        Raises :class:`ParameterError` for any other structure (prismatic, branched, a frame not
        on the last joint).
        """
        if model.nq != 6 or model.nv != 6 or model.njoints != 7:
            raise ParameterError(f"model must have six 1-DoF joints (nq = nv = 6), got nq={model.nq}, nv={model.nv}")
        Rs, ps, axes = [], [], []
        for j in range(1, 7):
            if model.parents[j] != j - 1 or model.joints[j].idx_q != j - 1:
                raise ParameterError(f"joint {model.names[j]!r} is not in series (parent {model.parents[j]})")
            jm = model.joints[j]
            jd = jm.createData()
            jm.calc(jd, np.zeros(6))
            S = np.asarray(jd.S, dtype=np.float64).reshape(6)
            if np.linalg.norm(S[:3]) > 1e-12 or abs(np.linalg.norm(S[3:]) - 1.0) > 1e-9:
                raise ParameterError(f"joint {model.names[j]!r} is not revolute (motion subspace {S.tolist()})")
            M = model.jointPlacements[j]
            Rs.append(np.array(M.rotation))
            ps.append(np.array(M.translation))
            axes.append(S[3:])
        fr = model.frames[frame_id]
        if fr.parentJoint != 6:
            raise ParameterError(f"frame {fr.name!r} must be attached to the last joint, got joint {fr.parentJoint}")
        return cls(
            placements_R=np.array(Rs),
            placements_p=np.array(ps),
            axes=np.array(axes),
            tcp_R=np.array(fr.placement.rotation),
            tcp_p=np.array(fr.placement.translation),
        )


class Kinematics(NamedTuple):
    """Batched forward kinematics (:func:`forward_kinematics`) at ``S`` configurations.

    ``q`` (S, 6) rad; ``p`` (S, 3) m and ``R`` (S, 3, 3) the TCP pose (world-from-TCP); ``J``
    (S, 6, 6) the world-aligned TCP Jacobian (Pinocchio's ``LOCAL_WORLD_ALIGNED``,
    ``[ṗ; ω] = J q̇``); ``J_w`` (S, 6, 6) the world (spatial) Jacobian, columns the joint screws
    ``ξ_i = [p_i × ω_i; ω_i]`` (Pinocchio's ``WORLD``; ``det J_w = det J``).
    """

    q: FloatArray
    p: FloatArray
    R: FloatArray
    J: FloatArray
    J_w: FloatArray


def forward_kinematics(kin: ArmKinematics, q: npt.ArrayLike) -> Kinematics:
    """TCP poses and Jacobians at ``q`` (S, 6) rad, batched (agrees with Pinocchio, tested).

    Per joint ``i``: ``T ← T · M_i · Rot(a_i, q_i)`` with Rodrigues
    ``M_R Rot = M_R + sin q A_i + (1 − cos q) C_i`` (precomputed ``A_i = M_R [a]×``,
    ``C_i = M_R [a]×²``); joint origin ``p_i`` and world axis ``ω_i = R_parent M_R a_i``.
    """
    qa = np.asarray(q, dtype=np.float64)
    if qa.ndim != 2 or qa.shape[1] != 6:
        raise ShapeError(f"q must have shape (S, 6), got {qa.shape}")
    S = qa.shape[0]
    vers = 1.0 - np.cos(qa)
    sn = np.sin(qa)
    R = np.broadcast_to(_EYE3, (S, 3, 3))
    p = np.zeros((S, 3))
    origins = np.empty((S, 6, 3))
    axes = np.empty((S, 6, 3))
    for i in range(6):
        p = p + np.einsum("sij,j->si", R, kin.placements_p[i])
        origins[:, i] = p
        axes[:, i] = np.einsum("sij,j->si", R, kin._Ra[i])
        local = kin.placements_R[i] + sn[:, i, None, None] * kin._A[i] + vers[:, i, None, None] * kin._C[i]
        R = R @ local
    p_tcp = p + np.einsum("sij,j->si", R, kin.tcp_p)
    R_tcp = R @ kin.tcp_R
    J = np.empty((S, 6, 6))
    J_w = np.empty((S, 6, 6))
    lin = _cross(axes, p_tcp[:, None, :] - origins)  # ω_i × (p_tcp − p_i)
    J[:, :3, :] = lin.transpose(0, 2, 1)
    J[:, 3:, :] = axes.transpose(0, 2, 1)
    J_w[:, :3, :] = _cross(origins, axes).transpose(0, 2, 1)  # p_i × ω_i
    J_w[:, 3:, :] = J[:, 3:, :]
    return Kinematics(q=qa, p=p_tcp, R=R_tcp, J=J, J_w=J_w)


class IkSamples(NamedTuple):
    """Result of :func:`solve_ik`: ``q`` (S, 6) rad, ``ok`` (S,) converged, ``err_pos_m`` (S,),
    ``err_rot_rad`` (S,), and ``kin`` the kinematics at ``q``."""

    q: FloatArray
    ok: BoolArray
    err_pos_m: FloatArray
    err_rot_rad: FloatArray
    kin: Kinematics


def _ik_errors(k: Kinematics, p_t: FloatArray, R_t: FloatArray) -> FloatArray:
    e = np.empty((k.p.shape[0], 6))
    e[:, :3] = p_t - k.p
    e[:, 3:] = _log_small(R_t @ k.R.transpose(0, 2, 1))
    return e


def _ik_newton(
    kin: ArmKinematics,
    p_t: FloatArray,
    R_t: FloatArray,
    q: FloatArray,
    iters: int,
    tol_m: float,
    tol_rad: float,
    damping: float,
    max_step: float,
) -> IkSamples:
    k = forward_kinematics(kin, q)
    e = _ik_errors(k, p_t, R_t)
    eye = damping * damping * _EYE6
    for _ in range(iters):
        ep = np.sqrt(np.einsum("si,si->s", e[:, :3], e[:, :3]))
        er = np.sqrt(np.einsum("si,si->s", e[:, 3:], e[:, 3:]))
        if np.all(ep < tol_m) and np.all(er < tol_rad):
            break
        J = k.J
        y = np.linalg.solve(J @ J.transpose(0, 2, 1) + eye, e[..., None])
        dq = (J.transpose(0, 2, 1) @ y)[..., 0]
        big = np.max(np.abs(dq), axis=1)
        dq *= np.minimum(1.0, max_step / np.maximum(big, 1e-300))[:, None]
        q = q + dq
        k = forward_kinematics(kin, q)
        e = _ik_errors(k, p_t, R_t)
    ep = np.sqrt(np.einsum("si,si->s", e[:, :3], e[:, :3]))
    er = np.sqrt(np.einsum("si,si->s", e[:, 3:], e[:, 3:]))
    return IkSamples(q=q, ok=(ep < tol_m) & (er < tol_rad), err_pos_m=ep, err_rot_rad=er, kin=k)


def solve_ik(
    kin: ArmKinematics,
    p_target: npt.ArrayLike,
    R_target: npt.ArrayLike,
    q_init: npt.ArrayLike | None,
    q_start: npt.ArrayLike,
    *,
    iters: int = 4,
    iters_continuation: int = 15,
    tol_m: float = 1e-4,
    tol_rad: float = 1e-3,
    damping: float = 1e-4,
    max_step_rad: float = 0.4,
    block: int = 8,
) -> IkSamples:
    """IK of ``S`` TCP poses along a trajectory, warm-started, on the robot's branch.

    ``p_target`` (S, 3) m, ``R_target`` (S, 3, 3); ``q_init`` (S, 6) rad a warm start (e.g. the
    previous corrector run interpolated in ``u``) or None; ``q_start`` (6,) rad the configuration
    before sample 0 (the measured ``q``). Damped Newton on the world-frame pose error
    ``e = [p* − p; log(R* Rᵀ)]``, ``Δq = Jᵀ (J Jᵀ + μ² I)⁻¹ e`` (capped at ``max_step_rad`` per
    joint), ``iters`` batched iterations from ``q_init``. Without ``q_init`` the samples are solved
    by continuation in blocks of ``block`` neighbours, each block starting from the last solution
    of the previous one (``q_start`` for the first). Then every sample that has not converged is
    solved again from its neighbour ``q_{s−1}`` (``q_start`` for ``s = 0``) with
    ``iters_continuation`` iterations. Continuation keeps the samples on the branch of ``q_start``.
    No joint-limit clipping: a sample beyond a limit is what the cost must see. Unreachable poses
    end with ``ok = False`` at the best ``q`` found.
    """
    p_t = np.asarray(p_target, dtype=np.float64)
    R_t = np.asarray(R_target, dtype=np.float64)
    q0 = np.asarray(q_start, dtype=np.float64)
    S = p_t.shape[0]
    if p_t.shape != (S, 3) or R_t.shape != (S, 3, 3) or q0.shape != (6,):
        raise ShapeError(f"p_target (S, 3), R_target (S, 3, 3), q_start (6,) expected, got {p_t.shape}, {R_t.shape}")
    opts = (tol_m, tol_rad, damping, max_step_rad)
    if q_init is not None:
        qi = np.array(q_init, dtype=np.float64)
        if qi.shape != (S, 6):
            raise ShapeError(f"q_init must have shape ({S}, 6), got {qi.shape}")
        res = _ik_newton(kin, p_t, R_t, qi, iters, *opts)
        if bool(res.ok.all()):
            return res
        q, ok = res.q.copy(), res.ok.copy()
        ep, er = res.err_pos_m.copy(), res.err_rot_rad.copy()
    else:
        # continuation by blocks: each block of neighbouring samples starts from the last solution
        # of the block before it (q_start for the first)
        q = np.empty((S, 6))
        ok = np.zeros(S, dtype=bool)
        ep = np.empty(S)
        er = np.empty(S)
        prev = q0
        for b0 in range(0, S, block):
            sl = slice(b0, min(b0 + block, S))
            m = sl.stop - sl.start
            one = _ik_newton(kin, p_t[sl], R_t[sl], np.repeat(prev[None], m, axis=0), iters_continuation, *opts)
            q[sl], ok[sl], ep[sl], er[sl] = one.q, one.ok, one.err_pos_m, one.err_rot_rad
            prev = one.q[-1]
    for s in np.flatnonzero(~ok).tolist():
        start = q0 if s == 0 else q[s - 1]
        one = _ik_newton(kin, p_t[s : s + 1], R_t[s : s + 1], start[None].copy(), iters_continuation, *opts)
        better = bool(one.ok[0]) or (one.err_pos_m[0] + one.err_rot_rad[0] < ep[s] + er[s])
        if better:
            q[s], ok[s], ep[s], er[s] = one.q[0], one.ok[0], one.err_pos_m[0], one.err_rot_rad[0]
    return IkSamples(q=q, ok=ok, err_pos_m=ep, err_rot_rad=er, kin=forward_kinematics(kin, q))


# --------------------------------------------------------------------------- cost (seed 000 §IV)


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


def _adjugate(J_w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``det J_w`` (S,) and ``adj(J_w)`` (S, 6, 6) by LU (``det · J_w⁻¹``) or, if any is exactly
    singular, by SVD (``adj = det(U) det(V) V diag(Π_{j≠i} σ_j) Uᵀ``, exact at rank 5)."""
    det = np.linalg.det(J_w)
    try:
        adj = det[:, None, None] * np.linalg.inv(J_w)
    except np.linalg.LinAlgError:
        U, sig, Vt = np.linalg.svd(J_w)
        prod_others = np.empty_like(sig)
        for i in range(6):
            prod_others[:, i] = np.prod(np.delete(sig, i, axis=1), axis=1)
        sgn = np.linalg.det(U) * np.linalg.det(Vt)
        adj = sgn[:, None, None] * (Vt.transpose(0, 2, 1) * prod_others[:, None, :]) @ U.transpose(0, 2, 1)
    return det, adj


def det_and_gradient(J_w: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``det J`` (S,) m³ and ``∂det J/∂q`` (S, 6) m³/rad from the world Jacobians ``J_w`` (S, 6, 6).

    Jacobi's formula with the joint-screw brackets (module docstring):
    ``∂det/∂q_k = ξ_kᵀ Σ_{i>k} s_i``, ``s_i = [ω_i × a_i; v_i × a_i + ω_i × b_i]``, ``[a_i; b_i]`` row
    ``i`` of ``adj(J_w)``. Valid for a 6R serial chain whose columns are ordered root first.
    """
    Jw = np.asarray(J_w, dtype=np.float64)
    if Jw.ndim != 3 or Jw.shape[1:] != (6, 6):
        raise ShapeError(f"J_w must have shape (S, 6, 6), got {Jw.shape}")
    det, adj = _adjugate(Jw)
    v = Jw[:, :3, :].transpose(0, 2, 1)  # (S, 6 joints, 3)
    w = Jw[:, 3:, :].transpose(0, 2, 1)
    a = adj[:, :, :3]  # rows i: (S, 6, 3)
    b = adj[:, :, 3:]
    s_lin = _cross(w, a)
    s_ang = _cross(v, a) + _cross(w, b)
    # T_k = Σ_{i>k} s_i: reverse cumulative sum, shifted by one
    T_lin = np.zeros_like(s_lin)
    T_ang = np.zeros_like(s_ang)
    T_lin[:, :-1] = np.cumsum(s_lin[:, :0:-1], axis=1)[:, ::-1]
    T_ang[:, :-1] = np.cumsum(s_ang[:, :0:-1], axis=1)[:, ::-1]
    grad = np.einsum("ski,ski->sk", v, T_lin) + np.einsum("ski,ski->sk", w, T_ang)
    return det, grad


def cost_from_det(
    params: IntegralCostParams, q: npt.ArrayLike, det_J: npt.ArrayLike, ddet_dq: npt.ArrayLike
) -> CostEval:
    """``H = H_JL + H_S`` and ``∂H/∂q`` at ``q`` (S, 6) from ``det J`` (S,) and ``∂det J/∂q`` (S, 6) (eq. 18)."""
    qa = np.asarray(q, dtype=np.float64)
    d = np.asarray(det_J, dtype=np.float64)
    g_det = np.asarray(ddet_dq, dtype=np.float64)
    if qa.ndim != 2 or d.shape != (qa.shape[0],) or g_det.shape != qa.shape:
        raise ShapeError(f"q (S, 6), det_J (S,), ddet_dq (S, 6) expected, got {qa.shape}, {d.shape}, {g_det.shape}")
    H_JL, g_JL = joint_limit_cost(params, qa)
    H_S, dH_ddet = singularity_cost(params, d)
    return CostEval(H=H_JL + H_S, H_JL=H_JL, H_S=H_S, dH_dq=g_JL + dH_ddet[:, None] * g_det, det_J=d)


def tick_cost(
    params: IntegralCostParams, q: npt.ArrayLike, det_J: float, ddet_dq: npt.ArrayLike
) -> tuple[float, float, FloatArray]:
    """``(H_JL, H_S, ∂H/∂q (6,))`` at one ``q`` (6,) rad: :func:`cost_from_det` as a float kernel (the tick)."""
    ql = np.asarray(q, dtype=np.float64).tolist()
    gd = np.asarray(ddet_dq, dtype=np.float64).tolist()
    lo, hi = params._lo.tolist(), params._hi.tolist()
    k = params.k_JL_per_rad2
    H_JL = 0.0
    g = [0.0] * 6
    for i in range(6):
        a = ql[i] - hi[i]
        b = lo[i] - ql[i]
        if a > 0.0:
            H_JL += k * a * a
            g[i] = 2.0 * k * a
        elif b > 0.0:
            H_JL += k * b * b
            g[i] = -2.0 * k * b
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
    """``H``, its terms and ``∂H/∂q`` at the configurations of ``k`` (:func:`forward_kinematics`).

    ``∂det J/∂q`` (:func:`det_and_gradient`) is computed only where ``|det J| < ε`` (elsewhere
    ``H_S`` and its gradient are 0), which spares the batched adjugate on most samples.
    """
    det = np.linalg.det(k.J_w)
    grad = np.zeros_like(k.q)
    active = ~(np.abs(det) >= params.eps_m3)  # also NaN
    if bool(active.any()):
        det_a, grad_a = det_and_gradient(k.J_w[active])
        det[active] = det_a
        grad[active] = grad_a
    return cost_from_det(params, k.q, det, grad)


# --------------------------------------------------------------------------- trajectory and plan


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


def _readonly(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


def pregrasp_pose(
    p_start: npt.ArrayLike, R_start: npt.ArrayLike, p_object: npt.ArrayLike, distance_m: float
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
    O = np.asarray(p_object, dtype=np.float64)
    if p0.shape != (3,) or R0.shape != (3, 3) or O.shape != (3,):
        raise ShapeError(f"p_start (3,), R_start (3, 3), p_object (3,) expected, got {p0.shape}, {R0.shape}, {O.shape}")
    r = _positive("distance_m", distance_m)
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
    rel = _qmul(np.array([q0[0], -q0[1], -q0[2], -q0[3]]), qf)  # q0⁻¹ qf, w ≥ 0
    nv = float(np.linalg.norm(rel[1:]))
    theta = (2.0 * math.atan2(nv, float(rel[0])) / nv) * rel[1:] if nv > 0.0 else np.zeros(3)  # rotation vector
    P = _qmul(q0[None], _exp_half(xi[:, None] * theta[None]))
    P[0], P[-1] = q0, qf
    n = spline.n_control_points
    return Trajectory(
        spline=spline,
        X=_readonly(X),
        P=_readonly(P),
        u=0.0,
        plan_id=int(plan_id),
        integrals=_readonly(np.zeros((4, n, 3))),
    )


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


def motion_directions(X: npt.ArrayLike, p_object: npt.ArrayLike, *, min_distance_m: float = 0.02) -> FloatArray:
    """``Q_i = [m_1,i m_2,i m_3,i]`` (N, 6, 3) of the control points ``X`` (N, 3) m (seed 000, eq. 7, derived).

    Rows ``[linear (m/s); angular (rad/s)]`` in W per unit of ``λ``: with ``s = (O − x)/d``,
    ``l_1 = s × e_y``, ``l_2 = e_x × s``: ``m_1 = [l_1; (l_1 × s)/d]``, ``m_2 = [l_2; (l_2 × s)/d]``,
    ``m_3 = [0; s]`` (module docstring: orbit on the sphere about O keeping the line of sight,
    and roll about it). ``d`` is floored at ``min_distance_m``.
    """
    Xa = np.asarray(X, dtype=np.float64)
    O = np.asarray(p_object, dtype=np.float64)
    if Xa.ndim != 2 or Xa.shape[1] != 3 or O.shape != (3,):
        raise ShapeError(f"X must be (N, 3) and p_object (3,), got {Xa.shape} and {O.shape}")
    Ps = O - Xa
    d = np.sqrt(np.einsum("ij,ij->i", Ps, Ps))
    s = Ps / np.maximum(d, 1e-12)[:, None]
    d_eff = np.maximum(d, min_distance_m)
    l1 = _cross(s, _EY[None])
    l2 = _cross(_EX[None], s)
    Q = np.zeros((Xa.shape[0], 6, 3))
    Q[:, :3, 0] = l1
    Q[:, 3:, 0] = _cross(l1, s) / d_eff[:, None]
    Q[:, :3, 1] = l2
    Q[:, 3:, 1] = _cross(l2, s) / d_eff[:, None]
    Q[:, 3:, 2] = s
    return Q


def human_velocities(
    params: IntegralParams, X: npt.ArrayLike, p_object: npt.ArrayLike, lam: npt.ArrayLike, first: int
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
    Q = motion_directions(Xa[first:], p_object, min_distance_m=params.min_distance_m)
    v = params.gains[first:, None] * (Q @ la)
    xdot[first:] = v[:, :3]
    omega[first:] = v[:, 3:]
    return xdot, omega


def stacked_Q(params: IntegralParams, X: npt.ArrayLike, p_object: npt.ArrayLike, first: int) -> FloatArray:
    """``Q`` (6 n_f, 3): ``k_H,i Q_i`` stacked over the free control points ``i ≥ first`` (eq. 6, 16)."""
    Xa = np.asarray(X, dtype=np.float64)
    n = params.n_control_points
    if first >= n:
        return np.zeros((0, 3))
    Q = motion_directions(Xa[first:], p_object, min_distance_m=params.min_distance_m)
    out: FloatArray = (params.gains[first:, None, None] * Q).reshape(-1, 3)
    return out


def _accumulate(integrals: FloatArray, f: int, dt: float, rates: FloatArray) -> FloatArray:
    out = integrals.copy()
    out[:, f:] += dt * rates
    return out


MAX_NEIGHBOUR_ROTATION_RAD = math.radians(150.0)
_COS_HALF_MAX = math.cos(MAX_NEIGHBOUR_ROTATION_RAD / 2.0)


def _guard_neighbours(P_old: FloatArray, P_new: FloatArray, first: int) -> FloatArray:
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
        if abs(d) < _COS_HALF_MAX:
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
    q = _qmul(_exp_half(wA * dt), _qmul(_exp_half(wH * dt), P[f:]))
    P[f:] = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    P = _guard_neighbours(traj.P, P, f)

    return traj._replace(
        X=_readonly(X),
        P=_readonly(P),
        integrals=_readonly(_accumulate(traj.integrals, f, dt, np.stack((vH, vA, wH, wA)))),
    )


def tick_step(
    params: IntegralParams,
    traj: Trajectory,
    first: int,
    lam: tuple[float, float, float] | list[float],
    p_object: npt.ArrayLike,
    xdot_A: npt.ArrayLike | None,
    omega_A: npt.ArrayLike | None,
    dt: float,
) -> Trajectory:
    """:func:`human_velocities` then :func:`merge_step` in one float kernel (the 1 ms tick's path).

    The same maths (eq. 6-7 with the derived ``Q_i``, then eq. 3-5) on the free rows ``i ≥ first``
    only, without the small-array numpy overhead (tested equal to the two reference functions).
    ``lam`` (3,) the human command; ``xdot_A``, ``omega_A`` (n, 3) the autonomous velocities or None.
    """
    n = traj.spline.n_control_points
    f = max(int(first), 1)
    if f >= n:
        return traj
    ox, oy, oz = np.asarray(p_object, dtype=np.float64).tolist()
    l1_, l2_, l3_ = (float(x) for x in lam)
    gains = params.gains.tolist()
    dmin = params.min_distance_m
    Xr = traj.X[f:].tolist()
    Pr = traj.P[f:].tolist()
    zero = [[0.0, 0.0, 0.0]] * (n - f)
    vA = zero if xdot_A is None else np.asarray(xdot_A, dtype=np.float64)[f:].tolist()
    wA = zero if omega_A is None else np.asarray(omega_A, dtype=np.float64)[f:].tolist()
    h = 0.5 * dt
    X_new: list[tuple[float, ...]] = []
    P_new: list[tuple[float, ...]] = []
    vH_rows: list[tuple[float, float, float]] = []
    wH_rows: list[tuple[float, float, float]] = []
    for r in range(n - f):
        x, y, z = Xr[r]
        k = gains[f + r]
        # eq. 7: s, l_1 = s × e_y = (−s_z, 0, s_x), l_2 = e_x × s = (0, −s_z, s_y), a = (l × s)/d
        px, py, pz = ox - x, oy - y, oz - z
        d = math.sqrt(px * px + py * py + pz * pz)
        inv = 1.0 / d if d > 1e-12 else 0.0
        sx, sy, sz = px * inv, py * inv, pz * inv
        inv_d = 1.0 / max(d, dmin)
        # l_1 × s = (−s_x s_y, s_x² + s_z², −s_y s_z), l_2 × s = (−(s_y² + s_z²), s_x s_y, s_x s_z)
        a1x, a1y, a1z = -sx * sy * inv_d, (sx * sx + sz * sz) * inv_d, -sz * sy * inv_d
        a2x, a2y, a2z = -(sz * sz + sy * sy) * inv_d, sy * sx * inv_d, sz * sx * inv_d
        vx, vy, vz = k * (-l1_ * sz), k * (-l2_ * sz), k * (l1_ * sx + l2_ * sy)
        wx = k * (l1_ * a1x + l2_ * a2x + l3_ * sx)
        wy = k * (l1_ * a1y + l2_ * a2y + l3_ * sy)
        wz = k * (l1_ * a1z + l2_ * a2z + l3_ * sz)
        vax, vay, vaz = vA[r]
        X_new.append((x + dt * vx + dt * vax, y + dt * vy + dt * vay, z + dt * vz + dt * vaz))
        vH_rows.append((vx, vy, vz))
        wH_rows.append((wx, wy, wz))
        # eq. 4-5: p ← exp(ω_A dt/2) ⊗ exp(ω_H dt/2) ⊗ p
        qw, qx, qy, qz = Pr[r]
        for ex, ey, ez in ((wx, wy, wz), tuple(wA[r])):
            ang = math.sqrt(ex * ex + ey * ey + ez * ez)
            if ang == 0.0:
                continue
            c, sn = math.cos(h * ang), math.sin(h * ang) / ang
            bx, by, bz = sn * ex, sn * ey, sn * ez
            qw, qx, qy, qz = (
                c * qw - bx * qx - by * qy - bz * qz,
                c * qx + bx * qw + by * qz - bz * qy,
                c * qy - bx * qz + by * qw + bz * qx,
                c * qz + bx * qy - by * qx + bz * qw,
            )
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        P_new.append((qw / nq, qx / nq, qy / nq, qz / nq))

    def put(a: FloatArray, rows: list[tuple[float, ...]]) -> FloatArray:
        out = a.copy()
        out[f:] = rows
        return _readonly(out)

    P_all = traj.P.copy()
    P_all[f:] = P_new
    P_all = _guard_neighbours(traj.P, P_all, f)
    P_all.setflags(write=False)
    return traj._replace(
        X=put(traj.X, X_new),
        P=P_all,
        integrals=_readonly(_accumulate(traj.integrals, f, dt, np.array((vH_rows, vA, wH_rows, wA)))),
    )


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


class Reference(NamedTuple):
    """The trajectory at one ``u`` (:func:`reference`): ``p`` (3,) m, ``wxyz`` (4,), ``dp_du`` (3,) m,
    ``omega_du`` (3,) rad (world angular velocity per unit ``u``: ``ω = Ω u̇``), ``first_free`` int."""

    p: FloatArray
    wxyz: FloatArray
    dp_du: FloatArray
    omega_du: FloatArray
    first_free: int


def reference(table: ReferenceTable, X: npt.ArrayLike, P: npt.ArrayLike, u: float) -> Reference:
    """``γ(u)``, ``η(u)``, ``γ'(u)``, ``Ω(u)`` from the four local control points (float kernel, ~10 µs).

    The same curve as :func:`control.bspline.position_derivatives` and
    :func:`control.quatspline.orientation_derivatives` (tested): on span ``k``,
    ``γ = Σ_r N_r x_{k−3+r}``, ``η = p_{k−3} ⊗ Π_j exp(ω_j β_j)``, ``Ω = Σ_j 2 β_j' R(q_{j−1}) ω_j``
    with ``β_j = Σ_{r≥j} N_r`` and ``ω_j = log(p'_{j−1}⁻¹ p'_j)`` of the locally sign-aligned
    control quaternions (the same rotations as the library's global alignment).
    """
    spline = table.spline
    f = first_free(spline, u)
    k0 = f - 4  # k − 3: the first local control point
    uu = min(max(float(u), 0.0), 1.0)
    dl = uu - table.starts[k0]
    N = []
    dN = []
    for c0, c1, c2, c3 in table.coef[k0]:
        N.append(c0 + dl * (c1 + dl * (c2 + dl * c3)))
        dN.append(c1 + dl * (2.0 * c2 + 3.0 * dl * c3))
    Xl = np.asarray(X, dtype=np.float64)[k0 : k0 + 4].tolist()
    Pl = np.asarray(P, dtype=np.float64)[k0 : k0 + 4].tolist()
    px = py = pz = dx = dy = dz = 0.0
    for r in range(4):
        x, y, z = Xl[r]
        px += N[r] * x
        py += N[r] * y
        pz += N[r] * z
        dx += dN[r] * x
        dy += dN[r] * y
        dz += dN[r] * z
    beta = (N[1] + N[2] + N[3], N[2] + N[3], N[3])
    dbeta = (dN[1] + dN[2] + dN[3], dN[2] + dN[3], dN[3])
    w, a, b, c = Pl[0]
    nrm = math.sqrt(w * w + a * a + b * b + c * c)
    pw, pa, pb, pc = w / nrm, a / nrm, b / nrm, c / nrm  # previous aligned control quaternion
    qw, qa, qb, qc = pw, pa, pb, pc  # running product q_{j−1}
    ox = oy = oz = 0.0
    for j in range(3):
        w, a, b, c = Pl[j + 1]
        nrm = math.sqrt(w * w + a * a + b * b + c * c)
        w, a, b, c = w / nrm, a / nrm, b / nrm, c / nrm
        if pw * w + pa * a + pb * b + pc * c < 0.0:
            w, a, b, c = -w, -a, -b, -c
        # ρ = conj(p_prev) ⊗ p
        rw = pw * w + pa * a + pb * b + pc * c
        rx = pw * a - pa * w - pb * c + pc * b
        ry = pw * b + pa * c - pb * w - pc * a
        rz = pw * c - pa * b + pb * a - pc * w
        pw, pa, pb, pc = w, a, b, c
        nv = math.sqrt(rx * rx + ry * ry + rz * rz)
        if nv > 0.0:
            ang = math.atan2(nv, rw)
            ux, uy, uz = rx / nv, ry / nv, rz / nv
        else:
            ang, ux, uy, uz = 0.0, 0.0, 0.0, 0.0
        wx, wy, wz = ang * ux, ang * uy, ang * uz  # ω_j (half rotation vector)
        # a_j = R(q_{j−1}) ω_j: v + 2 qw (u × v) + 2 u × (u × v)
        tx = 2.0 * (qb * wz - qc * wy)
        ty = 2.0 * (qc * wx - qa * wz)
        tz = 2.0 * (qa * wy - qb * wx)
        ajx = wx + qw * tx + (qb * tz - qc * ty)
        ajy = wy + qw * ty + (qc * tx - qa * tz)
        ajz = wz + qw * tz + (qa * ty - qb * tx)
        g = 2.0 * dbeta[j]
        ox += g * ajx
        oy += g * ajy
        oz += g * ajz
        # q_j = q_{j−1} ⊗ exp(ω_j β_j)
        h = ang * beta[j]
        ew, s = math.cos(h), math.sin(h)
        ex, ey, ez = s * ux, s * uy, s * uz
        qw, qa, qb, qc = (
            qw * ew - qa * ex - qb * ey - qc * ez,
            qw * ex + qa * ew + qb * ez - qc * ey,
            qw * ey - qa * ez + qb * ew + qc * ex,
            qw * ez + qa * ey - qb * ex + qc * ew,
        )
    nrm = math.sqrt(qw * qw + qa * qa + qb * qb + qc * qc)
    return Reference(
        p=np.array((px, py, pz)),
        wxyz=np.array((qw / nrm, qa / nrm, qb / nrm, qc / nrm)),
        dp_du=np.array((dx, dy, dz)),
        omega_du=np.array((ox, oy, oz)),
        first_free=f,
    )


# --------------------------------------------------------------------------- corrector (eq. 9-12, 16)


class CorrectorResult(NamedTuple):
    """One corrector run (:func:`corrector_step`); immutable, handed from the slow loop to the tick.

    - ``plan_id``, ``seq``: the plan and the run number; ``u``: the trajectory's ``u`` at the run;
      ``first_free``: ``f``.
    - Samples (S,): ``u_samples``; ``positions`` (S, 3) m, ``wxyz`` (S, 4) (w ≥ 0); ``q`` (S, 6) rad
      their IK, ``ik_ok`` (S,) bool; ``H``, ``H_JL``, ``H_S`` (S,) the cost along the future
      trajectory.
    - ``xdot_A`` (n, 3) m/s and ``omega_A`` (n, 3) rad/s: the autonomous control-point velocities
      (0 for ``i < f``); ``Pi`` (6 n_f,) their stack ``Π``; ``Q`` (6 n_f, 3) the stacked
      ``k_H,i Q_i``; ``f`` (3,) N the integral cue (eq. 16, sign chosen, module docstring).
    - ``X`` (n, 3), ``P`` (n, 4): the control points the run saw; ``stamp_s``: the caller's time
      stamp of the run (s), for a consumer that stops holding a stale ``Π``.
    """

    plan_id: int
    seq: int
    u: float
    first_free: int
    u_samples: FloatArray
    positions: FloatArray
    wxyz: FloatArray
    q: FloatArray
    ik_ok: BoolArray
    H: FloatArray
    H_JL: FloatArray
    H_S: FloatArray
    xdot_A: FloatArray
    omega_A: FloatArray
    Pi: FloatArray
    Q: FloatArray
    f: FloatArray
    X: FloatArray
    P: FloatArray
    stamp_s: float


def sample_trajectory(
    traj: Trajectory, u_samples: npt.ArrayLike, cp: QuatControlPoints | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``γ(u_s)`` (S, 3) m, ``η(u_s)`` (S, 4) wxyz (w ≥ 0) and their rotation matrices (S, 3, 3).

    ``cp``: ``traj.P`` already prepared (:func:`control.quatspline.prepare_control_quaternions`).
    """
    us = np.asarray(u_samples, dtype=np.float64)
    pos = position(traj.spline, traj.X, us)
    eta = _unit_w_positive(orientation(traj.spline, traj.P if cp is None else cp, us))
    return pos, eta, _quat_to_matrix(eta)


def pose_gradient(J: npt.ArrayLike, dH_dq: npt.ArrayLike, damping: float) -> FloatArray:
    """``w = (J Jᵀ + μ² I)⁻¹ J ∂H/∂qᵀ`` (S, 6): ``∂H/∂[γ; φ]`` through the damped ``J^{−T}`` (eq. 9-12).

    ``J`` (S, 6, 6) world-aligned, ``dH_dq`` (S, 6). ``w[:, :3]`` 1/m (position), ``w[:, 3:]`` 1/rad
    (world rotation); exact ``J^{−T} g`` for ``μ = 0``.
    """
    Ja = np.asarray(J, dtype=np.float64)
    g = np.asarray(dH_dq, dtype=np.float64)
    A = Ja @ Ja.transpose(0, 2, 1) + (damping * damping) * _EYE6
    out = np.linalg.solve(A, Ja @ g[..., None])[..., 0]
    return np.asarray(out, dtype=np.float64)


def _damped_lstsq(A: FloatArray, b: FloatArray, rel: float) -> FloatArray:
    """``(AᵀA + δ tr(AᵀA)/k I)⁻¹ Aᵀ b`` for ``A`` (M, k), ``b`` (M,) or (M, c)."""
    N = A.T @ A
    k = N.shape[0]
    mu = rel * max(float(np.trace(N)) / k, 1e-300)
    out: FloatArray = np.linalg.solve(N + mu * np.eye(k), A.T @ b)
    return out


def corrector_step(
    params: IntegralParams,
    cost: IntegralCostParams,
    kin: ArmKinematics,
    traj: Trajectory,
    p_object: npt.ArrayLike,
    q_start: npt.ArrayLike,
    *,
    warm: CorrectorResult | None = None,
    seq: int = 0,
    stamp_s: float = 0.0,
) -> CorrectorResult:
    """One run of the autonomous corrector and the integral cue (seed 000, eq. 9-12, 16; module docstring).

    ``traj`` the trajectory now; ``p_object`` (3,) m; ``q_start`` (6,) rad the measured joints (the
    IK's start at ``u``); ``warm`` the previous run on the same plan (its ``q`` interpolated in
    ``u`` warm-starts the IK) or None. With ``H = 0`` at every sample, ``Π = 0`` and ``f = 0``
    (and no design matrix is built).
    """
    n = params.n_control_points
    if traj.spline.n_control_points != n:
        raise ShapeError(f"the trajectory has {traj.spline.n_control_points} control points, params {n}")
    O = np.asarray(p_object, dtype=np.float64)
    q0 = np.asarray(q_start, dtype=np.float64)
    if O.shape != (3,) or q0.shape != (6,):
        raise ShapeError(f"p_object (3,) and q_start (6,) expected, got {O.shape} and {q0.shape}")
    S = params.n_samples
    u_c = float(traj.u)
    us = np.linspace(u_c, 1.0, S)
    cp = prepare_control_quaternions(traj.spline, traj.P)
    pos, eta, R_t = sample_trajectory(traj, us, cp)
    q_init = None
    if warm is not None and warm.plan_id == traj.plan_id and warm.q.shape == (S, 6):
        q_init = np.empty((S, 6))
        for j in range(6):
            q_init[:, j] = np.interp(us, warm.u_samples, warm.q[:, j])
    ik = solve_ik(
        kin,
        pos,
        R_t,
        q_init,
        q0,
        iters=params.ik_iters,
        iters_continuation=params.ik_iters_continuation,
        tol_m=params.ik_tol_m,
        tol_rad=params.ik_tol_rad,
        damping=params.ik_damping,
        max_step_rad=params.ik_max_step_rad,
    )
    ce = cost_and_gradient(cost, ik.kin)
    f = first_free(traj.spline, u_c)
    n_f = max(n - f, 0)
    xdot_A = np.zeros((n, 3))
    omega_A = np.zeros((n, 3))
    Pi = np.zeros(6 * n_f)
    Q = stacked_Q(params, traj.X, O, f)
    cue = np.zeros(3)
    if n_f > 0 and bool(np.any(ce.dH_dq != 0.0)):
        w = pose_gradient(ik.kin.J, ce.dH_dq, params.jpinv_damping)
        v_des = -params.k_A_pos_m2_per_s * w[:, :3]  # (S, 3) m/s, eq. 9
        phi_des = -params.k_A_rot_rad2_per_s * w[:, 3:]  # (S, 3) rad/s, eq. 11
        # samples before t_f (the current span) have zero rows on the free columns: left out
        keep = us >= traj.spline.knots[f]
        uk = us[keep]
        B = design_matrix(traj.spline, uk)[:, f:]  # (S', n_f), eq. 10
        D = rotation_design_matrix(traj.spline, cp, uk)[:, 3 * f :]  # (3S', 3 n_f), eq. 12
        xd = _damped_lstsq(B, v_des[keep], params.design_damping)  # (n_f, 3)
        wd = _damped_lstsq(D, phi_des[keep].reshape(-1), params.design_damping).reshape(n_f, 3)
        vmax = float(np.max(np.sqrt(np.einsum("ij,ij->i", xd, xd)))) if n_f else 0.0
        wmax = float(np.max(np.sqrt(np.einsum("ij,ij->i", wd, wd)))) if n_f else 0.0
        scale = min(
            1.0,
            params.max_cp_speed_m_per_s / max(vmax, 1e-300),
            params.max_cp_rate_rad_per_s / max(wmax, 1e-300),
        )
        xdot_A[f:] = scale * xd
        omega_A[f:] = scale * wd
        Pi = np.concatenate([xdot_A[f:], omega_A[f:]], axis=1).reshape(-1)
        # eq. 16 with K_τ = −k_τ I: f = +k_τ Q†Π, pushing the hand the way the corrector moves
        cue = integral_cue(-params.k_tau_N, Q, Pi, damping=params.cue_damping)
        nc = float(np.linalg.norm(cue))
        if nc > params.max_cue_N:
            cue *= params.max_cue_N / nc
    return CorrectorResult(
        plan_id=traj.plan_id,
        seq=int(seq),
        u=u_c,
        first_free=f,
        u_samples=_readonly(us),
        positions=_readonly(pos),
        wxyz=_readonly(eta),
        q=_readonly(ik.q),
        ik_ok=ik.ok,
        H=_readonly(ce.H),
        H_JL=_readonly(ce.H_JL),
        H_S=_readonly(ce.H_S),
        xdot_A=_readonly(xdot_A),
        omega_A=_readonly(omega_A),
        Pi=_readonly(Pi),
        Q=_readonly(Q),
        f=_readonly(cue),
        X=traj.X,
        P=traj.P,
        stamp_s=float(stamp_s),
    )
