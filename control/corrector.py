"""The autonomous corrector of the planned trajectory and the integral cue (seed 000, eq. 8-12 and 16).

This module owns one run of seed 000's corrector, :func:`corrector_step`: it samples the future
trajectory (:mod:`control.trajectory`), solves the samples' IK (:func:`control.ik.solve_ik_path`),
evaluates the constraint cost along them (:mod:`control.plan_cost`), maps its gradient to the
free control points' velocities ``Π`` (eq. 9-12, derived below; the extraction is garbled) and
turns ``Π`` into the operator's integral cue ``f`` (eq. 16); the result is the immutable
:class:`CorrectorResult` that the slow loop hands to the tick. Seed 000 is
``shared/seeds/000_80c938c3b46de820.txt``; notation as in :mod:`control.trajectory` (``n``
control points, the first free one ``f``, ``S`` samples ``u_s`` in ``[u, 1]``, ``q_s`` (S, 6),
``J_s`` (S, 6, 6) world-aligned).

Autonomous corrector (eq. 8-12), :func:`corrector_step`
--------------------------------------------------------
Eq. 8 (garbled) is the geometric Jacobian with the quaternion rate:
``[γ̇; η̇] = [J_P; M_QP(η) J_O] q̇``; in world-aligned form ``[γ̇; ω] = J q̇``.

1. Samples ``γ_s = γ(u_s)``, ``η_s = η(u_s)`` of the future trajectory (S uniform in
   ``[u, 1]``); ``q_s`` by damped Newton IK (:func:`control.ik.solve_ik_path`) warm-started from the previous run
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
model's joint placements, :class:`control.arm_kinematics.ArmKinematics`; 6 × 6 solves as stacked
LAPACK calls; ``∂det J/∂q`` only where ``|det J| < ε``; no design matrix when ``∂H/∂q = 0`` at
every sample). ``bench/bench_corrector.py`` times :func:`corrector_step`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from control.arm_kinematics import ArmKinematics
from control.bspline import design_matrix
from control.errors import ShapeError
from control.ik import solve_ik_path
from control.plan_cost import IntegralCostParams, cost_and_gradient
from control.pspm import integral_cue
from control.quatspline import prepare_control_quaternions, rotation_design_matrix
from control.trajectory import IntegralParams, Trajectory, first_free, readonly, sample_trajectory, stacked_Q

__all__ = ["CorrectorResult", "corrector_step", "pose_gradient"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_EYE6 = np.eye(6)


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
    return np.asarray(np.linalg.solve(N + mu * np.eye(k), A.T @ b), dtype=np.float64)


def corrector_step(
    params: IntegralParams,
    cost: IntegralCostParams,
    kin: ArmKinematics,
    traj: Trajectory,
    p_o: npt.ArrayLike,
    q_start: npt.ArrayLike,
    *,
    warm: CorrectorResult | None = None,
    seq: int = 0,
    stamp_s: float = 0.0,
) -> CorrectorResult:
    """One run of the autonomous corrector and the integral cue (seed 000, eq. 9-12, 16; module docstring).

    ``traj`` the trajectory now; ``p_o`` (3,) m; ``q_start`` (6,) rad the measured joints (the
    IK's start at ``u``); ``warm`` the previous run on the same plan (its ``q`` interpolated in
    ``u`` warm-starts the IK) or None. With ``H = 0`` at every sample, ``Π = 0`` and ``f = 0``
    (and no design matrix is built).
    """
    n = params.n_control_points
    if traj.spline.n_control_points != n:
        raise ShapeError(f"the trajectory has {traj.spline.n_control_points} control points, params {n}")
    O = np.asarray(p_o, dtype=np.float64)
    q0 = np.asarray(q_start, dtype=np.float64)
    if O.shape != (3,) or q0.shape != (6,):
        raise ShapeError(f"p_o (3,) and q_start (6,) expected, got {O.shape} and {q0.shape}")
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
    ik = solve_ik_path(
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
        u_samples=readonly(us),
        positions=readonly(pos),
        wxyz=readonly(eta),
        q=readonly(ik.q),
        ik_ok=ik.ok,
        H=readonly(ce.H),
        H_JL=readonly(ce.H_JL),
        H_S=readonly(ce.H_S),
        xdot_A=readonly(xdot_A),
        omega_A=readonly(omega_A),
        Pi=readonly(Pi),
        Q=readonly(Q),
        f=readonly(cue),
        X=traj.X,
        P=traj.P,
        stamp_s=float(stamp_s),
    )
