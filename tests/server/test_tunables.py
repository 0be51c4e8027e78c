"""One declaration per tunable (``control.params.tunable``): the registry, the validation and each mode's ``tune``.

Every key a mode reads is a tunable, every tunable a mode declares reaches its field, the
constructors' defaults are the declared ones, each choice's values are its ``Literal``'s, the
declared ranges lie inside the dataclasses' own domains, and ``GET /tunables`` and
``docs/protocol.md`` are derived from the declarations.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, get_args

import pytest

import scenes
from control import coaching, constraints, guidance, learned, params
from server import tuning
from server.errors import BadMessage, OutOfRange
from server.modes import MODES
from server.modes.base import Mode
from server.modes.guided import GuidancePose

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


@pytest.fixture(scope="module")
def modes(scene: scenes.Scene) -> dict[str, Mode]:
    return {name: cls(scene) for name, cls in MODES.items()}


class _Recorder(Mapping[str, Any]):
    """A tuning that records every name looked up in it."""

    def __init__(self, data: Mapping[str, Any]) -> None:
        self.data = dict(data)
        self.read: set[str] = set()

    def __getitem__(self, key: str) -> Any:
        self.read.add(key)
        return self.data[key]

    def __contains__(self, key: object) -> bool:
        self.read.add(str(key))
        return key in self.data

    def __iter__(self) -> Iterator[str]:
        self.read.update(self.data)  # iterating reads every name
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


@pytest.mark.parametrize("name", list(MODES))
def test_every_key_a_mode_reads_is_a_tunable(scene: scenes.Scene, name: str) -> None:
    mode = MODES[name](scene)
    rec = _Recorder(tuning.defaults())
    mode.tune(rec)
    assert rec.read, f"mode {name} reads no tunable"
    assert rec.read <= set(tuning.TUNABLES), sorted(rec.read - set(tuning.TUNABLES))
    assert rec.read == set(mode.tunable_names())


def test_every_tunable_is_read_by_some_mode() -> None:
    read = {n for cls in MODES.values() for n in cls.tunable_names()}
    by_cell = {t.name for t in tuning.TUNABLES.values() if t.owner in tuning.CELL_SOURCES}
    assert read | by_cell == set(tuning.TUNABLES) and not read & by_cell
    assert all(tuning.MODES_READING[n] for n in tuning.TUNABLES)


@pytest.mark.parametrize("name", list(MODES))
def test_tuned_params_hold_their_declared_classes(modes: dict[str, Mode], name: str) -> None:
    mode = modes[name]
    assert mode.tuned_params
    for attr, cls in mode.tuned_params.items():
        assert type(getattr(mode, attr)) is cls, (attr, cls)


@pytest.mark.parametrize("name", list(MODES))
def test_tuning_with_the_defaults_changes_nothing(scene: scenes.Scene, name: str) -> None:
    """The constructors start from the declared defaults (so the session's first tune is a no-op)."""
    mode = MODES[name](scene)
    before = {attr: getattr(mode, attr) for attr in mode.tuned_params}
    mode.tune(tuning.defaults())
    for attr, obj in before.items():
        assert getattr(mode, attr) is obj, attr


def _other_value(t: params.Tunable) -> Any:
    """A valid value different from the default (with every other tunable at its default)."""
    if t.kind == "bool":
        return not t.default
    if t.kind == "choice":
        return next(c for c in t.choices if c != t.default)
    return 0.5 * (float(t.default) + t.hi)  # inside the range; keeps d0 < dmax, θ0 < θmax, k_S/ε < h_S,max


@pytest.mark.parametrize("name", list(tuning.TUNABLES))
def test_each_tunable_reaches_its_field_in_every_mode_that_reads_it(scene: scenes.Scene, name: str) -> None:
    t = tuning.TUNABLES[name]
    value = _other_value(t)
    new = tuning.validate(tuning.defaults(), {name: value})
    if t.owner in tuning.CELL_SOURCES:  # read by the cell for every mode (the assistance switch)
        from server.cell import Cell, CellSpec, SetTuning

        cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep"))
        cell.submit(SetTuning(new))
        cell.tick()
        assert getattr(cell.assistance, t.field) == value
        assert tuning.MODES_READING[name] == tuple(MODES)
        return
    for mode_name in tuning.MODES_READING[name]:
        mode = MODES[mode_name](scene)
        mode.tune(new)
        (attr,) = [a for a, cls in mode.tuned_params.items() if cls is t.owner]
        assert getattr(getattr(mode, attr), t.field) == value, (mode_name, attr, t.field)


def test_literal_choices_are_the_tunables_choices() -> None:
    assert tuning.TUNABLES["guidance_pose"].choices == get_args(GuidancePose) == ("commanded", "measured")
    assert tuning.TUNABLES["guidance_variant"].choices == get_args(guidance.GuidanceVariant)
    assert tuning.TUNABLES["vibration_mode"].choices == get_args(constraints.VibrationMode)
    assert tuning.TUNABLES["learned_aggregate"].choices == get_args(learned.AggregatePolicy)
    choices = {n for n, t in tuning.TUNABLES.items() if t.kind == "choice"}
    assert choices == {
        "guidance_pose",
        "guidance_variant",
        "vibration_mode",
        "learned_aggregate",
        "learned_phase",
        "learned_context",
        "coaching_frame",
    }
    assert tuning.TUNABLES["coaching_frame"].choices == get_args(coaching.FrameKind)


def test_defaults_are_the_dataclass_defaults() -> None:
    d = tuning.defaults()
    for t in tuning.TUNABLES.values():
        assert d[t.name] == getattr(t.owner(), t.field), t.name


# Endpoints of a declared range that the dataclass refuses with the other tunables at their
# defaults, and the cross-constraint that refuses them.
_CROSS = {
    ("d0_m", "hi"): "dmax_m",
    ("dmax_m", "lo"): "dmax_m",
    ("theta_max_rad", "lo"): "theta_max_rad",
    ("coaching_zeta_min", "hi"): "zeta_min ≤ zeta_max",  # ζ_min = 1 above the default ζ_max = 0.8
    ("coaching_zeta_max", "lo"): "zeta_min ≤ zeta_max",
}


@pytest.mark.parametrize("end", ["lo", "hi"])
@pytest.mark.parametrize("name", [n for n, t in tuning.TUNABLES.items() if t.kind == "number"])
def test_declared_ranges_lie_inside_the_dataclass_domain(scene: scenes.Scene, name: str, end: str) -> None:
    value = getattr(tuning.TUNABLES[name], end)
    if (name, end) in _CROSS:
        with pytest.raises(OutOfRange, match=_CROSS[name, end]):
            tuning.validate(tuning.defaults(), {name: value})
        return
    new = tuning.validate(tuning.defaults(), {name: value})
    for mode_name in tuning.MODES_READING[name]:
        MODES[mode_name](scene).tune(new)  # accepted at the boundary: the mode never raises


@pytest.mark.parametrize(
    ("params", "error", "match"),
    [
        ({"integral_k_tau_N": 0.0}, OutOfRange, "integral_k_tau_N"),  # the cue gain must be > 0
        ({"integral_k_S_m3": 0.02, "integral_eps_m3": 0.002}, OutOfRange, "h_S_max"),  # k_S/ε above h_S,max
        ({"theta0_rad": 0.5, "theta_max_rad": 0.4}, OutOfRange, "theta0_rad"),
        ({"guidance_pose": "command"}, OutOfRange, "commanded, measured"),
        ({"guidance_pose": True}, OutOfRange, "guidance_pose"),
        ({"integral_K_roll_rad_per_s_per_m": "5"}, BadMessage, "number"),
        ({"integral_K_lambda_per_s": math.nan}, BadMessage, "finite"),
    ],
)
def test_validate_refuses(params: dict[str, Any], error: type[Exception], match: str) -> None:
    d = tuning.defaults()
    with pytest.raises(error, match=match):
        tuning.validate(d, params)
    assert d == tuning.defaults()


def test_validate_returns_floats_and_keeps_the_rest() -> None:
    d = tuning.defaults()
    new = tuning.validate(d, {"rho_p_N": 3, "guidance_pose": "measured"})
    assert new["rho_p_N"] == 3.0 and isinstance(new["rho_p_N"], float)
    assert new["guidance_pose"] == "measured"
    assert {k: v for k, v in new.items() if k not in ("rho_p_N", "guidance_pose")} == {
        k: v for k, v in d.items() if k not in ("rho_p_N", "guidance_pose")
    }


def test_an_integer_tunable_takes_whole_values_only() -> None:
    d = tuning.defaults()
    assert d["learned_T"] == 200 and isinstance(d["learned_T"], int)
    new = tuning.validate(d, {"learned_T": 50.0})
    assert new["learned_T"] == 50 and isinstance(new["learned_T"], int)
    with pytest.raises(OutOfRange, match="whole number"):
        tuning.validate(d, {"learned_T": 50.5})
    assert tuning.TUNABLES["learned_T"].integer and not tuning.TUNABLES["learned_h_m2"].integer
    assert {r["name"]: r for r in tuning.table()}["learned_T"]["integer"] is True


def test_table_is_the_wire_format() -> None:
    rows = tuning.table()
    assert [r["name"] for r in rows] == list(tuning.TUNABLES)
    for r in rows:
        t = tuning.TUNABLES[r["name"]]
        keys = {"name", "kind", "default", "unit", "doc", "sets", "modes"}
        keys |= {"min", "max"} if t.kind == "number" else {"choices"} if t.kind == "choice" else set()
        keys |= {"integer"} if t.integer else set()
        assert set(r) == keys, r["name"]
        assert r["kind"] in ("number", "bool", "choice")
        assert r["sets"] == t.target and r["modes"] == list(tuning.MODES_READING[t.name])
    by_name = {r["name"]: r for r in rows}
    assert by_name["guidance_pose"]["choices"] == ["commanded", "measured"]
    assert by_name["guidance_pose"]["sets"] == "server.modes.guided.GuidedModeParams.pose"
    assert by_name["d0_m"]["sets"] == "control.guidance.GuidanceParams.d0_m"
    assert (by_name["d0_m"]["min"], by_name["d0_m"]["max"]) == (1e-4, 0.1)


def test_docs_protocol_lists_the_tunables() -> None:
    text = (DOCS / "protocol.md").read_text(encoding="utf-8")
    assert tuning.markdown() in text, "docs/protocol.md: paste the output of `python -m server.tuning`"


def test_page_widgets_stay_inside_the_ranges() -> None:
    labels = [t.page.label for t in tuning.TUNABLES.values() if t.page is not None]
    assert len(labels) == len(set(labels))
    for t in tuning.TUNABLES.values():
        if t.page is None or t.kind != "number":
            continue
        lo, hi = t.page_range
        assert 0.0 < t.page.step <= hi - lo, t.name
        assert t.lo <= lo / t.page.scale * (1 + 1e-12) and hi / t.page.scale <= t.hi * (1 + 1e-12), t.name
