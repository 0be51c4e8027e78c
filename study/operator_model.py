"""A human-like virtual operator for the user studies of seed 001 §4, driven only through the API.

The operator acts like a person at the page: it moves its *hand* (the gizmo; ``hand_pose``),
presses the clutch and the gripper buttons, and looks at what the page shows (``state``: the
gripper pose ``slave``, the object poses ``objects``, the trial status). It never reads the
guidance wrench: in mode ``guided`` (SH) it feels the guidance only through its compliant hand,
as the subjects of seed 001 did (the visual interface did not show the guidance, §4.3.1.3).

Notation (world frame W, SI units; quaternions wxyz as in ``docs/conventions.md``):

- ``h`` hand position (3,), ``R_h`` hand orientation; ``p_m, R_m`` master handle; ``p_s, R_s``
  gripper TCP (frame S: ``x_S`` closing direction, ``z_S`` approach axis).
- ``T_c`` control period (the operator's update period), ``c`` compliance per period.
- ``v̂`` viewing direction of the overview camera (from the camera to the point looked at),
  ``l̂₁, l̂₂`` two unit vectors perpendicular to it.

Model, one mechanism per paragraph (parameters in :class:`OperatorParams`):

1. **Minimum-jerk sub-movements** (Flash & Hogan 1985). Every hand motion is a straight
   sub-movement ``h(t) = h₀ + s(t/T) Δh``, ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` (:func:`min_jerk`), with
   the rotation ``R_h(t) = exp(s(t/T) ω) R_h0`` (world-frame increment ``ω``). Its duration
   follows Fitts' law (Shannon form, MacKenzie 1992)
   ``T = a + b log₂(D/W + 1)`` (:func:`fitts_duration`) for the distance ``D`` and target width
   ``W``, and the larger of the translation and rotation times is used. The operator plans in
   *relative* terms, as a person with a screen does: it sees the error between the gripper and
   where the gripper should be, and moves its hand by that error (master and slave are coupled
   at scale 1, so this is right after any clutch re-indexing).
2. **Monoscopic depth perception**. At the first look at an object the operator misperceives
   its pose by ``δ₀ = (b + n_v) v̂ + n₁ l̂₁ + n₂ l̂₂`` and its yaw by ``ψ₀``: a subject-specific
   depth bias ``b`` and trial noise ``n_v`` along the camera's viewing direction (a few cm: a
   flat screen gives poor absolute depth), smaller lateral noise ``n₁, n₂`` and a yaw error.
   The overview camera ("overview" in the scene's MJCF) gives ``v̂``.
3. **Visual feedback correction** (Meyer et al. 1988, stochastic optimised sub-movements).
   After each sub-movement the operator waits a reaction time (about 250 ms), looks, and sees
   the remaining error ``e`` to the nearest grasp that looks right (see 5) as
   ``e + ρᵏ δ₀ + ε``: the first misperception fades by ``ρ`` per look (relative depth near the
   object is easier to judge than absolute depth) and ``ε`` is fresh perception noise whose
   standard deviation grows with the gripper–object separation (Weber's law). It then moves by
   ``g e_perceived`` (``g`` < 1: sub-movements undershoot), each correction ``k`` lasting
   ``κᵏ`` times its Fitts time (slower and, as the error shrinks, smaller), until the gripper
   *looks* aligned (perceived error within the subject's tolerance) or ``max_corrections``.
4. **Compliant hand** (equilibrium-point control, Feldman 1986; the hand "gives way"). Each
   control period the operator feels the handle's displacement from its hand,
   ``e_m = p_m − h`` (through the coupling spring the page simulates), removes the part its
   internal model expects from its own motion — the device's viscous lag ``−τ_lag ḣ``, which a
   subject learns in the practice minutes (Shadmehr & Mussa-Ivaldi 1994) — and yields to the
   rest with a gain and a small perception dead band::

        y ← y + k c · dz(e_m + τ_lag ḣ, δ_dead),    h_sent = h_planned + y,

   (``dz`` the soft dead zone ``e·max(0, 1 − δ/‖e‖)``), the same for rotations with
   ``log(R_m R_hᵀ)``. A steady pull of the handle (guidance ``τ_g`` in SH, constraint cues
   ``τ_c`` in every mode) thus drags the hand along with time constant ``T_c / c``: this is how
   guidance helps a real person. The yield is folded into the plan at the start of the next
   sub-movement (the operator accepts where it was pulled); the correction then aims at the
   nearest grasp that looks right from *there*, so a pull toward another valid grasp (the
   cube's other face pair, another spot along a long box) is not fought. When the pull is seen
   to drag the gripper *away* from every good grasp (it yielded more than its tolerance and
   the error is still above it), the operator stiffens its arm: ``k ← k · stiffen_factor`` for
   the rest of that grasp attempt (co-contraction, Franklin et al. 2003); ``k = 1`` otherwise.
5. **Grasp choice** (T and SH alike). Top-down, closing across a box part of the object that
   fits between the fingers, at the part's thin horizontal axis (so the cube's yaw counts
   modulo 90°, as in ``study.scripted.grasp_orientation``), the TCP at the perceived centre of
   the part (or, for long parts, anywhere along it, preferring the point nearest the object's
   centre of mass; near the corner of an L the other plate blocks the fingers). L-shaped
   objects are grasped across one plate; the operator picks the plate that needs the least
   wrist rotation, weighted by the distance from the object's centre of mass (a person grasps
   the heavy L near its heavy plate). Geometry comes from the scene's geoms (what a person sees).
6. **Clutching**. Before a transport reach the operator re-indexes its hand (clutch on, move
   the hand toward the middle of the master workspace, clutch off) when the planned hand
   target would come within ``workspace_margin_m`` of the master's workspace walls, and
   otherwise with probability ``clutch_prob_per_reach`` (a habit).
7. **Grasp, failure and transport**. Close, wait, check that the fingers did not close on
   nothing, lift a few cm — firmly: holding an object the operator stiffens its arm (compliance
   × ``stiffen_factor`` until the release), and lifts again if the gripper itself was held
   down — and look: if the object did not rise with the gripper the grasp failed: open, back
   off, look again and retry (counted). Otherwise lift to the carry height, move above the bin
   (aiming with some scatter) and release from about 0.24 m.
8. **Mode SF** (``fixed``, seed 001 §4.3.1.2): the autonomous controller keeps ``z_S`` on the
   object's centre and the server maps the hand's motion onto the four null-space directions
   (eq. 24; a sideways hand motion orbits the gripper about the object). The operator selects
   the object (``select_object``), reaches above it, corrects sideways *above* the object
   until the gripper looks upright (tilt within tolerance), descends along the approach axis,
   and near the object corrects along the axis and about it, and sideways only gently
   (``sf_lateral_gain``); it does not try to correct the tilt itself.

Per-subject values are drawn by :func:`draw_subject` from the distributions documented in
:data:`SUBJECT_DISTRIBUTIONS` (so 15 virtual subjects differ); everything random in one trial
comes from one seeded ``numpy`` generator, so a lockstep trial is reproducible from its seeds.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control.min_jerk import min_jerk, min_jerk_rate
from control.rotations import exp_so3, log_so3, matrix_to_quat, quat_to_matrix
from server.client import ConsoleConnection
from study.errors import RegionsMissing

FloatArray = NDArray[np.float64]

__all__ = [
    "GripperGeometry",
    "GraspOption",
    "OperatorParams",
    "OperatorReport",
    "PARAM_DOCS",
    "SceneView",
    "SUBJECT_DISTRIBUTIONS",
    "TrialOver",
    "TrialTimeout",
    "VirtualOperator",
    "draw_subject",
    "fitts_duration",
    "grasp_options",
    "parameter_table",
    "subjects",
]

Z = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------------------
# Fitts' law (the minimum-jerk profile is control.min_jerk)
# ----------------------------------------------------------------------------------------


def fitts_duration(distance: float, width: float, a_s: float, b_s_per_bit: float) -> float:
    """Movement time ``T = a + b log₂(D/W + 1)`` (Fitts' law, Shannon form), s.

    ``distance`` D and ``width`` W in the same unit (m or rad), ``W > 0``.
    """
    if width <= 0.0:
        raise ValueError(f"fitts_duration: width must be > 0, got {width!r}")
    return a_s + b_s_per_bit * math.log2(max(distance, 0.0) / width + 1.0)


# ----------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OperatorParams:
    """Every parameter of the virtual operator (units in the names; defaults = a median subject).

    Timing
        ``control_period_s``: operator update period T_c (the hand pose is sent every period).
        ``reaction_time_s``, ``reaction_time_sd_s``: visual reaction time before each look, and
        its trial-to-trial SD (about 200–300 ms for a choice reaction).
        ``fitts_a_s``, ``fitts_b_s_per_bit``: Fitts' law intercept and slope of the hand moves
        (slower than direct pointing: telemanipulation through a remote view).
        ``transport_width_m``: effective target width W of the large reaches (hover, bin).
        ``rot_width_rad``: effective angular target width of rotations.
        ``correction_slowdown``: κ, duration factor per successive correction (> 1: slower).
        ``min_move_s``: shortest sub-movement.
    Perception (seed 001 §4.1: a monoscopic screen two metres from the robot)
        ``depth_bias_m``: b, the subject's systematic error along the viewing direction
        (+ = perceives objects farther away).
        ``depth_noise_m``: SD of n_v, the per-attempt depth error along v̂.
        ``lateral_noise_m``: SD of n₁, n₂ (perpendicular to v̂).
        ``yaw_noise_rad``: SD of the per-attempt yaw misperception ψ₀.
        ``bias_decay``: ρ, fraction of the first misperception left at each later look.
        ``look_noise_view_m``, ``look_noise_lateral_m``: SD of the fresh perception noise of a
        look, along and across v̂, at zero separation.
        ``weber_view``, ``weber_lateral``: growth of those SDs per metre of gripper–target
        separation (Weber fractions).
        ``look_noise_yaw_rad``: SD of the fresh yaw noise of a look.
    Corrections and acceptance
        ``correction_gain``: g, fraction of the perceived error a correction covers.
        ``align_tol_m``, ``align_yaw_tol_rad``, ``align_tilt_tol_rad``: "looks aligned" limits
        on the perceived position error, yaw error and tilt of the approach axis.
        ``hover_tol_factor``: the tolerance above the object is this many times looser.
        ``max_corrections``, ``max_hover_corrections``: sub-movement limits before closing.
        ``hover_m``: height of the pre-grasp pose above the grasp.
    Compliant hand
        ``compliance``: c, fraction of the unexpected handle displacement the hand yields to
        per control period (time constant T_c / c).
        ``rot_compliance``: the same for rotations.
        ``lag_model_s``, ``rot_lag_model_s``: τ_lag, the subject's internal model of the
        device's viscous lag (the handle trails a moving hand by about
        ``(B + D_hand + D_dev) / K_hand`` = (20 + 15 + 2) / 300 ≈ 0.12 s; rotation
        (0.2 + 0.3 + 0.02) / 10 ≈ 0.05 s with the default master and mode parameters).
        ``yield_deadband_m``, ``yield_deadband_rad``: displacement felt as "no force"
        (0.5 N on the 300 N/m coupling spring ≈ 1.7 mm).
        ``max_yield_m``: cap on the accumulated yield between two sub-movements.
        ``stiffen_factor``: compliance multiplier each time the felt pull is seen to fight the
        operator's own correction (co-contraction; reset at every grasp attempt).
    Mode SF
        ``sf_lateral_gain``: near the object only this fraction of a sideways error is
        corrected (a sideways hand motion orbits the gripper about the object, eq. 24).
    Clutching
        ``clutch_prob_per_reach``: probability of a habitual re-index before a transport reach.
        ``clutch_reindex_m``: how far the hand is moved back while clutched.
        ``workspace_margin_m``: distance to the master's workspace wall that triggers one.
    Grasp and transport
        ``grip_wait_s``: wait after "close" before lifting.
        ``lift_check_m``: first lift, after which the operator looks whether the object rose.
        ``back_off_m``: retreat after a failed grasp.
        ``carry_height_m``: TCP height of the transport.
        ``drop_height_m``: TCP height of the release above the bin (seed: about 0.24 m).
        ``bin_aim_sd_m``: scatter of the aim point in the bin.
        ``release_wait_s``: wait after "open" over the bin.
    """

    control_period_s: float = 0.01
    reaction_time_s: float = 0.25
    reaction_time_sd_s: float = 0.03
    fitts_a_s: float = 0.45
    fitts_b_s_per_bit: float = 0.28
    transport_width_m: float = 0.04
    rot_width_rad: float = 0.15
    correction_slowdown: float = 1.2
    min_move_s: float = 0.3
    depth_bias_m: float = 0.0
    depth_noise_m: float = 0.02
    lateral_noise_m: float = 0.006
    yaw_noise_rad: float = math.radians(4.0)
    bias_decay: float = 0.45
    look_noise_view_m: float = 0.003
    look_noise_lateral_m: float = 0.001
    weber_view: float = 0.15
    weber_lateral: float = 0.04
    look_noise_yaw_rad: float = math.radians(1.5)
    correction_gain: float = 0.9
    align_tol_m: float = 0.006
    align_yaw_tol_rad: float = math.radians(5.0)
    align_tilt_tol_rad: float = math.radians(12.0)
    hover_tol_factor: float = 2.5
    max_corrections: int = 6
    max_hover_corrections: int = 2
    hover_m: float = 0.08
    compliance: float = 0.03
    rot_compliance: float = 0.03
    lag_model_s: float = 0.12
    rot_lag_model_s: float = 0.05
    yield_deadband_m: float = 0.0017
    yield_deadband_rad: float = 0.01
    max_yield_m: float = 0.25
    stiffen_factor: float = 0.3
    sf_lateral_gain: float = 0.5
    clutch_prob_per_reach: float = 0.1
    clutch_reindex_m: float = 0.08
    workspace_margin_m: float = 0.05
    grip_wait_s: float = 0.6
    lift_check_m: float = 0.05
    back_off_m: float = 0.06
    carry_height_m: float = 0.24
    drop_height_m: float = 0.24
    bin_aim_sd_m: float = 0.02
    release_wait_s: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, int) and not isinstance(v, bool):
                if v < 0:
                    raise ValueError(f"OperatorParams.{f.name} must be >= 0, got {v!r}")
                continue
            if not (isinstance(v, float) and math.isfinite(v)):
                raise ValueError(f"OperatorParams.{f.name} must be a finite float, got {v!r}")
            if f.name != "depth_bias_m" and v < 0.0:
                raise ValueError(f"OperatorParams.{f.name} must be >= 0, got {v!r}")
        positive = ("control_period_s", "transport_width_m", "rot_width_rad", "align_tol_m", "align_yaw_tol_rad")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"OperatorParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in (
            "compliance",
            "rot_compliance",
            "bias_decay",
            "clutch_prob_per_reach",
            "stiffen_factor",
            "sf_lateral_gain",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"OperatorParams.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 < self.correction_gain <= 1.5:
            raise ValueError(f"OperatorParams.correction_gain must be in (0, 1.5], got {self.correction_gain!r}")
        if self.correction_slowdown < 1.0:
            raise ValueError(f"OperatorParams.correction_slowdown must be >= 1, got {self.correction_slowdown!r}")


@dataclass(frozen=True)
class Dist:
    """A documented distribution of one subject parameter.

    ``kind``: ``"normal"`` (``a`` mean, ``b`` SD), ``"uniform"`` (``a`` low, ``b`` high) or
    ``"loguniform"`` (``a`` low, ``b`` high, both > 0); draws are clipped to ``[lo, hi]``.
    """

    kind: str
    a: float
    b: float
    lo: float = -math.inf
    hi: float = math.inf
    why: str = ""

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "normal":
            x = float(rng.normal(self.a, self.b))
        elif self.kind == "uniform":
            x = float(rng.uniform(self.a, self.b))
        elif self.kind == "loguniform":
            x = float(math.exp(rng.uniform(math.log(self.a), math.log(self.b))))
        else:  # pragma: no cover - validated by the table below
            raise ValueError(f"unknown distribution kind {self.kind!r}; kinds: normal, uniform, loguniform")
        return min(max(x, self.lo), self.hi)

    def describe(self) -> str:
        if self.kind == "normal":
            s = f"N({self.a:g}, {self.b:g}²)"
        elif self.kind == "uniform":
            s = f"U({self.a:g}, {self.b:g})"
        else:
            s = f"logU({self.a:g}, {self.b:g})"
        if math.isfinite(self.lo) or math.isfinite(self.hi):
            s += f" clipped to [{self.lo:g}, {self.hi:g}]"
        return s


_D = math.radians
#: Per-subject distributions (fields not listed keep the :class:`OperatorParams` default).
SUBJECT_DISTRIBUTIONS: dict[str, Dist] = {
    "reaction_time_s": Dist("normal", 0.25, 0.025, 0.18, 0.33, "visual choice reaction time"),
    "fitts_a_s": Dist("uniform", 0.35, 0.6, why="Fitts intercept, telemanipulation through a screen"),
    "fitts_b_s_per_bit": Dist("uniform", 0.2, 0.35, why="Fitts slope"),
    "correction_slowdown": Dist("uniform", 1.1, 1.35, why="each correction slower"),
    "depth_bias_m": Dist("normal", 0.0, 0.012, -0.03, 0.03, "systematic depth error of a monoscopic view"),
    "depth_noise_m": Dist("uniform", 0.012, 0.03, why="per-attempt depth error along the view"),
    "lateral_noise_m": Dist("uniform", 0.003, 0.008, why="per-attempt lateral error"),
    "yaw_noise_rad": Dist("uniform", _D(2.0), _D(6.0), why="per-attempt yaw error"),
    "bias_decay": Dist("uniform", 0.3, 0.6, why="misperception left per look"),
    "look_noise_view_m": Dist("uniform", 0.002, 0.005, why="fresh depth noise of a look"),
    "weber_view": Dist("uniform", 0.1, 0.2, why="depth noise growth with separation"),
    "correction_gain": Dist("normal", 0.9, 0.05, 0.75, 1.0, "sub-movements undershoot"),
    "align_tol_m": Dist("uniform", 0.004, 0.009, why="carefulness: position"),
    "align_yaw_tol_rad": Dist("uniform", _D(3.0), _D(7.0), why="carefulness: yaw"),
    "compliance": Dist("loguniform", 0.015, 0.06, why="hand compliance per 10 ms (τ 0.17–0.67 s)"),
    "rot_compliance": Dist("loguniform", 0.015, 0.06, why="wrist compliance per 10 ms"),
    "lag_model_s": Dist("normal", 0.12, 0.012, 0.08, 0.16, "learned viscous lag of the device"),
    "clutch_prob_per_reach": Dist("uniform", 0.0, 0.25, why="clutching habit"),
    "clutch_reindex_m": Dist("uniform", 0.05, 0.12, why="re-index distance"),
    "hover_m": Dist("uniform", 0.06, 0.1, why="pre-grasp height"),
    "carry_height_m": Dist("uniform", 0.22, 0.27, why="transport height"),
    "grip_wait_s": Dist("uniform", 0.45, 0.8, why="wait for the fingers"),
}


def draw_subject(rng: np.random.Generator, base: OperatorParams | None = None) -> OperatorParams:
    """One virtual subject: ``base`` with the fields of :data:`SUBJECT_DISTRIBUTIONS` drawn from ``rng``.

    Fields are drawn in sorted name order, so a seed gives the same subject whatever the
    dictionary order.
    """
    base = base or OperatorParams()
    values: dict[str, Any] = {name: SUBJECT_DISTRIBUTIONS[name].draw(rng) for name in sorted(SUBJECT_DISTRIBUTIONS)}
    return replace(base, **values)


def subjects(n: int, seed: int) -> list[OperatorParams]:
    """``n`` virtual subjects; subject ``i`` is drawn from ``default_rng([seed, 1, i])``.

    Subject ``i`` is the same in every experiment run with the same ``seed`` (seed 001 §4.4.2:
    the same fifteen subjects took part in both experiments).
    """
    if n < 1:
        raise ValueError(f"subjects: n must be >= 1, got {n!r}")
    return [draw_subject(np.random.default_rng([seed, 1, i])) for i in range(n)]


#: One line per :class:`OperatorParams` field: (model item of the module docstring, meaning).
PARAM_DOCS: dict[str, tuple[str, str]] = {
    "control_period_s": ("1", "operator update period T_c (a hand pose is sent every period)"),
    "reaction_time_s": ("3", "visual reaction time before each look"),
    "reaction_time_sd_s": ("3", "trial-to-trial SD of the reaction time"),
    "fitts_a_s": ("1", "Fitts' law intercept a of every sub-movement"),
    "fitts_b_s_per_bit": ("1", "Fitts' law slope b"),
    "transport_width_m": ("1", "effective target width W of the large reaches (to the hover pose, to the bin)"),
    "rot_width_rad": ("1", "effective angular target width of rotations"),
    "correction_slowdown": ("3", "κ: correction k lasts κᵏ times its Fitts time"),
    "min_move_s": ("1", "shortest sub-movement"),
    "depth_bias_m": ("2", "b: subject's systematic error along the camera's viewing direction (+ = farther)"),
    "depth_noise_m": ("2", "SD of the per-attempt depth error n_v along the viewing direction"),
    "lateral_noise_m": ("2", "SD of the per-attempt errors n₁, n₂ across the viewing direction"),
    "yaw_noise_rad": ("2", "SD of the per-attempt yaw misperception ψ₀"),
    "bias_decay": ("3", "ρ: fraction of the first misperception left at each later look"),
    "look_noise_view_m": ("3", "SD of a look's fresh depth noise at zero gripper–target separation"),
    "look_noise_lateral_m": ("3", "SD of a look's fresh lateral noise at zero separation"),
    "weber_view": ("3", "growth of the depth-noise SD per metre of separation (Weber fraction)"),
    "weber_lateral": ("3", "growth of the lateral-noise SD per metre of separation"),
    "look_noise_yaw_rad": ("3", "SD of a look's fresh yaw noise"),
    "correction_gain": ("3", "g: fraction of the perceived error one correction covers (undershoot)"),
    "align_tol_m": ("3", "'looks aligned' limit on the perceived position error"),
    "align_yaw_tol_rad": ("3", "'looks aligned' limit on the perceived yaw error"),
    "align_tilt_tol_rad": ("3", "'looks aligned' limit on the tilt of the approach axis from vertical"),
    "hover_tol_factor": ("3", "the tolerances above the object are this many times looser"),
    "max_corrections": ("3", "corrections at the grasp before closing anyway"),
    "max_hover_corrections": ("3", "corrections above the object before descending anyway"),
    "hover_m": ("7", "height of the pre-grasp pose above the grasp"),
    "compliance": ("4", "c: fraction of the unexpected handle displacement the hand yields to per period"),
    "rot_compliance": ("4", "the same for rotations"),
    "lag_model_s": ("4", "τ_lag: internal model of the handle's viscous lag behind a moving hand (≈ 37/300 s)"),
    "rot_lag_model_s": ("4", "the same for rotations (≈ 0.52/10 s)"),
    "yield_deadband_m": ("4", "handle displacement felt as no force (≈ 0.5 N on the 300 N/m coupling)"),
    "yield_deadband_rad": ("4", "the same for rotations"),
    "max_yield_m": ("4", "cap on the yield accumulated between two sub-movements"),
    "stiffen_factor": ("4", "compliance multiplier when the felt pull fights the operator's own correction"),
    "sf_lateral_gain": ("8", "SF near the object: fraction of a sideways error corrected (sideways = orbit)"),
    "clutch_prob_per_reach": ("6", "probability of a habitual clutch re-index before a transport reach"),
    "clutch_reindex_m": ("6", "how far the hand is moved back while clutched"),
    "workspace_margin_m": ("6", "distance to the master's workspace wall that forces a re-index"),
    "grip_wait_s": ("7", "wait after 'close' before lifting"),
    "lift_check_m": ("7", "first lift, after which the operator looks whether the object rose"),
    "back_off_m": ("7", "retreat after a failed grasp"),
    "carry_height_m": ("7", "TCP height during transport"),
    "drop_height_m": ("7", "TCP height of the release above the bin (seed: about 0.24 m)"),
    "bin_aim_sd_m": ("7", "scatter of the aim point in the bin"),
    "release_wait_s": ("7", "wait after 'open' above the bin"),
}


def parameter_table() -> str:
    """Markdown table of every operator parameter: default, per-subject distribution, meaning."""
    base = OperatorParams()
    lines = [
        "| parameter | model item | default | per-subject distribution | meaning |",
        "|---|---|---|---|---|",
    ]
    for f in fields(OperatorParams):
        item, meaning = PARAM_DOCS[f.name]
        v = getattr(base, f.name)
        default = f"{math.degrees(v):.3g}°" if f.name.endswith("_rad") else f"{v:g}"
        d = SUBJECT_DISTRIBUTIONS.get(f.name)
        dist = "fixed"
        if d is not None:
            dist = d.describe()
            if f.name.endswith("_rad"):
                deg = Dist(d.kind, math.degrees(d.a), math.degrees(d.b), math.degrees(d.lo), math.degrees(d.hi))
                dist = deg.describe() + " (degrees)"
        lines.append(f"| `{f.name}` | {item} | {default} | {dist} | {meaning} |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------
# what the operator sees of the cell
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GripperGeometry:
    """The parallel gripper as a person sees it (``scenes/romans_cell/arm1_gripper.xml``), m.

    ``max_opening_m`` finger gap when open; fingers ``finger_thickness_m`` thick (along x_S)
    and ``2 · finger_half_width_m`` wide (along y_S); fingertips ``tip_below_tcp_m`` beyond the
    TCP along z_S and the palm ``palm_above_tcp_m`` before it.
    """

    max_opening_m: float = 0.10
    finger_thickness_m: float = 0.012
    finger_half_width_m: float = 0.012
    tip_below_tcp_m: float = 0.02
    palm_above_tcp_m: float = 0.05
    clearance_m: float = 0.01  # free space per side the operator wants around the part
    tip_clearance_m: float = 0.004  # fingertips above the table


@dataclass(frozen=True)
class BoxPart:
    """One box geom of an object in its frame O: centre ``pos_O`` (3,), ``R_O`` (3, 3), half sizes (3,)."""

    name: str
    pos_O: tuple[float, float, float]
    R_O: tuple[tuple[float, float, float], ...]
    half_m: tuple[float, float, float]


def _triple(v: Any) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v)
    return (x, y, z)


@functools.lru_cache(maxsize=4)
def _scene_geometry(
    name: str,
) -> tuple[tuple[float, float, float], dict[str, tuple[BoxPart, ...]], dict[str, tuple[float, float, float]]]:
    """(camera "overview" position, box parts per object, centre of mass in O per object) of a scene."""
    import mujoco

    import scenes

    sc = scenes.load(name)
    mj = sc.mj_model
    cam = sc.cameras.get("overview")
    cam_pos = _triple(mj.cam_pos[cam]) if cam is not None else (-0.55, -0.95, 0.95)
    parts: dict[str, tuple[BoxPart, ...]] = {}
    coms: dict[str, tuple[float, float, float]] = {}
    for o in sc.objects:
        ps = []
        for g in o.geom_ids:
            if int(mj.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_BOX):
                continue
            R = quat_to_matrix(np.array(mj.geom_quat[g], dtype=float))
            ps.append(
                BoxPart(
                    name=str(mj.geom(g).name),
                    pos_O=_triple(mj.geom_pos[g]),
                    R_O=tuple(_triple(row) for row in R),
                    half_m=_triple(mj.geom_size[g]),
                )
            )
        parts[o.name] = tuple(ps)
        coms[o.name] = _triple(mj.body_ipos[o.body_id])
    return cam_pos, parts, coms


@dataclass(frozen=True)
class SceneView:
    """What the operator sees of a cell: the overview camera, object shapes, the bin, the device.

    ``parts`` maps an object name to its box parts; ``com_O`` to its centre of mass in O.
    ``bin_center_m`` (3,) and ``bin_half_m`` (its horizontal half sizes, 2,): the bin region;
    ``workspace_center_m`` / ``workspace_half_m`` (3,): the master's workspace box (felt as
    walls); all in W, m, from the session's wire ``regions`` (``hello``, docs/protocol.md).
    """

    camera_pos_m: tuple[float, float, float]
    parts: dict[str, tuple[BoxPart, ...]]
    com_O: dict[str, tuple[float, float, float]]
    bin_center_m: tuple[float, float, float]
    bin_half_m: tuple[float, float]
    workspace_center_m: tuple[float, float, float]
    workspace_half_m: tuple[float, float, float]

    @classmethod
    def from_scene(cls, name: str, regions: Mapping[str, Any] | None) -> SceneView:
        """The camera "overview" and the objects' box geoms of ``scenes.load(name)``, the bin and the
        master workspace of the session's ``regions`` (``ConsoleConnection.regions``).

        Raises:
            RegionsMissing: ``regions`` is None (a console that does not send them).
        """
        if regions is None:
            raise RegionsMissing(
                "the console sent no 'regions' (bin and master workspace) in its hello, docs/protocol.md: "
                "run the study against a console of the same version"
            )
        camera_pos, parts, coms = _scene_geometry(name)
        b, w = regions["bin"], regions["workspace"]
        return cls(
            camera_pos_m=camera_pos,
            parts=parts,
            com_O=coms,
            bin_center_m=_triple(b["center_m"]),
            bin_half_m=(float(b["half_m"][0]), float(b["half_m"][1])),
            workspace_center_m=_triple(w["center_m"]),
            workspace_half_m=_triple(w["half_m"]),
        )

    def view_axes(self, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(v̂, l̂₁, l̂₂): the viewing direction from the camera to ``p`` (3,) and two unit normals.

        ``l̂₁`` is horizontal (screen "left-right"), ``l̂₂ = v̂ × l̂₁`` (screen "up-down").
        """
        v = np.asarray(p, dtype=float) - np.asarray(self.camera_pos_m)
        v = v / np.linalg.norm(v)
        l1 = np.cross(Z, v)
        n1 = float(np.linalg.norm(l1))
        l1 = l1 / n1 if n1 > 1e-9 else np.array([1.0, 0.0, 0.0])
        l2 = np.cross(v, l1)
        return v, l1, l2


@dataclass(frozen=True)
class GraspOption:
    """One top-down grasp of one box part: TCP on ``centre + s·axis``, ``s ∈ [s_min, s_max]``.

    ``centre`` (3,) is at the grasp height (TCP z), ``axis`` (3,) the horizontal direction along
    which the grasp may slide, ``normal`` (3,) the horizontal closing direction (x_S = ±normal),
    ``width_m`` the part's thickness between the fingers, ``s_pref`` the preferred point (nearest
    the object's centre of mass).
    """

    object: str
    part: str
    centre: FloatArray
    axis: FloatArray
    normal: FloatArray
    s_min: float
    s_max: float
    s_pref: float
    width_m: float
    com: FloatArray

    def point(self, s: float) -> FloatArray:
        return np.asarray(self.centre + s * self.axis, dtype=float)

    def nearest_point(self, p: FloatArray) -> FloatArray:
        s = float(np.clip((np.asarray(p) - self.centre) @ self.axis, self.s_min, self.s_max))
        return self.point(s)


def _rect_overlap(
    c1: FloatArray, u1: FloatArray, h1: tuple[float, float], c2: FloatArray, u2: FloatArray, h2: tuple[float, float]
) -> bool:
    """2-D oriented rectangles (centre, unit first axis, half sizes) overlap (separating axes)."""
    axes1 = (u1, np.array([-u1[1], u1[0]]))
    axes2 = (u2, np.array([-u2[1], u2[0]]))
    d = c2 - c1
    for ax in (*axes1, *axes2):
        r1 = h1[0] * abs(axes1[0] @ ax) + h1[1] * abs(axes1[1] @ ax)
        r2 = h2[0] * abs(axes2[0] @ ax) + h2[1] * abs(axes2[1] @ ax)
        if abs(d @ ax) > r1 + r2:
            return False
    return True


def _footprint(
    part: BoxPart, p_o: FloatArray, R_o: FloatArray
) -> tuple[FloatArray, FloatArray, tuple[float, float], float, float] | None:
    """World footprint of a box: (centre xy, unit long axis xy, (half long, half short), z_top, verticality).

    None when no box axis is within 30° of vertical (the part is not graspable top-down).
    """
    R = R_o @ np.array(part.R_O)
    c = p_o + R_o @ np.array(part.pos_O)
    h = np.array(part.half_m)
    vert = np.abs(R[2, :])
    k = int(np.argmax(vert))
    if vert[k] < math.cos(math.radians(30.0)):
        return None
    z_top = float(c[2] + np.sum(h * vert))
    others = [i for i in range(3) if i != k]
    axes = []
    for i in others:
        a = R[:2, i].copy()
        n = float(np.linalg.norm(a))
        axes.append(a / n if n > 1e-9 else np.array([1.0, 0.0]))
    i_long = 0 if h[others[0]] >= h[others[1]] else 1
    i_short = 1 - i_long
    return c[:2].copy(), axes[i_long], (float(h[others[i_long]]), float(h[others[i_short]])), z_top, float(vert[k])


def grasp_options(
    view: SceneView,
    name: str,
    p_o: FloatArray,
    R_o: FloatArray,
    grip: GripperGeometry | None = None,
) -> list[GraspOption]:
    """Top-down grasps of object ``name`` at pose (``p_o`` (3,), ``R_o`` (3, 3)) that look right.

    For every box part with a near-vertical axis: closing across each horizontal axis whose
    thickness fits the open gripper with ``clearance_m`` a side; the TCP at the height that puts
    the fingertips ``max(tip_clearance, …)`` above the table and at least 3.5 cm into the part
    (``z* = max(tip_below + tip_clearance, z_top − 0.035)``); along the part, the range where the
    fingers (and their sweep across the closing direction) miss the object's other parts.
    """
    grip = grip or GripperGeometry()
    parts = view.parts.get(name, ())
    com = p_o + R_o @ np.array(view.com_O.get(name, (0.0, 0.0, 0.0)))
    feet = [(_footprint(p, p_o, R_o), p) for p in parts]
    out: list[GraspOption] = []
    for fp, part in feet:
        if fp is None:
            continue
        c_xy, u_long, (h_long, h_short), z_top, _ = fp
        u_short = np.array([-u_long[1], u_long[0]])
        z_grasp = max(grip.tip_below_tcp_m + grip.tip_clearance_m, z_top - 0.035)
        for axis2, normal2, h_along, h_across in (
            (u_long, u_short, h_long, h_short),
            (u_short, u_long, h_short, h_long),
        ):
            width = 2.0 * h_across
            if width > grip.max_opening_m - 2.0 * grip.clearance_m:
                continue
            s_lim = max(h_along - grip.finger_half_width_m, 0.0)
            # the fingers' footprint: along the axis ±finger_half_width, across ±(opening/2 + finger)
            half_fp = (grip.finger_half_width_m + 0.004, grip.max_opening_m / 2 + grip.finger_thickness_m)
            valid = []
            for s in np.linspace(-s_lim, s_lim, max(2, int(2 * s_lim / 0.002) + 1)):
                centre = c_xy + s * axis2
                hit = False
                for fp2, part2 in feet:
                    if part2 is part or fp2 is None:
                        continue
                    if _rect_overlap(centre, axis2, half_fp, fp2[0], fp2[1], fp2[2]):
                        hit = True
                        break
                if not hit:
                    valid.append(float(s))
            if not valid:
                continue
            # contiguous run containing the point nearest the centre of mass
            s_com = float(np.clip((com[:2] - c_xy) @ axis2, -s_lim, s_lim))
            runs: list[list[float]] = [[valid[0]]]
            step = 2 * s_lim / max(1, len(np.linspace(-s_lim, s_lim, max(2, int(2 * s_lim / 0.002) + 1))) - 1)
            for s in valid[1:]:
                if s - runs[-1][-1] <= step * 1.5 + 1e-12:
                    runs[-1].append(s)
                else:
                    runs.append([s])
            run = min(runs, key=lambda r: 0.0 if r[0] <= s_com <= r[-1] else min(abs(r[0] - s_com), abs(r[-1] - s_com)))
            s_pref = float(np.clip(s_com, run[0], run[-1]))
            centre3 = np.array([c_xy[0], c_xy[1], z_grasp])
            out.append(
                GraspOption(
                    object=name,
                    part=part.name,
                    centre=centre3,
                    axis=np.array([axis2[0], axis2[1], 0.0]),
                    normal=np.array([normal2[0], normal2[1], 0.0]),
                    s_min=run[0],
                    s_max=run[-1],
                    s_pref=s_pref,
                    width_m=width,
                    com=com,
                )
            )
    return out


def _yaw_error(R_s: FloatArray, normal: FloatArray, u: FloatArray) -> float:
    """Signed angle about ``u`` (3,) from the closing axis x_S to ±``normal``, wrapped to (−π/2, π/2]."""
    x = R_s[:, 0] - (R_s[:, 0] @ u) * u
    n = normal - (normal @ u) * u
    nx, nn = float(np.linalg.norm(x)), float(np.linalg.norm(n))
    if nx < 1e-9 or nn < 1e-9:
        return 0.0
    x, n = x / nx, n / nn
    a = math.atan2(float(np.cross(x, n) @ u), float(x @ n))
    a = (a + math.pi / 2) % math.pi - math.pi / 2
    return a


def _tilt(R_s: FloatArray) -> float:
    """Angle between the approach axis z_S and straight down (−z_W), rad."""
    return math.acos(float(np.clip(-R_s[2, 2], -1.0, 1.0)))


def _top_down(R_s: FloatArray, normal: FloatArray) -> FloatArray:
    """The top-down TCP orientation with x_S = ±normal, the sign nearest the current x_S."""
    n = normal / np.linalg.norm(normal)
    if n @ R_s[:, 0] < 0.0:
        n = -n
    z = -Z
    y = np.cross(z, n)
    return np.column_stack((n, y, z))


# ----------------------------------------------------------------------------------------
# the operator
# ----------------------------------------------------------------------------------------


class TrialOver(Exception):
    """The server ended the trial (its ``trial`` summary arrived)."""

    def __init__(self, summary: dict[str, Any]) -> None:
        super().__init__(summary.get("reason"))
        self.summary = summary


class TrialTimeout(Exception):
    """The trial's simulated time exceeded the operator's timeout."""


@dataclass
class OperatorReport:
    """What the operator did in one trial (counts) and how long it took (simulated s)."""

    grasp_attempts: int = 0
    retries: int = 0
    picks: int = 0
    corrections: int = 0
    looks: int = 0
    clutches: int = 0
    stiffenings: int = 0
    sim_time_s: float = 0.0
    timed_out: bool = False
    summary: dict[str, Any] | None = None
    errors: list[str] = field(default_factory=list)


class _Driver:
    """Advances the session by one control period: lockstep ``step`` or polling a ``fast`` one."""

    def __init__(self, conn: ConsoleConnection, clock: str) -> None:
        self.conn = conn
        self.clock = clock

    def advance(self, n_ticks: int, t_now: float) -> dict[str, Any]:
        if self.clock == "lockstep":
            return self.conn.step(n_ticks)
        target = t_now + 1e-3 * n_ticks - 1e-9
        while True:
            st = self.conn.request_state()
            if float(st["t"]) >= target:
                return st
            time.sleep(0.0005)


class VirtualOperator:
    """One virtual subject driving one connection (which must hold control) through one trial.

    Args:
        conn: a connection that holds control of a ``lockstep`` (reproducible) or ``fast`` session.
        params: the subject (:func:`draw_subject`).
        rng: the trial's random generator (perception noise, reaction times, clutching).
        view: what the operator sees of the cell (:meth:`SceneView.from_scene`).
        mode: ``teleop``, ``guided`` or ``fixed`` (changes only how SF is operated, model item 8).
        task_objects: the objects the task wants in the bin (None: every object in ``state``).
        timeout_s: simulated trial time after which :class:`TrialTimeout` ends the run.
    """

    def __init__(
        self,
        conn: ConsoleConnection,
        params: OperatorParams,
        rng: np.random.Generator,
        view: SceneView,
        *,
        mode: str = "teleop",
        task_objects: tuple[str, ...] | None = None,
        timeout_s: float = 90.0,
        grip: GripperGeometry | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.conn = conn
        self._log_fn = log
        self.p = params
        self.rng = rng
        self.view = view
        self.mode = mode
        self.grip = grip or GripperGeometry()
        self.task_objects = task_objects
        self.timeout_s = float(timeout_s)
        self.n_ticks = max(1, int(round(params.control_period_s * 1000)))
        self.driver = _Driver(conn, conn.clock)
        self.report = OperatorReport()
        self._trials0 = len(conn.trials)
        self.state = conn.step(1) if conn.clock == "lockstep" else conn.request_state()
        self._t_start: float | None = None
        self.base_p = np.array(self.state["hand"]["position"], dtype=float)
        self.base_R = quat_to_matrix(np.array(self.state["hand"]["wxyz"], dtype=float))
        self.y_p = np.zeros(3)
        self.y_r = np.zeros(3)
        self._compliant = True
        self._gripper_open = float(self.state["gripper_width_m"]) > 0.06
        self._stiffness_scale = 1.0  # multiplies the compliances (model item 4, stiffening)
        self._yield_since_move = np.zeros(3)  # yield accumulated since the last correction started
        self._last_target: FloatArray | None = None

    def _log(self, event: str, **kw: Any) -> None:
        """Debug trace (``log`` callback); it may print what the operator cannot see (``tau_g``)."""
        if self._log_fn is None:
            return
        st = self.state
        parts = [f"t={float(st['t']):7.3f}", f"{event:<10}"]
        for k, v in kw.items():
            if isinstance(v, np.ndarray):
                parts.append(f"{k}=[{', '.join(f'{x:+.4f}' for x in v)}]")
            elif isinstance(v, float):
                parts.append(f"{k}={v:+.4f}")
            else:
                parts.append(f"{k}={v}")
        tau_g = float(np.linalg.norm(st.get("tau_g", [0, 0, 0])[:3]))
        parts.append(f"|y|={float(np.linalg.norm(self.y_p)):.4f} |tau_g|={tau_g:.2f}")
        self._log_fn(" ".join(parts))

    # ------------------------------------------------------------------ perception helpers
    @property
    def p_s(self) -> FloatArray:
        return np.array(self.state["slave"]["position"], dtype=float)

    @property
    def R_s(self) -> FloatArray:
        return quat_to_matrix(np.array(self.state["slave"]["wxyz"], dtype=float))

    def object_pose(self, name: str) -> tuple[FloatArray, FloatArray]:
        o = self.state["objects"][name]
        return np.array(o["position"], dtype=float), quat_to_matrix(np.array(o["wxyz"], dtype=float))

    def _yaw_axis(self) -> FloatArray:
        """The axis the operator turns its hand about for yaw: world up, or the gripper's own axis in SF."""
        return -self.R_s[:, 2] if self.mode == "fixed" else Z

    # ------------------------------------------------------------------ the control period
    def start(self) -> None:
        """Mark the trial start (call right after ``trial_start``)."""
        self._t_start = float(self.state["t"])
        self._trials0 = len(self.conn.trials)

    def _period(self, v_cmd: FloatArray | None = None, w_cmd: FloatArray | None = None) -> dict[str, Any]:
        """Send the hand pose (plan + yield), advance one control period, feel the handle."""
        p_cmd = self.base_p + self.y_p
        R_cmd = exp_so3(self.y_r) @ self.base_R
        self.conn.hand_pose(p_cmd.tolist(), matrix_to_quat(R_cmd).tolist())
        self.state = self.driver.advance(self.n_ticks, float(self.state["t"]))
        if len(self.conn.trials) > self._trials0:
            raise TrialOver(self.conn.trials[-1])
        if self._t_start is not None and float(self.state["t"]) - self._t_start >= self.timeout_s:
            raise TrialTimeout()
        if self._compliant and not self.state.get("clutch", False):
            pr = self.p
            p_m = np.array(self.state["master"]["position"], dtype=float)
            R_m = quat_to_matrix(np.array(self.state["master"]["wxyz"], dtype=float))
            e = p_m - p_cmd
            if v_cmd is not None:
                e = e + pr.lag_model_s * v_cmd
            e_r = log_so3(R_m @ R_cmd.T)
            if w_cmd is not None:
                e_r = e_r + pr.rot_lag_model_s * w_cmd
            k = self._stiffness_scale
            dy = k * pr.compliance * _dead_zone(e, pr.yield_deadband_m)
            self.y_p = self.y_p + dy
            self._yield_since_move = self._yield_since_move + dy
            self.y_r = self.y_r + k * pr.rot_compliance * _dead_zone(e_r, pr.yield_deadband_rad)
            ny = float(np.linalg.norm(self.y_p))
            if ny > pr.max_yield_m:
                self.y_p *= pr.max_yield_m / ny
        return self.state

    def _absorb_yield(self) -> None:
        """Accept where the hand was pulled: the yield becomes part of the plan."""
        self._yield_since_move = np.zeros(3)
        self.base_p = self.base_p + self.y_p
        self.base_R = exp_so3(self.y_r) @ self.base_R
        self.y_p = np.zeros(3)
        self.y_r = np.zeros(3)

    def hold(self, seconds: float) -> dict[str, Any]:
        """Keep the hand still (still compliant) for ``seconds`` of simulated time."""
        for _ in range(max(1, int(round(seconds / self.p.control_period_s)))):
            self._period()
        return self.state

    def move(self, dp: FloatArray, w: FloatArray | None = None, duration_s: float = 1.0) -> dict[str, Any]:
        """One minimum-jerk sub-movement of the hand by ``dp`` (3,) m and world rotation ``w`` (3,) rad."""
        self._absorb_yield()
        p0, R0 = self.base_p.copy(), self.base_R.copy()
        dp = np.asarray(dp, dtype=float)
        w = np.zeros(3) if w is None else np.asarray(w, dtype=float)
        T = max(duration_s, self.p.control_period_s)
        N = max(1, int(round(T / self.p.control_period_s)))
        for k in range(1, N + 1):
            tau = k / N
            s, sd = min_jerk(tau), min_jerk_rate(tau) / T
            self.base_p = p0 + s * dp
            self.base_R = exp_so3(s * w) @ R0
            self._period(sd * dp, sd * w)
        return self.state

    def _duration(self, dist_m: float, angle_rad: float, width_m: float, slowdown: float = 1.0) -> float:
        pr = self.p
        t_p = fitts_duration(dist_m, width_m, pr.fitts_a_s, pr.fitts_b_s_per_bit)
        t_r = fitts_duration(angle_rad, pr.rot_width_rad, pr.fitts_a_s, pr.fitts_b_s_per_bit)
        return max(pr.min_move_s, max(t_p, t_r) * slowdown)

    def look(self) -> None:
        """Wait one visual reaction time (the hand holds still)."""
        pr = self.p
        rt = max(0.12, float(self.rng.normal(pr.reaction_time_s, pr.reaction_time_sd_s)))
        self.hold(rt)
        self.report.looks += 1

    def _look_noise(self, target: FloatArray, separation_m: float) -> FloatArray:
        pr = self.p
        v, l1, l2 = self.view.view_axes(target)
        sv = pr.look_noise_view_m + pr.weber_view * separation_m
        sl = pr.look_noise_lateral_m + pr.weber_lateral * separation_m
        n = self.rng.normal(size=3)
        return np.asarray(n[0] * sv * v + n[1] * sl * l1 + n[2] * sl * l2, dtype=float)

    # ------------------------------------------------------------------ clutching
    def clutch_reindex(self, direction: FloatArray, distance_m: float) -> None:
        """Clutch, move the hand by ``distance_m`` along ``direction`` (3,), unclutch."""
        d = np.asarray(direction, dtype=float)
        n = float(np.linalg.norm(d))
        if n < 1e-9 or distance_m <= 0.0:
            return
        self.report.clutches += 1
        self._absorb_yield()
        self._compliant = False
        self.conn.clutch(True)
        self.hold(0.12)
        self.move(d / n * distance_m, None, max(0.4, self._duration(distance_m, 0.0, self.p.transport_width_m) * 0.6))
        self.hold(0.08)
        self.conn.clutch(False)
        self.hold(0.06)
        self._compliant = True

    def _maybe_clutch(self, dp: FloatArray) -> None:
        """Model item 6: re-index before a transport reach near the workspace wall, or by habit."""
        pr, view = self.p, self.view
        hand = self.base_p + self.y_p
        target = hand + dp
        c = np.asarray(view.workspace_center_m)
        lo = c - np.asarray(view.workspace_half_m) + pr.workspace_margin_m
        hi = c + np.asarray(view.workspace_half_m) - pr.workspace_margin_m
        near_wall = bool(np.any(target < lo) or np.any(target > hi))
        habit = self.rng.random() < pr.clutch_prob_per_reach
        if near_wall:
            over = np.maximum(lo - target, 0.0) - np.maximum(target - hi, 0.0)
            self.clutch_reindex(over, float(np.linalg.norm(over)) + pr.clutch_reindex_m)
        elif habit:
            self.clutch_reindex(c - hand, min(pr.clutch_reindex_m, float(np.linalg.norm(c - hand))))

    # ------------------------------------------------------------------ gripper
    def open_gripper(self) -> None:
        self.conn.gripper(command="open")
        self._gripper_open = True

    def close_gripper(self) -> None:
        self.conn.gripper(command="close")
        self._gripper_open = False

    # ------------------------------------------------------------------ grasping
    def _nearest_option(self, name: str) -> tuple[GraspOption, FloatArray, float] | None:
        """The grasp that looks nearest from the current gripper pose: (option, TCP target, yaw error)."""
        p_o, R_o = self.object_pose(name)
        opts = grasp_options(self.view, name, p_o, R_o, self.grip)
        if not opts:
            return None
        u = self._yaw_axis()
        best: tuple[float, GraspOption, FloatArray, float] | None = None
        p_s, R_s = self.p_s, self.R_s
        for o in opts:
            tgt = o.nearest_point(p_s)
            yaw = _yaw_error(R_s, o.normal, u)
            cost = float(np.linalg.norm(tgt - p_s)) + 0.05 * abs(yaw)
            if best is None or cost < best[0]:
                best = (cost, o, tgt, yaw)
        assert best is not None
        return best[1], best[2], best[3]

    def _intended_option(self, name: str, p_err: FloatArray, yaw_err: float) -> GraspOption | None:
        """Model item 5: the grasp chosen on the misperceived object pose."""
        p_o, R_o = self.object_pose(name)
        c, s = math.cos(yaw_err), math.sin(yaw_err)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        opts = grasp_options(self.view, name, p_o + p_err, Rz @ R_o, self.grip)
        if not opts:
            return None
        R_s = self.R_s
        u = self._yaw_axis()

        def cost(o: GraspOption) -> float:
            return 0.05 * abs(_yaw_error(R_s, o.normal, u)) + float(np.linalg.norm(o.point(o.s_pref)[:2] - o.com[:2]))

        return min(opts, key=cost)

    def _rotation_to(self, option: GraspOption, yaw: float) -> FloatArray:
        """World rotation increment that aligns the gripper with ``option`` (yaw, and tilt in T/SH)."""
        R_s = self.R_s
        if self.mode != "fixed" and _tilt(R_s) > self.p.align_tilt_tol_rad:
            return log_so3(_top_down(R_s, option.normal) @ R_s.T)
        return yaw * self._yaw_axis()

    def _aligned(self, e: FloatArray, yaw: float, factor: float = 1.0, check_tilt: bool = True) -> bool:
        pr = self.p
        ok = float(np.linalg.norm(e)) <= pr.align_tol_m * factor and abs(yaw) <= pr.align_yaw_tol_rad * factor
        if check_tilt:
            ok = ok and _tilt(self.R_s) <= pr.align_tilt_tol_rad * (1.0 if factor <= 1.0 else 1.5)
        return ok

    def _perceive(
        self, name: str, delta0: FloatArray, psi0: float, k_look: int, above_m: float
    ) -> tuple[GraspOption, FloatArray, FloatArray, float] | None:
        """Model item 3: (option, true error, perceived error, perceived yaw) to the nearest good grasp."""
        pr = self.p
        near = self._nearest_option(name)
        if near is None:
            return None
        opt, tgt, yaw = near
        tgt = tgt + np.array([0.0, 0.0, above_m])
        e_true = tgt - self.p_s
        decay = pr.bias_decay**k_look
        e_perc = e_true + decay * delta0 + self._look_noise(tgt, float(np.linalg.norm(e_true)))
        yaw_perc = yaw + decay * psi0 + float(self.rng.normal(0.0, pr.look_noise_yaw_rad))
        return opt, e_true, e_perc, yaw_perc

    def _correct(self, name: str, delta0: FloatArray, psi0: float, k_look: int, stage: str, k_corr: int) -> bool:
        """Look, perceive the remaining error to the nearest good grasp, and correct it (one sub-movement).

        ``stage``: ``"hover"`` (the pre-grasp pose ``hover_m`` above, looser tolerance) or
        ``"grasp"``. In SF the final corrections are only along the approach axis and about it
        (the autonomy keeps the axis on the object; a sideways move near the object would swing
        the gripper about it). Returns True when the gripper looks aligned (no move made).
        """
        pr = self.p
        self.look()
        hover = stage == "hover"
        seen = self._perceive(name, delta0, psi0, k_look, pr.hover_m if hover else 0.0)
        if seen is None:
            return True
        opt, e_true, e_perc, yaw_perc = seen
        factor = pr.hover_tol_factor if hover else 1.0
        check_tilt = hover or self.mode != "fixed"
        aligned = self._aligned(e_perc, yaw_perc, factor, check_tilt)
        move_e = e_perc
        if self.mode == "fixed" and not hover:
            # SF near the object: push along the approach axis, nudge sideways only gently
            z_s = self.R_s[:, 2]
            axial = float(e_perc @ z_s) * z_s
            move_e = axial + pr.sf_lateral_gain * (e_perc - axial)
        self._log(
            "look",
            stage=stage,
            part=opt.part,
            e_true=e_true,
            e_perc=e_perc,
            yaw=math.degrees(yaw_perc),
            tilt=math.degrees(_tilt(self.R_s)),
            ok=aligned,
        )
        if aligned:
            return True
        self._note_conflict(e_true)
        self.report.corrections += 1
        g = pr.correction_gain
        w = self._rotation_to(opt, yaw_perc)
        dur = self._duration(
            float(np.linalg.norm(move_e)) * g,
            float(np.linalg.norm(w)) * g,
            2.0 * pr.align_tol_m * factor,
            pr.correction_slowdown ** (k_corr + 1),
        )
        self._last_target = self.p_s + e_true
        self.move(g * move_e, g * w, dur)
        return False

    def _note_conflict(self, e_true: FloatArray) -> None:
        """Stiffen (co-contract) when the hand was pulled away from where the last correction aimed.

        If, since the last correction, the hand yielded more than ``align_tol_m`` and the gripper
        now misses the grasp by more than that correction's residual, the felt pull is fighting
        the operator's intention: the compliance is multiplied by ``stiffen_factor`` for the
        rest of this grasp attempt (people raise their arm impedance against disturbing forces,
        Franklin et al. 2003).
        """
        pr = self.p
        if self._last_target is None:
            return
        pulled = float(np.linalg.norm(self._yield_since_move))
        if pulled > pr.align_tol_m and float(np.linalg.norm(e_true)) > pr.align_tol_m:
            self._stiffness_scale = max(0.05, self._stiffness_scale * pr.stiffen_factor)
            self.report.stiffenings += 1
            self._log("stiffen", pulled=pulled, scale=self._stiffness_scale)

    def _attempt_grasp(self, name: str) -> bool:
        """One grasp attempt on ``name``: reach, hover corrections, descend, fine corrections, close, check."""
        pr = self.p
        self.report.grasp_attempts += 1
        self._stiffness_scale = 1.0
        self._last_target = None
        p_o, _ = self.object_pose(name)
        v, l1, l2 = self.view.view_axes(p_o)
        n = self.rng.normal(size=3)
        delta0 = (
            (pr.depth_bias_m + n[0] * pr.depth_noise_m) * v
            + n[1] * pr.lateral_noise_m * l1
            + n[2] * pr.lateral_noise_m * l2
        )
        psi0 = float(self.rng.normal(0.0, pr.yaw_noise_rad))
        opt = self._intended_option(name, delta0, psi0)
        if opt is None:
            raise _Ungraspable(name)
        if self.mode == "fixed":
            self._select_object(name)
        if not self._gripper_open:
            self.open_gripper()
        # 1) transport reach to the pre-grasp pose above the (misperceived) grasp
        hover = opt.point(opt.s_pref) + np.array([0.0, 0.0, pr.hover_m])
        dp = hover - self.p_s
        if self.mode == "fixed":
            w = self._rotation_to(opt, _yaw_error(self.R_s, opt.normal, self._yaw_axis()))
        else:
            w = log_so3(_top_down(self.R_s, opt.normal) @ self.R_s.T)
        self._log("reach", obj=name, part=opt.part, delta0=delta0, psi0=math.degrees(psi0))
        self._maybe_clutch(dp)
        self.move(dp, w, self._duration(float(np.linalg.norm(dp)), float(np.linalg.norm(w)), pr.transport_width_m))
        k_look = 1
        # 2) corrections above the object (looser tolerance)
        for k in range(pr.max_hover_corrections):
            done = self._correct(name, delta0, psi0, k_look, "hover", k)
            k_look += 1
            if done:
                break
        # 3) descend to the grasp: the perceived remaining error (in SF along the approach axis)
        self.look()
        seen = self._perceive(name, delta0, psi0, k_look, 0.0)
        if seen is None:
            return False
        _, e_true, e_perc, _ = seen
        if self.mode == "fixed":
            z_s = self.R_s[:, 2]
            e_perc = float(e_perc @ z_s) * z_s
        k_look += 1
        self._log("descend", e_true=e_true, e_perc=e_perc)
        self._last_target = self.p_s + e_true
        self.move(e_perc, None, self._duration(float(np.linalg.norm(e_perc)), 0.0, 2.0 * pr.align_tol_m))
        # 4) fine corrections until it looks aligned
        for k in range(pr.max_corrections):
            done = self._correct(name, delta0, psi0, k_look, "grasp", k)
            k_look += 1
            if done:
                break
        # 5) close, check, lift a little (firmly: a person holding an object stiffens), check
        self.close_gripper()
        self.hold(pr.grip_wait_s)
        p_o_now, _ = self.object_pose(name)
        self._log("closed", width=float(self.state["gripper_width_m"]), tcp_minus_obj=self.p_s - p_o_now)
        if float(self.state["gripper_width_m"]) < 0.006:
            self._stiffness_scale = 1.0
            self._back_off()
            return False
        self._stiffness_scale = pr.stiffen_factor
        z0_tcp, z0_obj = float(self.p_s[2]), float(p_o_now[2])
        rise_tcp = rise_obj = 0.0
        for _ in range(3):  # if something holds the gripper down, lift again, harder
            self.move(np.array([0.0, 0.0, pr.lift_check_m]), None, self._duration(pr.lift_check_m, 0.0, 0.02))
            self.look()
            rise_tcp = float(self.p_s[2]) - z0_tcp
            rise_obj = float(self.state["objects"][name]["position"][2]) - z0_obj
            if rise_tcp >= 0.6 * pr.lift_check_m:
                break
            self._stiffness_scale = max(0.05, self._stiffness_scale * pr.stiffen_factor)
        held = rise_obj >= max(0.01, 0.5 * rise_tcp)
        self._log("lifted?", rise_tcp=rise_tcp, rise_obj=rise_obj, ok=held)
        if not held:
            self._stiffness_scale = 1.0
            self._back_off()
            return False
        return True

    def _back_off(self) -> None:
        self.open_gripper()
        self.hold(0.3)
        self.move(np.array([0.0, 0.0, self.p.back_off_m]), None, self._duration(self.p.back_off_m, 0.0, 0.02))

    def _select_object(self, name: str) -> None:
        """Mode fixed: tell the autonomous controller which object to point at (``select_object``)."""
        self.conn.select_object(name)

    def _transport(self, name: str) -> None:
        """Lift to the carry height, reach above the bin (aim with scatter), release."""
        pr = self.p
        dz = pr.carry_height_m - float(self.p_s[2])
        if dz > 0.01:
            self.move(np.array([0.0, 0.0, dz]), None, self._duration(dz, 0.0, pr.transport_width_m))
        bc = np.asarray(self.view.bin_center_m)
        aim = np.array([bc[0], bc[1], pr.drop_height_m])
        aim[:2] += self.rng.normal(0.0, pr.bin_aim_sd_m, size=2)
        dp = aim - self.p_s
        self._maybe_clutch(dp)
        self.move(dp, None, self._duration(float(np.linalg.norm(dp)), 0.0, pr.transport_width_m))
        self.look()
        half = np.asarray(self.view.bin_half_m) - 0.05
        off = self.p_s[:2] - bc[:2]
        if np.any(np.abs(off) > half):
            corr = np.zeros(3)
            corr[:2] = -off
            self.report.corrections += 1
            self.move(corr, None, self._duration(float(np.linalg.norm(corr)), 0.0, pr.transport_width_m))
        self._log("release", p_s=self.p_s)
        self.open_gripper()
        self.report.picks += 1
        self._stiffness_scale = 1.0
        self.hold(pr.release_wait_s)

    def pick_and_place(self, name: str) -> None:
        """Grasp ``name`` (retrying after failures) and drop it into the bin."""
        while True:
            if self._attempt_grasp(name):
                break
            self.report.retries += 1
        self._transport(name)

    # ------------------------------------------------------------------ the task
    def _remaining(self) -> list[str]:
        names = list(self.task_objects) if self.task_objects is not None else list(self.state["objects"])
        in_bin = set(self.state.get("trial", {}).get("in_bin", []))
        bc = np.asarray(self.view.bin_center_m)
        out = []
        for n in names:
            if n in in_bin or n not in self.state["objects"]:
                continue
            p = np.array(self.state["objects"][n]["position"], dtype=float)
            if p[2] < -0.1:  # fell off the table: out of reach
                continue
            if np.all(np.abs(p[:2] - bc[:2]) < np.asarray(self.view.bin_half_m)) and p[2] < 0.15:
                continue  # lies in the bin (the server will count it once released)
            out.append(n)
        return out

    def run(self) -> OperatorReport:
        """Pick every task object into the bin, nearest first, until the trial ends or times out."""
        if self._t_start is None:
            self.start()
        assert self._t_start is not None
        skip: set[str] = set()
        try:
            while True:
                left = [n for n in self._remaining() if n not in skip]
                if not left:
                    self.hold(0.5)
                    continue
                p_s = self.p_s
                name = min(left, key=lambda n: float(np.linalg.norm(self.object_pose(n)[0][:2] - p_s[:2])))
                try:
                    self.pick_and_place(name)
                except _Ungraspable:
                    skip.add(name)
        except TrialOver as e:
            self.report.summary = e.summary
        except TrialTimeout:
            self.report.timed_out = True
        self.report.sim_time_s = float(self.state["t"]) - self._t_start
        self.report.errors = [f"{m.get('of')}: {m.get('code')}" for m in self.conn.errors]
        return self.report


class _Ungraspable(Exception):
    """No top-down grasp of this object looks possible (e.g. it lies tilted)."""


def _dead_zone(e: FloatArray, width: float) -> FloatArray:
    """Soft dead zone ``e · max(0, 1 − width / ‖e‖)`` (3,)."""
    n = float(np.linalg.norm(e))
    if n <= width:
        return np.zeros(3)
    return np.asarray(e * (1.0 - width / n), dtype=float)
