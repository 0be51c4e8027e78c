"""The camera arm (arm 2) keeps the gripper and the target object in view (seed 000 §III-E).

Every ``EVERY_N_TICKS`` ticks the cell calls :meth:`CameraArm.update`, which submits one
:func:`camera_step` job (``server.jobs``; in a worker process in realtime):

1. the 30 Hz tracker (``perception.tracker.Tracker``) gives the camera's *estimates* of the
   gripper and object poses (image noise, depth noise growing with distance, held between
   refreshes, lost when out of view or occluded); until the gripper has been seen once, arm 1's
   forward kinematics stands in for it (at the cell's home pose it is beside the camera);
2. IBVS (``control.ibvs.camera_arm_qdot``) turns the image points of the gripper and the object
   into joint velocities of arm 2 that keep both inside a margin of the image and at a viewing
   distance, with joint-limit avoidance in the null space;
3. the joint velocities are integrated into arm 2's servo targets over the next ``N`` ticks.

The job is a function of its inputs: the tracker's state (its noise generator, sample clock and
held estimates) travels in and out with it, and the simulation state as the MuJoCo ``qpos``
(kinematics recomputed in the job's process). :meth:`CameraArm.apply` takes the result on the
tick; a result from before the last :meth:`reset` is dropped.

The target object is the session's selected object, else the one nearest to the gripper. The
estimates (``estimates``) are what mode ``integral`` plans with (seed 000 §IV: fiducials at
30 Hz). ``status()`` is the wire summary (``state.camera``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

from control import ibvs
from perception import tracker
from scenes import Scene
from server import jobs as jobs_mod

EVERY_N_TICKS = 33  # IBVS at 30 Hz, the rate of the tracker (seed 000 §IV)
MARGIN_PX = 25


@dataclass(frozen=True)
class CameraStep:
    """What one :func:`camera_step` returns (picklable)."""

    generation: int
    tracker_state: Any  # perception.tracker.TrackerState
    estimates: dict[str, Any]  # name -> perception.tracker.PoseEstimate
    target: str | None
    q_des: np.ndarray | None  # (6,) arm 2's new servo targets, rad, or None (nothing to track)
    in_margin: bool | None

    def __reduce__(self) -> tuple[Any, ...]:
        # the estimates packed (perception.tracker.pack_estimates): it crosses from the worker
        # and goes into the trial record as a pickle, 30 times a second
        ts, est = self.tracker_state, self.estimates
        q_des = None if self.q_des is None else self.q_des.tolist()
        if isinstance(ts, tracker.TrackerState) and _same_estimates(est, ts.estimates):
            packed: tuple[Any, ...] = ()  # (the tracker's own: unpickled once, with its state)
        else:
            names, arr = tracker.pack_estimates(est)
            packed = (names, arr.tobytes())
        return _camera_step, (self.generation, ts, packed, self.target, q_des, self.in_margin)


def _same_estimates(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return len(a) == len(b) and all(a.get(k) is v for k, v in b.items())


def _camera_step(
    generation: int,
    tracker_state: Any,
    packed: tuple[Any, ...],
    target: str | None,
    q_des: list[float] | None,
    in_margin: bool | None,
) -> CameraStep:
    est = tracker.unpack_estimates(*packed) if packed else dict(tracker_state.estimates)
    q = None if q_des is None else np.array(q_des)
    return CameraStep(generation, tracker_state, est, target, q, in_margin)


class _Kit:
    """The per-process, per-scene tools of :func:`camera_step` (a scratch MjData, Pinocchio data)."""

    def __init__(self, scene: Scene) -> None:
        from perception import cameras

        self.scene = scene
        self.arm = scene.camera_arm
        self.data = mujoco.MjData(scene.mj_model)
        self.pin_data = self.arm.model.createData()
        self.tracker = tracker.Tracker(scene, seed=0)
        K = cameras.camera_intrinsics(scene, 320, 240)
        self.params = ibvs.IbvsParams.from_intrinsics(K, margin_px=MARGIN_PX)
        _, self.T_fc = cameras.camera_mount(scene, cameras.CAMERA)
        self.points_w = tracker.ibvs_points_w


@functools.lru_cache(maxsize=4)
def _kit(scene_name: str) -> _Kit:
    return _Kit(jobs_mod.scene(scene_name))


def camera_step(
    scene_name: str,
    generation: int,
    tracker_state: Any,
    t: float,
    qpos: np.ndarray,
    target: str | None,
    gripper_prior: np.ndarray,
    dt: float,
    enabled: bool,
) -> CameraStep:
    """One tracker refresh and IBVS step from the cell state ``qpos`` at time ``t`` (the job)."""
    kit = _kit(scene_name)
    data = kit.data
    data.qpos[:] = qpos
    mujoco.mj_kinematics(kit.scene.mj_model, data)
    mujoco.mj_camlight(kit.scene.mj_model, data)
    kit.tracker.restore(tracker_state)
    estimates = kit.tracker.update(t, data)
    state = kit.tracker.state()

    def result(q_des: np.ndarray | None = None, in_margin: bool | None = None) -> CameraStep:
        return CameraStep(generation, state, dict(estimates), target, q_des, in_margin)

    if not enabled or target is None:
        return result()
    try:
        pts = kit.points_w(kit.scene, estimates, target, gripper_prior_w=gripper_prior)
    except KeyError:
        return result()
    if len(pts) == 0:
        return result()
    arm = kit.arm
    q = np.array(qpos[arm.qpos_adr], dtype=float)
    cmd = ibvs.camera_arm_qdot(kit.params, arm.model, kit.pin_data, arm.tcp_frame_id, q, pts, T_fc=kit.T_fc)
    qdot = np.asarray(cmd.qdot, dtype=float)
    if not np.all(np.isfinite(qdot)):
        return result()
    return result(np.clip(q + qdot * dt, arm.q_min, arm.q_max), bool(np.all(cmd.in_margin)))


class CameraArm:
    """IBVS camera-arm controller of one cell (the tick owns it; the work runs as jobs)."""

    def __init__(self, scene: Scene, jobs: jobs_mod.JobRunner, seed: int = 0) -> None:
        self.scene = scene
        self.jobs = jobs
        self.arm = scene.camera_arm
        self._fresh_state = tracker.Tracker(scene, seed=0).state
        self.tracker_state = tracker.Tracker(scene, seed=seed).state()
        self.estimates: dict[str, Any] = {}
        self.target: str | None = None
        self.in_margin = False
        self.q_des = np.zeros(6)
        self.enabled = True
        self._generation = 0
        self._data: Any = None

    def reset(self, data: Any) -> None:
        self._data = data
        self.q_des = np.array(data.qpos[self.arm.qpos_adr], dtype=float)
        self.tracker_state = self._fresh_state()
        self.estimates = {}
        self.in_margin = False
        self._generation += 1
        self.jobs.forget("camera")

    def update(self, t: float, data: Any, target: str | None, gripper_prior: np.ndarray, dt: float) -> None:
        """Submit one IBVS step: refresh the estimates, move arm 2's servo targets for the next ``dt``."""
        self._data = data
        job = jobs_mod.Job(
            "camera",
            camera_step,
            (
                self.scene.name,
                self._generation,
                self.tracker_state,
                float(t),
                np.array(data.qpos, dtype=float),
                target,
                np.asarray(gripper_prior, dtype=float),
                float(dt),
                self.enabled,
            ),
        )
        self.jobs.submit(job, self.apply)

    def apply(self, res: Any) -> None:
        """Take a :class:`CameraStep` on the tick (stale or failed ones are dropped)."""
        if not isinstance(res, CameraStep) or res.generation != self._generation:
            return
        self.tracker_state = res.tracker_state
        self.estimates = res.estimates
        self.target = res.target
        if res.q_des is not None and self._data is not None:
            self.in_margin = bool(res.in_margin)
            self.q_des = res.q_des
            self._data.ctrl[self.arm.actuator_ids] = self.q_des

    def estimate(self, name: str) -> np.ndarray | None:
        """The camera's estimate of an object's centre or the gripper TCP (3,), or None if never seen."""
        e = self.estimates.get(name)
        if e is None or not np.all(np.isfinite(e.p_w)):
            return None
        return np.asarray(e.p_w, dtype=float)

    def status(self) -> dict[str, Any]:
        seen = {n: bool(e.visible) for n, e in self.estimates.items() if n == "gripper" or n == self.target}
        return {"target": self.target, "in_view": self.in_margin, "visible": seen}


def tcp_prior(model: pin.Model, data: pin.Data, frame_id: int) -> np.ndarray:
    """Arm 1's TCP position from its kinematics (already computed at the measured q)."""
    return np.array(data.oMf[frame_id].translation, dtype=float)


__all__ = ["CameraArm", "CameraStep", "EVERY_N_TICKS", "camera_step", "tcp_prior"]
