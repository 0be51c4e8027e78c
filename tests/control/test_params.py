"""control.params: tunable declarations on parameter dataclasses, and control.feedback's damping."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np
import pytest

from control import feedback, guidance, params
from control.errors import ParameterError

Colour = Literal["red", "green"]


@dataclasses.dataclass(frozen=True)
class _Example:
    gain_per_s: float = params.tunable(
        2.0, name="ex_gain_per_s", lo=0.0, hi=10.0, unit="1/s", doc="a gain", page=params.PageWidget("k", step=0.5)
    )
    angle_rad: float = params.tunable(
        0.1, name="ex_angle_rad", lo=0.0, hi=1.0, unit="rad", doc="", page=params.PageWidget("a", scale=params.DEG)
    )
    colour: Colour = params.tunable("red", name="ex_colour", doc="a choice")
    on: bool = params.tunable(True, name="ex_on", doc="a switch")
    fixed_m: float = 0.3  # not tunable

    def __post_init__(self) -> None:
        if self.gain_per_s > 5.0 and not self.on:
            raise ParameterError("gain_per_s above 5 needs on")


def test_tunable_fields_resolve_kind_default_choices_and_target() -> None:
    got = {t.name: t for t in params.tunable_fields(_Example)}
    assert list(got) == ["ex_gain_per_s", "ex_angle_rad", "ex_colour", "ex_on"]
    g, a, c, o = got.values()
    assert (g.kind, g.default, g.lo, g.hi, g.unit, g.field) == ("number", 2.0, 0.0, 10.0, "1/s", "gain_per_s")
    assert (c.kind, c.choices, c.default) == ("choice", ("red", "green"), "red")
    assert (o.kind, o.default, o.choices) == ("bool", True, ())
    assert g.target.endswith("_Example.gain_per_s") and g.owner is _Example
    assert g.page_range == (0.0, 10.0)
    assert a.page_range == pytest.approx((0.0, 180.0 / math.pi))
    assert params.tunable_fields(_Example) is params.tunable_fields(_Example)  # resolved once


def test_apply_sets_the_tuned_fields_and_ignores_the_rest() -> None:
    x = _Example()
    assert params.apply(x, {"ex_gain_per_s": 2.0, "other": 1}) is x  # nothing changes: the same object
    y = params.apply(x, {"ex_gain_per_s": 3, "ex_colour": "green", "ex_on": False, "fixed_m": 9.0})
    assert (y.gain_per_s, y.colour, y.on, y.fixed_m) == (3.0, "green", False, 0.3)
    assert isinstance(y.gain_per_s, float)
    with pytest.raises(ParameterError):
        params.apply(x, {"ex_gain_per_s": 6.0, "ex_on": False})  # __post_init__ still runs
    g = guidance.GuidanceParams()
    h = params.apply(g, {"rho_p_N": 6, "guidance_variant": "continuous"})
    assert (h.rho_p_N, h.variant, g.rho_p_N) == (6.0, "continuous", 4.0)


def test_bad_declarations_are_refused() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoRange:
        x: float = params.tunable(1.0, name="x", doc="")

    @dataclasses.dataclass(frozen=True)
    class DefaultOutside:
        x: float = params.tunable(5.0, name="x", doc="", lo=0.0, hi=1.0)

    @dataclasses.dataclass(frozen=True)
    class FreeString:
        x: str = params.tunable("a", name="x", doc="")

    @dataclasses.dataclass(frozen=True)
    class NotAChoice:
        x: Colour = params.tunable("blue", name="x", doc="")  # type: ignore[assignment]

    @dataclasses.dataclass(frozen=True)
    class RangeOnABool:
        x: bool = params.tunable(True, name="x", doc="", lo=0.0, hi=1.0)

    for cls in (NoRange, DefaultOutside, FreeString, NotAChoice, RangeOnABool):
        with pytest.raises(TypeError):
            params.tunable_fields(cls)


def test_damping() -> None:
    d = feedback.DampingParams()
    np.testing.assert_array_equal(d.B, [20.0] * 3 + [0.2] * 3)
    assert not d.B.flags.writeable
    e = dataclasses.replace(d, B_lin_Ns_per_m=35)
    np.testing.assert_array_equal(e.B, [35.0] * 3 + [0.2] * 3)
    assert feedback.DampingParams(0.0, 0.0).B.sum() == 0.0
    for bad in (-1.0, math.nan, math.inf, True):
        with pytest.raises(ParameterError, match="B_lin_Ns_per_m"):
            feedback.DampingParams(B_lin_Ns_per_m=bad)
