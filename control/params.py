"""Live-tunable fields of the parameter dataclasses: each tunable declared once, on the field it sets.

A frozen parameter dataclass marks a field as tunable by giving :func:`tunable` as its default::

    rho_p_N: float = tunable(4.0, name="rho_p_N", lo=0.0, hi=20.0, unit="N", doc="peak force ρ_p (eq. 11)",
                             page=PageWidget("ρ_p peak force (N)", step=0.1))

The declaration holds the wire name (with its unit), the accepted range (SI, numbers only), the
unit, a one-line doc and, optionally, how the console page shows it (:class:`PageWidget`). The
field's annotation gives the kind: ``bool``; a ``Literal`` of strings, a *choice* whose values
are the Literal's (so the type checker and the accepted values cannot drift apart); or
``float`` or ``int``, a *number* (an ``int`` field accepts whole values only). The dataclass's
``__post_init__`` stays the check of its invariants (ranges, ``d0 < dmax``...); the server
validates a tuning by building the dataclass (``server.tuning``).

- :func:`tunable_fields` resolves a class's declarations into :class:`Tunable` records;
- :func:`apply` returns a copy of a parameter object with the values a tuning (name → value)
  holds for its tunable fields (``dataclasses.replace``; other names are ignored);
- :func:`check_positive` and :func:`check_count` are the field checks that several
  ``__post_init__`` share (they raise :class:`~control.errors.ParameterError` naming the field
  and the allowed range).

Pure Python: nothing here knows of the server, the wire or the page's toolkit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import numpy as np

from control.errors import DeclarationError, ParameterError

__all__ = [
    "DEG",
    "PageWidget",
    "Tunable",
    "TunableKind",
    "TunableSpec",
    "apply",
    "check_count",
    "check_positive",
    "tunable",
    "tunable_fields",
]

T = TypeVar("T")

#: Page units per radian, for :attr:`PageWidget.scale` of an angle shown in degrees.
DEG = 180.0 / math.pi

TunableKind = Literal["number", "bool", "choice"]
TuneValue = float | bool | str

_KEY = "tunable"


@dataclass(frozen=True)
class PageWidget:
    """How the console page shows a tunable: a slider (numbers), a dropdown (choices) or a checkbox.

    ``label`` is the widget's text. Numbers only: ``lo``, ``hi`` and ``step`` are in *page units*
    (``scale`` page units per SI unit: 1e3 for millimetres, :data:`DEG` for degrees); ``lo``/``hi``
    default to the tunable's range and must lie inside it (a slider never sends a refused value).
    """

    label: str
    lo: float | None = None
    hi: float | None = None
    step: float = 0.01
    scale: float = 1.0


@dataclass(frozen=True)
class TunableSpec:
    """What :func:`tunable` records in the field's metadata (see the module docstring)."""

    name: str
    doc: str
    unit: str = ""
    lo: float = -math.inf
    hi: float = math.inf
    page: PageWidget | None = None


@dataclass(frozen=True)
class Tunable:
    """One resolved tunable: its declaration, kind, default, and the dataclass field it sets."""

    name: str
    kind: TunableKind
    default: TuneValue
    lo: float  # numbers: accepted range, SI (−inf/inf otherwise)
    hi: float
    choices: tuple[str, ...]  # choices: the Literal's values (() otherwise)
    unit: str
    doc: str
    page: PageWidget | None
    owner: type  # the parameter dataclass
    field: str  # the field of ``owner`` it sets
    integer: bool = False  # a number whose field is an ``int``: only whole values are accepted

    @property
    def target(self) -> str:
        """``module.Class.field`` of the field this tunable sets."""
        return f"{self.owner.__module__}.{self.owner.__qualname__}.{self.field}"

    @property
    def page_range(self) -> tuple[float, float]:
        """The page slider's (lo, hi) in page units (numbers with a page widget only)."""
        assert self.page is not None and self.kind == "number"
        lo = self.page.lo if self.page.lo is not None else self.lo * self.page.scale
        hi = self.page.hi if self.page.hi is not None else self.hi * self.page.scale
        return lo, hi


def tunable(
    default: T,
    *,
    name: str,
    doc: str,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    page: PageWidget | None = None,
) -> T:
    """A dataclass field default that declares the field live-tunable as ``name`` (module docstring).

    ``lo``/``hi`` (SI) are required for a number and not allowed otherwise (checked by
    :func:`tunable_fields`, where the annotation is known).
    """
    spec = TunableSpec(
        name=name,
        doc=doc,
        unit=unit,
        lo=-math.inf if lo is None else float(lo),
        hi=math.inf if hi is None else float(hi),
        page=page,
    )
    out: T = dataclasses.field(default=default, metadata={_KEY: spec})
    return out


def _kind(owner: type, field: str, annotation: Any) -> tuple[TunableKind, tuple[str, ...]]:
    if annotation is bool:
        return "bool", ()
    if get_origin(annotation) is Literal:
        values = get_args(annotation)
        if not values or not all(isinstance(v, str) for v in values):
            raise DeclarationError(f"{owner.__qualname__}.{field}: a tunable Literal must list strings, got {values!r}")
        return "choice", tuple(values)
    if annotation in (float, int):
        return "number", ()
    raise DeclarationError(
        f"{owner.__qualname__}.{field}: a tunable field must be annotated bool, float or a Literal of strings, "
        f"got {annotation!r}"
    )


_RESOLVED: dict[type, tuple[Tunable, ...]] = {}


def tunable_fields(owner: type) -> tuple[Tunable, ...]:
    """The tunables declared on the dataclass ``owner``, in field order (resolved once per class).

    Raises :class:`~control.errors.DeclarationError` (a ``TypeError``) on a bad declaration (a
    field type that is not bool, float or a Literal of strings; a number without a finite range or
    with its default outside it; a default that is not one of the choices).
    """
    found = _RESOLVED.get(owner)
    if found is None:
        found = _RESOLVED[owner] = _resolve(owner)
    return found


def _resolve(owner: type) -> tuple[Tunable, ...]:
    if not dataclasses.is_dataclass(owner):
        raise DeclarationError(f"{owner!r} is not a dataclass")
    hints = get_type_hints(owner)
    out = []
    for f in dataclasses.fields(owner):
        spec = f.metadata.get(_KEY)
        if spec is None:
            continue
        kind, choices = _kind(owner, f.name, hints[f.name])
        default: Any = f.default
        where = f"{owner.__qualname__}.{f.name} ({spec.name})"
        if kind == "number":
            if not (math.isfinite(spec.lo) and math.isfinite(spec.hi) and spec.lo <= spec.hi):
                raise DeclarationError(f"{where}: a number needs finite lo <= hi, got [{spec.lo}, {spec.hi}]")
            if isinstance(default, bool) or not isinstance(default, (int, float)):
                raise DeclarationError(f"{where}: default must be a number, got {default!r}")
            if hints[f.name] is int and not isinstance(default, int):
                raise DeclarationError(f"{where}: an int field needs an int default, got {default!r}")
            default = int(default) if hints[f.name] is int else float(default)
            if not spec.lo <= default <= spec.hi:
                raise DeclarationError(f"{where}: default {default} outside [{spec.lo}, {spec.hi}]")
        else:
            if math.isfinite(spec.lo) or math.isfinite(spec.hi):
                raise DeclarationError(f"{where}: lo/hi apply to numbers only")
            if kind == "bool" and not isinstance(default, bool):
                raise DeclarationError(f"{where}: default must be a bool, got {default!r}")
            if kind == "choice" and default not in choices:
                raise DeclarationError(f"{where}: default {default!r} not one of {choices}")
        out.append(
            Tunable(
                name=spec.name,
                kind=kind,
                default=default,
                lo=spec.lo,
                hi=spec.hi,
                choices=choices,
                unit=spec.unit,
                doc=spec.doc,
                page=spec.page,
                owner=owner,
                field=f.name,
                integer=hints[f.name] is int,
            )
        )
    return tuple(out)


def apply(obj: T, tuning: Mapping[str, Any]) -> T:
    """``obj`` with the values ``tuning`` holds for its class's tunable fields (others ignored).

    ``tuning`` is trusted (validated where it entered, ``server.tuning.validate``); the
    dataclass's ``__post_init__`` still runs and raises ``ParameterError`` on an invalid value.
    Returns ``obj`` itself when nothing changes.
    """
    changes: dict[str, Any] = {}
    for t in tunable_fields(type(obj)):
        if t.name in tuning:
            value = tuning[t.name]
            if t.kind == "number":
                value = int(value) if t.integer else float(value)
            if value != getattr(obj, t.field):
                changes[t.field] = value
    if not changes:
        return obj
    out: T = dataclasses.replace(obj, **changes)  # type: ignore[type-var]
    return out


def check_positive(name: str, value: object) -> float:
    """``value`` as a float if it is finite and > 0, else :class:`ParameterError` naming ``name``."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a finite float > 0, got {value!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise ParameterError(f"{name} must be a finite float > 0, got {value!r}")
    return x


def check_count(name: str, value: object, low: int) -> int:
    """``value`` as an int if it is an int (not a bool) ``>= low``, else :class:`ParameterError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < low:
        raise ParameterError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)
