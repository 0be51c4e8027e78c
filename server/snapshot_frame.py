"""A snapshot packed for the shared slot: its numbers at fixed offsets, the rest in two small pickles.

The cell publishes a snapshot 250 times a second from its tick. Building the
:class:`server.snapshot.Snapshot` dataclass there (22 read-only array copies, five ``Pose`` objects,
``dataclasses.replace``) and pickling it cost about 225 µs a publish, half a tick. The tick now
fills one preallocated float64 block instead (:class:`Packer`), and the reader builds the dataclass
(:func:`unpack`), with its arrays as read-only views of the bytes it read.

A frame is four parts, written one after another into a slot of ``server.shm.SnapshotBuffer``::

    header (32 B, uint64): [bytes of the block, of the fast pickle, of the slow pickle, slow seq]
    block: float64, laid out by :class:`Layout`
    fast pickle: what is small and may change every tick (mode, H's terms, the mode's extras, ...)
    slow pickle: what changes rarely (the layout itself, health, the recording, the last trial's
                 summary), pickled again only when one of them is a new object; ``slow seq``
                 counts those, so that a reader unpickles it once per change

Integers (the tick, counters, ``guide_index``: −1 for None) and flags (1.0 / 0.0) are stored as
float64: exact below 2⁵³.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.snapshot import FloatArray, Health, Pose, RecordingStatus, Snapshot, TrialStatus

HEADER_WORDS = 4
HEADER_BYTES = 8 * HEADER_WORDS

#: The block's fixed part: (name, length). Then, per object of the scene, [present, position (3),
#: wxyz (4)]; then the geoms' positions (G, 3), their orientations (G, 4) and MuJoCo's qpos.
FIXED_FIELDS: tuple[tuple[str, int], ...] = (
    ("tick", 1),
    ("t", 1),
    ("H", 1),
    ("gripper_width_m", 1),
    ("clutch", 1),
    ("estop", 1),
    ("watchdog_hold", 1),
    ("trial_seq", 1),
    ("guide_index", 1),
    ("overruns", 1),
    ("q", 6),
    ("slave", 7),
    ("master", 7),
    ("hand", 7),
    ("tau_c", 6),
    ("tau", 6),
    ("vibration", 4),
    ("tau_g", 6),
    ("tau_h", 6),
    ("trial_active", 1),
    ("trial_elapsed_s", 1),
    ("trial_started", 1),
    ("trial_path_m", 1),
    ("trial_collisions", 1),
    ("trial_peak_force_N", 1),
)
OBJECT_WIDTH = 8


@dataclass(frozen=True)
class Layout:
    """Where each field lives in the block of one cell (its geoms, qpos and objects fix the size)."""

    n_geoms: int
    n_qpos: int
    objects: tuple[str, ...]
    at: dict[str, slice] = field(init=False, repr=False, compare=False)
    size: int = field(init=False, compare=False)

    def __post_init__(self) -> None:
        at: dict[str, slice] = {}
        k = 0
        for name, n in FIXED_FIELDS:
            at[name] = slice(k, k + n)
            k += n
        at["objects"] = slice(k, k + OBJECT_WIDTH * len(self.objects))
        k += OBJECT_WIDTH * len(self.objects)
        at["geom_xpos"] = slice(k, k + 3 * self.n_geoms)
        k += 3 * self.n_geoms
        at["geom_wxyz"] = slice(k, k + 4 * self.n_geoms)
        k += 4 * self.n_geoms
        at["qpos"] = slice(k, k + self.n_qpos)
        k += self.n_qpos
        object.__setattr__(self, "at", at)
        object.__setattr__(self, "size", k)

    def __reduce__(self) -> tuple[Any, ...]:
        return (Layout, (self.n_geoms, self.n_qpos, self.objects))


class Packer:
    """The writer's side: the block (``num``, filled by the cell) and the frame's other parts."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.num = np.zeros(layout.size)
        # views the cell writes through: no slicing on the tick
        at = layout.at
        self.view = {name: self.num[s] for name, s in at.items()}
        self.objects = self.num[at["objects"]].reshape(len(layout.objects), OBJECT_WIDTH)
        self.geom_xpos = self.num[at["geom_xpos"]].reshape(layout.n_geoms, 3)
        self.geom_wxyz = self.num[at["geom_wxyz"]].reshape(layout.n_geoms, 4)
        # slave, master, hand: consecutive rows of 7 (one kernel call writes them)
        assert at["master"].start == at["slave"].stop and at["hand"].start == at["master"].stop
        self.poses = self.num[at["slave"].start : at["hand"].stop].reshape(3, 7)
        self._header = np.zeros(HEADER_WORDS, dtype=np.uint64)
        self._fast = b""
        self._slow = b""
        self._slow_ids: tuple[int, ...] = ()
        self._slow_seq = 0
        self._slow_objs: tuple[Any, ...] = ()

    def set_meta(self, fast: tuple[Any, ...], slow: tuple[Health, RecordingStatus, Any, tuple[float, float]]) -> None:
        """This publish's small parts; the slow one is pickled again only if one of its objects is new."""
        self._fast = pickle.dumps(fast, protocol=pickle.HIGHEST_PROTOCOL)
        ids = tuple(id(o) for o in slow)
        if ids != self._slow_ids:
            self._slow_objs = slow  # keep them alive: a reused id() must not hide a change
            self._slow = pickle.dumps((self.layout, *slow), protocol=pickle.HIGHEST_PROTOCOL)
            self._slow_ids = ids
            self._slow_seq += 1

    def parts(self) -> tuple[memoryview, memoryview, bytes, bytes]:
        """The frame as the buffer copies it into a slot (no join)."""
        h = self._header
        h[0], h[1], h[2], h[3] = self.num.nbytes, len(self._fast), len(self._slow), self._slow_seq
        return h.data.cast("B"), self.num.data.cast("B"), self._fast, self._slow

    def frame(self) -> bytes:
        return b"".join(self.parts())


def _pose_of(a: FloatArray) -> Pose:
    return Pose(a[:3], a[3:7])


class Unpacker:
    """The reader's side: frames into snapshots, the slow part unpickled once per change."""

    def __init__(self) -> None:
        self._slow_seq = -1
        self._slow: tuple[Any, ...] = ()

    def unpack(self, data: bytes, **overrides: Any) -> Snapshot:
        """The snapshot of ``data`` (a frame), arrays as read-only views of it; ``overrides`` replace
        fields the reader knows better (the session's controller, perception, plan, trials)."""
        hdr = np.frombuffer(data, dtype=np.uint64, count=HEADER_WORDS)
        n_num, n_fast, n_slow, slow_seq = (int(x) for x in hdr)
        o_fast = HEADER_BYTES + n_num
        o_slow = o_fast + n_fast
        if slow_seq != self._slow_seq:
            self._slow = pickle.loads(data[o_slow : o_slow + n_slow])
            self._slow_seq = slow_seq
        layout, health, recording, trial_summary, bin_offset_m = self._slow
        (mode, clock, H_terms, task, grasped, in_bin, camera, mode_extras, selected_object) = pickle.loads(
            data[o_fast : o_fast + n_fast]
        )
        num = np.frombuffer(data, dtype=np.float64, count=n_num // 8, offset=HEADER_BYTES)
        at = layout.at
        s = {name: num[sl] for name, sl in at.items()}
        tick, t, H, width, clutch, estop, hold, trial_seq, guide, overruns = num[:10].tolist()
        objs = s["objects"].reshape(len(layout.objects), OBJECT_WIDTH)
        objects = {name: _pose_of(objs[i, 1:]) for i, name in enumerate(layout.objects) if objs[i, 0] > 0.5}
        trial = (
            TrialStatus(
                active=True,
                task=task,
                elapsed_s=float(s["trial_elapsed_s"][0]),
                started=bool(s["trial_started"][0]),
                grasped=grasped,
                in_bin=in_bin,
                path_m=float(s["trial_path_m"][0]),
                collisions=int(s["trial_collisions"][0]),
                peak_force_N=float(s["trial_peak_force_N"][0]),
            )
            if s["trial_active"][0] > 0.5
            else TrialStatus()
        )
        fields: dict[str, Any] = {
            "tick": int(tick),
            "t": t,
            "clock": clock,
            "mode": mode,
            "q": s["q"],
            "slave": _pose_of(s["slave"]),
            "master": _pose_of(s["master"]),
            "hand": _pose_of(s["hand"]),
            "H": H,
            "H_terms": H_terms,
            "tau_c": s["tau_c"],
            "tau": s["tau"],
            "vibration": s["vibration"],
            "gripper_width_m": width,
            "clutch": clutch > 0.5,
            "estop": estop > 0.5,
            "controller": None,
            "watchdog_hold": hold > 0.5,
            "trial": trial,
            "health": health,
            "geom_xpos": s["geom_xpos"].reshape(layout.n_geoms, 3),
            "geom_wxyz": s["geom_wxyz"].reshape(layout.n_geoms, 4),
            "objects": objects,
            "extras": {
                "tau_h": s["tau_h"].tolist(),
                "overruns": int(overruns),
                "camera": camera,
                "mode": mode_extras,
            },
            "qpos": s["qpos"],
            "plan": None,
            "trial_seq": int(trial_seq),
            "trial_summary": trial_summary,
            "tau_g": s["tau_g"],
            "guide_index": None if guide < 0 else int(guide),
            "selected_object": selected_object,
            "perception": None,
            "recording": recording,
            "bin_offset_m": bin_offset_m,
        }
        fields.update(overrides)
        return Snapshot(**fields)


__all__ = ["FIXED_FIELDS", "Layout", "Packer", "Unpacker"]
