"""The cell's side of a trial record: its metadata, its segments' columns, one row per tick.

A :class:`TrialRecording` wraps one :class:`records.recorder.Recorder` (``records/``: the file
format, the writer thread, the store). The cell calls :meth:`TrialRecording.row` at the end of
every tick of the trial and :meth:`TrialRecording.event` for what the tick consumed (every
applied command, every slow-work result it applied) and what happened (grasp, lift, in bin,
release, watchdog). The columns (``records.columns``) are the base columns, the mode's cost
terms ``H_<term>``, the present objects' poses and the mode's own cue columns
(``Mode.record_fields``); a mode switch mid-trial starts a new segment.

A row costs the tick the bytes of MuJoCo's ``qpos`` and references to its arrays (never
changed once made); every :data:`BUILD_TICKS` ticks the tick builds those rows at once
(:class:`_RowBuilder`: one join of the arrays' bytes, then one compiled kernel) and hands them to the
recorder, whose writer thread compresses and writes them. Object poses are their free joints' ``qpos`` (position and
quaternion in W after the step, like ``q``).
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from control.lazy import kernels
from control.rotations import matrix_to_quat
from records import columns as rc
from records.jsonable import to_json
from records.recorder import Recorder
from server import procs
from server.errors import ServerFault

if TYPE_CHECKING:
    from server.cell import Cell
    from server.modes import ModeOutput

_N_BASE = len(rc.base_columns())
_TICK_NUMBERS = 64  # control.kernels.RECORD_TICK_NUMBERS (checked by a test; the kernels load lazily)
#: rows are built this many ticks at a time on the tick (a vectorised build costs a tenth of a
#: row-by-row copy; building on the writer thread instead made it hold the GIL long enough, at
#: its lower priority, to stall the real-time tick: the build stays on the tick's side)
BUILD_TICKS = 32
_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


def command_event(msg: Any) -> dict[str, Any]:
    """A command as a JSON-able dict (pydantic messages by their dump, the cell's own by their fields;
    a command carrying pickled bytes, ``SetKept``, by their length: the cell records them as a blob)."""
    if isinstance(getattr(msg, "blob", None), bytes):
        return {"type": type(msg).__name__, "mode": getattr(msg, "mode", None), "blob_bytes": len(msg.blob)}
    dump = getattr(msg, "model_dump", None)
    if dump is not None:
        return dict(dump(mode="json"))
    if dataclasses.is_dataclass(msg) and not isinstance(msg, type):
        fields = {
            f.name: command_event(v) if hasattr(v, "model_dump") else to_json(v)
            for f in dataclasses.fields(msg)
            for v in (getattr(msg, f.name),)
        }
        return {"type": type(msg).__name__, **fields}
    return {"type": type(msg).__name__, "repr": repr(msg)}


def _float64_values(a: Any) -> np.ndarray:
    return np.frombuffer(a, np.float64) if isinstance(a, bytes) else np.asarray(a, np.float64).ravel()


class _RowBuilder:
    """Turns a few ticks' captures into the segment's float32 rows at once.

    A tick's capture is three appends: to ``arrays`` the bytes of MuJoCo's ``qpos`` and, by
    reference, ``p_hand, R_hand, p_m, R_m, p_s, R_s, τ, τ_c, τ_g, τ_h, vibration`` (arrays the tick
    never changes once made: the master state and the mode output are new objects every tick;
    ``test_recorded_rows_equal_the_tick_by_tick_reference_in_every_mode`` guards this); to
    ``scalars`` the tuple ``(H, clutch, estop, hold, decoupled, collision, *H terms)``; to ``outs``
    the mode output, when the mode records columns of its own. The build joins every array's
    bytes at once (``bytes.join`` over the buffers: a third of the cost of ``np.concatenate`` of
    many small arrays; it refuses a non-contiguous array, which is then copied the slow way) and
    hands the result to one compiled kernel (``control.kernels.record_rows``). Every array is
    float64 by the tick's construction; the count of numbers is checked.
    """

    def __init__(self, rec: TrialRecording, mode: Any, h_terms: tuple[str, ...], n_cols: int) -> None:
        self.qadr = rec._qadr
        self.obj_adr = np.asarray(rec._obj_adr, dtype=np.int64)
        self.mode = mode
        self.h_terms = h_terms
        self.n_cols = n_cols
        self.n_mode0 = _N_BASE + len(h_terms) + 7 * len(self.obj_adr)
        self.own_columns = self.n_mode0 < n_cols
        self.nq = rec._nq
        self.x_cols = self.nq + _TICK_NUMBERS

    def __call__(self, arrays: list[Any], scalars: list[tuple[Any, ...]], outs: list[Any]) -> np.ndarray:
        n = len(scalars)
        rows = np.empty((n, self.n_cols), np.float32)
        if n == 0:
            return rows
        try:
            X = np.frombuffer(b"".join(arrays), np.float64)
        except TypeError:  # an array not C-contiguous: copied the slow way
            X = np.concatenate([_float64_values(a) for a in arrays])
        if X.size != n * self.x_cols:
            raise ServerFault(f"record capture: {X.size} numbers for {n} ticks of {self.x_cols}")
        m = 6 + len(self.h_terms)
        scal = np.fromiter(itertools.chain.from_iterable(scalars), np.float64, n * m).reshape(n, m)
        kernels().record_rows(rows, X.reshape(n, self.x_cols), self.nq, self.qadr, self.obj_adr, scal)
        if self.own_columns:
            rows[:, self.n_mode0 :] = np.array([self.mode.record_values(o) for o in outs], dtype=float)
        return rows


#: MuJoCo's state of a trial's start: everything its integrator reads (``mj_getState``)
MJ_START_STATE = int(mujoco.mjtState.mjSTATE_INTEGRATION)


@dataclasses.dataclass(frozen=True)
class StartState:
    """The cell as a trial starts, before its first tick steps: the record's ``start_state`` blob.

    A readable summary of the start, for tools that read records without the console's code
    paths: ``tick`` is the cell's tick count as the trial starts (its first row is ``tick + 1``);
    ``mj_state`` is ``mujoco.mj_getState(…, MJ_START_STATE)`` (restore with ``mj_setState``);
    the rest is the cell's own state. Re-execution starts from the whole state instead (the
    ``cell_state`` blob beside it, ``server.reexecute``: the mode's filters and plans, the camera
    arm's tracker and the perception's grasp set are not in this one).
    """

    tick: int
    t: float
    mj_state: np.ndarray
    master_p: np.ndarray
    master_R: np.ndarray
    master_v: np.ndarray
    tau_prev: np.ndarray
    tau_h: np.ndarray
    p_hand: np.ndarray
    R_hand: np.ndarray
    hand_wrench_override: np.ndarray | None
    clutch: bool
    estop: bool
    hold: bool
    controlled: bool
    mode: str
    tuning: dict[str, Any]
    selected_object: str | None
    present: tuple[str, ...]
    seed: int

    @classmethod
    def of(cls, cell: Cell) -> StartState:
        sim = cell.sim
        state = np.empty(mujoco.mj_stateSize(sim.model, MJ_START_STATE))
        mujoco.mj_getState(sim.model, sim.data, state, MJ_START_STATE)
        ms = cell.master_state
        override = cell.hand_wrench_override
        return cls(
            tick=cell.tick_count,
            t=float(sim.data.time),
            mj_state=state,
            master_p=ms.p.copy(),
            master_R=ms.R.copy(),
            master_v=ms.v.copy(),
            tau_prev=cell.tau_prev.copy(),
            tau_h=cell.tau_h.copy(),
            p_hand=np.array(cell.p_hand, dtype=float),
            R_hand=np.array(cell.R_hand, dtype=float),
            hand_wrench_override=None if override is None else np.array(override, dtype=float),
            clutch=cell.clutch,
            estop=cell.estop,
            hold=cell.hold,
            controlled=cell.controlled,
            mode=cell.mode_name,
            tuning=dict(cell.tuning),
            selected_object=cell.selected_object,
            present=tuple(cell.present),
            seed=int(cell.seed),
        )

    def restore_physics(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Put MuJoCo's start state into ``data`` (of the same model)."""
        mujoco.mj_setState(model, data, np.asarray(self.mj_state, dtype=np.float64), MJ_START_STATE)


class TrialRecording:
    """The record of one trial, fed by the cell (module docstring)."""

    def __init__(self, cell: Cell, trial_id: str, path: Path, meta: dict[str, Any], out: ModeOutput) -> None:
        self.trial_id = trial_id
        self.path = path
        self.meta = meta
        # the writer thread runs in the real-time class one below the tick (a helper, server.procs):
        # it takes the GIL, and in the normal class it could be preempted while holding it,
        # stalling the real-time tick (priority inversion; bench_loop --trial, 30 s soaks: lateness
        # p99 0.87-2.26 ms in the normal class, 0.60-0.79 ms in the tick's, 0.36-0.56 ms with no
        # trial); it needs a few ms of CPU a second
        realtime = cell.clock == "realtime"
        self.recorder = Recorder(
            path, meta, dt=float(meta["dt"]), thread_setup=lambda: procs.helper_thread_priority(realtime)
        )
        if cell.clock != "realtime":  # fast, lockstep: a failure to create the file shows at once
            self.recorder.wait_opened()
        scene = cell.scene
        self._cam_adr = np.asarray(scene.camera_arm.qpos_adr)
        # qpos addresses: the gripper arm's joints, the camera arm's, the two fingers
        self._qadr = np.concatenate(
            [np.asarray(scene.gripper_arm.qpos_adr), self._cam_adr, np.asarray(scene.finger_qpos_adr)]
        ).astype(np.int64)
        # the objects' free joints: position and quaternion of each body in W, as MuJoCo steps them
        self._obj_adr = tuple(int(scene.object(n).qpos_adr) for n in cell.present)
        self._objects = tuple(cell.present)
        self._mode: str | None = None
        self._h_terms: tuple[str, ...] = ()
        self._n_cols = 0
        # the captures not yet built (fewer than BUILD_TICKS ticks; _RowBuilder)
        self._arrays: list[Any] = []
        self._scalars: list[tuple[Any, ...]] = []
        self._outs: list[Any] = []
        self._cap_tick0, self._cap_t0 = 0, 0.0
        self._qpos = cell.sim.data.qpos  # (a view of MjData's buffer, which the cell keeps for its life)
        self._nq = int(self._qpos.size)
        self._build: _RowBuilder | None = None
        self.start_segment(cell, out)

    @property
    def failed(self) -> str | None:
        return self.recorder.failed

    def start_segment(self, cell: Cell, out: ModeOutput) -> None:
        """Begin a segment with the current mode's columns (at trial start and after a mode switch)."""
        self.flush_rows()
        mode = cell.mode
        self._mode = cell.mode_name
        self._h_terms = tuple(out.H_terms)
        cols = rc.segment_columns(self._h_terms, self._objects, mode.record_columns())
        self._n_cols = len(cols)
        self._build = _RowBuilder(self, mode, self._h_terms, len(cols))
        self.recorder.segment(cols, cell.mode_name, cell.tick_count)

    def flush_rows(self) -> None:
        """Build the captured rows and hand them to the recorder (every BUILD_TICKS ticks, at a
        segment's end, at the trial's end)."""
        if self._scalars and self._build is not None:
            self.recorder.rows(self._cap_tick0, self._cap_t0, self._build(self._arrays, self._scalars, self._outs))
            self._arrays, self._scalars, self._outs = [], [], []

    def row(
        self,
        cell: Cell,
        out: ModeOutput,
        tau_h: np.ndarray,
        decoupled: bool,
        p_s: np.ndarray,
        R_s: np.ndarray,
        collision: bool,
    ) -> None:
        """The row of the tick just stepped (its TCP pose and collision flag as the tick has them):
        a capture, built with the next ones (:class:`_RowBuilder`)."""
        if cell.mode_name != self._mode or tuple(out.H_terms) != self._h_terms:  # (the terms in order)
            self.start_segment(cell, out)
        n = len(self._scalars)
        if n == 0:
            self._cap_tick0, self._cap_t0 = cell.tick_count, cell.sim.data.time
        elif cell.tick_count != self._cap_tick0 + n:  # not the next tick: a block of its own
            self.flush_rows()
            self._cap_tick0, self._cap_t0 = cell.tick_count, cell.sim.data.time
        ms = cell.master_state
        tau_g = out.tau_g
        self._arrays.extend(
            (
                self._qpos.tobytes(),
                cell.p_hand,
                cell.R_hand,
                ms.p,
                ms.R,
                p_s,
                R_s,
                out.tau,
                out.tau_c,
                _ZERO6 if tau_g is None else tau_g,
                tau_h,
                out.vibration,
            )
        )
        self._scalars.append((out.H, cell.clutch, cell.estop, cell.hold, decoupled, collision, *out.H_terms.values()))
        if self._build is not None and self._build.own_columns:
            self._outs.append(out)
        if n + 1 >= BUILD_TICKS:
            self.flush_rows()

    def reference_row(self, cell: Cell, out: ModeOutput, tau_h: np.ndarray, decoupled: bool) -> np.ndarray:
        """The row of this tick, one value at a time, float64 (the reference the builder is tested against)."""
        sim = cell.sim
        d = sim.data
        r = np.zeros(self._n_cols)

        def put_pose(at: int, p: np.ndarray, R: np.ndarray) -> None:
            r[at : at + 3] = p
            r[at + 3 : at + 7] = matrix_to_quat(R)

        r[0:6] = sim.q
        r[6:12] = d.qpos[self._cam_adr]
        put_pose(12, cell.p_hand, cell.R_hand)
        ms = cell.master_state
        put_pose(19, ms.p, ms.R)
        p_s, R_s = sim.tcp_pose()
        put_pose(26, p_s, R_s)
        r[33:39] = out.tau
        r[39:45] = out.tau_c
        r[45:51] = out.tau_g if out.tau_g is not None else 0.0
        r[51:57] = tau_h
        r[57:61] = out.vibration
        r[61] = out.H
        r[62] = sim.gripper_width_m
        r[63] = cell.clutch
        r[64] = cell.estop
        r[65] = cell.hold
        r[66] = decoupled
        r[67] = cell.monitor.collision
        k = _N_BASE
        for name in self._h_terms:
            r[k] = out.H_terms[name]
            k += 1
        for name in self._objects:
            a = cell.scene.object(name).qpos_adr
            r[k : k + 7] = d.qpos[a : a + 7]
            k += 7
        vals = cell.mode.record_values(out)
        if vals:
            r[k:] = vals
        return r

    def event(self, tick: int, kind: str, data: Any) -> None:
        self.recorder.event(tick, kind, data)

    def blob(self, tick: int, kind: str, info: dict[str, Any], obj: Any, pickled: bytes | None = None) -> None:
        self.recorder.blob(tick, kind, info, obj, pickled)

    def close(self, summary: dict[str, Any], *, wait: bool) -> None:
        self.flush_rows()
        self.recorder.close(summary, wait=wait)


def trial_meta(cell: Cell, trial_id: str, task: str, path: Path, extra: dict[str, Any]) -> dict[str, Any]:
    """The META block (and the store's row) of a trial starting now."""
    per = cell.perception.state
    return {
        "id": trial_id,
        "session": cell.id,
        "scene": cell.scene.name,
        "seed": cell.seed,
        "layout": {
            "objects": list(cell.present),
            "poses": {n: [*cell.sim.data.xpos[cell.scene.object(n).body_id].tolist()] for n in cell.present},
        },
        "mode": cell.mode_name,
        "clock": cell.clock,
        "tuning": to_json(cell.tuning),
        "grasp_set_id": per.grasp_set_id() if per.status == "ready" else None,
        "task": task,
        "started": time.time(),
        "t0": cell.sim.t,
        "tick0": cell.tick_count,
        "dt": cell.dt,
        "pid": cell.owner_pid,
        "record": str(path),
        "writer_pid": os.getpid(),
        **extra,
    }
