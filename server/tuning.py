"""Live-tunable gains and thresholds (the ``tune`` message and the page's sliders).

Seed 001's operators tuned the guidance thresholds at runtime (§3.2.3); the console lets a
trainer or a script do the same. A session keeps one validated :class:`Tuning` (name -> value)
across mode switches; each mode reads the names it uses (``Mode.tune``). Names carry their
unit; values are SI (radians, not degrees).

``validate(current, changes)`` checks every name, type and range and the cross-constraints
(``d0_m < dmax_m``, ``theta0_rad < theta_max_rad``) and returns the new tuning, or raises
``BadMessage`` / ``OutOfRange`` and changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, get_args

from server.errors import BadMessage, OutOfRange
from server.modes.guided import GuidancePose

TuneValue = float | bool | str


@dataclass(frozen=True)
class Tunable:
    """One tunable: its kind, default, range (numbers) or choices (strings), and what it is."""

    name: str
    default: TuneValue
    lo: float = 0.0
    hi: float = 0.0
    choices: tuple[str, ...] = ()
    unit: str = ""
    doc: str = ""

    @property
    def kind(self) -> str:
        if isinstance(self.default, bool):
            return "bool"
        if isinstance(self.default, str):
            return "choice"
        return "number"

    def to_wire(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "kind": self.kind, "default": self.default, "unit": self.unit}
        if self.kind == "number":
            out.update(min=self.lo, max=self.hi)
        if self.kind == "choice":
            out["choices"] = list(self.choices)
        out["doc"] = self.doc
        return out


TUNABLES: dict[str, Tunable] = {
    t.name: t
    for t in (
        # seed 001 §3.2.3, eq. 11-18 (mode guided)
        Tunable("rho_p_N", 4.0, 0.0, 20.0, unit="N", doc="peak guidance force ρ_p (eq. 11, 13)"),
        Tunable("rho_theta_Nm", 0.3, 0.0, 2.0, unit="N·m", doc="peak guidance torque ρ_θ (eq. 12, 14)"),
        Tunable("d0_m", 0.005, 1e-4, 0.1, unit="m", doc="distance of the force peak d0 (eq. 11)"),
        Tunable("dmax_m", 0.07, 1e-3, 0.5, unit="m", doc="guidance range d_max (eq. 11)"),
        Tunable("theta0_rad", math.radians(5.0), 1e-3, 1.0, unit="rad", doc="angle of the torque peak θ0 (eq. 12)"),
        Tunable(
            "theta_max_rad", math.radians(170.0), 0.01, math.pi, unit="rad", doc="angular guidance range θ_max (eq. 12)"
        ),
        Tunable("mu_m_per_rad", 0.05, 0.0, 1.0, unit="m/rad", doc="weight of the angle in |x_i − x_s| (eq. 16)"),
        Tunable(
            "guidance_variant",
            "paper",
            choices=("paper", "continuous"),
            doc="eq. 13-14 as written (small steps at d0, θ0) or the continuous variant",
        ),
        Tunable("guidance_fade", True, doc="fade the non-closest candidates near the closest one (eq. 18)"),
        Tunable(
            "guidance_pose",
            "commanded",
            choices=get_args(GuidancePose),
            doc="gripper pose the guidance is computed at: commanded by the coupling (no servo lag) or measured",
        ),
        # seed 001 §3.2.2, eq. 9-10 and eq. 2/19 (every mode)
        Tunable("nu_c", 0.05, 1e-6, 1.0, unit="N per unit of (∂H/∂q J†)ᵀ", doc="constraint cue gain ν_c (eq. 9)"),
        Tunable("nu_v", 0.05, 1e-6, 10.0, unit="1/N", doc="vibration gain ν_v (eq. 10)"),
        Tunable("vibration_mode", "uniform", choices=("uniform", "directional"), doc="bracelet motor pattern"),
        Tunable("B_lin_Ns_per_m", 20.0, 0.0, 200.0, unit="N·s/m", doc="translational damping B (eq. 2)"),
        Tunable("B_rot_Nms_per_rad", 0.2, 0.0, 5.0, unit="N·m·s/rad", doc="rotational damping B (eq. 2)"),
        # seed 001 §4.3.1.2, eq. 23 (mode fixed)
        Tunable("k_sf_per_s", 2.0, 0.0, 20.0, unit="1/s", doc="gain k of the SF primary task (eq. 23)"),
        # seed 000 (mode integral)
        Tunable("integral_k_tau_N", 100.0, 0.0, 1000.0, unit="N per (m/s)", doc="integral cue gain K_τ (eq. 16)"),
        Tunable("integral_k_u_per_s", 0.3, 0.01, 2.0, unit="1/s per rad", doc="u̇ = k_u λ_u (motion along the plan)"),
        Tunable("integral_K_lambda_per_s", 1.0, 0.05, 10.0, unit="1/s", doc="λ1,2 = K_λ y_M (eq. 14)"),
        Tunable("integral_pregrasp_distance_m", 0.15, 0.05, 0.4, unit="m", doc="distance of the final pre-grasp pose"),
        Tunable("integral_q_th_rad", 0.349, 0.05, 0.8, unit="rad", doc="joint-limit threshold q_th of H_JL (§IV)"),
    )
}

Tuning = dict[str, TuneValue]


def defaults() -> Tuning:
    return {name: t.default for name, t in TUNABLES.items()}


def _check_one(name: str, value: Any) -> TuneValue:
    t = TUNABLES.get(name)
    if t is None:
        raise BadMessage(f"unknown tunable {name!r}; tunables: {', '.join(TUNABLES)}")
    if t.kind == "bool":
        if not isinstance(value, bool):
            raise BadMessage(f"{name} must be true or false, got {value!r}")
        return value
    if t.kind == "choice":
        if not isinstance(value, str) or value not in t.choices:
            raise OutOfRange(f"{name} must be one of {', '.join(t.choices)}; got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BadMessage(f"{name} must be a number ({t.unit}), got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise BadMessage(f"{name} must be finite")
    if not t.lo <= v <= t.hi:
        raise OutOfRange(f"{name} = {v:g} {t.unit} outside [{t.lo:g}, {t.hi:g}]")
    return v


def validate(current: Tuning, changes: dict[str, Any]) -> Tuning:
    """The tuning after ``changes``; raises (and changes nothing) on any invalid entry."""
    new = dict(current)
    for name, value in changes.items():
        new[name] = _check_one(name, value)
    if float(new["d0_m"]) >= float(new["dmax_m"]):
        raise OutOfRange(f"d0_m ({new['d0_m']:g}) must be below dmax_m ({new['dmax_m']:g})")
    if float(new["theta0_rad"]) >= float(new["theta_max_rad"]):
        raise OutOfRange(f"theta0_rad ({new['theta0_rad']:g}) must be below theta_max_rad ({new['theta_max_rad']:g})")
    return new


def table() -> list[dict[str, Any]]:
    """Every tunable for ``GET /tunables`` and the docs."""
    return [t.to_wire() for t in TUNABLES.values()]
