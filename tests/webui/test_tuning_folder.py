"""The page's tuning folder is derived from the tunables' declarations and looks as it did.

``webui.tuning_folder.build_tuning_folder`` runs against a recording stand-in for viser's GUI API
(no server, no browser): the widgets, their labels, ranges, steps and order are the ones the page
showed before the declarations moved onto the parameter dataclasses, and a slider sends SI values
(``webui.panel`` sends each as a ``server.protocol.Tune``).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from server import tuning as tuning_mod
from webui.tuning_folder import build_tuning_folder

DEG = 180.0 / math.pi

# (name, label, page min, page max, step, page units per SI unit): the page before this change,
# plus modes learned's and coaching's.
SLIDERS = [
    ("rho_p_N", "ρ_p peak force (N)", 0.0, 20.0, 0.1, 1.0),
    ("rho_theta_Nm", "ρ_θ peak torque (N·m)", 0.0, 2.0, 0.01, 1.0),
    ("d0_m", "d0 (mm)", 0.1, 50.0, 0.1, 1e3),
    ("dmax_m", "d_max (mm)", 5.0, 300.0, 1.0, 1e3),
    ("theta0_rad", "θ0 (deg)", 0.1, 45.0, 0.1, DEG),
    ("theta_max_rad", "θ_max (deg)", 1.0, 180.0, 1.0, DEG),
    ("mu_m_per_rad", "μ (m/rad)", 0.0, 0.5, 0.005, 1.0),
    ("nu_c", "ν_c constraint gain", 0.001, 0.5, 0.001, 1.0),
    ("nu_v", "ν_v vibration gain (1/N)", 0.001, 1.0, 0.001, 1.0),
    ("B_lin_Ns_per_m", "B linear (N·s/m)", 0.0, 100.0, 0.5, 1.0),
    ("B_rot_Nms_per_rad", "B angular (N·m·s/rad)", 0.0, 2.0, 0.01, 1.0),
    ("k_sf_per_s", "k SF gain (1/s)", 0.0, 10.0, 0.1, 1.0),
    # mode learned (seed 003)
    ("learned_K_p0_N_per_m", "Learned K_p0 (N/m)", 0.0, 2000.0, 10.0, 1.0),
    ("learned_alpha_p_per_m2", "Learned α_p (1/m²)", 100.0, 5e4, 100.0, 1.0),
    ("learned_K_phi0_Nm_per_rad", "Learned K_φ0 (N·m/rad)", 0.0, 20.0, 0.1, 1.0),
    ("learned_alpha_phi_per_rad2", "Learned α_φ (1/rad²)", 1.0, 2000.0, 1.0, 1.0),
    ("learned_h_m2", "Learned h (cm²)", 1.0, 1000.0, 1.0, 1e4),
    ("learned_T", "Learned T (steps)", 20.0, 2000.0, 10.0, 1.0),
    ("learned_I0", "Learned I_0 (nats)", 0.0, 1000.0, 1.0, 1.0),
    # mode coaching (seed 004)
    ("coaching_k_x_N_per_m", "Coaching k_x (N/m)", 0.0, 2000.0, 10.0, 1.0),
    ("coaching_k_o_Nm", "Coaching k_o (mN·m)", 0.1, 10.0, 0.1, 1e3),
    ("coaching_eps_m2", "Coaching ε (mm²)", 0.01, 10.0, 0.01, 1e6),
    ("coaching_rho_min", "Coaching ρ_min", 0.0, 1.0, 0.01, 1.0),
    ("coaching_v0_m_per_s", "Coaching v₀ (cm/s)", 0.0, 50.0, 0.5, 100.0),
    ("coaching_zeta", "Coaching ζ", 0.0, 1.0, 0.05, 1.0),
    ("coaching_zeta_min", "Coaching ζ_min", 0.01, 1.0, 0.05, 1.0),
    ("coaching_zeta_max", "Coaching ζ_max", 0.01, 1.0, 0.05, 1.0),
    ("coaching_d_m", "Coaching d (cm)", 0.1, 10.0, 0.1, 100.0),
    ("coaching_nu_min", "Coaching ν_min", 0.01, 1.0, 0.05, 1.0),
    ("coaching_nu_max", "Coaching ν_max", 1.0, 100.0, 0.5, 1.0),
]
DROPDOWNS = [
    ("guidance_variant", "Guidance eq. 13-14", ("paper", "continuous")),
    ("guidance_pose", "Guidance at pose", ("commanded", "measured")),
    ("vibration_mode", "Vibration", ("uniform", "directional")),
    ("learned_aggregate", "Learned aggregation", ("threshold", "always")),
    ("learned_phase", "Learned phase", ("time", "projection")),
    ("learned_context", "Learned context", ("true", "perceived")),
    ("coaching_frame", "Coaching frame", ("frenet", "projector")),
]
CHECKBOXES = [
    ("guidance_fade", "Fade near a candidate (eq. 18)"),
    ("assist_constraints", "Constraint cue"),
    ("assist_guidance", "Guidance"),
    ("assist_mode_cue", "Mode's own cue"),
]


class _Handle:
    def __init__(self, kind: str, label: str, value: Any, **kw: Any) -> None:
        self.kind, self.label, self.value, self.kw = kind, label, value, kw
        self.callbacks: list[Any] = []

    def on_update(self, cb: Any) -> None:
        self.callbacks.append(cb)

    def user_sets(self, value: Any) -> None:
        self.value = value
        for cb in self.callbacks:
            cb(SimpleNamespace(client=object()))


class _Gui:
    def __init__(self) -> None:
        self.widgets: list[_Handle] = []

    def add_slider(self, label: str, *, min: float, max: float, step: float, initial_value: float) -> _Handle:
        h = _Handle("slider", label, initial_value, min=min, max=max, step=step)
        self.widgets.append(h)
        return h

    def add_dropdown(self, label: str, options: Any, *, initial_value: str) -> _Handle:
        h = _Handle("dropdown", label, initial_value, options=tuple(options))
        self.widgets.append(h)
        return h

    def add_checkbox(self, label: str, initial_value: bool) -> _Handle:
        h = _Handle("checkbox", label, initial_value)
        self.widgets.append(h)
        return h


def _build(tuning: dict[str, Any]) -> tuple[_Gui, dict[str, Any], list[dict[str, Any]]]:
    """The folder built on a recording GUI: (the GUI, name -> widget, the params sent)."""
    sent: list[dict[str, Any]] = []
    gui = _Gui()
    widgets = build_tuning_folder(gui, tuning, sent.append)  # type: ignore[arg-type]
    return gui, widgets, sent


def test_the_tuning_folder_looks_as_before() -> None:
    d = tuning_mod.defaults()
    gui, widgets, _ = _build(d)
    got = [(w.kind, w.label) for w in gui.widgets]
    want = (
        [("slider", s[1]) for s in SLIDERS]
        + [("dropdown", x[1]) for x in DROPDOWNS]
        + [("checkbox", c[1]) for c in CHECKBOXES]
    )
    assert got == want
    for w, (name, _label, lo, hi, step, k) in zip(gui.widgets, SLIDERS, strict=False):
        assert (w.kw["min"], w.kw["max"], w.kw["step"]) == (lo, hi, step), name
        assert math.isclose(w.value, min(max(float(d[name]) * k, lo), hi), rel_tol=1e-12), name
        assert widgets[name] is w
    for w, (name, _label, options) in zip(gui.widgets[len(SLIDERS) :], DROPDOWNS, strict=False):
        assert w.kw["options"] == options and w.value == d[name], name
    assert gui.widgets[-1].value is True


def test_widgets_send_si_values_inside_the_range() -> None:
    _, h, sent = _build({**tuning_mod.defaults(), "d0_m": 0.01})
    assert math.isclose(h["d0_m"].value, 10.0)  # shown in mm
    h["d0_m"].user_sets(7.5)
    h["theta_max_rad"].user_sets(180.0)  # degrees: exactly π, never above the range
    h["guidance_pose"].user_sets("measured")
    h["guidance_fade"].user_sets(False)
    assert math.isclose(sent[0]["d0_m"], 0.0075, rel_tol=1e-12)
    assert sent[1]["theta_max_rad"] <= math.pi and math.isclose(sent[1]["theta_max_rad"], math.pi)
    assert sent[2:] == [{"guidance_pose": "measured"}, {"guidance_fade": False}]
    for params in sent:
        tuning_mod.validate(tuning_mod.defaults(), params)  # every value the page sends is accepted
