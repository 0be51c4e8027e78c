"""Mode ``teleop``: condition T of seed 001 (§4.3.1.1).

The operator commands all six DoF of the gripper through the master/slave coupling of eq. 3
(``control.coupling``) and feels only the constraint cues: eq. 19 with the damping sign
corrected (``docs/conventions.md``)::

    τ = τ_c − B v_m,    τ_c = −ν_c (∂H/∂q J†)ᵀ   (eq. 9),    τ_v = ν_v ‖τ_c‖   (eq. 10)

with H the joint-limit + singularity cost of eq. 4-6 (``control.constraints``) and B the
damping of ``control.feedback``. Tunables (``tuned_params``): ν_c, ν_v, the vibration pattern
(``ConstraintParams``) and B (``DampingParams``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from control import constraints, coupling, feedback
from scenes import Scene
from server.modes.base import Mode, ModeOutput, TickInput


class TeleopMode(Mode):
    name = "teleop"
    seed_ref = "seed 001 §4.3.1.1, eq. 3, 4-10, 19"
    tuned_params = {"constraint_params": constraints.ConstraintParams, "damping": feedback.DampingParams}

    def __init__(
        self,
        scene: Scene,
        *,
        coupling_params: coupling.CouplingParams | None = None,
        constraint_params: constraints.ConstraintParams | None = None,
        damping: feedback.DampingParams | None = None,
    ) -> None:
        super().__init__(scene)
        arm = scene.gripper_arm
        # scale 1: the virtual master's workspace covers the cell (server.session.default_master_params)
        self.coupling_params = coupling_params or coupling.CouplingParams(scale_translation=1.0, scale_rotation=1.0)
        base = constraint_params or constraints.ConstraintParams()
        q_min = tuple(float(x) for x in arm.q_min)
        q_max = tuple(float(x) for x in arm.q_max)
        self.constraint_params = replace(base, q_min_rad=q_min, q_max_rad=q_max)  # type: ignore[arg-type]
        # B: translational N·s/m and rotational N·m·s/rad damping of eq. 19 (applied as −B v_m).
        self.damping = damping or feedback.DampingParams()
        self.anchor: coupling.CouplingAnchor | None = None
        self._was_decoupled = True

    def reset(self, inp: TickInput) -> None:
        self.anchor = coupling.anchor(inp.p_m, inp.R_m, inp.p_s, inp.R_s)
        self._was_decoupled = inp.decoupled

    def update(self, inp: TickInput) -> ModeOutput:
        v_s, tau, tau_c, ev, vib = self._parts(inp)
        return ModeOutput(
            v_s=v_s, tau=tau, tau_c=tau_c, H=float(ev.H), H_terms=dict(ev.H_terms), vibration=vib, dH_dq=ev.dH_dq
        )

    def _parts(self, inp: TickInput) -> tuple[Any, Any, Any, Any, Any]:
        """(v_s, τ = τ_c − B v_m, τ_c, the constraint evaluation, vibration levels)."""
        ev = constraints.constraint_cost(
            self.constraint_params, inp.pin_model, inp.pin_data, inp.q, inp.frame_id, kinematics_ready=True, J=inp.J
        )
        tau_c = constraints.constraint_cue(self.constraint_params, ev.dH_dq, ev.J)
        vib = constraints.vibration_levels(self.constraint_params, tau_c, inp.R_hand)
        tau = tau_c - self.damping.B * inp.v_m
        if inp.decoupled or self.anchor is None:
            v_s = np.zeros(6)
        else:
            if self._was_decoupled:
                # clutch released / control resumed: re-anchor so that the slave does not jump
                self.anchor = coupling.anchor(inp.p_m, inp.R_m, inp.p_s, inp.R_s)
            v_s = coupling.slave_twist(self.coupling_params, self.anchor, inp.p_m, inp.R_m, inp.v_m, inp.p_s, inp.R_s)
        self._was_decoupled = inp.decoupled
        return v_s, tau, tau_c, ev, vib
