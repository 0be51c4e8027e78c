"""The "Tuning" folder of each tab: one widget per live tunable, derived from its declaration.

Owns the folder's widgets and how they send. The folder is derived from the tunables'
declarations (``server.tuning.TUNABLES``): each tunable with a page widget
(``control.params.PageWidget``) gets a slider (numbers; range, step and display scale from the
widget: degrees and millimetres are easier to read), a dropdown (choices) or a checkbox
(booleans), in declaration order within each group, the groups in ``TUNE_GUI`` order. Widgets
start at the session's tuning; a change by the operator is sent in SI units (a slider's value
divided by its scale, kept inside the accepted range against the scale's rounding), one
``{name: value}`` at a time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import viser

if TYPE_CHECKING:
    from control.params import TuneValue

__all__ = ["TUNE_GUI", "build_tuning_folder", "show_tuning"]

TUNE_GUI: tuple[str, ...] = ("number", "choice", "bool")  # the order of the groups


def build_tuning_folder(
    gui: viser.GuiApi, tuning: Mapping[str, TuneValue], on_change: Callable[[dict[str, Any]], object]
) -> dict[str, Any]:
    """Add the widgets to ``gui`` (inside whatever folder it is adding to), starting at
    ``tuning`` (name -> SI value; a missing name starts at its default); a change by the operator
    calls ``on_change({name: SI value})``. Returns name -> widget handle."""
    from server.tuning import TUNABLES

    shown = sorted((t for t in TUNABLES.values() if t.page is not None), key=lambda t: TUNE_GUI.index(t.kind))
    widgets: dict[str, Any] = {}
    for t in shown:
        assert t.page is not None
        initial = _page_value(t, tuning)
        if t.kind == "number":
            lo, hi = t.page_range
            widgets[t.name] = gui.add_slider(t.page.label, min=lo, max=hi, step=t.page.step, initial_value=initial)
        elif t.kind == "choice":
            widgets[t.name] = gui.add_dropdown(t.page.label, t.choices, initial_value=initial)
        else:
            widgets[t.name] = gui.add_checkbox(t.page.label, initial)

    for t in shown:
        assert t.page is not None
        scale = t.page.scale if t.kind == "number" else None

        def changed(
            event: Any,
            name: str = t.name,
            handle: Any = widgets[t.name],
            scale: float | None = scale,
            lo: float = t.lo,
            hi: float = t.hi,
        ) -> None:
            if event.client is None:
                return
            value: Any = handle.value
            if scale is not None:  # page units -> SI, kept inside the range against the scale's rounding
                value = min(max(float(value) / scale, lo), hi)
            on_change({name: value})

        widgets[t.name].on_update(changed)
    return widgets


def _page_value(t: Any, tuning: Mapping[str, TuneValue]) -> Any:
    """The widget value of tunable ``t`` in ``tuning`` (a slider's in page units, inside its range)."""
    value = tuning.get(t.name, t.default)
    if t.kind == "number":
        lo, hi = t.page_range
        return min(max(float(value) * t.page.scale, lo), hi)
    return str(value) if t.kind == "choice" else bool(value)


def show_tuning(widgets: Mapping[str, Any], tuning: Mapping[str, TuneValue]) -> None:
    """Set the folder's widgets to ``tuning`` (another session's, after a switch); nothing is sent."""
    from server.tuning import TUNABLES

    for name, handle in widgets.items():
        value = _page_value(TUNABLES[name], tuning)
        if handle.value != value:
            handle.value = value
