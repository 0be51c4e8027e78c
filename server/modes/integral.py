"""Mode ``integral``: planning-based shared control with integral haptic cues (seed 000, §III-IV).

The gripper follows a planned trajectory (``control.trajectory``: B-spline positions, quaternion
spline orientations) from its pose when the mode starts to a pre-grasp pose at
``pregrasp_distance_m`` from the selected object (``inp.target_p``; with no object selected, the
plan aims at a point 20 cm ahead of the gripper along its approach axis, and
``extras["target"] == "ahead"``). The operator reshapes the part of the trajectory not yet
travelled and moves along it; an autonomous corrector (100 Hz, :meth:`IntegralMode.slow_job`)
bends the future trajectory away from joint limits and singularities, and the operator feels
the corrections as integral cues rendered through PSPM.

Master axes (seed 000 §IV: three DoF for λ, one for λ_u, two blocked)
----------------------------------------------------------------------
``y_M = p_m − p_rest`` (m, world; ``p_rest`` = the handle position at :meth:`reset`) and
``θ = log(R_m R_restᵀ)`` (rad, world):

- ``λ = K_λ dz(y_M)`` (eq. 14): handle along world **x** → ``λ₁`` (orbit of the free control
  points over the sphere about the object, ``m₁``: toward +x for a gripper above the object),
  **y** → ``λ₂`` (orbit ``m₂``, toward +y from above), **z** → ``λ₃`` (roll about the line of sight
  ``m₃``); ``dz`` a 5 mm dead zone. Units: λ₁, λ₂ m/s, λ₃ rad/s.
- rotation of the handle about world **z** (``θ_z``) → ``λ_u = dz(θ_z)`` (0.05 rad dead zone),
  ``u̇ = k_u λ_u``: turn counter-clockwise (seen from above) to move forward along the
  trajectory, clockwise to move back.
- rotation about world **x** and **y**: blocked by a stiff spring-damper toward the rest
  orientation (12 N·m/rad, 0.6 N·m·s/rad, as in mode ``fixed``).

Feedback on the master (N, N·m, world)::

    τ[:3] = K_M (ψ̄ − y_M) − B_M ẏ_M − B_lin ṗ_m        PSPM spring carrying the cue f (eq. 15-17)
    τ[3:] = −K_b P_xy θ − B_b P_xy ω_m − K_u θ_z e_z − B_u ω_z e_z − B_rot ω_m

``ψ̄`` is the PSPM-modulated set position of ``ψ_d = K_M⁻¹ f`` (``control.pspm.pspm_update`` every
tick), ``f`` the latest corrector's cue (0 while decoupled). ``tau_c`` reports the rendered cue
part ``[K_M ψ̄; 0]``. No vibration (seed 000 has none).

Slave: ``v_s = [γ'(u) u̇ + k_p (γ(u) − p_s); Ω(u) u̇ + k_r log(R(η(u)) R_sᵀ)]`` (feed-forward along the
trajectory plus a proportional pose error). Only control points after the current knot span ever
move, so ``γ(u)``, ``η(u)`` never jump. While decoupled: ``λ = 0``, ``λ_u = 0``, ``v_s = 0``.

Slow work: the tick (:meth:`update`) owns the trajectory (an immutable ``control.trajectory.Trajectory``
replaced every tick); :meth:`slow_job` hands it to :func:`corrector_job` (``control.corrector.
corrector_step``, in a worker process in realtime) and :meth:`apply_job` swaps in the immutable
``CorrectorResult`` it returns (dropped if the plan changed meanwhile). The tick
integrates the result's control-point velocities ``Π`` (zero-order hold) together with the
human's (eq. 3-5) and never waits for the corrector.

Tunables (``tuned_params``, set by :meth:`Mode.tune`): ``B_lin_Ns_per_m``, ``B_rot_Nms_per_rad``
(``control.feedback.DampingParams``, shared); ``integral_pregrasp_distance_m`` (next plan),
``integral_k_u_per_s``, ``integral_k_A_pos_m2_per_s``, ``integral_k_A_rot_rad2_per_s``,
``integral_k_tau_N`` (cue gain k_τ) of ``control.trajectory.IntegralParams``;
``integral_k_JL_per_rad2``, ``integral_q_th_rad``, ``integral_k_S_m3``, ``integral_eps_m3`` of
``control.plan_cost.IntegralCostParams``; ``integral_K_lambda_per_s`` (K_λ of λ₁, λ₂) and
``integral_K_roll_rad_per_s_per_m`` (K_λ of λ₃) of :class:`IntegralModeParams`. The names,
ranges and units are declared on those fields (``GET /tunables``).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from control import arm_kinematics, constraints, corrector, feedback, plan_cost, pspm, trajectory
from control.errors import ParameterError
from control.params import tunable
from control.rotations import log_so3, quat_to_matrix
from scenes import Scene
from server.jobs import Job
from server.modes.base import Mode, ModeOutput, TickInput


@dataclass(frozen=True)
class IntegralModeParams:
    """Master mapping, device springs and slave tracking of mode ``integral`` (units in the names).

    ``K_lambda_per_s`` (1/s, > 0) and ``K_roll_rad_per_s_per_m`` (rad/(s·m), > 0): ``λ = K_λ y_M``
    with ``K_λ = (K_lambda_per_s, K_lambda_per_s, K_roll_rad_per_s_per_m)`` (``K_lambda``, (3,),
    derived; both live-tunable as ``integral_K_lambda_per_s``, ``integral_K_roll_rad_per_s_per_m``);
    ``dead_zone_m`` ≥ 0;
    ``lambda_u_dead_zone_rad`` ≥ 0; ``K_u_Nm_per_rad``, ``B_u_Nms_per_rad`` ≥ 0: centring spring
    of the λ_u axis; ``K_block_Nm_per_rad``, ``B_block_Nms_per_rad`` ≥ 0: the blocked axes;
    ``k_track_pos_per_s``, ``k_track_rot_per_s`` ≥ 0: slave pose-error gains; ``ahead_m`` > 0: the
    target distance when no object is selected; ``max_hold_s`` > 0: a corrector result older than
    this (a stalled worker in realtime) no longer moves the control points nor the cue.
    """

    K_lambda_per_s: float = tunable(
        1.0, name="integral_K_lambda_per_s", lo=0.05, hi=10.0, unit="1/s", doc="λ1,2 = K_λ y_M (eq. 14)"
    )
    K_roll_rad_per_s_per_m: float = tunable(
        5.0,
        name="integral_K_roll_rad_per_s_per_m",
        lo=0.05,
        hi=50.0,
        unit="rad/(s·m)",
        doc="λ3 = K_λ,3 y_M,z: roll about the line of sight (eq. 14)",
    )
    dead_zone_m: float = 0.005
    lambda_u_dead_zone_rad: float = 0.05
    K_u_Nm_per_rad: float = 1.0
    B_u_Nms_per_rad: float = 0.05
    K_block_Nm_per_rad: float = 12.0
    B_block_Nms_per_rad: float = 0.6
    k_track_pos_per_s: float = 5.0
    k_track_rot_per_s: float = 5.0
    ahead_m: float = 0.2
    max_hold_s: float = 0.1

    K_lambda: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in (
            "dead_zone_m",
            "lambda_u_dead_zone_rad",
            "K_u_Nm_per_rad",
            "B_u_Nms_per_rad",
            "K_block_Nm_per_rad",
            "B_block_Nms_per_rad",
            "k_track_pos_per_s",
            "k_track_rot_per_s",
        ):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("K_lambda_per_s", "K_roll_rad_per_s_per_m", "ahead_m", "max_hold_s"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise ParameterError(f"{name} must be finite and > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        K = self.K_lambda_per_s
        object.__setattr__(self, "K_lambda", (K, K, self.K_roll_rad_per_s_per_m))


@dataclass(frozen=True, eq=False)
class _Plan:
    """What a plan was made from (immutable): id, object point, source, initial samples, final pose."""

    plan_id: int
    p_object: np.ndarray  # (3,) m
    target: str  # "object" or "ahead"
    initial_positions: np.ndarray  # (S, 3) m: γ_0 at S uniform u in [0, 1]


def _dz(x: float, width: float) -> float:
    """Continuous dead zone ``sign(x) max(|x| − width, 0)``."""
    if x > width:
        return x - width
    if x < -width:
        return x + width
    return 0.0


class IntegralMode(Mode):
    """Seed 000's shared control with integral cues (module docstring for the axes and the feedback)."""

    name = "integral"
    seed_ref = "seed 000 §III-A..D, eq. 1-18, §IV"
    slow_every_n_ticks = 10  # the corrector at 100 Hz
    needs_perception = False
    target_source = "camera"
    selects_object = True
    has_plan = True
    drawings = frozenset({"plan"})
    tuned_params = {
        "damping": feedback.DampingParams,
        "params": trajectory.IntegralParams,
        "cost_params": plan_cost.IntegralCostParams,
        "mode_params": IntegralModeParams,
    }
    record_fields = (("lambda", 3), ("lambda_u", 1), ("f", 3), ("u", 1), ("plan_seq", 1))

    def __init__(
        self,
        scene: Scene,
        *,
        params: trajectory.IntegralParams | None = None,
        cost_params: plan_cost.IntegralCostParams | None = None,
        mode_params: IntegralModeParams | None = None,
        pspm_params: pspm.PspmParams | None = None,
    ) -> None:
        super().__init__(scene)
        arm = scene.gripper_arm
        self.params = params or trajectory.IntegralParams()
        base = cost_params or plan_cost.IntegralCostParams()
        self.cost_params = replace(
            base,
            q_min_rad=tuple(float(x) for x in arm.q_min),  # type: ignore[arg-type]
            q_max_rad=tuple(float(x) for x in arm.q_max),  # type: ignore[arg-type]
        )
        self.mode_params = mode_params or IntegralModeParams()
        self.pspm_params = pspm_params or pspm.PspmParams(K_M_N_per_m=(60.0, 60.0, 60.0), B_M_Ns_per_m=(5.0, 5.0, 5.0))
        if self.pspm_params.n_axes != 3:
            raise ParameterError(f"pspm_params must have 3 axes (the λ axes), got {self.pspm_params.n_axes}")
        self._K_M_f = self.pspm_params.K_M_N_per_m
        self._B_M_f = self.pspm_params.B_M_Ns_per_m
        self.kin = arm_kinematics.ArmKinematics.from_model(arm.model, arm.tcp_frame_id)
        self.damping = feedback.DampingParams()
        self._table = trajectory.ReferenceTable(self.params.spline)
        self._plan_ids = itertools.count(1)
        self._seqs = itertools.count(1)
        self._p_rest = np.zeros(3)
        self._R_rest = np.eye(3)
        self._pspm = pspm.PspmState.initial(self.pspm_params)
        self._plan: _Plan | None = None
        self._traj: trajectory.Trajectory | None = None
        self._result: corrector.CorrectorResult | None = None
        self._result_active = False  # the held result has a non-zero Π
        self._result_seen: corrector.CorrectorResult | None = None

    # ------------------------------------------------------------------ planning
    def reset(self, inp: TickInput) -> None:
        """Rest point of the master = its pose now; a new plan from the gripper's pose (:meth:`plan_reset`)."""
        self._p_rest = np.array(inp.p_m, dtype=float)
        self._R_rest = np.array(inp.R_m, dtype=float)
        self._pspm = pspm.PspmState.initial(self.pspm_params)
        self.plan_reset(inp)

    def plan_reset(self, inp: TickInput) -> None:
        """Re-plan from the current gripper pose toward the pre-grasp pose of ``inp.target_p`` (or 20 cm ahead)."""
        prm = self.params
        p_s = np.array(inp.p_s, dtype=float)
        R_s = np.array(inp.R_s, dtype=float)
        if inp.target_p is None:
            p_obj = p_s + self.mode_params.ahead_m * R_s[:, 2]
            target = "ahead"
        else:
            p_obj = np.array(inp.target_p, dtype=float)
            target = "object"
        p_f, R_f = trajectory.pregrasp_pose(p_s, R_s, p_obj, prm.pregrasp_distance_m)
        plan_id = next(self._plan_ids)
        traj = trajectory.initial_plan(prm, p_s, R_s, p_f, R_f, plan_id=plan_id)
        initial, _, _ = trajectory.sample_trajectory(traj, np.linspace(0.0, 1.0, prm.n_samples))
        p_obj.setflags(write=False)
        initial.setflags(write=False)
        self._plan = _Plan(plan_id=plan_id, p_object=p_obj, target=target, initial_positions=initial)
        self._traj = traj
        # The first corrector run (IK by continuation, a few ms) is the next slow job's: off the
        # tick in realtime; until then the plan has no cost and no correction.
        self._result = None

    # ------------------------------------------------------------------ slow loop (corrector, 100 Hz)
    def slow_job(self, inp: TickInput) -> Job | None:
        """One corrector run on the latest trajectory (:func:`corrector_job`), or None without a plan."""
        traj, plan, prev = self._traj, self._plan, self._result
        if traj is None or plan is None or plan.plan_id != traj.plan_id:
            return None
        warm = prev if prev is not None and prev.plan_id == traj.plan_id else None
        args = (
            self.params,
            self.cost_params,
            self.kin,
            traj,
            plan.p_object,
            np.asarray(inp.q, dtype=float),
            warm,
            next(self._seqs),
            float(inp.t),
        )
        return Job("corrector", corrector_job, args)

    def apply_job(self, result: Any) -> None:
        """Swap in a corrector result if it belongs to the current plan (else it is stale: dropped)."""
        if not isinstance(result, corrector.CorrectorResult):
            return  # JobFailed: keep the last result (it goes stale after max_hold_s)
        current = self._traj
        if current is not None and current.plan_id == result.plan_id:
            self._result = result

    # ------------------------------------------------------------------ tick
    def update(self, inp: TickInput) -> ModeOutput:
        traj, plan = self._traj, self._plan
        if traj is None or plan is None:
            self.reset(inp)
            traj, plan = self._traj, self._plan
            assert traj is not None and plan is not None
        res = self._result
        if res is not None and (res.plan_id != traj.plan_id or inp.t - res.stamp_s > self.mode_params.max_hold_s):
            res = None  # another plan's, or stale (the worker stalled): hold nothing
        if res is not self._result_seen:
            self._result_seen = res
            self._result_active = res is not None and bool(np.any(res.Pi))
        prm, mp = self.params, self.mode_params
        dt = float(inp.dt)
        # master: λ (eq. 14) from the handle displacement, λ_u from its turn about z_W
        pm = inp.p_m.tolist()
        pr = self._p_rest.tolist()
        y = [pm[0] - pr[0], pm[1] - pr[1], pm[2] - pr[2]]
        theta = log_so3(inp.R_m @ self._R_rest.T)
        tx, ty, tz = theta.tolist()
        K = mp.K_lambda
        if inp.decoupled:
            lam = [0.0, 0.0, 0.0]
            lam_u = 0.0
        else:
            lam = [K[i] * _dz(y[i], mp.dead_zone_m) for i in range(3)]
            lam_u = _dz(tz, mp.lambda_u_dead_zone_rad)
        # u (forward/backward), then the control points after the span of both u's (eq. 3-6)
        u_old = traj.u
        u_new = trajectory.advance_u(u_old, lam_u, prm.k_u_per_s, dt)
        spline = traj.spline
        first = trajectory.first_free(spline, max(u_old, u_new))
        n = spline.n_control_points
        human = first < n and (lam[0] != 0.0 or lam[1] != 0.0 or lam[2] != 0.0)
        auto = first < n and self._result_active and res is not None
        if human or auto:
            xA = res.xdot_A if auto and res is not None else None
            wA = res.omega_A if auto and res is not None else None
            traj = trajectory.tick_step(prm, traj, first, lam, plan.p_object, xA, wA, dt)
        traj = traj._replace(u=u_new)
        self._traj = traj
        # slave: track γ(u), η(u)
        ref = trajectory.reference(self._table, traj.X, traj.P, u_new)
        if inp.decoupled:
            v_s = np.zeros(6)
        else:
            u_dot = (u_new - u_old) / dt
            ex, ey, ez = log_so3(quat_to_matrix(ref.wxyz) @ inp.R_s.T).tolist()
            rx, ry, rz = ref.p.tolist()
            sx, sy, sz = inp.p_s.tolist()
            dx, dy, dz = ref.dp_du.tolist()
            ox, oy, oz = ref.omega_du.tolist()
            kp, kr = mp.k_track_pos_per_s, mp.k_track_rot_per_s
            v_s = np.array(
                (
                    dx * u_dot + kp * (rx - sx),
                    dy * u_dot + kp * (ry - sy),
                    dz * u_dot + kp * (rz - sz),
                    ox * u_dot + kr * ex,
                    oy * u_dot + kr * ey,
                    oz * u_dot + kr * ez,
                )
            )
        # this mode's cost at the current q (seed 000 §IV)
        det, ddet = constraints.det_jacobian_and_gradient(inp.pin_model, inp.pin_data, inp.q, inp.frame_id)
        H_JL, H_S, dH_dq = plan_cost.tick_cost(self.cost_params, inp.q, det, ddet)
        # master feedback: PSPM spring with the integral cue on the λ axes (eq. 15-17)
        if res is None or inp.decoupled:
            f = [0.0, 0.0, 0.0]
        else:
            f = res.f.tolist()
        K_M, B_M = self._K_M_f, self._B_M_f
        psi_d = np.array((f[0] / K_M[0], f[1] / K_M[1], f[2] / K_M[2]))
        vx, vy, vz, wx, wy, wz = inp.v_m.tolist()
        self._pspm, F = pspm.pspm_update(self.pspm_params, self._pspm, psi_d, np.array(y), inp.v_m[:3], dt)
        Fx, Fy, Fz = F.tolist()
        bl, br = self.damping.B_lin_Ns_per_m, self.damping.B_rot_Nms_per_rad
        kb, bb = mp.K_block_Nm_per_rad, mp.B_block_Nms_per_rad
        tau = np.array(
            (
                Fx - (B_M[0] + bl) * vx,
                Fy - (B_M[1] + bl) * vy,
                Fz - (B_M[2] + bl) * vz,
                -kb * tx - (bb + br) * wx,
                -kb * ty - (bb + br) * wy,
                -mp.K_u_Nm_per_rad * tz - (mp.B_u_Nms_per_rad + br) * wz,
            )
        )
        p0, p1, p2 = self._pspm.psi.tolist()
        tau_c = np.array((K_M[0] * p0, K_M[1] * p1, K_M[2] * p2, 0.0, 0.0, 0.0))
        return ModeOutput(
            v_s=v_s,
            tau=tau,
            tau_c=tau_c,
            H=H_JL + H_S,
            H_terms={"joint_limits": H_JL, "singularity": H_S},
            vibration=np.zeros(4),
            dH_dq=dH_dq,
            extras={
                "lambda": lam,
                "lambda_u": lam_u,
                "f": f,
                "u": u_new,
                "plan_seq": res.seq if res is not None else 0,
                "plan_id": plan.plan_id,
                "target": plan.target,
            },
        )

    # ------------------------------------------------------------------ wire
    def plan_key(self, out: ModeOutput) -> str | None:
        ex = out.extras
        if "plan_id" not in ex:
            return None
        return f"{ex['plan_id']}:{ex.get('plan_seq')}"

    def plan_message(self) -> dict[str, Any]:
        """The latest corrector result as a ``plan`` message (:func:`plan_message_of`)."""
        return plan_message_of(self._result, self._plan, self._traj, self.params.n_samples)

    def plan_message_later(self) -> Callable[[], dict[str, Any]]:
        """:meth:`plan_message` over the (immutable) result, plan and trajectory of now: a new
        correction comes 100 times a second, and the realtime cell builds it off the tick."""
        return functools.partial(plan_message_of, self._result, self._plan, self._traj, self.params.n_samples)


def plan_message_of(
    res: corrector.CorrectorResult | None, plan: _Plan | None, traj: trajectory.Trajectory | None, S: int
) -> dict[str, Any]:
    """A corrector result as a ``plan`` message (JSON-ready lists; world frame, m, wxyz).

    ``samples`` (S) of the future trajectory ``u ∈ [u_run, 1]`` with the cost ``H`` and its
    terms per sample; ``control_points`` (n) as the run saw them; ``initial``: the initial
    plan's positions at S uniform u; ``final_pose``: the trajectory's end ``(x_{n−1}, p_{n−1})``.
    """
    if plan is None or traj is None:
        return {"type": "plan", "seq": 0, "evaluated": False}
    if res is None or res.plan_id != plan.plan_id:  # not corrected yet: the samples, no cost
        return _unevaluated_message(plan, traj, S)
    P_last = res.P[-1]
    wxyz_last = (-P_last if P_last[0] < 0.0 else P_last).tolist()
    return {
        "type": "plan",
        "evaluated": True,
        "seq": res.seq,
        "plan_id": res.plan_id,
        "u": res.u,
        "first_free": res.first_free,
        "target": plan.target,
        "object": plan.p_object.tolist(),
        "u_samples": res.u_samples.tolist(),
        "samples": {"positions": res.positions.tolist(), "wxyz": res.wxyz.tolist()},
        "H": res.H.tolist(),
        "H_terms": {"joint_limits": res.H_JL.tolist(), "singularity": res.H_S.tolist()},
        "ik_ok": res.ik_ok.tolist(),
        "control_points": {"positions": res.X.tolist(), "wxyz": res.P.tolist()},
        "initial": plan.initial_positions.tolist(),
        "final_pose": {"position": res.X[-1].tolist(), "wxyz": wxyz_last},
        "f": res.f.tolist(),
    }


def _unevaluated_message(plan: _Plan, traj: trajectory.Trajectory, S: int) -> dict[str, Any]:
    us = np.linspace(traj.u, 1.0, S)
    pos, wxyz, _ = trajectory.sample_trajectory(traj, us)
    P_last = traj.P[-1]
    zeros = [0.0] * S
    return {
        "type": "plan",
        "evaluated": False,
        "seq": 0,
        "plan_id": plan.plan_id,
        "u": traj.u,
        "first_free": trajectory.first_free(traj.spline, traj.u),
        "target": plan.target,
        "object": plan.p_object.tolist(),
        "u_samples": us.tolist(),
        "samples": {"positions": pos.tolist(), "wxyz": wxyz.tolist()},
        "H": zeros,
        "H_terms": {"joint_limits": zeros, "singularity": zeros},
        "ik_ok": [False] * S,
        "control_points": {"positions": traj.X.tolist(), "wxyz": traj.P.tolist()},
        "initial": plan.initial_positions.tolist(),
        "final_pose": {"position": traj.X[-1].tolist(), "wxyz": (-P_last if P_last[0] < 0.0 else P_last).tolist()},
        "f": [0.0, 0.0, 0.0],
    }


def corrector_job(
    params: trajectory.IntegralParams,
    cost_params: plan_cost.IntegralCostParams,
    kin: arm_kinematics.ArmKinematics,
    traj: trajectory.Trajectory,
    p_object: np.ndarray,
    q: np.ndarray,
    warm: corrector.CorrectorResult | None,
    seq: int,
    stamp_s: float,
) -> corrector.CorrectorResult:
    """The slow-work job of mode integral: one corrector run (seed 000 eq. 9-12, 18)."""
    return corrector.corrector_step(params, cost_params, kin, traj, p_object, q, warm=warm, seq=seq, stamp_s=stamp_s)
