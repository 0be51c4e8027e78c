"""The cell's side of a trial record: its metadata, its segments' columns, one row per tick.

A :class:`TrialRecording` wraps one :class:`records.recorder.Recorder` (``records/``: the file
format, the writer thread, the store). The cell calls :meth:`TrialRecording.row` at the end of
every tick of the trial and :meth:`TrialRecording.event` for what the tick consumed (every
applied command, every slow-work result it applied) and what happened (grasp, lift, in bin,
release, watchdog). The columns (``records.columns``) are the base columns, the mode's cost
terms ``H_<term>``, the present objects' poses and the mode's own cue columns
(``Mode.record_fields``); a mode switch mid-trial starts a new segment.

Filling a row costs a few microseconds: every value is copied into one preallocated float64
row by a compiled kernel (``control.kernels.record_row``), which the recorder casts into its
float32 buffer.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from control.lazy import kernels
from control.rotations import matrix_to_quat
from records import columns as rc
from records.jsonable import to_json
from records.recorder import Recorder
from server import procs

if TYPE_CHECKING:
    from server.cell import Cell
    from server.modes import ModeOutput

_N_BASE = len(rc.base_columns())
_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


def command_event(msg: Any) -> dict[str, Any]:
    """A command as a JSON-able dict (pydantic messages by their dump, the cell's own by their fields)."""
    dump = getattr(msg, "model_dump", None)
    if dump is not None:
        return dict(dump(mode="json"))
    if dataclasses.is_dataclass(msg) and not isinstance(msg, type):
        fields = {f.name: to_json(getattr(msg, f.name)) for f in dataclasses.fields(msg)}
        return {"type": type(msg).__name__, **fields}
    return {"type": type(msg).__name__, "repr": repr(msg)}


class TrialRecording:
    """The record of one trial, fed by the cell (module docstring)."""

    def __init__(self, cell: Cell, trial_id: str, path: Path, meta: dict[str, Any], out: ModeOutput) -> None:
        self.trial_id = trial_id
        self.path = path
        self.meta = meta
        self.recorder = Recorder(path, meta, dt=float(meta["dt"]), thread_init=procs.drop_thread_priority)
        if cell.clock != "realtime":  # fast, lockstep: a failure to create the file shows at once
            self.recorder.wait_opened()
        scene = cell.scene
        self._cam_adr = np.asarray(scene.camera_arm.qpos_adr)
        self._bodies = np.array([scene.object(n).body_id for n in cell.present], dtype=np.int64)
        self._objects = tuple(cell.present)
        self._mode: str | None = None
        self._h_terms: tuple[str, ...] = ()
        self._row = np.zeros(0)
        self.start_segment(cell, out)

    @property
    def failed(self) -> str | None:
        return self.recorder.failed

    def start_segment(self, cell: Cell, out: ModeOutput) -> None:
        """Begin a segment with the current mode's columns (at trial start and after a mode switch)."""
        mode = cell.mode
        self._mode = cell.mode_name
        self._h_terms = tuple(out.H_terms)
        cols = rc.segment_columns(self._h_terms, self._objects, mode.record_columns())
        d = cell.sim.data
        a = self._cam_adr
        # views into MjData's own buffers (they stay valid: MuJoCo updates them in place)
        cam_q = d.qpos[int(a[0]) : int(a[0]) + 6] if np.array_equal(a, np.arange(a[0], a[0] + 6)) else None
        self._static = (cam_q, d.xpos, d.xquat, self._bodies)
        self._n_obj0 = _N_BASE + len(self._h_terms)
        self._n_mode0 = self._n_obj0 + 7 * len(self._objects)
        self._row = np.zeros(len(cols))
        self._scalars = np.zeros(6 + len(self._h_terms))
        self.recorder.segment(cols, cell.mode_name, cell.tick_count)

    def _put_pose(self, at: int, p: np.ndarray, R: np.ndarray) -> None:
        r = self._row
        r[at : at + 3] = p
        r[at + 3 : at + 7] = matrix_to_quat(R)

    def row(self, cell: Cell, out: ModeOutput, tau_h: np.ndarray, decoupled: bool) -> None:
        """The row of the tick just stepped (the compiled ``control.kernels.record_row``)."""
        if cell.mode_name != self._mode or tuple(out.H_terms) != self._h_terms:
            self.start_segment(cell, out)
        sim = cell.sim
        ms = cell.master_state
        p_s, R_s = sim.tcp_pose()
        sc = self._scalars
        sc[:6] = (out.H, sim.gripper_width_m, cell.clutch, cell.estop, cell.hold, decoupled)
        if self._h_terms:
            terms = out.H_terms
            sc[6:] = [terms[name] for name in self._h_terms]
        cam_q, xpos, xquat, bodies = self._static
        r = self._row
        kernels().record_row(
            r,
            sim.q,
            cam_q if cam_q is not None else sim.data.qpos[self._cam_adr],
            cell.p_hand,
            cell.R_hand,
            ms.p,
            ms.R,
            p_s,
            R_s,
            out.tau,
            out.tau_c,
            out.tau_g if out.tau_g is not None else _ZERO6,
            tau_h,
            out.vibration,
            sc,
            xpos,
            xquat,
            bodies,
        )
        if self._n_mode0 < len(r):
            r[self._n_mode0 :] = cell.mode.record_values(out)
        self.recorder.row(cell.tick_count, sim.t, r)

    def _fill_reference(self, cell: Cell, out: ModeOutput, tau_h: np.ndarray, decoupled: bool) -> np.ndarray:
        """The row :meth:`row` writes, in numpy (the reference the kernel is tested against)."""
        sim = cell.sim
        d = sim.data
        r = self._row
        r[0:6] = sim.q
        r[6:12] = d.qpos[self._cam_adr]
        self._put_pose(12, cell.p_hand, cell.R_hand)
        ms = cell.master_state
        self._put_pose(19, ms.p, ms.R)
        p_s, R_s = sim.tcp_pose()
        self._put_pose(26, p_s, R_s)
        r[33:39] = out.tau
        r[39:45] = out.tau_c
        if out.tau_g is not None:
            r[45:51] = out.tau_g
        else:
            r[45:51] = 0.0
        r[51:57] = tau_h
        r[57:61] = out.vibration
        r[61] = out.H
        r[62] = sim.gripper_width_m
        r[63] = cell.clutch
        r[64] = cell.estop
        r[65] = cell.hold
        r[66] = decoupled
        k = _N_BASE
        for name in self._h_terms:
            r[k] = out.H_terms[name]
            k += 1
        if len(self._bodies):
            n = len(self._bodies)
            block = r[self._n_obj0 : self._n_mode0].reshape(n, 7)
            block[:, :3] = d.xpos[self._bodies]
            block[:, 3:] = d.xquat[self._bodies]
        vals = cell.mode.record_values(out)
        if vals:
            r[self._n_mode0 :] = vals
        return r.copy()

    def event(self, tick: int, kind: str, data: Any) -> None:
        self.recorder.event(tick, kind, data)

    def blob(self, tick: int, kind: str, info: dict[str, Any], obj: Any) -> None:
        self.recorder.blob(tick, kind, info, obj)

    def close(self, summary: dict[str, Any], *, wait: bool) -> None:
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
