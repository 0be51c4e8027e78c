"""The mode interface: one Mode turns master state into a slave command and the next feedback.

A mode is called once per 1 ms tick by the cell (``server/cell.py``) with a :class:`TickInput`
and returns a :class:`ModeOutput`. It may only call ``control/`` functions for its maths.

Slow work (trajectory correctors, learning updates) is a job: every ``slow_every_n_ticks`` ticks
the cell asks :meth:`Mode.slow_job` for a picklable :class:`server.jobs.Job` (a module-level
function of its inputs), runs it (synchronously in ``fast`` and ``lockstep``, so that a seed and a
command sequence give the same states; in a worker process in ``realtime``) and hands the result
to :meth:`Mode.apply_job` on the tick; the mode drops a result that is stale by its own token.

Everything the host (cell, session, page) needs to know about a mode is declared here, so that no
host code names a mode: whether it needs the scan (``needs_perception``), where its target object's
centre comes from (``target_source``), whether it picks the nearest object when none is selected
(``selects_object``), whether it runs on recorded demonstrations (``needs_demonstrations``: the
session loads them from the store and the cell hands them to :meth:`Mode.set_demonstrations`;
entering the mode without any is refused with ``mode_unavailable``), whether it has a plan
(``has_plan``: :meth:`plan_reset`, :meth:`plan_key`, :meth:`plan_message`), and what the page
draws for it (``drawings``).

Tuning: a mode declares the parameter objects it lets the session tune in ``tuned_params``
(attribute name -> frozen dataclass); the fields of those dataclasses declared with
``control.params.tunable`` are the mode's tunables (``server.tuning`` collects them for
``GET /tunables``, the validation and the page), and :meth:`Mode.tune` sets them.

Frames: every twist and wrench here is in the world frame W, ordered [linear; angular].
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from control import params as tunables
from scenes import Scene

if TYPE_CHECKING:
    from server.demonstrations import DemonstrationSet, StretchEnd
    from server.jobs import Job

TargetSource = Literal["none", "perception", "camera", "truth"]
"""Where ``TickInput.target_p`` comes from: nowhere (None), the scan's object centres, the
camera arm's 30 Hz estimates (falling back to the scan's, then to the object's drawn pose), or the
simulation's true body position of the object (what a recorded demonstration's context is)."""
Drawing = Literal["grasps", "plan"]
"""What the page draws for a mode: the grasp candidates and cloud, the planned trajectory."""

FloatArray = NDArray[np.float64]
_EMPTY_P = np.zeros((0, 3))
_EMPTY_R = np.zeros((0, 3, 3))
_EMPTY_P.setflags(write=False)
_EMPTY_R.setflags(write=False)


@dataclass(frozen=True)
class TickInput:
    """What a mode sees at one tick (all world frame, SI units)."""

    t: float  # simulated time, s
    dt: float  # tick period, s
    q: FloatArray  # (6,) measured joint positions of the gripper arm, rad
    p_s: FloatArray  # (3,) TCP position
    R_s: FloatArray  # (3, 3) TCP orientation
    J: FloatArray  # (6, 6) TCP Jacobian, LOCAL_WORLD_ALIGNED, rows [v; ω]
    p_m: FloatArray  # (3,) master handle position
    R_m: FloatArray  # (3, 3) master handle orientation
    v_m: FloatArray  # (6,) master handle twist [ṗ_m; ω_m]
    R_hand: FloatArray  # (3, 3) operator hand orientation (for directional vibration)
    decoupled: bool  # clutch engaged, e-stop, watchdog hold or nobody in control
    pin_model: pin.Model
    pin_data: pin.Data  # scratch data of the gripper arm (kinematics already at q)
    frame_id: int  # TCP frame of the gripper arm
    # Perception (seed 001 §3.1): grasp candidates and the selected object's estimated centre.
    grasp_p: FloatArray = field(default_factory=lambda: _EMPTY_P)  # (N, 3) TCP positions at the grasps
    grasp_R: FloatArray = field(default_factory=lambda: _EMPTY_R)  # (N, 3, 3) TCP orientations at the grasps
    target_p: FloatArray | None = None  # (3,) centre of the selected object (mode fixed), or None
    holding: bool = False  # the gripper holds an object (both fingers on it; checked every 0.1 s)
    gripper_target_m: float = 0.08  # the gripper's commanded width (m; the last gripper command's)
    scene_name: str = ""  # the scene, by name, for slow-work jobs (``server.jobs.scene``)


@dataclass(frozen=True)
class ModeOutput:
    """A mode's answer: the slave twist and the feedback on the master for the next tick."""

    v_s: FloatArray  # (6,) commanded slave twist in W
    tau: FloatArray  # (6,) total feedback wrench on the master in W (before device saturation)
    tau_c: FloatArray  # (6,) constraint cue part of tau
    H: float
    H_terms: dict[str, float]
    vibration: FloatArray  # (4,) bracelet levels 0..1
    dH_dq: FloatArray | None = None  # (6,) gradient of H, for the slave-side safety block
    tau_g: FloatArray | None = None  # (6,) grasp guidance part of tau (mode guided)
    guide_index: int | None = None  # index of the guiding candidate in TickInput.grasp_p
    extras: dict[str, Any] = field(default_factory=dict)


class Mode(ABC):
    """Base of every mode; subclasses set ``name`` and implement :meth:`update`."""

    name: ClassVar[str]
    seed_ref: ClassVar[str] = ""
    slow_every_n_ticks: ClassVar[int] = 0  # 0: no slow work
    needs_perception: ClassVar[bool] = False  # the cell scans when the mode starts
    target_source: ClassVar[TargetSource] = "none"
    selects_object: ClassVar[bool] = False  # select the object nearest the gripper when none is
    has_plan: ClassVar[bool] = False  # plan_reset / plan_key / plan_message are meaningful
    needs_demonstrations: ClassVar[bool] = False  # set_demonstrations is called before reset
    #: which recorded trials are its demonstrations (a tag), the steps they are resampled to and
    #: where each one's stretch ends (``server.demonstrations.load``), and what they are called
    demonstration_tag: ClassVar[str] = "demonstration"
    demonstration_T: ClassVar[int] = 200
    demonstration_T_tunable: ClassVar[str | None] = None  # the tunable that sets T instead, if any
    demonstration_until: ClassVar[StretchEnd] = "close"
    demonstration_noun: ClassVar[str] = "demonstrations"
    #: the sub-states ``mode_substate`` may select, the first the one a mode starts in (none: refused)
    substates: ClassVar[tuple[str, ...]] = ()
    drawings: ClassVar[frozenset[Drawing]] = frozenset()
    #: attribute -> the frozen dataclass it holds, whose tunable fields :meth:`tune` sets
    tuned_params: ClassVar[Mapping[str, type]] = {}
    #: the mode's own cue terms recorded every tick (``records.columns``): ``(extras key, length)``;
    #: a key absent from a tick's ``ModeOutput.extras`` is recorded as NaN
    record_fields: ClassVar[tuple[tuple[str, int], ...]] = ()

    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    @abstractmethod
    def reset(self, inp: TickInput) -> None:
        """Start (or restart) the mode from the current master and slave state."""

    @abstractmethod
    def update(self, inp: TickInput) -> ModeOutput:
        """One tick."""

    def slow_job(self, inp: TickInput) -> Job | None:
        """The slow-work job due at this tick, or None (default: none)."""
        return None

    def apply_job(self, result: Any) -> None:  # noqa: B027 - optional hook
        """Take a slow-work result on the tick (a ``server.jobs.JobFailed`` if the job raised)."""

    @classmethod
    def demonstration_steps(cls, tuning: Mapping[str, Any]) -> int:
        """The steps its demonstrations are resampled to under ``tuning``: ``demonstration_T``, or
        the value of its ``demonstration_T_tunable``."""
        name = cls.demonstration_T_tunable
        return int(tuning.get(name, cls.demonstration_T)) if name else cls.demonstration_T

    def set_demonstrations(self, demos: DemonstrationSet | None) -> None:  # noqa: B027 - optional hook
        """Take the dataset the mode runs on (modes with ``needs_demonstrations``)."""

    def current_target_source(self) -> TargetSource:
        """Where the target comes from now: :attr:`target_source`, unless a mode makes it a setting."""
        return self.target_source

    def set_substate(self, substate: str) -> None:  # noqa: B027 - optional hook
        """Enter one of :attr:`substates` (validated by the session)."""

    def kept(self) -> Any:
        """What the next instance of this mode in the same cell takes over (:meth:`restore`) after a
        ``reset`` or a switch away and back (default: nothing): e.g. mode coaching's learned path."""
        return None

    def restore(self, kept: Any) -> None:  # noqa: B027 - optional hook
        """Take over what an earlier instance :meth:`kept` (after :meth:`set_demonstrations`)."""

    def kept_key(self) -> str | None:
        """Under which key what :meth:`kept` holds now outlives the cell (the session stores it
        whenever the mode's plan changes and gives it to the next cell that enters the mode with
        the same key: :meth:`kept_key_of` its demonstrations), or None: nothing worth keeping (default)."""
        return None

    @classmethod
    def kept_key_of(cls, demos: DemonstrationSet) -> str | None:
        """The key a cell's instance running on ``demos`` keeps under (None: the mode keeps nothing)."""
        return None

    def trial_info(self) -> dict[str, Any]:
        """What the mode adds to a trial's summary as ``mode_info`` when the trial ends (default:
        nothing): e.g. the dataset an execution of mode ``learned`` ran on."""
        return {}

    def plan_reset(self, inp: TickInput) -> None:
        """Re-plan from the current state (modes with ``has_plan``)."""
        raise NotImplementedError(f"mode {self.name!r} has no plan")

    def plan_key(self, out: ModeOutput) -> str | None:
        """An id of the current plan and its correction (changes when :meth:`plan_message` would)."""
        return None

    def plan_message(self) -> dict[str, Any] | None:
        """The wire ``plan`` message of the current plan (docs/protocol.md), or None."""
        return None

    def plan_message_later(self) -> Callable[[], dict[str, Any] | None] | None:
        """:meth:`plan_message` as a call over what it reads now (immutable inputs captured), for a
        mode whose plan changes at the slow-work rate: the realtime cell then builds the message on
        its sender thread, off the tick. None (the default): the cell builds it on the tick."""
        return None

    def tune(self, tuning: Mapping[str, Any]) -> None:
        """Apply the session's validated tuning (``server.tuning``) to the objects of ``tuned_params``.

        Each object is replaced by a copy with the values ``tuning`` holds for its tunable
        fields (``control.params.apply``); other names are ignored. All objects are built
        before any is set, so an invalid (unvalidated) value raises and changes nothing.
        """
        new = {attr: tunables.apply(getattr(self, attr), tuning) for attr in self.tuned_params}
        for attr, obj in new.items():
            setattr(self, attr, obj)

    @classmethod
    def record_columns(cls) -> tuple[str, ...]:
        """The names of :attr:`record_fields`' columns: ``key`` (length 1) or ``key_0``, ``key_1``..."""
        return tuple(k if n == 1 else f"{k}_{i}" for k, n in cls.record_fields for i in range(n))

    def record_values(self, out: ModeOutput) -> list[float]:
        """This tick's values of :meth:`record_columns` (from ``out.extras``)."""
        vals: list[float] = []
        ex = out.extras
        for key, n in self.record_fields:
            v = ex.get(key)
            if v is None:
                vals += [float("nan")] * n
            elif n == 1:
                vals.append(float(v))
            else:
                vals += [float(x) for x in v]
        return vals

    @classmethod
    def tunable_names(cls) -> tuple[str, ...]:
        """The names of the tunables :meth:`tune` reads, in declaration order."""
        return tuple(t.name for owner in cls.tuned_params.values() for t in tunables.tunable_fields(owner))


ZERO6 = np.zeros(6)
ZERO6.setflags(write=False)
