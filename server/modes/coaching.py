"""Mode ``coaching``: speed-scaled DMPs with compliance adaptation along the path (seed 004).

Seed 004's robot is guided physically; here the master's handle is the body under impedance
control (``docs/conventions.md``): its reference ``p_l``, ``R_l`` comes from the SS-DMP of the
taught path (``control.ssdmp``), the operator's hand acts on it through the hand spring, and the
slave follows the handle through the coupling of mode ``teleop``, whose constraint cues still act::

    τ = τ_teleop + τ_coach,    τ_coach = K (x_l − x_m) + D (ẋ_l − ẋ_m)

with ``K = blockdiag(R_p diag(k_x, k_⊥y, k_⊥z) R_pᵀ, k_q I)`` (eq. 24 with ρ of eq. 26, or eq. 29
while the speed is taught) and ``D = 2 √m K^½`` (eq. 18, on the velocity relative to the reference).

- **Taught paths** are recorded trials tagged ``taught_path`` (the assistance off), from the first
  motion to the last (``server.demonstrations``, ``until="end"``); entering the mode with none gives
  ``mode_unavailable``. The SS-DMP is fitted from them by regression, ``Σ_1 = s₀ I`` (Algorithm 1,
  lines 1-2), and rolled out over :data:`TABLE_T` samples of nominal time as slow work.
- **A cycle** (Algorithm 1, lines 5-11) is armed when the handle rests (below
  :data:`START_SPEED_M_S`) within :data:`START_M` of the path's start and starts when it then
  moves (2 mm, the trials' first motion): an operator who leaves the handle at the start does not
  run, and teach, a cycle. The cue fades in over :data:`FADE_S`. Each tick advances the nominal time by
  ``dt/ν`` and looks the reference up; ``ln ν`` follows the tangential error (eq. 27) around the
  learned ``ν_l(s)``, within ``[ν_min, ν_max]``. The cycle ends at ``s ≤ s_min`` (the table's end):
  its samples of the handle's pose, ν and ζ are learned into the next cycle's table (eq. 19-22, 28,
  ``control.coaching.learn_cycle``) as slow work, and the path's version goes up. The handle's
  position is sampled without its error along the path (``p_m + e_xp t``): the seed iterates eq. 27
  until it converges, which leaves no such error; integrated once a tick, ν lags, and eq. 19 would
  learn the lag as a shift of the path along itself. (Projecting each sample onto the nearest point
  of the path instead was tried: it re-times the path, and the refitted DMP's speed then jumps.)
- **Sub-states** (``mode_substate``): ``cooperate`` (the default: eq. 24, ζ fixed at
  ``coaching_zeta``); ``teach_speed`` (eq. 29: stiff across the path; the cycle learns ν only);
  ``teach_path`` (τ = 0, the handle's path is recorded from its first motion and becomes the new
  path when the sub-state is left; too short a path is refused with why in ``teach_error``);
  ``coach`` (ζ from eq. 30 for the whole cycle). A cooperating cycle turns into ``coach`` by itself
  when the operator slows the reference below ``v₀`` where the learned speed is above it (by
:data:`COACH_SLOWER` at least, for :data:`COACH_HOLD_S`); it stays so
  until the cycle ends. While coaching, at ``ζ = ζ_max`` the reference follows the handle (§4.2):
  the stiffness is taken to zero, and back through the tank.
- **Passivity**: every change of K (along the path, with ρ, on fading, on following) goes through
  the energy tank ``control.tank.stiffness_tank`` (``kernels.tank_cue``), full at :data:`TANK_J`
  when the cue engages.
- The path, its covariances and ν survive a ``reset`` and a mode switch in the same cell
  (:meth:`Mode.kept`), and, once a cycle has learned them, the cell itself: the session keeps
  them in the store (``mode_kept``, under the dataset's version, :meth:`kept_key`) and a new cell
  (a new session, a restart, a crash) on the same taught paths takes them over (``SetKept``).

``extras`` (``state.mode_state``): ``substate`` (``coach`` once a cycle coaches), ``cycle_state``
(``waiting`` for the handle at the path's start, ``armed`` there at rest, ``running``,
``teaching``), ``s``, ``nu``, ``zeta``, ``k_x``, ``k_perp`` (2,), ``k_q``, ``v``, ``rho``, ``cycle``,
``path_version``, ``dataset_version``, ``dataset``, ``n_paths``, ``p_ref``, ``wxyz_ref``, ``frame`` (9,
column-major ``[t n b]``), ``p_sample`` (3,: the handle's position without its error along the
path, what the cycle learns from), ``tau_coach`` (6,), ``tank_J``, ``fade``, ``teach_error``.
Recorded per tick: ``tau_coach``, ``s``, ``nu``, ``zeta``, ``k_perp``, ``k_x``, ``p_ref``.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from control import coaching as C
from control.lazy import coaching_kernel
from control.master import MasterParams
from control.rotations import exp_so3, matrix_to_quat, matrix_to_quat_batch
from control.ssdmp import DMPParams
from scenes import Scene
from server.demonstrations import MIN_DURATION_S, MIN_PATH_M, R_REST, TAUGHT_TAG, DemonstrationSet
from server.jobs import Job, JobFailed
from server.metrics import MOTION_M
from server.modes.base import ModeOutput, TickInput
from server.modes.teleop import TeleopMode

TABLE_T = 2000  # samples of a cycle's table (nominal time)
TAUGHT_T = 400  # samples a taught path is resampled to
FADE_S = 0.5
KEPT_FORMAT = 1  # of what :meth:`CoachingMode.kept` holds; a change makes the stored paths unused
TANK_J = 0.5
START_M = 0.03  # a cycle starts with the handle this near the path's start
START_SPEED_M_S = 0.02  # ... and this slow (a handle passing through the start does not start one)
#: a cycle coaches once the operator has slowed the reference below v₀ by this factor on the learned
#: speed (ν ≥ 1.5 ν_l) where that speed is above v₀: the lag of an operator who keeps pace while the
#: path accelerates through v₀ (ν a few % above ν_l) must not start coaching
COACH_SLOWER = 1.5
COACH_HOLD_S = 0.25  # ... for this long (the handle's lag as a cycle starts is shorter)
MAX_SAMPLES = 600_000  # a cycle's or a taught path's samples kept (10 min at 1 kHz)
PATH_POINTS = 400  # points of the path sent to the page
_MASTER = MasterParams()
_DMP = DMPParams()
_ALPHA_S = _DMP.alpha_s


# ---------------------------------------------------------------- slow work
@dataclass(frozen=True, eq=False)
class PathTable:
    """A cycle's table and what it belongs to: the dataset's version, the path's version (0 for the
    taught path, +1 per learned cycle or re-teaching) and the token of the job that made it."""

    token: int
    dataset_version: str
    path_version: int
    table: C.CoachingTable
    zone: np.ndarray  # (T,) bool: where the cycle that made it coached (ζ > ζ_min)


Path3 = tuple[np.ndarray, np.ndarray, np.ndarray]  # (t (n,), P (n, 3), Q (n, 4)): a path over time


def fit_job(token: int, dataset_version: str, paths: list[Path3], params: C.CoachingParams) -> PathTable:
    """Slow work: the SS-DMP of the taught path(s) and its first table (``control.coaching.first_table``)."""
    tab = C.first_table(paths, params, TABLE_T, _DMP)
    return PathTable(token, dataset_version, 0, tab, np.zeros(TABLE_T, dtype=bool))


@dataclass(frozen=True, eq=False)
class Samples:
    """A cycle's samples as the tick keeps them (orientations as matrices: turned into
    quaternions in the slow work, off the tick)."""

    t: np.ndarray
    p_m: np.ndarray
    R_m: np.ndarray
    nu: np.ndarray
    zeta: np.ndarray


def learn_job(
    token: int, dataset_version: str, path_version: int, tab: C.CoachingTable, samples: Samples, learn_path: bool,
    params: C.CoachingParams,
) -> PathTable:  # fmt: skip
    """Slow work: Algorithm 1, lines 11-13 (``control.coaching.learn_cycle``)."""
    q = matrix_to_quat_batch(samples.R_m)
    cyc = C.Cycle(t=samples.t, p_m=samples.p_m, q_m=q, nu=samples.nu, zeta=samples.zeta)
    new = C.learn_cycle(tab, cyc, learn_path=learn_path, frame=params.frame, nu_bounds=(params.nu_min, params.nu_max))
    zone = np.interp(tab.t, cyc.t, cyc.zeta) > params.zeta_min + 1e-9 if learn_path else np.zeros(len(tab.t), bool)
    return PathTable(token, dataset_version, path_version + 1, new, zone)


def _paths_of(demos: DemonstrationSet) -> list[Path3]:
    """The taught paths as ``(t, P, Q)``: the demonstrations' handle features back to poses."""
    out = []
    for X, dur in zip(demos.X, demos.durations_s, strict=True):
        t = np.linspace(0.0, float(dur), X.shape[0])
        Q = np.stack([matrix_to_quat(exp_so3(phi) @ R_REST) for phi in X[:, 3:]])
        out.append((t, X[:, :3].copy(), Q))
    return out


def taught_path(t: list[float], P: list[np.ndarray], R: list[np.ndarray]) -> Path3 | str:
    """A path taught in the ``teach_path`` sub-state as ``(t, P, Q)`` resampled to :data:`TAUGHT_T`
    (the stationary tail cut off), or why it cannot be one."""
    if len(t) < 5:
        return "the handle did not move"
    ta = np.asarray(t) - t[0]
    Pa = np.asarray(P)
    away = np.flatnonzero(np.linalg.norm(Pa - Pa[-1], axis=1) > MOTION_M)
    end = len(ta) if not len(away) else min(len(ta), int(away[-1]) + 2)
    ta, Pa = ta[:end], Pa[:end]
    path = float(np.linalg.norm(np.diff(Pa, axis=0), axis=1).sum())
    dur = float(ta[-1]) if len(ta) else 0.0
    if dur < MIN_DURATION_S or path < MIN_PATH_M:
        return (
            f"a taught path needs at least {MIN_DURATION_S:g} s and {MIN_PATH_M * 100:g} cm from the first "
            f"motion to the last; this one has {dur:.2f} s and {path * 100:.1f} cm"
        )
    Q = matrix_to_quat_batch(np.asarray(R[:end]))
    for k in range(1, len(Q)):
        if Q[k] @ Q[k - 1] < 0.0:
            Q[k] = -Q[k]
    tt = np.linspace(0.0, dur, TAUGHT_T)
    Pr = np.stack([np.interp(tt, ta, Pa[:, j]) for j in range(3)], 1)
    Qr = np.stack([np.interp(tt, ta, Q[:, j]) for j in range(4)], 1)
    Qr /= np.linalg.norm(Qr, axis=1, keepdims=True)
    return tt, Pr, Qr


# ---------------------------------------------------------------- the mode
class CoachingMode(TeleopMode):
    """Seed 004's cooperation scheme on top of mode teleop (module docstring)."""

    name = "coaching"
    seed_ref = "seed 004 §2-4, eq. 2-30"
    slow_every_n_ticks = 50
    needs_demonstrations = True
    demonstration_tag = TAUGHT_TAG
    demonstration_T = TAUGHT_T
    demonstration_until = "end"
    demonstration_noun = "a taught path"
    has_plan = True  # the path is sent as a ``coaching_path``; plan_reset restarts the cycle
    substates = ("cooperate", "teach_speed", "teach_path", "coach")
    tuned_params = {**TeleopMode.tuned_params, "coaching_params": C.CoachingParams}
    record_fields = (
        ("tau_coach", 6), ("s", 1), ("nu", 1), ("zeta", 1), ("k_perp", 2), ("k_x", 1), ("p_ref", 3),
    )  # fmt: skip

    def __init__(self, scene: Scene, **kw: Any) -> None:
        super().__init__(scene, **kw)
        self.coaching_params = C.CoachingParams()
        self._packed_for: C.CoachingParams | None = None
        self._frames_for: C.CoachingTable | None = None
        self._params_crc: tuple[C.CoachingParams | None, str] = (None, "")
        self._frame_rows_arr = np.zeros((0, 9))
        self._packed_arr = np.zeros(len(C.PACKED))
        self.substate = "cooperate"
        self.demos: DemonstrationSet | None = None
        self._path: PathTable | None = None
        self._tokens = 0
        self._fit_asked: tuple[Any, ...] | None = None
        self._pending: Job | None = None  # a learning job not yet applied (asked again while due)
        self._pending_token = 0
        self._cycles = 0
        self._teach_error: str | None = None
        self._restart_due = False
        self._teach_reset()
        self._cycle_reset()

    # ------------------------------------------------------------------ interface
    def kept(self) -> Any:
        """The learned path survives a reset and a mode switch in this cell, with the learning of
        a cycle that has ended but not been applied yet (its job is asked for again)."""
        return (self._path, self._cycles, self._tokens, self._pending, self._pending_token)

    def restore(self, kept: Any) -> None:
        """Take a learned path of this dataset (and a learning pending on it), unless this instance
        has learned further."""
        path, cycles, tokens, pending, pending_token = kept
        if path is None or self.demos is None or path.dataset_version != self.demos.version:
            return
        if self._path is not None and self._path.path_version > path.path_version:
            return
        if path.table.frame_kind != self.coaching_params.frame:
            path = PathTable(path.token, path.dataset_version, path.path_version,
                             C.reframe(path.table, self.coaching_params.frame), path.zone)  # fmt: skip
        self._path, self._cycles, self._tokens = path, cycles, max(tokens, self._tokens)
        if pending is not None and self._pending is None:
            self._pending, self._pending_token = pending, pending_token
        if self._state != "waiting":
            self._cycle_reset()

    def kept_key(self) -> str | None:
        """A path some cycle has learned (version ≥ 1) outlives the cell, under its dataset's version
        (a first fit of the taught paths is made again from them)."""
        path = self._path
        if path is None or path.path_version < 1 or self.demos is None:
            return None
        return self.kept_key_of(self.demos)

    @classmethod
    def kept_key_of(cls, demos: DemonstrationSet) -> str | None:
        return f"{demos.version}:{KEPT_FORMAT}"

    def set_demonstrations(self, demos: DemonstrationSet | None) -> None:
        self.demos = demos
        if self._path is not None and (demos is None or self._path.dataset_version != demos.version):
            self._path = None

    def set_substate(self, substate: str) -> None:
        if substate == self.substate:
            return
        if self.substate == "teach_path":
            self._finish_teaching()
        self.substate = substate
        self._restart_due = True

    def _frame_rows(self, tab: C.CoachingTable) -> np.ndarray:
        """``tab.frame`` as (T, 9) rows, each frame column-major (``[t n b]``: the state's ``frame``)."""
        if self._frames_for is not tab:
            self._frame_rows_arr = np.ascontiguousarray(tab.frame.transpose(0, 2, 1)).reshape(len(tab.frame), 9)
            self._frames_for = tab
        return self._frame_rows_arr

    def _packed(self) -> np.ndarray:
        prm = self.coaching_params
        if self._packed_for is not prm:
            self._packed_arr = C.pack(prm, _MASTER.mass_kg, _MASTER.inertia_kgm2[0])
            self._packed_for = prm
        return self._packed_arr

    def tune(self, tuning: Mapping[str, Any]) -> None:
        """Apply the tuning; a new frame kind re-frames the path (what was learned is kept); new
        initial stiffnesses re-fit a path no cycle has learned on yet (they set its Σ_1)."""
        old = getattr(self, "coaching_params", None)
        super().tune(tuning)
        new, path = self.coaching_params, self._path
        if old is None or path is None:
            return
        if path.path_version == 0 and (old.k_init, old.k_q_init, old.k_o, old.eps) != (
            new.k_init, new.k_q_init, new.k_o, new.eps,
        ):  # fmt: skip
            self._fit_asked = None
            self._path = None
        elif old.frame != new.frame:
            table = C.reframe(path.table, new.frame)
            self._path = PathTable(path.token, path.dataset_version, path.path_version, table, path.zone)

    def reset(self, inp: TickInput) -> None:
        super().reset(inp)
        self._cycle_reset()
        self._teach_reset()

    def plan_reset(self, inp: TickInput) -> None:
        """Restart the cycle: wait for the handle at the path's start."""
        self._cycle_reset()

    def trial_info(self) -> dict[str, Any]:
        if self.demos is None:
            return {}
        return {
            "dataset_version": self.demos.version,
            "dataset": self.demos.dataset,
            "n_paths": self.demos.n,
            "path_version": None if self._path is None else self._path.path_version,
            "cycles": self._cycles,
        }

    # ------------------------------------------------------------------ state
    def _cycle_reset(self) -> None:
        self._state = "waiting"
        self._armed_at = np.zeros(3)
        self._tp = 0.0  # nominal time, s
        self._u = 0.0  # ln ν − ln ν_l(s)
        self._coaching = False
        self._slow_s = 0.0  # how long the operator has held the reference below v₀
        self._fade = 0.0
        self._K = np.zeros((6, 6))
        self._e_prev = np.zeros(6)
        self._E = TANK_J
        #: the cycle's samples: nominal time, handle position and orientation (matrices), ν, ζ
        self._samples: tuple[list[float], list[np.ndarray], list[np.ndarray], list[float], list[float]] = (
            [], [], [], [], [],
        )  # fmt: skip

    def _teach_reset(self) -> None:
        self._teach_p0: np.ndarray | None = None
        self._teach: tuple[list[float], list[np.ndarray], list[np.ndarray]] = ([], [], [])

    def _finish_teaching(self) -> None:
        t, P, R = self._teach
        got = taught_path(t, P, R)
        self._teach_reset()
        if isinstance(got, str):
            self._teach_error = got
            return
        self._teach_error = None
        if self.demos is not None:
            self._tokens += 1
            version = self.demos.version
            self._pending = Job("coaching_fit", fit_job, (self._tokens, version, [got], self.coaching_params))
            self._pending_token = self._tokens

    # ------------------------------------------------------------------ slow work
    def slow_job(self, inp: TickInput) -> Job | None:
        if self._pending is not None:
            return self._pending
        d = self.demos
        if d is None or self._path is not None:
            return None
        key = (d.version, self.coaching_params.frame)
        if key == self._fit_asked:
            return None
        self._fit_asked = key
        self._tokens += 1
        self._pending_token = self._tokens
        self._pending = Job("coaching_fit", fit_job, (self._tokens, d.version, _paths_of(d), self.coaching_params))
        return self._pending

    def apply_job(self, result: Any) -> None:
        """Take the table of the pending job (a stale one is dropped; a failure of the pending
        kind is not asked again). A cycle running on the old table restarts (its samples belong to
        that table, and the reference would jump under the stiffness the tank has paid for); a
        table made for another frame kind than the one tuned now is re-framed."""
        if not isinstance(result, PathTable):
            if isinstance(result, JobFailed) and self._pending is not None and result.kind == self._pending.kind:
                self._pending = None
            return
        if result.token != self._pending_token:
            return
        self._pending = None
        if self.demos is None or result.dataset_version != self.demos.version:
            return
        path_version = result.path_version
        if self._path is not None and result.path_version == 0:  # a re-taught path
            path_version = self._path.path_version + 1
        table = result.table
        if table.frame_kind != self.coaching_params.frame:
            table = C.reframe(table, self.coaching_params.frame)
        self._path = PathTable(result.token, result.dataset_version, path_version, table, result.zone)
        if self._state != "waiting":
            self._cycle_reset()

    def _end_cycle(self) -> None:
        path = self._path
        t, P, R, nu, zeta = self._samples
        self._cycles += 1
        refitting = self._pending is not None and self._pending.kind == "coaching_fit"
        if path is not None and len(t) >= 5 and not refitting:  # a path being replaced learns nothing
            cyc = Samples(t=np.array(t), p_m=np.array(P), R_m=np.array(R), nu=np.array(nu), zeta=np.array(zeta))
            self._tokens += 1
            self._pending_token = self._tokens
            learn_path = self.substate != "teach_speed"
            args = (self._tokens, path.dataset_version, path.path_version, path.table, cyc, learn_path)
            self._pending = Job("coaching_learn", learn_job, (*args, self.coaching_params))
        self._cycle_reset()

    # ------------------------------------------------------------------ the drawn path
    def plan_key(self, out: ModeOutput) -> str | None:
        p = self._path
        if p is None:
            return None
        prm = self.coaching_params
        if self._params_crc[0] is not prm:  # (asked at every publish: the repr only when the tuning changed)
            self._params_crc = (prm, f"{zlib.crc32(repr(prm).encode()):08x}")
        return f"coaching:{p.dataset_version}:{p.path_version}:{self._params_crc[1]}"

    def plan_message(self) -> dict[str, Any] | None:
        p, d = self._path, self.demos
        if p is None or d is None:
            return None
        tab, prm = p.table, self.coaching_params
        idx = np.unique(np.linspace(0, len(tab.t) - 1, PATH_POINTS).astype(int))
        k_perp = C.across_stiffness(tab.var[idx], prm.k_o, prm.eps, 1.0)
        return {
            "type": "coaching_path",
            "points": tab.p[idx].tolist(),
            "k_perp_N_per_m": k_perp.tolist(),
            "nu": tab.nu_l[idx].tolist(),
            "zone": p.zone[idx].astype(bool).tolist(),
            "k_max_N_per_m": prm.k_o / prm.eps,
            "duration_s": tab.duration,
            "path_version": p.path_version,
            "dataset_version": p.dataset_version,
            "n_paths": d.n,
            "cycles": self._cycles,
        }

    # ------------------------------------------------------------------ tick
    def _teach_tick(self, inp: TickInput) -> None:
        if self._teach_p0 is None:
            self._teach_p0 = inp.p_m.copy()
        t, P, R = self._teach
        if not t and float(np.linalg.norm(inp.p_m - self._teach_p0)) <= MOTION_M:
            return
        if len(t) < MAX_SAMPLES:
            t.append(inp.t)
            P.append(inp.p_m)
            R.append(inp.R_m)

    def update(self, inp: TickInput) -> ModeOutput:
        v_s, tau, tau_c, ev, vib = self._parts(inp)
        if self._restart_due:
            self._restart_due = False
            self._cycle_reset()
        base: dict[str, Any] = {
            "path_version": None if self._path is None else self._path.path_version,
            "dataset_version": None if self.demos is None else self.demos.version,
            "dataset": None if self.demos is None else self.demos.dataset,
            "n_paths": 0 if self.demos is None else self.demos.n,
            "cycle": self._cycles,
            "teach_error": self._teach_error,
        }
        if self.substate == "teach_path":  # compliant: τ = 0, the handle's path recorded
            self._teach_tick(inp)
            base.update(substate="teach_path", cycle_state="teaching", taught_s=len(self._teach[0]) * inp.dt)
            return ModeOutput(
                v_s=v_s, tau=np.zeros(6), tau_c=np.zeros(6), H=float(ev.H), H_terms=dict(ev.H_terms),
                vibration=np.zeros(4), dH_dq=ev.dH_dq, extras=base,
            )  # fmt: skip
        path = self._path
        if path is None:
            base.update(substate=self.substate, cycle_state="waiting")
            return ModeOutput(
                v_s=v_s, tau=tau, tau_c=tau_c, H=float(ev.H), H_terms=dict(ev.H_terms), vibration=vib,
                dH_dq=ev.dH_dq, extras=base,
            )  # fmt: skip
        tab, prm = path.table, self.coaching_params
        if (
            self._state == "waiting"
            and not inp.decoupled
            and float(np.linalg.norm(inp.p_m - tab.p[0])) < START_M
            and float(np.linalg.norm(inp.v_m[:3])) < START_SPEED_M_S
        ):
            self._state = "armed"  # at rest at the start: the cycle begins when the handle moves
            self._armed_at = inp.p_m.copy()
        elif self._state == "armed" and float(np.linalg.norm(inp.p_m - self._armed_at)) > MOTION_M:
            self._state = "running"
        running = self._state == "running"
        advance = running and not inp.decoupled
        want = 1.0 if advance else 0.0
        step = inp.dt / FADE_S
        if want > 0.0 and self._fade == 0.0:
            self._E = TANK_J
        self._fade = min(want, self._fade + step) if want > self._fade else max(want, self._fade - step)
        speed_gains = self.substate == "teach_speed"
        coaching = not speed_gains and (self._coaching or self.substate == "coach")
        tau_coach, self._K, self._e_prev, self._E, self._u, tp, rep = coaching_kernel().cycle_tick(
            tab.p, tab.dp, tab.nu_l, tab.frame, tab.var, tab.var_q, tab.R_ref, tab.omega, tab.duration,
            self._tp, self._u, self._packed(), speed_gains, coaching, advance, self._fade, self._K,
            self._e_prev, self._E, TANK_J, inp.p_m, inp.R_m, inp.v_m, inp.dt,
        )  # fmt: skip
        vals = rep.tolist()
        nu, v, rho, k_x, k_py, k_pz, k_q, zeta, e_xp, nu_l, i_f, speed_nominal = vals[:12]
        i = int(i_f)
        if not speed_gains:  # coach once the operator has held the reference below v₀ (module docstring)
            slowed = running and speed_nominal / nu_l >= prm.v0 > v and nu >= COACH_SLOWER * nu_l
            self._slow_s = self._slow_s + inp.dt if slowed else 0.0
            if self.substate == "cooperate" and not self._coaching and self._slow_s >= COACH_HOLD_S:
                self._coaching = True  # for the rest of the cycle, from the next tick
        if advance:
            t, P, R, N, Z = self._samples
            if len(t) < MAX_SAMPLES:
                t.append(self._tp)  # the phase these values were computed at
                # the handle's position without its error along the path (``p_sample``): eq. 27
                # iterated to convergence, as the seed does, leaves none; integrated once a tick
                # it lags, and eq. 19 would learn that lag as a shift of the path along itself
                P.append(vals[15:18])
                R.append(inp.R_m)  # new arrays every tick: kept by reference (quaternions in slow work)
                N.append(nu)
                Z.append(zeta)
            self._tp = tp
        duration = tab.duration
        extras = {
            **base,
            "substate": "coach" if coaching else self.substate,
            "cycle_state": self._state,
            "s": math.exp(-_ALPHA_S * min(self._tp, duration) / tab.dmp.tau),
            "nu": nu,
            "zeta": zeta,
            "v": v,
            "rho": rho,
            "k_x": k_x,
            "k_perp": [k_py, k_pz],
            "k_q": k_q,
            "p_ref": vals[12:15],
            "p_sample": vals[15:18],
            "wxyz_ref": tab.q[i].tolist(),
            "frame": self._frame_rows(tab)[i].tolist(),
            "tau_coach": tau_coach.tolist(),
            "tank_J": self._E,
            "fade": self._fade,
        }
        if running and self._tp >= duration:
            self._end_cycle()
        return ModeOutput(
            v_s=v_s, tau=tau + tau_coach, tau_c=tau_c, H=float(ev.H), H_terms=dict(ev.H_terms), vibration=vib,
            dH_dq=ev.dH_dq, extras=extras,
        )  # fmt: skip
