"""Inverse kinematics of the 6R arm: every IK of the console, by damped least squares.

This module owns the arm's inverse kinematics, three solvers for three tasks, none in the 1 ms
tick: :func:`solve_ik` / :func:`solve_ik_batch` put the TCP at a pose within the joint limits
(Pinocchio, Levenberg–Marquardt on the SE(3) log error; the grasp filter of seed 001 §3.1, "we
discarded all grasps that were not within the workspace of our robot", and the scripted pick
tests); :func:`solve_ik_path` solves ``S`` poses along a trajectory at once, warm-started and on
the robot's branch, without clipping (the corrector of seed 000 eq. 9-12, step 1, on the batched
kinematics of :mod:`control.arm_kinematics`); :func:`solve_pointing_ik` puts a camera mounted on
the TCP at a point with its optical axis along a direction, roll free (the 18 scan viewpoints of
seed 001 §3.1, :mod:`perception.viewpoints`).

Pose IK (:func:`solve_ik`)
--------------------------
Notation (:mod:`control`): ``q`` (6,) rad; the target pose of frame ``f`` is
``oMd = (R_target, p_target)`` (world-from-frame, m); ``oMf(q)`` is the frame's pose at ``q``.
Each iteration is one Levenberg–Marquardt step on the local error twist (Pinocchio's
``log6``, ``Jlog6``, frame Jacobian in ``LOCAL``):

    fMd = oMf(q)⁻¹ oMd,      e = log6(fMd) = [ν; ω] (m, rad, in frame f),
    J_e = −Jlog6(fMd⁻¹) J_f(q),                        (∂e/∂q, 6×6)
    Δq = −(J_eᵀ J_e + λ I)⁻¹ J_eᵀ e,    λ = λ_min + λ_e ‖e‖²,
    q ← clip(q + s Δq, q_min, q_max),   s = min(1, Δ_max / ‖Δq‖_∞).

The error-dependent damping ``λ_e ‖e‖²`` (Sugihara, IEEE T-RO 27(5), 2011) makes far targets
take short, well-conditioned steps and near ones full Gauss–Newton steps. Joint limits are
handled by clamping with one active-set pass: a joint that the step would push beyond a limit
is moved onto the limit, and the remaining joints are re-solved for the linearised residual.

Convergence is reported in the task's own units: ``err_pos_m = ‖p(q) − p_target‖`` and
``err_rot_rad = ‖log3(R(q)ᵀ R_target)‖``; success means both below their tolerances with ``q``
inside the limits. A target out of reach stops after ``max_iter`` iterations (or earlier, once
the error has stopped decreasing) with ``success=False`` and the closest ``q`` found.

IK along a path (:func:`solve_ik_path`)
---------------------------------------
Damped Newton on the world-frame pose error ``e = [p* − p; log(R* Rᵀ)]``,
``Δq = Jᵀ (J Jᵀ + μ² I)⁻¹ e`` (world-aligned ``J``, capped at ``max_step_rad`` per joint), batched
over the ``S`` samples with :func:`control.arm_kinematics.forward_kinematics`; warm-started (the
previous corrector run) or by continuation from the neighbouring samples, which keeps every
sample on the branch of the measured ``q``. No joint clipping: a sample beyond a limit is what
the corrector's cost must see. Errors in the same units as above.

Pointing IK (:func:`solve_pointing_ik`)
---------------------------------------
The 5-D task of a camera frame C fixed to the TCP frame F (``T_fc``): its centre ``c`` at
``c_des`` and its optical axis ``z_C`` along ``axis_des``, the roll about ``z_C`` free. Rows
``J_c = J_v − [r]× J_ω`` (the camera point, ``r = c − p_F``) and ``[x_C; y_C]ᵀ J_ω`` (pointing),
errors ``c_des − c`` and ``[x_C; y_C]ᵀ (z_C × a)``; ``Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`` with
``λ² = 1e-4``, capped at 0.3 rad (2-norm) per step, ``q`` clipped to the joint limits; 150 steps
at most, converged at 1e-4 m and 1e-3 rad with the axis pointing forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from control.arm_kinematics import ArmKinematics, Kinematics, forward_kinematics
from control.errors import ParameterError, ShapeError
from control.rotations import log_so3_batch

__all__ = [
    "IkBatchResult",
    "IkParams",
    "IkPathResult",
    "IkResult",
    "solve_ik",
    "solve_ik_batch",
    "solve_ik_path",
    "solve_pointing_ik",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_EYE6 = np.eye(6)


@dataclass(frozen=True)
class IkParams:
    """Parameters of :func:`solve_ik` (all finite; units in the names).

    - ``tol_m`` (> 0, m), ``tol_rad`` (> 0, rad): convergence thresholds on the position and
      orientation errors.
    - ``max_iter`` (≥ 1): iterations per start.
    - ``damping_min`` (> 0, λ_min) and ``damping_err`` (≥ 0, λ_e): LM damping (module docstring).
    - ``max_step_rad`` (> 0): largest joint change per iteration (∞-norm).
    - ``stall_iter`` (≥ 1): stop a start early when the error norm has not dropped by 1 % over
      this many iterations (an unreachable target).
    - ``n_restarts`` (≥ 0): further starts from uniformly random ``q`` within the limits when the
      first start fails; ``seed`` makes them deterministic.
    """

    tol_m: float = 1e-4
    tol_rad: float = 1e-3
    max_iter: int = 200
    damping_min: float = 1e-6
    damping_err: float = 0.1
    max_step_rad: float = 0.5
    stall_iter: int = 25
    n_restarts: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("tol_m", "tol_rad", "damping_min", "max_step_rad"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {value!r}")
        if not (isinstance(self.damping_err, (int, float)) and math.isfinite(self.damping_err)):
            raise ParameterError(f"damping_err must be finite and in [0, inf), got {self.damping_err!r}")
        if self.damping_err < 0.0:
            raise ParameterError(f"damping_err must be finite and in [0, inf), got {self.damping_err!r}")
        for name in ("max_iter", "stall_iter"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ParameterError(f"{name} must be an int >= 1, got {value!r}")
        if not (isinstance(self.n_restarts, int) and self.n_restarts >= 0):
            raise ParameterError(f"n_restarts must be an int >= 0, got {self.n_restarts!r}")
        if not isinstance(self.seed, int):
            raise ParameterError(f"seed must be an int, got {self.seed!r}")


class IkResult(NamedTuple):
    """Result of :func:`solve_ik`.

    ``q`` (6,) rad, within the limits; ``success``: both errors below tolerance;
    ``err_pos_m`` (m) and ``err_rot_rad`` (rad) at ``q``; ``iterations``: total over all starts.
    """

    q: FloatArray
    success: bool
    err_pos_m: float
    err_rot_rad: float
    iterations: int


class IkBatchResult(NamedTuple):
    """Result of :func:`solve_ik_batch` for N targets: ``q`` (N, 6) rad, ``success`` (N,) bool,
    ``err_pos_m`` (N,) m, ``err_rot_rad`` (N,) rad, ``iterations`` (N,) int."""

    q: FloatArray
    success: npt.NDArray[np.bool_]
    err_pos_m: FloatArray
    err_rot_rad: FloatArray
    iterations: npt.NDArray[np.int_]


def _check_vec(a: npt.ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite, got {arr!r}")
    return arr


def _check_rotation(R: FloatArray, name: str) -> None:
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0.0):
        raise ParameterError(f"{name} must be a rotation matrix (orthonormal, det +1)")


def _check_limits(model: pin.Model, q_min: npt.ArrayLike, q_max: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    if model.nq != 6 or model.nv != 6:
        raise ShapeError(f"the model must have nq = nv = 6 (a 6R arm), got nq={model.nq}, nv={model.nv}")
    lo = _check_vec(q_min, (6,), "q_min")
    hi = _check_vec(q_max, (6,), "q_max")
    if not np.all(hi > lo):
        raise ParameterError(f"q_max must exceed q_min joint by joint, got q_min={lo!r}, q_max={hi!r}")
    return lo, hi


def _frame_errors(oMf: pin.SE3, p: FloatArray, R: FloatArray) -> tuple[float, float]:
    err_p = float(np.linalg.norm(oMf.translation - p))
    err_r = float(np.linalg.norm(pin.log3(oMf.rotation.T @ R)))
    return err_p, err_r


def _solve_from(
    model: pin.Model,
    data: pin.Data,
    frame_id: int,
    oMd: pin.SE3,
    q_start: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    prm: IkParams,
) -> tuple[FloatArray, bool, float, float, int]:
    """One LM run from ``q_start``; returns (q, success, err_pos_m, err_rot_rad, iterations)."""
    q = np.clip(q_start, lo, hi)
    eye = np.eye(6)
    best_norm = math.inf
    since_best = 0
    it = 0
    p_t, R_t = oMd.translation, oMd.rotation
    while True:
        pin.forwardKinematics(model, data, q)
        oMf = pin.updateFramePlacement(model, data, frame_id)
        err_p, err_r = _frame_errors(oMf, p_t, R_t)
        if err_p < prm.tol_m and err_r < prm.tol_rad:
            return q, True, err_p, err_r, it
        if it >= prm.max_iter:
            return q, False, err_p, err_r, it
        fMd = oMf.actInv(oMd)
        e = pin.log6(fMd).vector
        e_norm = float(np.linalg.norm(e))
        if e_norm < best_norm * 0.99:
            best_norm, since_best = e_norm, 0
        else:
            since_best += 1
            if since_best >= prm.stall_iter:
                return q, False, err_p, err_r, it
        J_f = pin.computeFrameJacobian(model, data, q, frame_id, pin.ReferenceFrame.LOCAL)
        J = -pin.Jlog6(fMd.inverse()) @ J_f
        lam = prm.damping_min + prm.damping_err * e_norm * e_norm
        JtJ = J.T @ J
        dq = -np.linalg.solve(JtJ + lam * eye, J.T @ e)
        q_try = q + dq
        hit = (q_try < lo) | (q_try > hi)
        if np.any(hit):
            # Active set: joints pushed past a limit go onto it; the others take the residual.
            free = ~hit
            dq_hit = np.clip(q_try, lo, hi)[hit] - q[hit]
            dq = np.zeros(6)
            dq[hit] = dq_hit
            if np.any(free):
                Jf = J[:, free]
                r = e + J[:, hit] @ dq_hit
                dq[free] = -np.linalg.solve(Jf.T @ Jf + lam * np.eye(int(free.sum())), Jf.T @ r)
        step = float(np.max(np.abs(dq)))
        if step > prm.max_step_rad:
            dq *= prm.max_step_rad / step
        q = np.clip(q + dq, lo, hi)
        it += 1


def solve_ik(
    model: pin.Model,
    data: pin.Data,
    frame_id: int,
    p_target: npt.ArrayLike,
    R_target: npt.ArrayLike,
    q0: npt.ArrayLike,
    *,
    q_min: npt.ArrayLike,
    q_max: npt.ArrayLike,
    params: IkParams | None = None,
    tol_m: float | None = None,
    tol_rad: float | None = None,
    max_iter: int | None = None,
) -> IkResult:
    """Joint configuration putting frame ``frame_id`` at ``(p_target, R_target)`` (module docstring).

    ``model`` (nq = nv = 6, revolute joints) is read only, ``data`` is scratch. ``p_target`` (3,) m
    and ``R_target`` (3, 3) world-from-frame in W; ``q0`` (6,) rad the start; ``q_min``,
    ``q_max`` (6,) rad the joint limits (the result is always inside them). ``tol_m``,
    ``tol_rad`` and ``max_iter``, when given, override the fields of ``params``.
    Raises :class:`~control.errors.ShapeError` / :class:`~control.errors.ParameterError` on
    wrong shapes, non-finite inputs or a non-rotation ``R_target``.
    """
    prm = params or IkParams()
    if tol_m is not None or tol_rad is not None or max_iter is not None:
        prm = replace(
            prm,
            tol_m=prm.tol_m if tol_m is None else tol_m,
            tol_rad=prm.tol_rad if tol_rad is None else tol_rad,
            max_iter=prm.max_iter if max_iter is None else max_iter,
        )
    lo, hi = _check_limits(model, q_min, q_max)
    p = _check_vec(p_target, (3,), "p_target")
    R = _check_vec(R_target, (3, 3), "R_target")
    _check_rotation(R, "R_target")
    qs = _check_vec(q0, (6,), "q0")
    if not 0 <= frame_id < model.nframes:
        raise ParameterError(f"frame_id must be in [0, {model.nframes}), got {frame_id}")
    oMd = pin.SE3(R, p)
    q, ok, ep, er, it = _solve_from(model, data, frame_id, oMd, qs, lo, hi, prm)
    total = it
    if not ok and prm.n_restarts:
        rng = np.random.default_rng(prm.seed)
        best = (ep + er * 0.1, q, ep, er)
        for _ in range(prm.n_restarts):
            q_r, ok, ep, er, it = _solve_from(model, data, frame_id, oMd, rng.uniform(lo, hi), lo, hi, prm)
            total += it
            if ok:
                return IkResult(q_r, True, ep, er, total)
            if ep + er * 0.1 < best[0]:
                best = (ep + er * 0.1, q_r, ep, er)
        _, q, ep, er = best
    return IkResult(q, ok, ep, er, total)


def solve_ik_batch(
    model: pin.Model,
    data: pin.Data,
    frame_id: int,
    p_targets: npt.ArrayLike,
    R_targets: npt.ArrayLike,
    q0: npt.ArrayLike,
    *,
    q_min: npt.ArrayLike,
    q_max: npt.ArrayLike,
    params: IkParams | None = None,
    warm_start: bool = True,
    mu_m_per_rad: float = 0.1,
) -> IkBatchResult:
    """:func:`solve_ik` for N targets ``p_targets`` (N, 3) m, ``R_targets`` (N, 3, 3), in order.

    With ``warm_start``, target i starts from the solution of the nearest target already solved
    successfully (roto-translational distance ``‖Δp‖ + μ θ``, ``μ = mu_m_per_rad``), and falls back
    to ``q0`` (6,) rad if that start fails; otherwise every target starts from ``q0``.
    """
    P = np.asarray(p_targets, dtype=np.float64)
    Rs = np.asarray(R_targets, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or Rs.shape != (P.shape[0], 3, 3):
        raise ShapeError(f"p_targets must be (N, 3) and R_targets (N, 3, 3), got {P.shape} and {Rs.shape}")
    if not (math.isfinite(mu_m_per_rad) and mu_m_per_rad >= 0.0):
        raise ParameterError(f"mu_m_per_rad must be finite and in [0, inf), got {mu_m_per_rad!r}")
    qs = _check_vec(q0, (6,), "q0")
    n = P.shape[0]
    out_q = np.zeros((n, 6))
    out_ok = np.zeros(n, dtype=bool)
    out_ep = np.zeros(n)
    out_er = np.zeros(n)
    out_it = np.zeros(n, dtype=np.int_)
    solved: list[int] = []
    for i in range(n):
        start = qs
        if warm_start and solved:
            idx = np.array(solved)
            d = np.linalg.norm(P[idx] - P[i], axis=1)
            cos = (np.einsum("kab,ab->k", Rs[idx], Rs[i]) - 1.0) * 0.5
            d = d + mu_m_per_rad * np.arccos(np.clip(cos, -1.0, 1.0))
            start = out_q[idx[int(np.argmin(d))]]
        res = solve_ik(model, data, frame_id, P[i], Rs[i], start, q_min=q_min, q_max=q_max, params=params)
        it = res.iterations
        if not res.success and start is not qs:
            res = solve_ik(model, data, frame_id, P[i], Rs[i], qs, q_min=q_min, q_max=q_max, params=params)
            it += res.iterations
        out_q[i], out_ok[i], out_ep[i], out_er[i], out_it[i] = res.q, res.success, res.err_pos_m, res.err_rot_rad, it
        if res.success:
            solved.append(i)
    return IkBatchResult(out_q, out_ok, out_ep, out_er, out_it)


# --------------------------------------------------------------------------- IK along a path


class IkPathResult(NamedTuple):
    """Result of :func:`solve_ik_path`: ``q`` (S, 6) rad, ``ok`` (S,) converged, ``err_pos_m`` (S,),
    ``err_rot_rad`` (S,), and ``kin`` the kinematics at ``q``."""

    q: FloatArray
    ok: BoolArray
    err_pos_m: FloatArray
    err_rot_rad: FloatArray
    kin: Kinematics


def _ik_errors(k: Kinematics, p_t: FloatArray, R_t: FloatArray) -> FloatArray:
    e = np.empty((k.p.shape[0], 6))
    e[:, :3] = p_t - k.p
    e[:, 3:] = log_so3_batch(R_t @ k.R.transpose(0, 2, 1))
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
) -> IkPathResult:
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
    return IkPathResult(q=q, ok=(ep < tol_m) & (er < tol_rad), err_pos_m=ep, err_rot_rad=er, kin=k)


def solve_ik_path(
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
) -> IkPathResult:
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
    return IkPathResult(q=q, ok=ok, err_pos_m=ep, err_rot_rad=er, kin=forward_kinematics(kin, q))


# --------------------------------------------------------------------------- pointing IK


def solve_pointing_ik(
    model: pin.Model,
    data: pin.Data,
    frame_id: int,
    T_fc: npt.ArrayLike,
    c_des: npt.ArrayLike,
    axis_des: npt.ArrayLike,
    q0: npt.ArrayLike,
    *,
    q_min: npt.ArrayLike,
    q_max: npt.ArrayLike,
) -> FloatArray | None:
    """``q`` (6,) rad putting camera C (mounted at ``T_fc`` (4, 4) on frame ``frame_id``) at ``c_des`` (3,) m
    with its optical axis ``z_C`` along the unit ``axis_des`` (3,), roll free (module docstring).

    ``q0`` (6,) rad the start, ``q_min``, ``q_max`` (6,) rad the limits (``q`` stays inside);
    ``data`` is scratch. Returns None if it does not converge (1e-4 m, 1e-3 rad) in 150 steps.
    """
    T_fc = np.asarray(T_fc, dtype=np.float64)
    c_des = np.asarray(c_des, dtype=np.float64)
    axis_des = np.asarray(axis_des, dtype=np.float64)
    q = np.array(q0, dtype=np.float64)
    lam2 = 1e-4
    for _ in range(150):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, frame_id)
        oMf = data.oMf[frame_id]
        T = np.asarray(oMf.homogeneous) @ T_fc
        J = pin.getFrameJacobian(model, data, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        c, x, y, z = T[:3, 3], T[:3, 0], T[:3, 1], T[:3, 2]
        r = c - np.asarray(oMf.translation)
        Jw = J[3:]
        Jc = J[:3] + np.cross(Jw.T, r).T  # v_c = v + ω × r
        e_p = c_des - c
        e_r = np.cross(z, axis_des)
        if np.linalg.norm(e_p) < 1e-4 and np.linalg.norm(e_r) < 1e-3 and float(z @ axis_des) > 0.0:
            return q
        A = np.vstack([Jc, x @ Jw, y @ Jw])
        e = np.concatenate([e_p, [x @ e_r, y @ e_r]])
        if float(z @ axis_des) < 0.0:  # pointing backwards: turn about x_C first
            e[3] = 1.0
        dq = A.T @ np.linalg.solve(A @ A.T + lam2 * np.eye(5), e)
        n = float(np.linalg.norm(dq))
        if n > 0.3:
            dq *= 0.3 / n
        q = np.clip(q + dq, q_min, q_max)
    return None
