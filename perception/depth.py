"""The wrist RGB-D camera of the scan of seed 001 §3.1: ray-cast depth images with an SR300-like sensor model.

This module owns the recording of one view, "at each position, a new point cloud is recorded"
(seed 001 §3.1, ``shared/seeds/001_3c3a64885f4bcf6f.txt``): the wrist camera's pinhole model at
the scan's resolution (:func:`scan_camera`), the ray caster of the cell (:class:`RayCaster`,
MuJoCo's ``mj_multiRay`` on a copy of the model whose gripper arm is hidden but for its fingers)
and the depth image with the sensor model (:func:`render_depth`). No seed equation: the sensor
model is SR300-like (the paper's camera is not named).

- Pinhole ``f = (H/2) / tan(fovy/2)`` px, ``c_x = (W − 1)/2``, ``c_y = (H − 1)/2``
  (:class:`control.camera_model.CameraIntrinsics`); the ray of pixel ``(u, v)`` is
  ``r = ((u − c_x)/f, (v − c_y)/f, 1)`` so that the hit distance along ``r`` is the z-depth ``z``
  and ``p_C = z r`` (back-projection). ``T_wc`` (4, 4) the camera's pose, OpenCV frame
  (:func:`perception.cameras.arm_camera_pose`).
- Sensor model: ``z̃ = z + ε``, ``ε ~ N(0, (k z²)²)`` with ``k = noise_k_per_m`` (1.5e-3 /m:
  σ = 0.45 mm at 0.55 m); no return if ``z̃ ∉ [z_min, z_max]``, if the incidence angle
  ``θ = acos(−n·r̂)`` exceeds ``θ_max`` (75°), if the ray hits the gripper's own fingers, or at
  random with probability ``dropout_prob``.
"""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np
from numpy.typing import NDArray

from control.camera_model import CameraIntrinsics
from perception.cameras import arm_camera_pose, camera_intrinsics, wrist_camera
from perception.scan_params import ScanParams
from perception.workspace import arm_geoms, check_data
from scenes import Scene

__all__ = ["RayCaster", "render_depth", "scan_camera"]

FloatArray = NDArray[np.float64]

#: The geom group the gripper arm's own geoms are moved to in the ray-casting copy of the model.
_HIDDEN_GROUP = 5
_RAY_GROUPS = np.array([1, 1, 1, 1, 1, 0], dtype=np.uint8)


def scan_camera(scene: Scene, params: ScanParams) -> CameraIntrinsics:
    """The wrist camera's pinhole model at the resolution (and ``fovy_rad``, if given) of ``params``."""
    return camera_intrinsics(scene, params.width_px, params.height_px, wrist_camera(scene), fovy_rad=params.fovy_rad)


class RayCaster:
    """Ray casting of the cell (``mj_multiRay``) seen by the wrist camera (module docstring).

    A copy of the model has the gripper arm's geoms moved to a hidden group, except the fingers:
    a ray that hits a finger returns nothing (occlusion by the gripper). ``data`` is copied.
    """

    def __init__(self, scene: Scene, data: mujoco.MjData, params: ScanParams) -> None:
        self.scene = scene
        self.params = params
        self.camera = scan_camera(scene, params)
        m = copy.deepcopy(scene.mj_model)
        fingers = set(scene.finger_geom_ids)
        hidden = [g for g in arm_geoms(scene) if g not in fingers]
        m.geom_group[hidden] = _HIDDEN_GROUP
        self.m = m
        self.d = mujoco.MjData(m)
        self.d.qpos[:] = data.qpos
        self.occluder = np.zeros(m.ngeom + 1, dtype=bool)  # index −1 (no hit) maps to the last
        self.occluder[list(fingers)] = True
        self.rays = self.camera.rays()
        n = len(self.rays)
        self.geomid = np.zeros(n, dtype=np.int32)
        self.dist = np.zeros(n)
        self.normal = np.zeros(3 * n)
        self.cutoff = params.max_range_m * float(np.max(np.linalg.norm(self.rays, axis=1))) + 0.1

    def cast(self, q: FloatArray, T_wc: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.int32]]:
        """Exact z-depth (H, W) m (NaN: no hit or hidden), cos of the incidence angle (H, W), geom ids."""
        d = self.d
        d.qpos[self.scene.gripper_arm.qpos_adr] = q
        mujoco.mj_kinematics(self.m, d)
        vec = np.ascontiguousarray(self.rays @ T_wc[:3, :3].T)
        n = len(vec)
        mujoco.mj_multiRay(
            self.m,
            d,
            np.ascontiguousarray(T_wc[:3, 3]),
            vec.reshape(-1),
            _RAY_GROUPS,
            True,
            -1,
            self.geomid,
            self.dist,
            self.normal,
            n,
            self.cutoff,
        )
        gid = self.geomid.copy()
        z = self.dist.copy()
        hit = (gid >= 0) & ~self.occluder[gid]
        z[~hit] = np.nan
        nrm = self.normal.reshape(-1, 3)
        cos_inc = -np.einsum("ij,ij->i", nrm, vec) / np.linalg.norm(vec, axis=1)
        shape = (self.camera.height_px, self.camera.width_px)
        return z.reshape(shape), cos_inc.reshape(shape), gid.reshape(shape)

    def render(self, q: FloatArray, T_wc: FloatArray, rng: np.random.Generator | None) -> FloatArray:
        """Sensor-model depth (H, W) m with NaN for no return (see the module docstring)."""
        z, cos_inc, _ = self.cast(q, T_wc)
        p = self.params
        ok = np.isfinite(z) & (cos_inc >= math.cos(p.max_incidence_rad))
        if rng is not None:
            eps = rng.standard_normal(z.shape)
            drop = rng.random(z.shape) < p.dropout_prob
            z = z + p.noise_k_per_m * np.where(ok, z, 0.0) ** 2 * eps
            ok &= ~drop
        ok &= (z >= p.min_range_m) & (z <= p.max_range_m)
        return np.where(ok, z, np.nan)


def render_depth(
    scene: Scene,
    data: mujoco.MjData | None,
    q: FloatArray,
    params: ScanParams | None = None,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Depth image (H, W) m of the wrist camera with the arm at ``q`` (6,) rad; NaN: no return.

    The object layout is ``data``'s (default: home keyframe; never modified). With ``rng`` the
    sensor noise and random dropouts are drawn from it; with None the depth is exact (range,
    incidence and finger occlusion still apply). The camera pose is
    :func:`perception.cameras.arm_camera_pose` (which checks ``q``).
    """
    params = params or ScanParams()
    if data is None:
        data = scene.make_data()
    check_data(scene, data)
    T_wc = arm_camera_pose(scene, q, wrist_camera(scene))
    return RayCaster(scene, data, params).render(np.asarray(q, dtype=float), T_wc, rng)
