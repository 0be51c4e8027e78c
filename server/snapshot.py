"""The immutable snapshot that the loop publishes after every tick.

Readers (websocket senders, the viser page, tests) get the latest one with
``Session.snapshot()`` and never block the loop. Arrays in a snapshot are read-only
copies: a reader can keep one as long as it likes.

Frames and units follow ``docs/conventions.md``: world frame W, metres, radians, seconds,
newtons; quaternions (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def frozen_array(a: Any) -> FloatArray:
    """A read-only float64 copy of ``a``."""
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Pose:
    """A pose in the world frame: position (3,) m and unit quaternion wxyz (4,)."""

    position: FloatArray
    wxyz: FloatArray

    def to_wire(self) -> dict[str, list[float]]:
        return {"position": self.position.tolist(), "wxyz": self.wxyz.tolist()}


@dataclass(frozen=True)
class RecordingStatus:
    """The record of the current (or last) trial (``state.recording`` on the wire)."""

    state: str = "off"  # off | recording | failed
    trial_id: str | None = None
    message: str = ""

    def to_wire(self) -> dict[str, Any]:
        return {"state": self.state, "trial_id": self.trial_id, "message": self.message}


@dataclass(frozen=True)
class TrialStatus:
    """Live trial status (``state.trial`` on the wire)."""

    active: bool = False
    task: str | None = None
    elapsed_s: float = 0.0
    started: bool = False  # the slave has moved since trial_start
    grasped: tuple[str, ...] = ()
    in_bin: tuple[str, ...] = ()
    # live metrics so far (server.metrics.Trial): the gripper's path, collision onsets, peak |f_h|
    path_m: float = 0.0
    collisions: int = 0
    peak_force_N: float = 0.0

    def to_wire(self) -> dict[str, Any]:
        return {
            "active": self.active,
            "task": self.task,
            "elapsed_s": self.elapsed_s,
            "started": self.started,
            "grasped": list(self.grasped),
            "in_bin": list(self.in_bin),
            "path_m": self.path_m,
            "collisions": self.collisions,
            "peak_force_N": self.peak_force_N,
        }


@dataclass(frozen=True)
class Health:
    """Loop health: real-time factor, tick compute-time percentiles (s) over the last 4,096 ticks,
    lateness p99 and the whole-run figures of ``server.loop.HealthMeter.run_stats`` (``run``)."""

    rtf: float = 0.0
    tick_p50_s: float = 0.0
    tick_p99_s: float = 0.0
    ticks_per_s: float = 0.0
    late_p99_s: float = 0.0
    run: dict[str, Any] = field(default_factory=dict)

    def to_wire(self) -> dict[str, Any]:
        return {
            "rtf": self.rtf,
            "tick_p50_ms": self.tick_p50_s * 1e3,
            "tick_p99_ms": self.tick_p99_s * 1e3,
            "ticks_per_s": self.ticks_per_s,
            "late_p99_ms": self.late_p99_s * 1e3,
        }


@dataclass(frozen=True)
class Snapshot:
    """Everything a reader may show about one session after one tick."""

    tick: int
    t: float  # simulated time, s
    clock: str
    mode: str
    q: FloatArray  # (6,) gripper-arm joint positions, rad
    slave: Pose  # gripper TCP frame S
    master: Pose  # virtual master handle frame M (mapped into the world frame)
    hand: Pose  # the operator's hand (gizmo) pose
    H: float  # constraint cost H(q) of the active mode
    H_terms: dict[str, float]  # its terms, e.g. {"joint_limits": .., "singularity": ..}
    tau_c: FloatArray  # (6,) constraint cue wrench on the master, world frame [N, N·m]
    tau: FloatArray  # (6,) total feedback wrench on the master, world frame
    vibration: FloatArray  # (4,) bracelet motor levels 0..1
    gripper_width_m: float
    clutch: bool  # True = decoupled
    estop: bool
    controller: str | None  # client id holding control, or None
    watchdog_hold: bool  # realtime: controller silent > 200 ms, slave held
    trial: TrialStatus
    health: Health
    # Drawing data for the page: world poses of every MJCF geom, (G, 3) and (G, 4) wxyz.
    geom_xpos: FloatArray = field(repr=False)
    geom_wxyz: FloatArray = field(repr=False)
    # Object name -> world pose of each waste object.
    objects: dict[str, Pose] = field(default_factory=dict, repr=False)
    extras: dict[str, Any] = field(default_factory=dict, repr=False)  # mode-specific
    # The summary of the last finished trial and a counter that increments at each trial end:
    # a sender sends a ``trial`` message whenever ``trial_seq`` changed since its last look.
    trial_seq: int = 0
    trial_summary: dict[str, Any] | None = field(default=None, repr=False)
    tau_g: FloatArray = field(default_factory=lambda: frozen_array(np.zeros(6)))  # (6,) guidance part of tau
    guide_index: int | None = None  # the guiding grasp candidate (mode guided)
    selected_object: str | None = None  # mode fixed: the object pointed at
    # The session's perception (cloud, candidates); a sender sends ``grasps`` when its seq changed.
    perception: Any = field(default=None, repr=False)
    qpos: FloatArray | None = field(default=None, repr=False)  # the whole MuJoCo qpos (camera image)
    plan: dict[str, Any] | None = field(default=None, repr=False)  # mode integral's plan message
    recording: RecordingStatus = field(default_factory=RecordingStatus)
    bin_offset_m: tuple[float, float] = (0.0, 0.0)  # the bin's offset from its place (reset {bin_offset_m})

    def state_message(self, client_id: str | None = None) -> dict[str, Any]:
        """The wire ``state`` message (docs/protocol.md); ``controller`` is from ``client_id``'s view."""
        return {
            "type": "state",
            "tick": self.tick,
            "t": self.t,
            "clock": self.clock,
            "mode": self.mode,
            "q": self.q.tolist(),
            "slave": self.slave.to_wire(),
            "master": self.master.to_wire(),
            "hand": self.hand.to_wire(),
            "H": self.H,
            "H_terms": dict(self.H_terms),
            "tau_c": self.tau_c.tolist(),
            "tau": self.tau.tolist(),
            "vibration": self.vibration.tolist(),
            "gripper_width_m": self.gripper_width_m,
            "clutch": self.clutch,
            "estop": self.estop,
            "controller": client_id is not None and self.controller == client_id,
            "controlled": self.controller is not None,
            "watchdog_hold": self.watchdog_hold,
            "trial": self.trial.to_wire(),
            "recording": self.recording.to_wire(),
            "health": self.health.to_wire(),
            "objects": {k: v.to_wire() for k, v in self.objects.items()},
            "tau_g": self.tau_g.tolist(),
            "guide_index": self.guide_index,
            "selected_object": self.selected_object,
            "bin_offset_m": list(self.bin_offset_m),
            "camera": self.extras.get("camera"),
            "mode_state": self.extras.get("mode") or {},
            "perception": self.perception.wire_status()
            if self.perception is not None
            else {"status": "none", "progress": 0.0, "message": "", "seq": 0},
        }
