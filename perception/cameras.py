"""The cell's cameras: their intrinsics, mounts and poses, in the OpenCV camera convention.

This module owns where a scene camera is and how it images: the one MuJoCo-to-OpenCV axis
change :data:`MJ_TO_CV`, the camera's pinhole intrinsics from the MJCF's ``fovy``
(:func:`camera_intrinsics`, a :class:`control.camera_model.CameraIntrinsics`), its fixed mount
``T_fc`` on the TCP frame F of the arm carrying it (:func:`camera_mount`, from the MJCF) and its
pose ``T_wc`` (4, 4) world-from-camera either from a MuJoCo state (:func:`camera_pose`) or from
the arm's joint configuration by Pinocchio's forward kinematics (:func:`arm_camera_pose`,
``T_wc(q) = T_wf(q) T_fc``). Its users are the camera arm of seed 000 §III-E (the image,
:mod:`perception.camera`; the tracker, :mod:`perception.tracker`; IBVS in ``server.camera_arm``)
and the wrist RGB-D camera of the scan of seed 001 §3.1 (:mod:`perception.viewpoints`,
:mod:`perception.depth`). No seed equation.

Camera frame C (``docs/conventions.md``): z the optical axis forward, x right, y down. A MuJoCo
camera looks along its own −z with y up, so ``R_wc = R_w,mj · diag(1, −1, −1)`` (the x axes
agree, y and z flip). Frames as in :mod:`control`: ``T_ab`` the pose of b in a.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from control.camera_model import CameraIntrinsics
from control.rotations import homogeneous
from perception.errors import ParameterError, UnknownNameError
from scenes import ArmModel, Scene

__all__ = [
    "CAMERA",
    "MJ_TO_CV",
    "arm_camera_pose",
    "camera_id",
    "camera_intrinsics",
    "camera_mount",
    "camera_pose",
    "wrist_camera",
]

FloatArray = npt.NDArray[np.float64]

#: The camera arm's camera, the default of the camera image and of the tracker.
CAMERA = "a2_camera"
#: MuJoCo camera axes (x right, y up, looking along −z) to OpenCV (x right, y down, z forward).
MJ_TO_CV = np.diag([1.0, -1.0, -1.0])
MJ_TO_CV.setflags(write=False)


def wrist_camera(scene: Scene) -> str:
    """The name of the gripper arm's wrist RGB-D camera (``a1_wrist_rgbd`` in ``romans_cell``)."""
    return scene.gripper_arm.prefix + "wrist_rgbd"


def camera_id(scene: Scene, camera: str) -> int:
    """MuJoCo id of the camera named ``camera``; :class:`UnknownNameError` lists the scene's cameras."""
    if camera not in scene.cameras:
        raise UnknownNameError(f"scene {scene.name!r} has no camera {camera!r}; cameras: {sorted(scene.cameras)}")
    return scene.cameras[camera]


def camera_intrinsics(
    scene: Scene, width: int, height: int, camera: str = CAMERA, *, fovy_rad: float | None = None
) -> CameraIntrinsics:
    """Pinhole intrinsics of a MuJoCo camera rendered at ``width``×``height`` px (its ``cam_fovy``).

    ``fovy_rad`` (rad) overrides the MJCF's vertical field of view.
    """
    cid = camera_id(scene, camera)
    fovy = math.radians(float(scene.mj_model.cam_fovy[cid])) if fovy_rad is None else float(fovy_rad)
    return CameraIntrinsics.from_fovy(fovy_rad=fovy, width_px=int(width), height_px=int(height))


def camera_pose(scene: Scene, data: mujoco.MjData, camera: str = CAMERA) -> FloatArray:
    """``T_wc`` (4, 4) world-from-camera of a MuJoCo camera at the state ``data`` (OpenCV frame).

    ``R_wc = cam_xmat · diag(1, −1, −1)``, ``t_wc = cam_xpos`` (m); needs ``mj_kinematics`` (or
    ``mj_forward``) to have run on ``data``.
    """
    cid = camera_id(scene, camera)
    T = np.eye(4)
    T[:3, :3] = np.asarray(data.cam_xmat[cid], dtype=np.float64).reshape(3, 3) @ MJ_TO_CV
    T[:3, 3] = data.cam_xpos[cid]
    return T


def _quat_mat(quat: npt.ArrayLike) -> FloatArray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def camera_mount(scene: Scene, camera: str) -> tuple[ArmModel, FloatArray]:
    """The arm that carries ``camera`` and the camera's fixed mount ``T_fc`` (4, 4) on its TCP frame F.

    From the MJCF: the camera and the arm's TCP site are on one body b, so
    ``T_fc = T_bf⁻¹ T_bc`` with ``T_bc`` the camera (OpenCV frame) and ``T_bf`` the site in b.
    For ``a2_camera`` it is the identity (the camera sits on ``a2_tcp`` with axes x, −y, −z of
    the site). :class:`ParameterError` if no arm's TCP is on the camera's body.
    """
    m = scene.mj_model
    cam = camera_id(scene, camera)
    for arm in scene.arms:
        site = arm.tcp_site_id
        if m.cam_bodyid[cam] == m.site_bodyid[site]:
            T_bc = homogeneous(_quat_mat(m.cam_quat[cam]) @ MJ_TO_CV, np.array(m.cam_pos[cam], dtype=float))
            T_bf = homogeneous(_quat_mat(m.site_quat[site]), np.array(m.site_pos[site], dtype=float))
            return arm, np.asarray(np.linalg.solve(T_bf, T_bc), dtype=np.float64)
    raise ParameterError(f"camera {camera!r} must be mounted on the TCP site's body of one of the arms")


def arm_camera_pose(scene: Scene, q: npt.ArrayLike, camera: str) -> FloatArray:
    """``T_wc(q) = T_wf(q) T_fc`` (4, 4), OpenCV frame: the camera's pose with its arm at ``q`` (6,) rad.

    Pinocchio's forward kinematics of the arm that carries ``camera`` (:func:`camera_mount`),
    whatever the MuJoCo state; agrees with :func:`camera_pose` at the same configuration.
    """
    arm, T_fc = camera_mount(scene, camera)
    qa = np.asarray(q, dtype=float)
    if qa.shape != (6,) or not np.all(np.isfinite(qa)):
        raise ParameterError(f"q must be a finite (6,) joint configuration in rad, got shape {qa.shape}")
    pdata = arm.model.createData()
    pin.framesForwardKinematics(arm.model, pdata, qa)
    out: FloatArray = np.asarray(pdata.oMf[arm.tcp_frame_id].homogeneous) @ T_fc
    return out
