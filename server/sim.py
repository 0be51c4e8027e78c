"""The simulated slave side: MuJoCo physics of the cell plus the arms' Pinocchio kinematics.

MuJoCo integrates everything (arms through position servos with gravity compensation, gripper
fingers through force-limited servos, objects through contacts and friction). Joint positions
are written directly only by :meth:`Simulation.reset`. Pinocchio gives the gripper arm's TCP pose
and Jacobian at the measured joint positions.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

import scenes
from control.lazy import kernels
from scenes import Scene
from server.errors import ConfigError

FloatArray = NDArray[np.float64]
PARK_XY = (-2.4, 2.4)  # m, on the floor, far from both arms and the scanned region
PARK_Z = -0.7495  # the floor plane is at z = -0.75; object origins are on their bottom faces
#: fixtures a reset may place (``reset {fixture}``): name -> (mocap body, height m, the object it lifts)
FIXTURES = {"box": ("box_fixture", 0.16, "wooden_cube")}
BIN_CLEARANCE_M = 0.02  # a moved bin keeps this far from every object's footprint on the table


def lay_out(scene: Scene, data: mujoco.MjData, seed: int) -> None:
    """The home keyframe in ``data``, the objects laid by ``seed`` (0: the authored layout)."""
    mujoco.mj_resetDataKeyframe(scene.mj_model, data, scene.home_key_id)
    if seed:
        scenes.relayout(scene, data, seed)


def bin_offset_problem(
    scene: Scene, data: mujoco.MjData, offset_m: tuple[float, float], present: tuple[str, ...]
) -> str | None:
    """Why the bin cannot stand ``offset_m`` (dx, dy) from its place in the scene with the layout
    in ``data`` (its footprint would leave the table top, or come within
    :data:`BIN_CLEARANCE_M` of a present object's footprint circle), or None if it can."""
    m = scene.mj_model
    dx, dy = float(offset_m[0]), float(offset_m[1])
    home = np.asarray(m.body_pos[scene.bin_body_id], dtype=float)
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) == scene.bin_body_id:
            c, half = np.asarray(m.geom_pos[g][:2]) + home[:2] + (dx, dy), np.asarray(m.geom_size[g][:2])
            lo, hi = np.minimum(lo, c - half), np.maximum(hi, c + half)
    t = scene.table_geom_id
    t_c, t_half = np.asarray(m.geom_pos[t][:2], dtype=float), np.asarray(m.geom_size[t][:2], dtype=float)
    if np.any(lo < t_c - t_half - 1e-9) or np.any(hi > t_c + t_half + 1e-9):
        return (
            f"bin_offset_m [{dx:g}, {dy:g}] puts the bin (x {lo[0]:.3f}..{hi[0]:.3f}, y {lo[1]:.3f}..{hi[1]:.3f} m) "
            f"off the table top (x {t_c[0] - t_half[0]:.3f}..{t_c[0] + t_half[0]:.3f}, "
            f"y {t_c[1] - t_half[1]:.3f}..{t_c[1] + t_half[1]:.3f} m)"
        )
    for o in scene.objects:
        if o.name not in present:
            continue
        p = np.asarray(data.qpos[o.qpos_adr : o.qpos_adr + 2], dtype=float)
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - p, p - hi)))  # from the footprint box
        if gap < o.footprint_radius_m + BIN_CLEARANCE_M:
            return (
                f"bin_offset_m [{dx:g}, {dy:g}] stands the bin on or within {BIN_CLEARANCE_M * 100:g} cm of "
                f"{o.name} at ({p[0]:.3f}, {p[1]:.3f}) m; move the bin elsewhere or reset with another seed or objects"
            )
    return None


class Simulation:
    """One MuJoCo world of a scene; not thread-safe (the loop owns it)."""

    def __init__(self, scene: Scene, seed: int = 0, objects: tuple[str, ...] | None = None) -> None:
        self.scene = scene
        self.model = scene.mj_model
        self.data = mujoco.MjData(self.model)
        self.arm = scene.gripper_arm
        self.pin_data = self.arm.model.createData()
        self.q_des = np.zeros(6)
        self.gripper_target_m = 0.08
        # the arm's qpos/qvel/ctrl addresses as slices where they are consecutive (MJCF order):
        # a slice is read without numpy's fancy-indexing overhead, every tick
        self._q_at = _as_slice(self.arm.qpos_adr)
        self._qdot_at = _as_slice(self.arm.dof_adr)
        self._ctrl_at = _as_slice(self.arm.actuator_ids)
        f0, f1 = (int(a) for a in scene.finger_qpos_adr)
        self._finger_at = (f0, f1)
        self._geom_body = np.array(self.model.geom_bodyid, dtype=np.int64)
        self._geom_quat_local = np.array(self.model.geom_quat, dtype=float)
        body_name = [str(self.model.body(int(self.model.geom_bodyid[g])).name) for g in range(self.model.ngeom)]
        self.left_finger_geoms = frozenset(g for g in scene.finger_geom_ids if "left" in body_name[g])
        self.right_finger_geoms = frozenset(scene.finger_geom_ids) - self.left_finger_geoms
        self.reset(seed, objects)

    # -- state changes -------------------------------------------------------------------
    def reset(
        self,
        seed: int = 0,
        objects: tuple[str, ...] | None = None,
        fixture: str | None = None,
        bin_offset_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """Home keyframe; seed 0 keeps the authored object layout, any other seed re-lays it.

        ``objects``: the names of the objects on the table (default: all); the others are parked
        on the floor outside the cell (``PARK_XY``), where nothing reaches or scans them.
        ``fixture`` (:data:`FIXTURES`): ``"box"`` stands the 16 cm box on the table under the
        wooden cube and the cube on it (seed 003 §VI's test condition); None parks it under the floor.
        ``bin_offset_m`` (dx, dy): the bin (a mocap body) stands that far from its place in the
        scene (seed 004 §4.3's moved goal; checked by :func:`bin_offset_problem` before).
        """
        lay_out(self.scene, self.data, seed)
        bin_mocap = int(self.model.body_mocapid[self.scene.bin_body_id])
        if bin_mocap >= 0:
            self.data.mocap_pos[bin_mocap] = self.model.body_pos[self.scene.bin_body_id] + (*bin_offset_m, 0.0)
        elif any(bin_offset_m):
            raise ConfigError(f"scene {self.scene.name!r}: its bin is not a mocap body, it cannot be moved")
        if fixture is not None:
            body, height, lifted = FIXTURES[fixture]
            o = self.scene.object(lifted)
            mocap = int(self.model.body(body).mocapid[0])
            x, y = self.data.qpos[o.qpos_adr : o.qpos_adr + 2]
            self.data.mocap_pos[mocap] = [x, y, 0.0]
            self.data.mocap_quat[mocap] = self.data.qpos[o.qpos_adr + 3 : o.qpos_adr + 7]
            self.data.qpos[o.qpos_adr + 2] += height
        present = set(objects) if objects is not None else {o.name for o in self.scene.objects}
        for k, o in enumerate(self.scene.objects):
            if o.name not in present:
                x, y = PARK_XY[0], PARK_XY[1] - 0.35 * k
                self.data.qpos[o.qpos_adr : o.qpos_adr + 7] = [x, y, PARK_Z, 1.0, 0.0, 0.0, 0.0]
                self.data.qvel[o.dof_adr : o.dof_adr + 6] = 0.0
        self.q_des = np.array(self.data.qpos[self.arm.qpos_adr], dtype=float)
        self.gripper_target_m = float(sum(self.data.qpos[self.scene.finger_qpos_adr]))
        self.data.ctrl[self.arm.actuator_ids] = self.q_des
        self.data.ctrl[self.scene.finger_actuator_ids] = self.gripper_target_m / 2
        cam = self.scene.camera_arm
        self.data.ctrl[cam.actuator_ids] = self.data.qpos[cam.qpos_adr]
        mujoco.mj_forward(self.model, self.data)
        self.update_kinematics()

    def set_joint_target(self, q_des: FloatArray) -> None:
        """Joint-space servo target of the gripper arm (rad), clipped to the joint limits."""
        np.minimum(np.maximum(q_des, self.arm.q_min), self.arm.q_max, out=self.q_des)
        self.data.ctrl[self._ctrl_at] = self.q_des

    def set_gripper_width(self, width_m: float) -> None:
        """Opening target 0..max width (m); the finger servos are force-limited in the MJCF."""
        w = float(np.clip(width_m, 0.0, self.scene.gripper_max_width_m))
        self.gripper_target_m = w
        self.data.ctrl[self.scene.finger_actuator_ids] = w / 2

    def step(self) -> None:
        mujoco.mj_step(self.model, self.data)
        self.update_kinematics()

    # -- readings ------------------------------------------------------------------------
    def update_kinematics(self) -> None:
        """Pinocchio FK and world-aligned TCP Jacobian at the measured q.

        The readings of the step (``q``, the TCP pose, its Jacobian) are taken here once, as
        read-only arrays, and returned by :attr:`q`, :meth:`tcp_pose` and :meth:`tcp_jacobian`
        until the next step (the tick reads each of them several times)."""
        m, d, fid = self.arm.model, self.pin_data, self.arm.tcp_frame_id
        q = self.data.qpos[self._q_at].copy()
        pin.computeJointJacobians(m, d, q)
        oMf = pin.updateFramePlacement(m, d, fid)  # (reading d.oMf[fid] costs 4 µs more)
        p_s, R_s = oMf.translation.copy(), oMf.rotation.copy()
        J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        for a in (q, p_s, R_s, J):
            a.setflags(write=False)
        self._q, self._p_s, self._R_s, self._J = q, p_s, R_s, J

    @property
    def t(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> FloatArray:
        """(6,) rad, the gripper arm's measured joints at the last step (read-only)."""
        return self._q

    @property
    def qdot(self) -> FloatArray:
        return self.data.qvel[self._qdot_at].copy()

    def tcp_pose(self) -> tuple[FloatArray, FloatArray]:
        """(p_s (3,), R_s (3, 3)) of the TCP frame S in W, from Pinocchio at the measured q (read-only)."""
        return self._p_s, self._R_s

    def tcp_jacobian(self) -> FloatArray:
        """(6, 6) TCP Jacobian, LOCAL_WORLD_ALIGNED: rows [v; ω] in W at the TCP point (read-only)."""
        return self._J

    @property
    def gripper_width_m(self) -> float:
        f0, f1 = self._finger_at
        qpos = self.data.qpos
        return float(qpos[f0] + qpos[f1])

    def object_pose(self, body_id: int) -> tuple[FloatArray, FloatArray]:
        """(position (3,), wxyz (4,)) of a body in W."""
        return self.data.xpos[body_id].copy(), self.data.xquat[body_id].copy()

    def geom_poses(self) -> tuple[FloatArray, FloatArray]:
        """World poses of every geom: (G, 3) positions and (G, 4) wxyz.

        A geom's world orientation is its body's times its own in the body (``xquat ⊗ geom_quat``),
        the product MuJoCo forms for ``geom_xmat``; one batched product instead of G conversions.
        """
        return self.data.geom_xpos.copy(), self.geom_quats()

    def geom_quats(self) -> FloatArray:
        """(G, 4) wxyz of every geom in W (:meth:`geom_poses`' orientations)."""
        # w ≥ 0, as mju_mat2Quat gives; compiled (control.kernels.geom_quats): the numpy version
        # (control.rotations.quat_multiply_batch) took about 15 times as long, 250 times a second
        q: FloatArray = kernels().geom_quats(self.data.xquat, self._geom_body, self._geom_quat_local)
        return q


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice if its entries are consecutive and increasing, else ``idx`` itself."""
    a = np.asarray(idx, dtype=int).ravel()
    if len(a) > 0 and np.array_equal(a, np.arange(a[0], a[0] + len(a))):
        return slice(int(a[0]), int(a[0]) + len(a))
    return a
