"""Mode ``learned``: learning-based shared control from demonstrations (seed 003 §III-V).

The operator teleoperates as in mode ``teleop`` (the coupling of eq. 3, the constraint cues τ_c,
the handle damping) and the handle is drawn along the approach the demonstrations took to the
target object, by the impedance of eq. 11 (``control.learned``)::

    τ = τ_teleop + τ_learn,    τ_learn = K(t) e + B(t) ė,    e = x_d(t) − x_M,    ė = ẋ_d(t) − v_m

- **The distribution** at the context s (the selected object's true position, else the nearest
  object's: ``target_source = "truth"``, what a demonstration's context is) is fitted from the
  session's demonstrations (eq. 8-10) and tabulated over the T steps with ``K`` (eq. 12-13) and the
  critically damped ``B`` (eq. 14 corrected) as slow work (:func:`table_job`); the tick looks the
  step up. A new fit is asked for when the context moves by a 5 mm grid step, the dataset or the
  tuning changes; in ``realtime`` the cue starts once the first fit has arrived.
- **The phase** starts when the gripper first moves (2 mm or 1° from its pose when the mode was
  entered, the demonstrations' start) and advances with elapsed time scaled by the weighted mean
  demonstration duration; it holds at the last step (``control.learned.phase_index``). With
  ``learned_phase = projection`` it is instead the nearest step of the mean path ahead of the
  last one (``control.learned.project_phase``, at most 5 steps a tick): an operator who stops is
  not pulled on along the path. ``learned_context = perceived`` takes the context from the camera
  arm's estimate instead of the object's true pose (the demonstrations' are true poses).
- **Fading**: the cue fades in over :data:`FADE_S` on entering the mode (and after a clutch or a
  hold) and out once the gripper holds the object (the execution is over: carrying it to the bin
  is plain teleop with its constraint cues) or while the master is decoupled.
- **Passivity**: the stiffness changes along the path and with the fade; each change goes
  through the energy tank of ``control.tank.stiffness_tank`` (filled by the damper's
  dissipation, full at :data:`TANK_J` whenever the cue engages from off: on entering the mode, after
  a clutch or a hold), so that a changing stiffness injects no more than the tank holds, at most
  ``TANK_J`` per engagement beyond what the damper dissipated. Far from the mean the stiffness can
  then grow only as far as ``½ eᵀ K e ≤ TANK_J`` allows (0.5 J: 100 N/m at 10 cm); the damping
  follows the fade directly (it only dissipates). The phase's clock runs only while coupled.

- **Executions and aggregation** (eq. 15-16, Algorithm 1): an execution runs from the first
  motion to the gripper's closing (a command at or below 5 cm, as a demonstration's stretch) or
  the grasp; the handle's path over it becomes a demonstration at the end context and its
  information gain against the dataset is slow work (:func:`gain_job`). Whether it is aggregated
  (``learned_I0``, ``learned_aggregate``) goes into the trial's summary (``mode_info``, with the
  dataset's version it ran on); the session tags the trial ``demonstration`` then, and the next
  ``reset`` or entry into the mode runs on the grown dataset.

- **Sub-states** (``mode_substate``): ``execute`` (the default) and ``demonstrate``, where the
  master is fully compliant (τ = 0: no learned, constraint or damping cue) so that a trial
  tagged ``demonstration`` recorded in it adds to the dataset; back in ``execute`` a new execution
  starts.

``extras`` (``state.mode_state``): ``substate``, ``phase`` (0..1), ``step``, ``fade``, ``tank_J``,
``stiffness_N_per_m`` (the mean eigenvalue of the position stiffness now acting), ``tau_learn``
(6,), ``n_demos``, ``dataset_version``, ``dataset`` (the store dataset, ``{name, version}``, or None
for every tagged trial), ``executing``, ``information_gain`` and ``aggregate`` of the
execution (None until computed); recorded per tick: ``tau_learn``, ``phase``,
``fade``, ``tank_J``.

Tunables: those of mode ``teleop`` and ``learned_*`` of ``control.learned.LearnedParams``.
"""

from __future__ import annotations

import itertools
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from control import learned
from control.lazy import kernels
from control.master import MasterParams
from control.params import PageWidget, tunable
from control.rotations import exp_so3, log_so3, matrix_to_quat
from scenes import Scene
from server.demonstrations import CLOSE_WIDTH_M, MIN_DURATION_S, R_REST, DemonstrationSet
from server.jobs import Job
from server.metrics import MOTION_M, MOTION_RAD
from server.modes.base import ModeOutput, TargetSource, TickInput
from server.modes.teleop import TeleopMode

FADE_S = 0.5  # the cue's fade in and out, s
MAX_SAMPLES = 600_000  # an execution's handle poses kept for its information gain (10 min at 1 kHz)
TANK_J = 0.5  # the energy tank's capacity and its content on entering the mode, J
PROJECTION_WINDOW = 5  # phase by projection: steps it may move on per tick
CONTEXT_GRID_M = 0.005  # a new fit when the context moves by a step of this grid
_MASTER = MasterParams()


PhaseSource = Literal["time", "projection"]
ContextSource = Literal["true", "perceived"]


@dataclass(frozen=True)
class LearnedModeParams:
    """How an execution reads the distribution: the phase from elapsed time (seed 003) or by
    projection onto the mean path; the context from the object's true pose or the camera arm's
    estimate (the demonstrations' contexts are true poses, from their records)."""

    phase: PhaseSource = tunable(
        "time",
        name="learned_phase",
        doc="the phase: elapsed time scaled by the demonstrations' duration (seed 003), or the nearest "
        "point of the mean path ahead (projection)",
        page=PageWidget("Learned phase"),
    )
    context: ContextSource = tunable(
        "true",
        name="learned_context",
        doc="the context s: the target object's true position, or the camera arm's estimate (perceived)",
        page=PageWidget("Learned context"),
    )


@dataclass(frozen=True, eq=False)
class Table:
    """A fitted distribution (``control.learned.LearnedTable``) with the 6 × 6 gains per step and the
    key it was fitted for (the dataset version, the parameters, the context on its grid)."""

    key: tuple[Any, ...]
    table: learned.LearnedTable
    K6: np.ndarray  # (T, 6, 6) blockdiag(K_p, K_φ)
    B6: np.ndarray  # (T, 6, 6) blockdiag(B_p, B_φ)
    R_d: np.ndarray  # (T, 3, 3) the mean orientation exp(φ) R_REST


def table_job(
    key: tuple[Any, ...],
    S: np.ndarray,
    X: np.ndarray,
    durations_s: np.ndarray,
    s_test: np.ndarray,
    params: learned.LearnedParams,
) -> Table:
    """Slow work: eq. 8-14 at ``s_test`` for every step (``control.learned.tabulate``)."""
    tab = learned.tabulate(S, X, durations_s, s_test, params, _MASTER.mass_kg, _MASTER.inertia_kgm2)
    T = tab.mean.shape[0]
    K6 = np.zeros((T, 6, 6))
    B6 = np.zeros((T, 6, 6))
    K6[:, :3, :3], K6[:, 3:, 3:] = tab.K_p, tab.K_phi
    B6[:, :3, :3], B6[:, 3:, 3:] = tab.B_p, tab.B_phi
    R_d = np.stack([exp_so3(phi) @ R_REST for phi in tab.mean[:, 3:]])
    return Table(key=key, table=tab, K6=K6, B6=B6, R_d=R_d)


@dataclass(frozen=True)
class Gain:
    """The information gain (eq. 16, nats) of one execution against the dataset it ran on."""

    execution: int  # the execution's token (stale results are dropped)
    version: str  # the dataset's version
    information_gain: float
    duration_s: float


def gain_job(
    execution: int,
    version: str,
    S: np.ndarray,
    X: np.ndarray,
    t: np.ndarray,
    P: list[np.ndarray],
    R: list[np.ndarray],
    s_new: np.ndarray,
) -> Gain:
    """Slow work: the execution's handle path as a demonstration (pose features resampled to the
    dataset's T) and its information gain ``I(D, D_new)`` (``control.learned.information_gain``)."""
    feats = np.stack([learned.pose_features(p, Rk, R_REST) for p, Rk in zip(P, R, strict=True)])
    X_new = learned.resample(t, feats, X.shape[1])
    gain = learned.information_gain(S, X, s_new[None, :], X_new[None, :, :])
    return Gain(execution, version, float(gain), float(t[-1] - t[0]))


class LearnedMode(TeleopMode):
    """Seed 003's learned impedance cue on top of mode teleop (module docstring)."""

    name = "learned"
    seed_ref = "seed 003 §III-V, eq. 8-14"
    slow_every_n_ticks = 50  # checks whether a new fit is due; the fit itself runs only then
    target_source = "truth"
    selects_object = True
    needs_demonstrations = True
    demonstration_T = learned.LearnedParams().T  # the demonstrations are resampled to it
    demonstration_T_tunable = "learned_T"
    has_plan = True  # the fitted distribution is sent as a ``learned_path``; plan_reset restarts the execution
    substates = ("execute", "demonstrate")
    tuned_params = {
        **TeleopMode.tuned_params,
        "learned_params": learned.LearnedParams,
        "aggregation": learned.AggregationParams,
        "mode_params": LearnedModeParams,
    }
    record_fields = (("tau_learn", 6), ("phase", 1), ("fade", 1), ("tank_J", 1))

    def __init__(self, scene: Scene, **kw: Any) -> None:
        super().__init__(scene, **kw)
        self.learned_params = learned.LearnedParams()
        self.substate = "execute"
        self._restart_due = False
        self.aggregation = learned.AggregationParams()
        self.mode_params = LearnedModeParams()
        self._executions = itertools.count(1)
        self.demos: DemonstrationSet | None = None
        self._table: Table | None = None
        self._plan_key_of: tuple[Table | None, str] = (None, "")
        self._asked: tuple[Any, ...] | None = None
        self._start_execution(None)

    def current_target_source(self) -> TargetSource:
        return "camera" if self.mode_params.context == "perceived" else "truth"

    def set_substate(self, substate: str) -> None:
        """``execute``: the learned cue (a new execution from the next tick); ``demonstrate``: the
        master fully compliant (τ = 0, no cue of any kind) for recording a demonstration."""
        if substate != self.substate:
            self.substate = substate
            self._restart_due = True

    def set_demonstrations(self, demos: DemonstrationSet | None) -> None:
        self.demos = demos
        self._check_table()

    def tune(self, tuning: Mapping[str, Any]) -> None:
        super().tune(tuning)
        self._check_table()
        self._gain_info = self._gain_extras()  # the aggregation threshold may have changed

    def _check_table(self) -> None:
        """Drop the table if it was fitted for another dataset or tuning (the tick waits for a new fit)."""
        if self._table is not None and self._table.key[:2] != self._asked_prefix():
            self._table = None

    def _start_execution(self, inp: TickInput | None) -> None:
        self._p0 = None if inp is None else inp.p_s.copy()
        self._R0 = None if inp is None else inp.R_s.copy()
        self._t_motion: float | None = None
        self._elapsed = 0.0  # coupled time since the first motion (the phase's clock), s
        self._step = 0  # the phase's step at the last tick
        self._done = False
        self._execution = next(self._executions)
        self._path_t: list[float] = []
        self._path_p: list[np.ndarray] = []
        self._path_R: list[np.ndarray] = []
        self._s_end: np.ndarray | None = None
        self._gain_due = False
        self._gain: Gain | None = None
        self._gain_info = self._gain_extras()
        self._fade = 0.0
        self._K = np.zeros((6, 6))
        self._E = TANK_J
        self._e_prev = np.zeros(6)

    def reset(self, inp: TickInput) -> None:
        super().reset(inp)
        self._start_execution(inp)

    # ------------------------------------------------------------------ slow work
    def _key(self, inp: TickInput) -> tuple[Any, ...] | None:
        if self.demos is None or inp.target_p is None:
            return None
        cell = tuple(int(v) for v in np.round(np.asarray(inp.target_p) / CONTEXT_GRID_M))
        return (self.demos.version, self.learned_params, cell)

    def slow_job(self, inp: TickInput) -> Job | None:
        """The information gain of an execution that has just ended, else a new fit when the key
        changed since the last one asked for (else None)."""
        if self._gain_due and self.demos is not None and self._s_end is not None:
            self._gain_due = False
            d = self.demos
            args = (self._execution, d.version, d.S, d.X, np.array(self._path_t), self._path_p, self._path_R)
            return Job("learned_gain", gain_job, (*args, self._s_end))
        key = self._key(inp)
        if key is None or key == self._asked or self.demos is None or self._done:
            return None
        self._asked = key
        d = self.demos
        s_test = np.asarray(key[2], dtype=float) * CONTEXT_GRID_M
        return Job("learned_fit", table_job, (key, d.S, d.X, d.durations_s, s_test, self.learned_params))

    def apply_job(self, result: Any) -> None:
        """Take a fit of the current dataset and tuning, or the gain of the current execution (a
        stale one, or a failure, is dropped)."""
        if isinstance(result, Gain):
            if result.execution == self._execution:
                self._gain = result
                self._gain_info = self._gain_extras()
            return
        if isinstance(result, Table) and self.demos is not None and result.key[:2] == self._asked_prefix():
            self._table = result

    def _asked_prefix(self) -> tuple[Any, ...] | None:
        return None if self.demos is None else (self.demos.version, self.learned_params)

    # ------------------------------------------------------------------ the drawn distribution
    def plan_reset(self, inp: TickInput) -> None:
        """Restart the execution from here: the phase from 0 at the next motion, the cue faded in."""
        self._start_execution(inp)

    def plan_key(self, out: ModeOutput) -> str | None:
        """The fit's identity: its dataset, parameters and context (a new mode instance that fits
        the same again gives the same key, the clients already have it)."""
        tab = self._table
        if tab is None:
            return None
        if self._plan_key_of[0] is not tab:  # (asked at every publish: made once per fit)
            version, params, cell = tab.key
            key = f"learned:{version}:{zlib.crc32(repr(params).encode()):08x}:{','.join(map(str, cell))}"
            self._plan_key_of = (tab, key)
        return self._plan_key_of[1]

    def plan_message(self) -> dict[str, Any] | None:
        """The fitted distribution as a ``learned_path`` message (``docs/protocol.md``)."""
        tab, d = self._table, self.demos
        if tab is None or d is None:
            return None
        t = tab.table
        R = tab.R_d
        return {
            "type": "learned_path",
            "mean": t.mean[:, :3].tolist(),
            "wxyz": [matrix_to_quat(Rk).tolist() for Rk in R],
            "sigma_m": np.sqrt(np.linalg.eigvalsh(t.cov[:, :3, :3])[:, -1]).tolist(),
            "stiffness_N_per_m": (np.trace(t.K_p, axis1=1, axis2=2) / 3.0).tolist(),
            "K_p0": self.learned_params.K_p0,
            "duration_s": t.duration_s,
            "context": [float(v) * CONTEXT_GRID_M for v in tab.key[2]],
            "dataset_version": d.version,
            "n_demos": d.n,
        }

    # ------------------------------------------------------------------ executions
    def _end_execution(self, inp: TickInput) -> None:
        self._done = True
        t = self._path_t
        if self.demos is not None and inp.target_p is not None and t and t[-1] - t[0] >= MIN_DURATION_S:
            self._s_end = np.asarray(inp.target_p, dtype=float).copy()
            self._gain_due = True  # too short an execution has no gain (it would not be a demonstration)

    def _gain_extras(self) -> dict[str, Any]:
        g = self._gain
        if g is None:
            return {"information_gain": None, "aggregate": None}
        return {"information_gain": g.information_gain, "aggregate": self.aggregation.aggregates(g.information_gain)}

    def trial_info(self) -> dict[str, Any]:
        """The dataset the execution ran on, its information gain and whether it is to be aggregated
        (the session tags the trial ``demonstration`` then: Algorithm 1)."""
        if self.demos is None:
            return {}
        return {
            "dataset_version": self.demos.version,
            "dataset": self.demos.dataset,
            "n_demos": self.demos.n,
            "I0": self.aggregation.I0,
            "policy": self.aggregation.policy,
            **self._gain_extras(),
        }

    # ------------------------------------------------------------------ tick
    def _moved(self, inp: TickInput) -> bool:
        if self._p0 is None or self._R0 is None:
            self._p0, self._R0 = inp.p_s.copy(), inp.R_s.copy()
            return False
        if float(np.linalg.norm(inp.p_s - self._p0)) > MOTION_M:
            return True
        return float(np.linalg.norm(log_so3(inp.R_s @ self._R0.T))) > MOTION_RAD

    def update(self, inp: TickInput) -> ModeOutput:
        v_s, tau, tau_c, ev, vib = self._parts(inp)
        if self._restart_due:
            self._restart_due = False
            self._start_execution(inp)
        if self.substate == "demonstrate":  # fully compliant: τ = 0 (seed 003 §IV)
            return ModeOutput(
                v_s=v_s,
                tau=np.zeros(6),
                tau_c=np.zeros(6),
                H=float(ev.H),
                H_terms=dict(ev.H_terms),
                vibration=np.zeros(4),
                dH_dq=ev.dH_dq,
                extras={"substate": "demonstrate", "n_demos": 0 if self.demos is None else self.demos.n},
            )
        if self._t_motion is None and self._moved(inp):
            self._t_motion = inp.t
        elif self._t_motion is not None and not inp.decoupled:
            self._elapsed += inp.dt  # the phase holds while the master is decoupled (clutch, hold)
        if not self._done and self._t_motion is not None:
            if inp.gripper_target_m <= CLOSE_WIDTH_M or inp.holding:
                self._end_execution(inp)  # it ends at the gripper's closing, as a demonstration does
            elif len(self._path_t) < MAX_SAMPLES:
                self._path_t.append(inp.t)
                self._path_p.append(inp.p_m)  # new arrays every tick: kept by reference
                self._path_R.append(inp.R_m)
        elif inp.holding:
            self._done = True
        tab = self._table  # of the current dataset and tuning (_check_table)
        want = 1.0 if (tab is not None and not inp.decoupled and not self._done) else 0.0
        step = inp.dt / FADE_S
        if want > 0.0 and self._fade == 0.0:
            self._E = TANK_J  # each engagement of the cue starts with a full tank (module docstring)
        self._fade = min(want, self._fade + step) if want > self._fade else max(want, self._fade - step)
        extras: dict[str, Any] = {
            "substate": "execute",
            "fade": self._fade,
            "n_demos": 0 if self.demos is None else self.demos.n,
            "dataset_version": None if self.demos is None else self.demos.version,
            "dataset": None if self.demos is None else self.demos.dataset,
            "executing": self._t_motion is not None and not self._done,
            **self._gain_info,
        }
        if tab is None:
            self._K[:] = 0.0
            extras.update(phase=0.0, step=0, tank_J=self._E, stiffness_N_per_m=0.0, tau_learn=[0.0] * 6)
        else:
            t = tab.table
            T = t.mean.shape[0]
            if self.mode_params.phase == "projection":
                i = learned.project_phase(t.mean[:, :3], inp.p_m, self._step, PROJECTION_WINDOW)
            else:
                i = learned.phase_index(self._elapsed, t.duration_s, T)
            self._step = i
            tau_learn, K, self._e_prev, self._E = kernels().tank_cue(
                t.mean[i, :3], tab.R_d[i], t.v_d[i], tab.K6[i], tab.B6[i], self._fade, self._K, self._e_prev,
                self._E, TANK_J, inp.p_m, inp.R_m, inp.v_m, inp.dt,
            )  # fmt: skip
            self._K = K
            tau = tau + tau_learn
            extras.update(
                phase=i / (T - 1),
                step=i,
                tank_J=self._E,
                stiffness_N_per_m=float(K[0, 0] + K[1, 1] + K[2, 2]) / 3.0,
                tau_learn=tau_learn.tolist(),
            )
        return ModeOutput(
            v_s=v_s,
            tau=tau,
            tau_c=tau_c,
            H=float(ev.H),
            H_terms=dict(ev.H_terms),
            vibration=vib,
            dH_dq=ev.dH_dq,
            extras=extras,
        )
