"""Live-tunable gains and thresholds: ``GET /tunables``, the ``tune`` message and the page's sliders.

Seed 001's operators tuned the guidance thresholds at runtime (§3.2.3); the console lets a
trainer or a script do the same. Each tunable is declared **once**, on the field of the frozen
parameter dataclass it sets (``control.params.tunable``: wire name with its unit, accepted range,
doc, page widget; the field's type gives the kind, a ``Literal`` the choices). Each mode names
the parameter objects it lets the session tune (``Mode.tuned_params``); this module collects
their declarations into :data:`TUNABLES` and derives everything else from them:

- :func:`defaults`: name -> the field's default (the session's initial tuning);
- :func:`validate` (once, where a ``tune`` message enters the session): every name, type and
  range, then each parameter dataclass the changes touch is built from the whole new tuning, so
  its own ``__post_init__`` checks the cross-constraints (``d0_m < dmax_m``,
  ``theta0_rad < theta_max_rad``, ``k_S/ε < h_S,max``...). It returns the new tuning or raises
  ``BadMessage`` / ``OutOfRange`` and changes nothing: one bad entry refuses the whole message;
- :func:`table`: the rows of ``GET /tunables``; :func:`markdown`: the table in
  ``docs/protocol.md`` (``python -m server.tuning`` prints it);
- the page's tuning folder (``webui.tuning_folder``) reads :data:`TUNABLES` (labels, slider ranges,
  steps and display scales are in the declarations' ``page`` widgets).

A session keeps one validated :data:`Tuning` (name -> value) across mode switches and hands it
to ``Mode.tune``, which sets the fields it owns (``control.params.apply``). Values are SI
(radians, not degrees).
"""

from __future__ import annotations

import math
from typing import Any

from control import assistance, coaching, constraints, feedback, guidance, learned, plan_cost, shared_fixed, trajectory
from control.errors import ParameterError
from control.params import Tunable, TuneValue, tunable_fields
from server.errors import BadMessage, OutOfRange, ServerFault
from server.modes import MODES
from server.modes.guided import GuidedModeParams
from server.modes.integral import IntegralModeParams
from server.modes.learned import LearnedModeParams

__all__ = ["SOURCES", "TUNABLES", "Tunable", "TuneValue", "Tuning", "defaults", "markdown", "table", "validate"]

Tuning = dict[str, TuneValue]

#: The parameter dataclasses that carry tunables, in the order of ``GET /tunables`` and the page.
#: Exactly the classes the modes list in ``tuned_params`` (checked below).
SOURCES: tuple[type, ...] = (
    guidance.GuidanceParams,  # seed 001 §3.2.3, eq. 11-18 (mode guided)
    GuidedModeParams,
    constraints.ConstraintParams,  # seed 001 §3.2.2, eq. 9-10
    feedback.DampingParams,  # seed 001 eq. 2 / 19 (every mode)
    shared_fixed.SFParams,  # seed 001 §4.3.1.2, eq. 23 (mode fixed)
    trajectory.IntegralParams,  # seed 000 (mode integral)
    plan_cost.IntegralCostParams,
    IntegralModeParams,
    learned.LearnedParams,  # seed 003 eq. 8-14 (mode learned)
    learned.AggregationParams,  # seed 003 eq. 15-16, Algorithm 1
    LearnedModeParams,
    coaching.CoachingParams,  # seed 004 eq. 19-30 (mode coaching)
    assistance.AssistanceParams,  # the assistance switch (every mode; applied by the cell)
)
#: The parameter dataclasses the cell itself reads for every mode (not a mode's ``tuned_params``).
CELL_SOURCES: tuple[type, ...] = (assistance.AssistanceParams,)


def _collect() -> tuple[dict[str, Tunable], dict[str, tuple[str, ...]]]:
    declared = {owner for mode in MODES.values() for owner in mode.tuned_params.values()} | set(CELL_SOURCES)
    if declared != set(SOURCES):
        missing = sorted(c.__qualname__ for c in declared - set(SOURCES))
        unused = sorted(c.__qualname__ for c in set(SOURCES) - declared)
        raise ServerFault(f"server.tuning.SOURCES: add {missing}, remove {unused}")
    out: dict[str, Tunable] = {}
    for owner in SOURCES:
        for t in tunable_fields(owner):
            if t.name in out:
                raise ServerFault(f"tunable {t.name!r} declared twice: {out[t.name].target} and {t.target}")
            out[t.name] = t
    readers = {
        name: tuple(m for m, cls in MODES.items() if t.owner in CELL_SOURCES or t.owner in cls.tuned_params.values())
        for name, t in out.items()
    }
    return out, readers


TUNABLES, MODES_READING = _collect()
"""``TUNABLES``: name -> :class:`~control.params.Tunable`; ``MODES_READING``: name -> the modes that read it."""


def defaults() -> Tuning:
    """Every tunable at its declared default."""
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
    if t.integer:
        if not v.is_integer():
            raise OutOfRange(f"{name} must be a whole number ({t.unit}), got {v:g}")
        return int(v)
    return v


def _check_owner(owner: type, tuning: Tuning, changed: list[str]) -> None:
    """Build ``owner`` from ``tuning``: its ``__post_init__`` checks the cross-constraints."""
    fields = tunable_fields(owner)
    try:
        owner(**{t.field: tuning.get(t.name, t.default) for t in fields})
    except ParameterError as exc:
        raise OutOfRange(f"{', '.join(changed)}: {exc}") from None


def validate(current: Tuning, changes: dict[str, Any]) -> Tuning:
    """The tuning after ``changes``; raises (and changes nothing) on any invalid entry."""
    new = dict(current)
    for name, value in changes.items():
        new[name] = _check_one(name, value)
    for owner in SOURCES:
        changed = [t.name for t in tunable_fields(owner) if t.name in changes]
        if changed:
            _check_owner(owner, new, changed)
    return new


def _wire(t: Tunable) -> dict[str, Any]:
    out: dict[str, Any] = {"name": t.name, "kind": t.kind, "default": t.default, "unit": t.unit}
    if t.kind == "number":
        out.update(min=t.lo, max=t.hi)
        if t.integer:
            out["integer"] = True
    if t.kind == "choice":
        out["choices"] = list(t.choices)
    out["doc"] = t.doc
    out["sets"] = t.target
    out["modes"] = list(MODES_READING[t.name])
    return out


def table() -> list[dict[str, Any]]:
    """Every tunable for ``GET /tunables``: name, kind, default, unit, min/max or choices, doc, sets, modes."""
    return [_wire(t) for t in TUNABLES.values()]


def markdown() -> str:
    """The tunables as the markdown table of ``docs/protocol.md``."""
    rows = [
        "| name | kind | unit | default | range or choices | modes | sets | doc |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in TUNABLES.values():
        if t.kind == "number":
            default, values = f"{t.default:.6g}", f"[{t.lo:g}, {t.hi:g}]"
        elif t.kind == "choice":
            default, values = f"`{t.default}`", ", ".join(f"`{c}`" for c in t.choices)
        else:
            default, values = str(t.default).lower(), "true, false"
        modes = ", ".join(MODES_READING[t.name])
        doc = t.doc.replace("|", "\\|")
        rows.append(f"| `{t.name}` | {t.kind} | {t.unit} | {default} | {values} | {modes} | `{t.target}` | {doc} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
