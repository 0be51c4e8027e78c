"""Mode ``fixed``: condition SF of seed 001 (§4.3.1.2, eq. 20-25; the scheme of its ref. [37]).

An autonomous controller keeps the gripper's approach axis ``z_s`` pointed at the selected
object's centre (eq. 20-23, the centre estimated from the scanned cloud, ``server.perceive``);
the operator commands the four null-space directions of eq. 24 with the master's velocity
(``control.shared_fixed.master_to_lambda``: push/pull along ``z_s``, twist about it, move along
``x_s``/``y_s`` to orbit the object); the slave twist is ``u_A`` of eq. 25.

The two other master directions (rotation about ``x_s`` and ``y_s``) are held by the device:
a stiff rotational spring-damper toward a reference orientation ``R_ref`` that follows the
master's free rotation (about ``z_s``) only::

    R_ref ← exp(P_free ω_m dt) R_ref,   e = log(R_m R_refᵀ),
    τ_block = −K_b P_b e − B_b P_b ω_m,  P_b = x_s x_sᵀ + y_s y_sᵀ

Feedback: ``τ = τ_c + τ_block − B v_m`` with the constraint cues of ``teleop`` (eq. 9-10).
Tunables (``tuned_params``): those of ``teleop`` and the gain k of eq. 23 (``SFParams``).
Without a selected object the session picks the one nearest to the gripper when the mode
starts; with none at all the primary task is off and Λ alone moves the gripper.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from control import constraints, feedback, shared_fixed
from control.rotations import exp_so3, log_so3
from server.modes.base import Mode, ModeOutput, TickInput

K_BLOCK_NM_PER_RAD = 12.0  # stiff for a hand (the device saturates at 3 N·m anyway)
B_BLOCK_NMS_PER_RAD = 0.6


class FixedMode(Mode):
    name = "fixed"
    seed_ref = "seed 001 §4.3.1.2, eq. 20-25; eq. 4-10"
    needs_perception = True
    target_source = "perception"
    selects_object = True
    drawings = frozenset({"grasps"})
    tuned_params = {
        "constraint_params": constraints.ConstraintParams,
        "damping": feedback.DampingParams,
        "sf_params": shared_fixed.SFParams,
    }
    record_fields = (("alignment_rad", 1), ("distance_m", 1))

    def __init__(self, scene: Any) -> None:
        super().__init__(scene)
        arm = scene.gripper_arm
        base = constraints.ConstraintParams()
        self.constraint_params = replace(
            base,
            q_min_rad=tuple(float(x) for x in arm.q_min),  # type: ignore[arg-type]
            q_max_rad=tuple(float(x) for x in arm.q_max),  # type: ignore[arg-type]
        )
        # The console couples master and slave 1:1 (server.session.default_master_params).
        self.sf_params = shared_fixed.SFParams(scale_translation=1.0, scale_rotation=1.0)
        self.damping = feedback.DampingParams()
        self.R_ref: np.ndarray | None = None

    def reset(self, inp: TickInput) -> None:
        self.R_ref = inp.R_m.copy()

    def update(self, inp: TickInput) -> ModeOutput:
        ev = constraints.constraint_cost(
            self.constraint_params, inp.pin_model, inp.pin_data, inp.q, inp.frame_id, kinematics_ready=True, J=inp.J
        )
        tau_c = constraints.constraint_cue(self.constraint_params, ev.dH_dq, ev.J)
        vib = constraints.vibration_levels(self.constraint_params, tau_c, inp.R_hand)
        mapping = shared_fixed.master_to_lambda(self.sf_params, inp.R_s, inp.v_m)
        # the device holds the blocked directions (rotation about x_s, y_s)
        if self.R_ref is None:
            self.R_ref = inp.R_m.copy()
        x_s, y_s = inp.R_s[:, 0], inp.R_s[:, 1]
        P_b = np.outer(x_s, x_s) + np.outer(y_s, y_s)
        w_m = inp.v_m[3:]
        self.R_ref = exp_so3((w_m - P_b @ w_m) * inp.dt) @ self.R_ref
        e = log_so3(inp.R_m @ self.R_ref.T)
        tau_block = np.zeros(6)
        tau_block[3:] = -K_BLOCK_NM_PER_RAD * (P_b @ e) - B_BLOCK_NMS_PER_RAD * (P_b @ w_m)
        tau = tau_c + tau_block - self.damping.B * inp.v_m
        extras: dict[str, Any] = {"lambda": mapping.lam.tolist()}
        if inp.decoupled:
            v_s = np.zeros(6)
            self.R_ref = inp.R_m.copy()  # re-anchor: no spring wind-up while clutched
        elif inp.target_p is None:
            v_s = np.zeros(6)
            R = inp.R_s
            lam = mapping.lam
            v_s[:3] = R @ np.array([lam[2], lam[3], lam[0]])  # no object: the four axes move the TCP
            v_s[3:] = R[:, 2] * lam[1]
        else:
            res = shared_fixed.sf_twist(self.sf_params, inp.p_s, inp.R_s, inp.target_p, mapping.lam)
            v_s = np.asarray(res.twist, dtype=float)
            extras["alignment_rad"] = float(res.alignment_rad)
            extras["distance_m"] = float(res.d)
        return ModeOutput(
            v_s=v_s,
            tau=tau,
            tau_c=tau_c,
            H=float(ev.H),
            H_terms=dict(ev.H_terms),
            vibration=vib,
            dH_dq=ev.dH_dq,
            extras=extras,
        )
