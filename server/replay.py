"""A recorded trial played back: the page's snapshots rebuilt from its record (the training issue, item 5).

:class:`Replay` reads one record (``records.reader``) and answers :meth:`Replay.snapshot_at`: the
``server.snapshot.Snapshot`` the page would have drawn at a time of the trial, so that the same
drawing code (``webui.cell_view``, the meters, the plots) redraws it. From the row at that time:

- MuJoCo's ``qpos`` is rebuilt from the recorded joints of both arms, the objects' free-joint
  poses and the gripper width (each finger at half of it: the record keeps the width, the two
  fingers' servos share one target), the objects not on the table where the trial's scene parks
  them; one ``mj_kinematics`` then gives every geom's world pose;
- the hand, master and slave poses, ``tau``, ``tau_c``, ``tau_g``, the vibration levels, H and
  its terms, the flags and the mode are the row's.

A trial that switched modes has several segments; time runs across them. :attr:`Replay.events`
lists what a trainer jumps to: the recorded grasps, releases, lifts, objects in the bin, each
start of a collision (the ``collision`` column rising), and the cue peaks (the largest local
maxima of |f_c|, at least :data:`PEAK_MIN_N` and :data:`PEAK_GAP_S` apart).
:meth:`Replay.series` gives the plots' signals over a window of the trial.

Reading a 60 s record and preparing its replay takes a fraction of a second
(``bench/bench_training.py`` prints it); each snapshot costs one ``mj_kinematics`` and a batched
quaternion product in numpy (a replay runs in the page's process, which does not load numba).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

import scenes
from control.rotations import quat_multiply_batch
from records import columns as C
from records.reader import read_record
from server.errors import ServerFault
from server.sim import Simulation
from server.snapshot import Health, Pose, Snapshot, TrialStatus, frozen_array

PEAK_MIN_N = 1.0  # a cue peak is at least this |f_c| (N)
PEAK_GAP_S = 1.0  # and this far from a higher one
PEAKS_MAX = 8
_EVENT_KINDS = ("grasp", "release", "lift", "in_bin")


@dataclass(frozen=True)
class Event:
    """A moment to jump to: ``t`` s from the trial's start, its ``kind`` and a label."""

    t: float
    kind: str
    label: str


class Replay:
    """One trial's record, ready to be played back (module docstring). Not thread-safe: one
    player (a page tab) owns it."""

    def __init__(self, path: Path, scene: scenes.Scene) -> None:
        rec = read_record(Path(path))
        self.meta = rec.meta
        self.trial_id = str(rec.meta.get("id", Path(path).stem))
        self.scene = scene
        segs = [s for s in rec.segments if len(s.ticks)]
        if not segs:
            raise ServerFault(f"trial {self.trial_id}: its record has no rows to replay")
        self._segs = segs
        self._t0 = float(segs[0].t[0])
        self._t = np.concatenate([s.t for s in segs]) - self._t0  # s from the first row
        self._seg_of = np.concatenate([np.full(len(s.ticks), k) for k, s in enumerate(segs)])
        self._row_of = np.concatenate([np.arange(len(s.ticks)) for s in segs])
        present = tuple(o.name for o in scene.objects if all(f"obj_{o.name}_p_x" in s.columns for s in segs))
        self._sim = Simulation(scene, int(rec.meta.get("seed", 0)), present)
        self._qpos0 = np.array(self._sim.data.qpos)
        self._geom_body = np.array(scene.mj_model.geom_bodyid, dtype=np.int64)
        self._cols = [{c: k for k, c in enumerate(s.columns)} for s in segs]  # name -> index, per segment
        self._maps = [self._qpos_map(idx, present) for idx in self._cols]
        self.duration_s = float(self._t[-1])
        self.events = self._events(rec.events, rec.meta)

    # ------------------------------------------------------------------ reading
    def _qpos_map(self, idx: dict[str, int], present: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, int]:
        """(qpos addresses, their column indices, the gripper width's column) of one segment."""
        adr: list[int] = []
        col: list[int] = []
        sc = self.scene
        for k, a in enumerate(sc.gripper_arm.qpos_adr):
            adr.append(int(a))
            col.append(idx[f"q{k + 1}"])
        for k, a in enumerate(sc.camera_arm.qpos_adr):
            adr.append(int(a))
            col.append(idx[f"cam_q{k + 1}"])
        for name in present:
            base = int(sc.object(name).qpos_adr)
            for j, s in enumerate(C.POSE_SUFFIXES):
                adr.append(base + j)
                col.append(idx[f"obj_{name}_{s}"])
        return np.array(adr, dtype=np.int64), np.array(col, dtype=np.int64), idx["gripper_width_m"]

    def _row(self, t: float) -> tuple[int, int, np.ndarray]:
        """(segment, its row, the row's values) of the last row at or before ``t``."""
        k = int(np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 1))
        seg, r = int(self._seg_of[k]), int(self._row_of[k])
        return seg, r, self._segs[seg].values[r].astype(np.float64)

    def time_of_tick(self, tick: int) -> float:
        for s in self._segs:
            if s.ticks[0] <= tick <= s.ticks[-1]:
                return float(s.t[tick - s.ticks[0]] - self._t0)
        first = self._segs[0].ticks[0]
        return 0.0 if tick < first else self.duration_s

    def _events(self, recorded: list[list[Any]], meta: dict[str, Any]) -> list[Event]:
        out: list[Event] = []
        for item in recorded:
            tick, kind, data = int(item[0]), str(item[1]), item[2] if len(item) > 2 else {}
            if kind in _EVENT_KINDS:
                obj = (data or {}).get("object", "")
                out.append(Event(self.time_of_tick(tick), kind, f"{kind} {obj}".strip()))
        collision = self.column("collision")
        rises = np.flatnonzero(np.diff((collision > 0.5).astype(np.int8)) == 1) + 1
        if len(collision) and collision[0] > 0.5:
            rises = np.concatenate([[0], rises])
        out += [Event(float(self._t[k]), "collision", "collision") for k in rises]
        f_c = np.linalg.norm(np.stack([self.column(f"tau_c_{s}") for s in ("fx", "fy", "fz")], axis=1), axis=1)
        for k in _peaks(self._t, f_c, PEAK_MIN_N, PEAK_GAP_S, PEAKS_MAX):
            out.append(Event(float(self._t[k]), "cue_peak", f"cue peak {f_c[k]:.1f} N"))
        return sorted(out, key=lambda e: e.t)

    def column(self, name: str) -> np.ndarray:
        """One column across the segments (float64; NaN where a segment lacks it)."""
        parts = []
        for s in self._segs:
            if name in s.columns:
                parts.append(s.values[:, s.columns.index(name)].astype(np.float64))
            else:
                parts.append(np.full(len(s.ticks), np.nan))
        return np.concatenate(parts)

    def series(self, t_from: float, t_to: float, names: tuple[str, ...], points: int = 200) -> dict[str, np.ndarray]:
        """``t`` and each named signal (a column, or ``|tau|``, ``|tau_c|``, ``|tau_g|``: a force's
        norm) at ``points`` times evenly over ``[t_from, t_to]`` (clipped to the trial)."""
        t = np.linspace(max(0.0, t_from), min(self.duration_s, max(t_to, t_from)), points)
        rows = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 1)
        out = {"t": t}
        for name in names:
            if name.startswith("|") and name.endswith("|"):
                w = name[1:-1]
                v = np.linalg.norm(np.stack([self.column(f"{w}_{s}") for s in ("fx", "fy", "fz")], axis=1), axis=1)
            else:
                v = self.column(name)
            out[name] = v[rows]
        return out

    # ------------------------------------------------------------------ snapshots
    def _geom_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Every geom's world pose after ``mj_kinematics``, as ``Simulation.geom_poses`` gives it
        (w ≥ 0), in numpy: the page's process does not load the compiled kernels (numba) for it."""
        d, m = self._sim.data, self.scene.mj_model
        q = quat_multiply_batch(d.xquat[self._geom_body], m.geom_quat)
        q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
        return np.array(d.geom_xpos), q

    def snapshot_at(self, t: float) -> Snapshot:
        """The snapshot of the trial ``t`` s after its first row (clipped to the trial)."""
        seg, r, row = self._row(t)
        s = self._segs[seg]
        cols = self._cols[seg]
        adr, col, width_col = self._maps[seg]
        d = self._sim.data
        d.qpos[:] = self._qpos0
        d.qpos[adr] = row[col]
        d.qpos[self.scene.finger_qpos_adr] = row[width_col] / 2.0
        mujoco.mj_kinematics(self.scene.mj_model, d)
        xpos, wxyz = self._geom_poses()

        def pose(prefix: str) -> Pose:
            p = np.array([row[cols[f"{prefix}_{x}"]] for x in C.POSE_SUFFIXES])
            q = p[3:] / max(float(np.linalg.norm(p[3:])), 1e-12)
            return Pose(position=frozen_array(p[:3]), wxyz=frozen_array(q))

        def wrench(prefix: str) -> np.ndarray:
            return frozen_array(np.array([row[cols[f"{prefix}_{x}"]] for x in C.WRENCH_SUFFIXES]))

        flag = {f: bool(row[cols[f]] > 0.5) for f in C.FLAGS}
        h_terms = {c[2:]: float(row[k]) for c, k in cols.items() if c.startswith("H_")}
        objects = {o.name: pose(f"obj_{o.name}") for o in self.scene.objects if f"obj_{o.name}_p_x" in cols}
        guide = cols.get("mode_guide_index")
        guide_index = int(row[guide]) if guide is not None and row[guide] >= 0 else None
        return Snapshot(
            tick=int(s.ticks[r]),
            t=float(np.clip(t, 0.0, self.duration_s)),
            clock=str(self.meta.get("clock", "realtime")),
            mode=s.mode,
            q=frozen_array(np.array([row[cols[f"q{i}"]] for i in range(1, 7)])),
            slave=pose("slave"),
            master=pose("master"),
            hand=pose("hand"),
            H=float(row[cols["H"]]),
            H_terms=h_terms,
            tau_c=wrench("tau_c"),
            tau=wrench("tau"),
            vibration=frozen_array(np.array([row[cols[f"vib_{i}"]] for i in range(4)])),
            gripper_width_m=float(row[width_col]),
            clutch=flag["clutch"],
            estop=flag["estop"],
            controller=None,
            watchdog_hold=flag["hold"],
            trial=TrialStatus(),
            health=Health(),
            geom_xpos=frozen_array(xpos),
            geom_wxyz=frozen_array(wxyz),
            objects=objects,
            tau_g=wrench("tau_g"),
            guide_index=guide_index,
            qpos=frozen_array(np.array(d.qpos)),
        )


def _peaks(t: np.ndarray, y: np.ndarray, floor: float, gap_s: float, most: int) -> list[int]:
    """Indices of the largest local maxima of ``y`` above ``floor``, each ``gap_s`` from a higher one."""
    if len(y) < 3:
        return []
    inner = np.flatnonzero((y[1:-1] >= y[:-2]) & (y[1:-1] > y[2:]) & (y[1:-1] >= floor)) + 1
    chosen: list[int] = []
    for k in inner[np.argsort(-y[inner], kind="stable")]:
        if all(abs(t[k] - t[j]) >= gap_s for j in chosen):
            chosen.append(int(k))
            if len(chosen) == most:
                break
    return sorted(chosen)
