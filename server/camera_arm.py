"""The camera arm (arm 2) keeps the gripper and the target object in view (seed 000 §III-E).

Every ``EVERY_N_TICKS`` ticks the session calls :meth:`CameraArm.update`:

1. the 30 Hz tracker (``perception.camera.Tracker``) gives the camera's *estimates* of the
   gripper and object poses (image noise, depth noise growing with distance, held between
   refreshes, lost when out of view or occluded); until the gripper has been seen once, arm 1's
   forward kinematics stands in for it (at the cell's home pose it is beside the camera);
2. IBVS (``control.ibvs.camera_arm_qdot``) turns the image points of the gripper and the object
   into joint velocities of arm 2 that keep both inside a margin of the image and at a viewing
   distance, with joint-limit avoidance in the null space;
3. the joint velocities are integrated into arm 2's servo targets over the next ``N`` ticks.

The target object is the session's selected object, else the one nearest to the gripper. The
estimates (``estimates``) are what mode ``integral`` plans with (seed 000 §IV: fiducials at
30 Hz). ``status()`` is the wire summary (``state.camera``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from control import ibvs
from scenes import Scene

EVERY_N_TICKS = 33  # IBVS at 30 Hz, the rate of the tracker (seed 000 §IV)


class CameraArm:
    """IBVS camera-arm controller of one session (not thread-safe: the tick owns it)."""

    def __init__(self, scene: Scene, seed: int = 0) -> None:
        from perception import camera as cam

        self.scene = scene
        self.arm = scene.camera_arm
        self.pin_data = self.arm.model.createData()
        self.tracker = cam.Tracker(scene, seed=seed)
        K = cam.camera_intrinsics(scene, 320, 240)
        self.params = ibvs.IbvsParams.from_intrinsics(K, margin_px=25)
        self.T_fc = cam.tcp_to_camera(scene)
        self._points_w = cam.ibvs_points_w
        self.estimates: dict[str, Any] = {}
        self.target: str | None = None
        self.in_margin = False
        self.q_des = np.zeros(6)
        self.enabled = True

    def reset(self, data: Any) -> None:
        self.q_des = np.array(data.qpos[self.arm.qpos_adr], dtype=float)
        self.tracker = type(self.tracker)(self.scene, self.tracker.params, seed=0)
        self.estimates = {}
        self.in_margin = False

    def update(self, t: float, data: Any, target: str | None, gripper_prior: np.ndarray, dt: float) -> None:
        """One IBVS step: refresh the estimates, move arm 2's servo targets for the next ``dt``."""
        self.estimates = self.tracker.update(t, data)
        self.target = target
        if not self.enabled or target is None:
            return
        try:
            pts = self._points_w(self.scene, self.estimates, target, gripper_prior_w=gripper_prior)
        except KeyError:
            return
        if len(pts) == 0:
            return
        q = np.array(data.qpos[self.arm.qpos_adr], dtype=float)
        cmd = ibvs.camera_arm_qdot(
            self.params, self.arm.model, self.pin_data, self.arm.tcp_frame_id, q, pts, T_fc=self.T_fc
        )
        qdot = np.asarray(cmd.qdot, dtype=float)
        if not np.all(np.isfinite(qdot)):
            return
        self.in_margin = bool(np.all(cmd.in_margin))
        self.q_des = np.clip(q + qdot * dt, self.arm.q_min, self.arm.q_max)
        data.ctrl[self.arm.actuator_ids] = self.q_des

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


__all__ = ["CameraArm", "EVERY_N_TICKS", "tcp_prior"]
