"""Mode ``guided``: condition SH of seed 001 (§3, §4.3.1.3), the paper's proposed approach.

The operator commands all six DoF through the coupling of eq. 3 (as in ``teleop``) and feels,
besides the constraint cues, the multi-target "magnetic" guidance toward the grasp candidates
(``control.guidance``, eq. 11-18)::

    τ = τ_c + τ_g − B v_m        (eq. 2, damping sign as in docs/conventions.md)

Guidance is kinesthetic only; the vibration levels come from τ_c alone (§3.2).

The guidance is computed at the gripper pose the coupling commands (eq. 3,
``control.coupling.desired_slave_pose``), not at the measured ``x_s`` (``guidance_pose =
"measured"`` gives the paper's choice): the two agree once the slave has caught up (about
10 ms), but the servo lag inside the guidance loop, with the light virtual master (0.5 kg) and
the 800 N/m slope of eq. 11 inside d0, made a 5 Hz limit cycle at the default B = 20 N·s/m
(docs/conventions.md). The guidance is off while the master is decoupled (clutch, e-stop,
watchdog, nobody in control): the slave does not follow the handle then, so a pull toward a
grasp would only drag the handle away; and while the gripper holds an object (the guidance is
for the approach; pulls toward other grasps would only disturb the transport). ``guide_index``
is the closest candidate of eq. 17 while some candidate is within ``d_max`` (so that it exerts
a pull), else None.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any, Literal

import numpy as np

from control import coupling, guidance
from server.modes.base import ModeOutput, TickInput
from server.modes.teleop import TeleopMode

#: The gripper pose the guidance is computed at (tunable ``guidance_pose``).
GuidancePose = Literal["commanded", "measured"]

_KEYS = {
    "rho_p_N": "rho_p_N",
    "rho_theta_Nm": "rho_theta_Nm",
    "d0_m": "d0_m",
    "dmax_m": "dmax_m",
    "theta0_rad": "theta0_rad",
    "theta_max_rad": "theta_max_rad",
    "mu_m_per_rad": "mu_m_per_rad",
    "guidance_variant": "variant",
    "guidance_fade": "fade",
}


class GuidedMode(TeleopMode):
    name = "guided"
    seed_ref = "seed 001 §3.2, eq. 2, 3, 4-18"
    needs_perception = True

    def __init__(self, scene: Any, **kw: Any) -> None:
        super().__init__(scene, **kw)
        self.guidance_params = guidance.GuidanceParams()
        self.guide_on: GuidancePose = "commanded"

    def tune(self, tuning: Mapping[str, Any]) -> None:
        super().tune(tuning)
        changes = {field: tuning[key] for key, field in _KEYS.items() if key in tuning}
        self.guide_on = tuning.get("guidance_pose", self.guide_on)
        self.guidance_params = replace(self.guidance_params, **changes)

    def update(self, inp: TickInput) -> ModeOutput:
        v_s, tau, tau_c, ev, vib = self._parts(inp)
        tau_g = _ZERO6
        guide: int | None = None
        if not inp.decoupled and not inp.holding and len(inp.grasp_p):
            p_x, R_x = inp.p_s, inp.R_s
            if self.guide_on == "commanded" and self.anchor is not None:
                p_x, R_x = coupling.desired_slave_pose(self.coupling_params, self.anchor, inp.p_m, inp.R_m)
            # Every τ_i is zero beyond d_max (eq. 11, 13): skip the full evaluation then (exact).
            diff = inp.grasp_p - p_x
            d2_min = float(np.einsum("ij,ij->i", diff, diff).min())
            if d2_min < self.guidance_params.dmax_m**2:
                g = guidance.guidance_wrench_trusted(self.guidance_params, p_x, R_x, inp.grasp_p, inp.grasp_R)
                tau_g = g.tau_g
                tau = tau + tau_g
                guide = g.closest if g.closest >= 0 else None
        return ModeOutput(
            v_s=v_s,
            tau=tau,
            tau_c=tau_c,
            H=float(ev.H),
            H_terms=dict(ev.H_terms),
            vibration=vib,
            dH_dq=ev.dH_dq,
            tau_g=tau_g,
            guide_index=guide,
        )


_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)
