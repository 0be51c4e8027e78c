"""Trials and their metrics (seed 001 §4.3.3 / §4.4.3).

A trial is picking objects and releasing them in the bin. From the simulation each tick:

- *grasped*: both fingers touch the object;
- *lifted*: grasped and the object's body origin (on its bottom face) 1 cm or more above the table;
- *in bin*: the object's centre of mass is inside the bin region and it is not grasped.

Per trial: success (every task object in the bin), completion time (from the first slave motion,
i.e. the TCP 2 mm or 1° away from its pose at trial start, to the last release in the bin),
linear path length Σ‖Δp_s‖ and angular motion Σ‖log(R_k R_{k-1}ᵀ)‖ of the end-effector,
mean and peak operator force ‖f_h‖ (the hand's force on the master handle), time spent
clutched, collisions (onsets) and time in collision of the gripper arm with the environment (the
table, floor, pedestals, bin, camera arm) or an object other than the task's (a link touching any
object, a finger touching a non-task object). The per-tick record of a trial is
``server.recording`` / ``records``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from control.lazy import kernels
from scenes import Scene
from server.errors import ConfigError

FloatArray = NDArray[np.float64]

TASKS = {"cube": ("wooden_cube",), "all": None}  # None: every object of the scene
MOTION_M, MOTION_RAD = 2e-3, math.radians(1.0)  # the first motion: 2 mm or 1° from the start pose


class TickRecord(NamedTuple):
    """What the trial's metrics need from one tick (world frame, SI; a tuple: built every tick)."""

    t: float
    p_s: FloatArray  # (3,)
    R_s: FloatArray  # (3, 3)
    f_h: FloatArray  # (3,) operator's force on the handle
    clutch: bool
    dt: float
    collision: bool = False  # the gripper arm touches the environment or a non-target object


class Trial:
    """One running trial; fed every tick by the session."""

    def __init__(
        self,
        scene: Scene,
        task: str,
        index: int,
        first: TickRecord,
        present: tuple[str, ...] | None = None,
    ) -> None:
        if task not in TASKS:
            raise ConfigError(f"unknown task {task!r}; tasks: {sorted(TASKS)}")
        names = TASKS[task] or (present if present is not None else tuple(o.name for o in scene.objects))
        self.task = task
        self.index = index
        self.objects = [scene.object(n) for n in names]
        self.t_start = first.t
        self.p0, self.R0 = first.p_s.copy(), first.R_s.copy()
        self.prev_p, self.prev_R = first.p_s.copy(), first.R_s.copy()
        self.t_motion: float | None = None
        self.t_last_release: float | None = None
        self.path_m = 0.0
        self.angle_rad = 0.0
        self.force_sum = 0.0
        self.force_peak = 0.0
        self.ticks = 0
        self.clutched_s = 0.0
        self.grasped: frozenset[str] | set[str] = frozenset()
        self.lifted: frozenset[str] | set[str] = frozenset()
        self.in_bin: frozenset[str] | set[str] = frozenset()
        self._task_names = frozenset(o.name for o in self.objects)
        self.targets = sum(1 << i for i, o in enumerate(scene.objects) if o.name in self._task_names)
        self._states: ObjectStates | None = None  # the last tick's, as the monitor gave them
        self.collisions = 0  # collision onsets (ObjectMonitor.observe with the trial's targets)
        self.collision_s = 0.0
        self._colliding = False

    def update(
        self, rec: TickRecord, states: ObjectStates
    ) -> tuple[frozenset[str] | set[str], frozenset[str] | set[str], frozenset[str] | set[str]] | None:
        """Add one tick; if the task objects' grasped, lifted or in-bin sets changed, the sets before."""
        step = kernels().pose_distance
        dp, dth = step(rec.p_s, rec.R_s, self.prev_p, self.prev_R)
        if self.t_motion is None:
            d0, th0 = step(rec.p_s, rec.R_s, self.p0, self.R0)
            if d0 > MOTION_M or th0 > MOTION_RAD:
                self.t_motion = rec.t
        if self.t_motion is not None:
            self.path_m += dp
            self.angle_rad += dth
        self.prev_p, self.prev_R = rec.p_s, rec.R_s  # read-only arrays of the tick (server.sim)
        if rec.collision:
            if not self._colliding:
                self.collisions += 1
            self.collision_s += rec.dt
        self._colliding = rec.collision
        fx, fy, fz = rec.f_h[0], rec.f_h[1], rec.f_h[2]
        f = math.sqrt(fx * fx + fy * fy + fz * fz)
        self.force_sum += f
        self.force_peak = max(self.force_peak, f)
        self.ticks += 1
        if rec.clutch:
            self.clutched_s += rec.dt
        if states is self._states:  # the monitor answers the same object while nothing changes
            return None
        self._states = states
        grasped, lifted, in_bin = states
        task_names = self._task_names
        before = (self.grasped, self.lifted, self.in_bin)
        newly_in = (in_bin & task_names) - self.in_bin
        if newly_in:
            self.t_last_release = rec.t
        self.grasped = grasped & task_names
        self.lifted = self.lifted | (lifted & task_names)
        self.in_bin = in_bin & task_names
        return before if (self.grasped, self.lifted, self.in_bin) != before else None

    @property
    def success(self) -> bool:
        return len(self.in_bin) == len(self.objects)

    def elapsed(self, t: float) -> float:
        return t - self.t_start

    def finish(self, t: float, reason: str) -> dict[str, Any]:
        start = self.t_motion if self.t_motion is not None else self.t_start
        end = self.t_last_release if (self.success and self.t_last_release is not None) else t
        summary: dict[str, Any] = {
            "index": self.index,
            "task": self.task,
            "objects": [o.name for o in self.objects],
            "success": self.success,
            "reason": reason,
            "completion_time_s": float(end - start),
            "t_first_motion_s": None if self.t_motion is None else float(self.t_motion),
            "t_last_release_s": None if self.t_last_release is None else float(self.t_last_release),
            "linear_path_m": self.path_m,
            "angular_motion_rad": self.angle_rad,
            "mean_operator_force_N": self.force_sum / max(self.ticks, 1),
            "peak_operator_force_N": self.force_peak,
            "clutched_s": self.clutched_s,
            "collisions": self.collisions,
            "collision_s": self.collision_s,
            "ticks": self.ticks,
            "in_bin": sorted(self.in_bin),
            "lifted": sorted(self.lifted),
        }
        return summary


ObjectStates = tuple[frozenset[str], frozenset[str], frozenset[str]]  # (grasped, lifted, in bin)


class ObjectMonitor:
    """Grasped / lifted / in-bin detection from the simulation (compiled: it runs every tick of a trial).

    :meth:`observe` answers the same :data:`ObjectStates` object while the states do not change,
    so a caller sees a change by identity."""

    def __init__(self, scene: Scene) -> None:
        mj = scene.mj_model
        self.scene = scene
        self.names = tuple(o.name for o in scene.objects)
        if len(self.names) * kernels().STATE_BITS > 63:
            raise ConfigError(f"scene {scene.name!r}: {len(self.names)} objects; the monitor packs at most 21")
        self._packed = -1
        self._states: ObjectStates = (frozenset(), frozenset(), frozenset())
        self._views: tuple[Any, ...] = ()  # (MjData, xipos, xpos, bin centre, bin R): views, bound once
        self.bin_site = scene.bin_site_id
        self.bin_half = np.array(mj.site_size[scene.bin_site_id])
        self.body_ids = np.array([o.body_id for o in scene.objects], dtype=np.int64)
        # per geom: the index of the object it belongs to (−1: none) and its finger bit (1 left, 2 right)
        self._owner = np.full(mj.ngeom, -1, dtype=np.int64)
        for k, o in enumerate(scene.objects):
            self._owner[list(o.geom_ids)] = k
        self._finger = np.zeros(mj.ngeom, dtype=np.int64)
        self._left: frozenset[int] | None = None
        # per geom: 1 if it is the gripper arm's (fingers included); 1 if it is the environment
        # the arm must not touch (world: table, floor, pedestals; the bin; the camera arm)
        body_of = np.asarray(mj.geom_bodyid)
        body_name = [str(mj.body(int(b)).name) for b in body_of]
        prefix = scene.gripper_arm.prefix
        self._arm = np.array([n.startswith(prefix) for n in body_name], dtype=np.int64)
        env_bodies = {0, scene.bin_body_id}
        cam = scene.camera_arm.prefix
        env = [int(b) in env_bodies or n.startswith(cam) for b, n in zip(body_of, body_name, strict=True)]
        self._env = np.array(env, dtype=np.int64)
        self.collision = False  # at the last observe with targets

    def _finger_bits(self, sim: Any) -> NDArray[np.int64]:
        if self._left is not sim.left_finger_geoms:
            self._finger[:] = 0
            self._finger[list(sim.left_finger_geoms)] = 1
            self._finger[list(sim.right_finger_geoms)] = 2
            self._left = sim.left_finger_geoms
        return self._finger

    def observe(self, sim: Any, targets: int | None = None) -> ObjectStates:
        """(grasped, lifted, in bin) object names now (the compiled ``control.kernels.object_states``).

        With ``targets`` (bit ``k``: the scene's object ``k``, ``Trial.targets``) it also sets
        :attr:`collision` from the same contacts (``control.kernels.arm_collides``): any gripper-arm
        geom touching the environment, a link touching an object, or a finger touching an object
        not in ``targets``."""
        d = sim.data
        v = self._views
        if not v or v[0] is not d:  # views into MjData's own buffers: MuJoCo updates them in place
            s = self.bin_site
            v = self._views = (d, d.xipos, d.xpos, d.site_xpos[s], d.site_xmat[s].reshape(3, 3))
        k = kernels()
        geom, finger = d.contact.geom, self._finger_bits(sim)
        packed = k.object_states(geom, self._owner, finger, v[1], v[2], self.body_ids, v[3], v[4], self.bin_half)
        if targets is not None:
            self.collision = bool(k.arm_collides(geom, self._arm, self._env, self._owner, finger, targets))
        if packed != self._packed:
            self._packed = packed
            self._states = self._unpack(packed)
        return self._states

    def _unpack(self, packed: int) -> ObjectStates:
        k = kernels()
        names = self.names
        bits = [(packed >> (k.STATE_BITS * i)) & 7 for i in range(len(names))]
        return (
            frozenset(n for n, b in zip(names, bits, strict=True) if b & k.HELD),
            frozenset(n for n, b in zip(names, bits, strict=True) if b & k.LIFTED),
            frozenset(n for n, b in zip(names, bits, strict=True) if b & k.IN_BIN),
        )

    def _observe_reference(self, sim: Any) -> tuple[set[str], set[str], set[str]]:
        """:meth:`observe` in numpy (the reference the kernel is tested against)."""
        d = sim.data
        n = len(self.names)
        touch = np.zeros(n, dtype=np.int64)  # per object: the finger bits touching it
        if d.ncon:
            g = d.contact.geom  # (ncon, 2)
            finger = self._finger_bits(sim)
            for a, b in ((0, 1), (1, 0)):
                obj = self._owner[g[:, b]]
                bits = finger[g[:, a]]
                hit = (obj >= 0) & (bits > 0)
                if hit.any():
                    np.bitwise_or.at(touch, obj[hit], bits[hit])
        held = touch == 3
        centre = d.site_xpos[self.bin_site]
        R = d.site_xmat[self.bin_site].reshape(3, 3)
        local = (d.xipos[self.body_ids] - centre) @ R  # centres of mass in the bin's frame
        inside = np.all(np.abs(local) <= self.bin_half, axis=1) & ~held
        up = held & (d.xpos[self.body_ids, 2] > 0.01)  # body origins lie on the objects' bottom faces
        names = self.names
        return (
            {names[k] for k in np.flatnonzero(held)},
            {names[k] for k in np.flatnonzero(up)},
            {names[k] for k in np.flatnonzero(inside)},
        )
