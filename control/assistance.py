"""The assistance switch: turn the haptic cues off, down to a fully compliant master (τ = 0).

Demonstrations (seed 003 §IV: the operator moves a compliant master, no cues) and exercises with
assistance off need the feedback gone, and the gains ``nu_c``/``nu_v`` cannot reach zero. Every
mode splits its feedback wrench τ into the constraint cue τ_c (seed 001 eq. 9-10), the grasp
guidance τ_g (eq. 18, mode guided) and the rest, the mode's own cue (damping, eq. 2/19; the
integral cue f of seed 000 eq. 15-17; the PSPM springs). The three switches keep or drop each
part, so with all three off τ = 0 and the master is fully compliant; the bracelet's vibration
(the constraint cue's tactile channel) goes with the constraint cue.

Pure: arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.params import PageWidget, tunable

FloatArray = NDArray[np.float64]
_ZERO4 = np.zeros(4)
_ZERO4.setflags(write=False)
_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


@dataclass(frozen=True)
class AssistanceParams:
    """Which parts of the feedback reach the master (module docstring); all on by default."""

    constraints: bool = tunable(
        True,
        name="assist_constraints",
        doc="constraint cue τ_c and the bracelet's vibration on (seed 001 eq. 9-10)",
        page=PageWidget("Constraint cue"),
    )
    guidance: bool = tunable(
        True, name="assist_guidance", doc="grasp guidance τ_g on (seed 001 eq. 18)", page=PageWidget("Guidance")
    )
    mode_cue: bool = tunable(
        True,
        name="assist_mode_cue",
        doc="the mode's own cue on (damping, the integral cue, the PSPM springs)",
        page=PageWidget("Mode's own cue"),
    )

    @property
    def full(self) -> bool:
        return self.constraints and self.guidance and self.mode_cue


def assisted_feedback(
    params: AssistanceParams, tau: FloatArray, tau_c: FloatArray, tau_g: FloatArray | None, vibration: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray]:
    """(τ, τ_c, τ_g, vibration) with the switched-off parts removed; τ = Σ of the parts kept."""
    g = tau_g if tau_g is not None else _ZERO6
    own = tau - tau_c - g
    kept_c = tau_c if params.constraints else _ZERO6
    kept_g = g if params.guidance else _ZERO6
    kept_own = own if params.mode_cue else _ZERO6
    out_tau = kept_c + kept_g + kept_own
    vib = vibration if params.constraints else _ZERO4
    return out_tau, kept_c, (None if tau_g is None else kept_g), vib
