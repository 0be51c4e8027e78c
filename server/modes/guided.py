"""Mode ``guided``: condition SH of seed 001 (§3, §4.3.1.3), the paper's proposed approach.

The operator commands all six DoF through the coupling of eq. 3 (as in ``teleop``) and feels,
besides the constraint cues, the multi-target "magnetic" guidance toward the grasp candidates
(``control.guidance``, eq. 11-18)::

    τ = τ_c + τ_g − B v_m        (eq. 2, damping sign as in docs/conventions.md)

Guidance is kinesthetic only; the vibration levels come from τ_c alone (§3.2).

The guidance is computed at the gripper pose the coupling commands (eq. 3,
``control.coupling.desired_slave_pose``), not at the measured ``x_s`` (tunable
``guidance_pose`` of :class:`GuidedModeParams`; ``"measured"`` gives the paper's choice): the
two agree once the slave has caught up (about 10 ms), but the servo lag inside the guidance
loop, with the light virtual master (0.5 kg) and the 800 N/m slope of eq. 11 inside d0, made a
5 Hz limit cycle at the default B = 20 N·s/m (docs/conventions.md). The guidance is off while
the master is decoupled (clutch, e-stop, watchdog, nobody in control): the slave does not
follow the handle then, so a pull toward a grasp would only drag the handle away; and while the
gripper holds an object (the guidance is for the approach; pulls toward other grasps would only
disturb the transport). ``guide_index`` is the closest candidate of eq. 17 while some candidate
is within ``d_max`` (so that it exerts a pull), else None.

Tunables (``tuned_params``): those of ``teleop``, the guidance parameters of eq. 11-18
(``control.guidance.GuidanceParams``) and ``guidance_pose`` (:class:`GuidedModeParams`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np

from control import coupling, guidance
from control.errors import ParameterError
from control.params import PageWidget, tunable
from server.modes.base import ModeOutput, TickInput
from server.modes.teleop import TeleopMode

#: The gripper pose the guidance is computed at.
GuidancePose = Literal["commanded", "measured"]
_POSES: tuple[GuidancePose, ...] = get_args(GuidancePose)


@dataclass(frozen=True)
class GuidedModeParams:
    """Settings of mode ``guided`` beyond eq. 11-18 (``control.guidance.GuidanceParams``).

    - ``pose``: the gripper pose the guidance is computed at, ``"commanded"`` (the pose the
      coupling of eq. 3 commands; the default, module docstring) or ``"measured"`` (``x_s``,
      the paper's). Live-tunable as ``guidance_pose``.
    """

    pose: GuidancePose = tunable(
        "commanded",
        name="guidance_pose",
        doc="gripper pose the guidance is computed at: commanded by the coupling (no servo lag) or measured",
        page=PageWidget("Guidance at pose"),
    )

    def __post_init__(self) -> None:
        if self.pose not in _POSES:
            raise ParameterError(f"pose must be one of {', '.join(map(repr, _POSES))}, got {self.pose!r}")


class GuidedMode(TeleopMode):
    name = "guided"
    seed_ref = "seed 001 §3.2, eq. 2, 3, 4-18"
    needs_perception = True
    drawings = frozenset({"grasps"})
    tuned_params = {
        **TeleopMode.tuned_params,
        "guidance_params": guidance.GuidanceParams,
        "guided_params": GuidedModeParams,
    }
    record_fields = (("guide_index", 1),)

    def record_values(self, out: ModeOutput) -> list[float]:
        """The guiding candidate's index (−1: none)."""
        return [-1.0 if out.guide_index is None else float(out.guide_index)]

    def __init__(
        self,
        scene: Any,
        *,
        guidance_params: guidance.GuidanceParams | None = None,
        guided_params: GuidedModeParams | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(scene, **kw)
        self.guidance_params = guidance_params or guidance.GuidanceParams()
        self.guided_params = guided_params or GuidedModeParams()

    def update(self, inp: TickInput) -> ModeOutput:
        v_s, tau, tau_c, ev, vib = self._parts(inp)
        tau_g = _ZERO6
        guide: int | None = None
        if not inp.decoupled and not inp.holding and len(inp.grasp_p):
            p_x, R_x = inp.p_s, inp.R_s
            if self.guided_params.pose == "commanded" and self.anchor is not None:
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
