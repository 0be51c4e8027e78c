"""Virtual RGB-D scan of the cell and multi-view ICP registration (seed 001 §3.1).

Seed 001 §3.1 (``shared/seeds/001_3c3a64885f4bcf6f.txt``): "we attached a RGB-D camera to the
end-effector of our robotic manipulator [...] and we performed an automated scanning of the
scene. The scanning routine iteratively builds a point cloud by driving the robot to 18
different pre-programmed positions around the scene. At each position, a new point cloud is
recorded and merged with the previous ones using the Iterative Closest Point (ICP) algorithm."
Here the robot is the gripper arm of the MuJoCo cell, the camera its wrist camera
``a1_wrist_rgbd``, and the recording a ray-cast depth image with an SR300-like sensor model.

Notation (frames as in ``docs/conventions.md``; SI units):

- ``W`` world (+z up, table top z = 0); ``S`` the gripper's TCP; ``C_i`` the camera at view
  ``i`` in the **OpenCV optical convention** (x right, y down, z forward). MuJoCo's camera
  frame looks along −z with y up: ``R_W_C = R_W_Cmj · diag(1, −1, −1)``.
- ``T_W_Ci = T_W_S(q_i) · T_S_C`` (4, 4): the true camera pose, forward kinematics of the arm's
  Pinocchio model at the joint configuration ``q_i`` (6,) rad times the fixed mount ``T_S_C``
  read from the MJCF.
- Viewpoints: camera centres ``c_i = a + r (cos e cos φ, cos e sin φ, sin e)`` on rings of
  elevation ``e`` around the look-at point ``a``, optical axis ``z_Ci ∥ a − c_i``; ``q_i`` by a
  damped-least-squares IK on the 5-D task (position, pointing; roll free) within the joint
  limits; a view that cannot be reached without collision is replaced by a higher/closer one
  or skipped (and reported).
- Pinhole ``f = (H/2) / tan(fovy/2)`` px, ``c_x = (W − 1)/2``, ``c_y = (H − 1)/2``; the ray of
  pixel ``(u, v)`` is ``r = ((u − c_x)/f, (v − c_y)/f, 1)`` so that the hit distance along ``r``
  is the z-depth ``z`` and ``p_C = z r`` (back-projection).
- Sensor model (SR300-like): ``z̃ = z + ε``, ``ε ~ N(0, (k z²)²)`` with ``k = noise_k_per_m``
  (1.5e-3 /m: σ = 0.45 mm at 0.55 m); no return if ``z̃ ∉ [z_min, z_max]``, if the incidence
  angle ``θ = acos(−n·r̂)`` exceeds ``θ_max`` (75°), if the ray hits the gripper's own fingers,
  or at random with probability ``dropout_prob``.
- Calibration error: the views are back-projected with the believed pose
  ``T̃_W_Ci = T_W_Ci · Δ_i``, ``Δ_i = (exp([δθ_i]×), δt_i)``, ``δθ_i ~ N(0, σ_θ²/3 · I)``,
  ``δt_i ~ N(0, σ_t²/3 · I)`` (so ``E‖δt‖² = σ_t²``), seeded per view.
- Registration (``shared/notes/references.md`` §6): per view voxel-downsample to ``v`` (for the
  merge) and ``2v`` (for registration: at ``2v`` it was as accurate here and 2.5 times
  cheaper), normals of the ``2v`` cloud (radius ``3v``) oriented toward the camera; pairwise
  point-to-plane ICP ``min_T Σ ρ((T p − q) · n_q)`` with Tukey's ``ρ`` (``k = d/3``), the
  source a normal-space sample of the ``2v`` cloud (at most 300 points per normal bin, so that
  the table does not drown the objects), coarse (``d_c``) then fine (``d_f = 1.5v``),
  initialised with ``T̃_W_Cj⁻¹ T̃_W_Ci``; odometry edges ``(i, i+1)`` and loop edges to the
  nearest views. Edge information ``Λ_ij = Σ_k J_kᵀ J_k``, ``J_k = [(T p_k × n_k)ᵀ, n_kᵀ]``
  over the fine correspondences (point-to-plane, in Open3D's ``[ω; v]`` order: unlike Open3D's
  point-to-point ``get_information_matrix_from_point_clouds`` it does not claim that a plane
  fixes the translation along itself). Pose graph ``min_X Σ e_ijᵀ Λ_ij e_ij``,
  ``e_ij ≈ log(T_ij⁻¹ X_j⁻¹ X_i)``, Levenberg–Marquardt (``global_optimization``). Every view
  also has a prior edge to a fixed world node, ``X_i ≈ T̃_W_Ci`` with
  ``Λ = σ_p² diag(3/σ_θ² I₃, 3/σ_t² I₃)`` (``σ_p`` the median point-to-plane ICP residual, as
  ``Λ_ij`` is in units of correspondences): the forward kinematics are unbiased measurements of
  the absolute poses, so the priors fix the gauge (their information-weighted mean, an error of
  about σ/√n) and the directions that the mostly planar scene leaves unobserved.
- Merge: ``X_i`` applied to the ``v`` clouds, crop box, voxel-downsample (``v``), normals
  estimated (radius ``2v``, at most 16 neighbours) and oriented outward: toward the mean
  direction to the cameras that saw the voxel.

The registration is evaluated against the simulator's truth (never used to make the cloud):
distances of the merged points to the true surfaces (meshes of the MuJoCo geoms), and the pose
errors ``‖t̂ − t‖`` (m), ``∠(R̂ᵀR)`` (rad) of the registered and of the believed poses, and the
registered poses' errors after removing their best common rigid offset ``G`` (``pose_relative_*``:
what ICP fixes; the gauge ``G`` itself is only known to about σ/√n from the priors).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
import open3d as o3d
import pinocchio as pin
from numpy.typing import NDArray
from scipy.spatial import cKDTree

import scenes
from control.rotations import exp_so3, log_so3
from perception.errors import ScanError
from perception.geom_mesh import geom_mesh
from scenes import ArmModel, Scene

__all__ = [
    "CACHE_MAX_ENTRIES",
    "FORMAT_VERSION",
    "PinholeCamera",
    "Registration",
    "ScanParams",
    "ScanResult",
    "ViewReport",
    "Viewpoint",
    "cache_key",
    "camera_model",
    "camera_pose",
    "default_cache_dir",
    "default_crop_box",
    "format_report",
    "plan_viewpoints",
    "register_views",
    "render_depth",
    "scan",
    "viewpoints",
]

FloatArray = NDArray[np.float64]
Progress = Callable[[int, int, str], None]

#: Bump when the algorithm or the cache layout changes (part of the cache key).
FORMAT_VERSION = 1
#: At most this many scans are kept in the cache directory (the most recently written).
CACHE_MAX_ENTRIES = 32
#: The geom group the gripper arm's own geoms are moved to in the ray-casting copy of the model.
_HIDDEN_GROUP = 5
_RAY_GROUPS = np.array([1, 1, 1, 1, 1, 0], dtype=np.uint8)
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])
_NORMAL_NN = 16
_NSS_PER_BIN = 300


class _ViewClouds(NamedTuple):
    fine: o3d.geometry.PointCloud  # voxel v, "normals" toward the camera: the merge
    coarse: o3d.geometry.PointCloud  # voxel 2v with normals: the ICP target
    source: o3d.geometry.PointCloud  # normal-space sample of coarse: the ICP source


_reg = o3d.pipelines.registration


# --------------------------------------------------------------------------------------------
# parameters and results
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScanParams:
    """Parameters of :func:`scan` (seed 001 §3.1); units in the names, validated on creation."""

    n_views: int = 18
    width_px: int = 320
    height_px: int = 240
    fovy_rad: float | None = None  # None: the wrist camera's fovy in the MJCF (55°)
    min_range_m: float = 0.2
    max_range_m: float = 1.5
    noise_k_per_m: float = 1.5e-3  # σ_z = k z²
    max_incidence_rad: float = math.radians(75.0)
    dropout_prob: float = 0.01
    calib_sigma_m: float = 0.004  # RMS norm of the per-view translation error
    calib_sigma_rad: float = math.radians(0.7)  # RMS angle of the per-view rotation error
    voxel_m: float = 0.004
    icp_coarse_m: float = 0.03  # coarse max correspondence distance (capture range of the calibration error)
    icp_fine_m: float | None = None  # None: 1.5 voxel_m
    icp_max_iter: int = 30
    min_fitness: float = 0.3  # an ICP edge with a lower fine fitness is dropped
    loop_neighbours: int = 3  # loop edges per view to its nearest views (camera centres)
    view_distance_m: float = 0.55
    view_elevations_rad: tuple[float, ...] = (math.radians(45.0), math.radians(70.0))
    look_at_m: tuple[float, float, float] | None = None  # None: centre of the layout region
    crop_box_m: tuple[float, float, float, float, float, float] | None = None  # x0 x1 y0 y1 z0 z1
    crop_height_m: float = 0.30  # height of the default crop box above the table top
    seed: int = 0

    def __post_init__(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ScanError(f"ScanParams: {what}")

        for name in ("n_views", "width_px", "height_px", "icp_max_iter", "loop_neighbours", "seed"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool), f"{name} must be an int, got {v!r}")
        need(2 <= self.n_views <= 200, f"n_views must be in [2, 200], got {self.n_views}")
        need(8 <= self.width_px <= 4096, f"width_px must be in [8, 4096], got {self.width_px}")
        need(8 <= self.height_px <= 4096, f"height_px must be in [8, 4096], got {self.height_px}")
        need(self.icp_max_iter >= 1, f"icp_max_iter must be >= 1, got {self.icp_max_iter}")
        need(self.loop_neighbours >= 0, f"loop_neighbours must be >= 0, got {self.loop_neighbours}")
        need(self.seed >= 0, f"seed must be >= 0, got {self.seed}")
        floats = {
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
            "noise_k_per_m": self.noise_k_per_m,
            "max_incidence_rad": self.max_incidence_rad,
            "dropout_prob": self.dropout_prob,
            "calib_sigma_m": self.calib_sigma_m,
            "calib_sigma_rad": self.calib_sigma_rad,
            "voxel_m": self.voxel_m,
            "icp_coarse_m": self.icp_coarse_m,
            "min_fitness": self.min_fitness,
            "view_distance_m": self.view_distance_m,
            "crop_height_m": self.crop_height_m,
        }
        for name, v in floats.items():
            need(isinstance(v, int | float) and math.isfinite(v), f"{name} must be a finite number, got {v!r}")
        need(
            0.0 < self.min_range_m < self.max_range_m,
            f"need 0 < min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}",
        )
        need(self.noise_k_per_m >= 0.0, f"noise_k_per_m must be >= 0, got {self.noise_k_per_m}")
        need(
            0.0 < self.max_incidence_rad <= math.pi / 2,
            f"max_incidence_rad must be in (0, π/2], got {self.max_incidence_rad}",
        )
        need(0.0 <= self.dropout_prob < 1.0, f"dropout_prob must be in [0, 1), got {self.dropout_prob}")
        need(self.calib_sigma_m >= 0.0, f"calib_sigma_m must be >= 0, got {self.calib_sigma_m}")
        need(0.0 <= self.calib_sigma_rad < 0.5, f"calib_sigma_rad must be in [0, 0.5) rad, got {self.calib_sigma_rad}")
        need(0.0005 <= self.voxel_m <= 0.05, f"voxel_m must be in [0.0005, 0.05] m, got {self.voxel_m}")
        need(self.icp_coarse_m > 0.0, f"icp_coarse_m must be > 0, got {self.icp_coarse_m}")
        if self.icp_fine_m is not None:
            need(
                math.isfinite(self.icp_fine_m) and 0.0 < self.icp_fine_m <= self.icp_coarse_m,
                f"icp_fine_m must be in (0, icp_coarse_m] or None, got {self.icp_fine_m}",
            )
        need(0.0 <= self.min_fitness <= 1.0, f"min_fitness must be in [0, 1], got {self.min_fitness}")
        need(
            self.min_range_m < self.view_distance_m < self.max_range_m,
            f"view_distance_m must lie in the sensor range, got {self.view_distance_m}",
        )
        need(self.crop_height_m > 0.0, f"crop_height_m must be > 0, got {self.crop_height_m}")
        if self.fovy_rad is not None:
            need(
                isinstance(self.fovy_rad, int | float) and 0.0 < self.fovy_rad < math.pi,
                f"fovy_rad must be in (0, π) or None, got {self.fovy_rad!r}",
            )
        els = self.view_elevations_rad
        need(
            isinstance(els, tuple) and 1 <= len(els) <= self.n_views,
            f"view_elevations_rad must be a tuple of 1..n_views angles, got {els!r}",
        )
        need(all(0.0 < e < math.pi / 2 for e in els), f"view_elevations_rad must lie in (0, π/2), got {els!r}")
        if self.look_at_m is not None:
            need(
                len(self.look_at_m) == 3 and all(map(math.isfinite, self.look_at_m)),
                f"look_at_m must be 3 finite numbers, got {self.look_at_m!r}",
            )
        if self.crop_box_m is not None:
            b = self.crop_box_m
            need(
                len(b) == 6 and all(map(math.isfinite, b)) and b[0] < b[1] and b[2] < b[3] and b[4] < b[5],
                f"crop_box_m must be (x0, x1, y0, y1, z0, z1) with x0 < x1, y0 < y1, z0 < z1, got {b!r}",
            )

    @property
    def icp_fine_distance_m(self) -> float:
        return self.icp_fine_m if self.icp_fine_m is not None else 1.5 * self.voxel_m


@dataclass(frozen=True, eq=False)
class ViewReport:
    """One view of a scan: where it was taken and how well it registered.

    ``fitness``, ``inlier_rmse_m`` and ``plane_rmse_m`` are the means over the accepted pairwise
    ICP edges that touch the view (fine stage); the pose errors compare the believed (``before``: forward
    kinematics with the injected calibration error) and the registered (``after``) camera poses
    with the true ones.
    """

    index: int
    q: FloatArray  # (6,) rad
    azimuth_rad: float
    elevation_rad: float
    distance_m: float
    fitness: float
    inlier_rmse_m: float  # Open3D's point-to-point RMSE of the inliers (includes the 2v spacing)
    plane_rmse_m: float  # point-to-plane RMS residual of the same correspondences
    n_points: int  # valid depth pixels in the crop box
    pose_error_before_m: float
    pose_error_before_deg: float
    pose_error_after_m: float
    pose_error_after_deg: float
    note: str = ""


@dataclass(frozen=True, eq=False)
class ScanResult:
    """The merged cloud of a scan and its report (seed 001 §3.1).

    ``points`` (N, 3) and ``normals`` (N, 3, unit, outward) in W; ``camera_poses`` (V, 4, 4) the
    registered ``T_W_Ci`` (OpenCV optical frames) of the views in ``views``;
    ``registration_error`` holds ``surface_{mean,median,p95,max}_m`` (merged cloud to the true
    surfaces), the same for the unregistered merge (``surface_before_*``) and for a merge with
    the true poses (``surface_true_pose_*``, the floor set by noise and voxels),
    ``pose_{before,after}_{mean,max}_{m,deg}``, ``noise_sigma_mean_m`` and edge counts;
    ``timings_s`` the stages of the original run; ``notes`` the replaced and skipped views.
    """

    points: FloatArray
    normals: FloatArray
    views: tuple[ViewReport, ...]
    registration_error: dict[str, float]
    duration_s: float
    from_cache: bool
    cache_key: str
    camera_poses: FloatArray
    timings_s: dict[str, float]
    notes: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class Viewpoint:
    """A planned view: joint configuration ``q`` (6,) rad and the camera centre it realises."""

    index: int
    q: FloatArray
    position_m: FloatArray  # (3,) camera centre c_i in W
    azimuth_rad: float
    elevation_rad: float
    distance_m: float
    note: str = ""


@dataclass(frozen=True, eq=False)
class Registration:
    """Output of :func:`register_views`.

    ``poses`` (V, 4, 4) the registered ``T_W_Ci``; ``points`` / ``normals`` (N, 3) the merged
    cloud in W; ``fitness`` / ``inlier_rmse_m`` / ``plane_rmse_m`` (V,) per view (mean over its
    accepted edges, NaN if none); ``edges`` (E, 2) the ICP edges kept by the pose graph (fine fitness at least
    ``min_fitness``, not pruned by its line process); ``timings_s`` per stage.
    """

    poses: FloatArray
    points: FloatArray
    normals: FloatArray
    fitness: FloatArray
    inlier_rmse_m: FloatArray
    plane_rmse_m: FloatArray
    edges: NDArray[np.int_]
    n_edges_tried: int
    timings_s: dict[str, float]


# --------------------------------------------------------------------------------------------
# camera model and kinematics
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics (px); rays and back-projection in the OpenCV optical frame."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    @classmethod
    def from_fovy(cls, width_px: int, height_px: int, fovy_rad: float) -> PinholeCamera:
        """Square pixels, ``f = (H/2)/tan(fovy/2)``, principal point at the image centre."""
        f = 0.5 * height_px / math.tan(0.5 * fovy_rad)
        return cls(width_px, height_px, f, f, 0.5 * (width_px - 1), 0.5 * (height_px - 1))

    def rays(self) -> FloatArray:
        """(H·W, 3) rays ``((u − c_x)/f_x, (v − c_y)/f_y, 1)``, row-major over (v, u)."""
        u, v = np.meshgrid(np.arange(self.width_px, dtype=float), np.arange(self.height_px, dtype=float))
        r = np.stack([(u - self.cx_px) / self.fx_px, (v - self.cy_px) / self.fy_px, np.ones_like(u)], axis=-1)
        return r.reshape(-1, 3)

    def backproject(self, depth: FloatArray) -> FloatArray:
        """(H, W, 3) points ``p_C = z r`` of a depth image (H, W) in m; NaN where depth is NaN."""
        depth = np.asarray(depth, dtype=float)
        if depth.shape != (self.height_px, self.width_px):
            raise ScanError(f"depth must have shape ({self.height_px}, {self.width_px}), got {depth.shape}")
        return np.asarray(self.rays().reshape(self.height_px, self.width_px, 3) * depth[..., None], dtype=np.float64)

    def project(self, points_c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixel coordinates (N, 2) ``(u, v)`` and depths (N,) of points (N, 3) in the camera frame."""
        p = np.asarray(points_c, dtype=float).reshape(-1, 3)
        z = p[:, 2]
        uv = np.stack([self.fx_px * p[:, 0] / z + self.cx_px, self.fy_px * p[:, 1] / z + self.cy_px], axis=1)
        return uv, z


def _wrist_camera_id(scene: Scene) -> int:
    name = scene.gripper_arm.prefix + "wrist_rgbd"
    if name not in scene.cameras:
        raise ScanError(f"scene {scene.name!r} has no wrist camera {name!r}; cameras: {sorted(scene.cameras)}")
    return scene.cameras[name]


def camera_model(scene: Scene, params: ScanParams) -> PinholeCamera:
    """The wrist camera's pinhole model at the resolution of ``params``."""
    fovy = params.fovy_rad
    if fovy is None:
        fovy = math.radians(float(scene.mj_model.cam_fovy[_wrist_camera_id(scene)]))
    return PinholeCamera.from_fovy(params.width_px, params.height_px, fovy)


def _pose(R: FloatArray, t: FloatArray) -> FloatArray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _quat_mat(quat: FloatArray) -> FloatArray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def _tcp_from_camera(scene: Scene) -> FloatArray:
    """Fixed mount ``T_S_C`` (4, 4) of the wrist camera (OpenCV frame) on the TCP, from the MJCF."""
    m = scene.mj_model
    cam = _wrist_camera_id(scene)
    site = scene.gripper_arm.tcp_site_id
    if m.cam_bodyid[cam] != m.site_bodyid[site]:
        raise ScanError("the wrist camera must be mounted on the TCP site's body")
    T_b_c = _pose(_quat_mat(m.cam_quat[cam]) @ _MJ_TO_CV, np.array(m.cam_pos[cam], dtype=float))
    T_b_s = _pose(_quat_mat(m.site_quat[site]), np.array(m.site_pos[site], dtype=float))
    return np.asarray(np.linalg.solve(T_b_s, T_b_c), dtype=np.float64)


def camera_pose(scene: Scene, q: FloatArray) -> FloatArray:
    """True camera pose ``T_W_C(q) = T_W_S(q) T_S_C`` (4, 4), OpenCV optical frame, by Pinocchio FK."""
    q = _check_q(scene.gripper_arm, q)
    arm = scene.gripper_arm
    pdata = arm.model.createData()
    pin.framesForwardKinematics(arm.model, pdata, q)
    return np.asarray(pdata.oMf[arm.tcp_frame_id].homogeneous) @ _tcp_from_camera(scene)


def _check_q(arm: ArmModel, q: FloatArray) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ScanError(f"q must be a finite (6,) joint configuration in rad, got shape {q.shape}")
    return q


def _pose_error(T_a: FloatArray, T_b: FloatArray) -> tuple[float, float]:
    """(‖t_a − t_b‖ m, ∠(R_aᵀ R_b) deg)."""
    dt = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    dr = float(np.linalg.norm(log_so3(T_a[:3, :3].T @ T_b[:3, :3])))
    return dt, math.degrees(dr)


# --------------------------------------------------------------------------------------------
# workspace
# --------------------------------------------------------------------------------------------
def _table_aabb(scene: Scene, data: mujoco.MjData | None = None) -> FloatArray:
    """(2, 3) world AABB of the table geom (from the compiled model at the given state)."""
    m = scene.mj_model
    g = scene.table_geom_id
    if data is None:
        data = scene.make_data()
    R = np.asarray(data.geom_xmat[g], dtype=float).reshape(3, 3)
    half = np.abs(R) @ np.asarray(m.geom_size[g], dtype=float)
    c = np.asarray(data.geom_xpos[g], dtype=float)
    return np.stack([c - half, c + half])


def default_crop_box(scene: Scene, params: ScanParams | None = None) -> tuple[float, float, float, float, float, float]:
    """Workspace box ``(x0, x1, y0, y1, z0, z1)`` m: the table top's extent, 1 cm below it to
    ``crop_height_m`` above it (``params.crop_box_m`` if given)."""
    params = params or ScanParams()
    if params.crop_box_m is not None:
        return params.crop_box_m
    lo, hi = _table_aabb(scene)
    top = float(hi[2])
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), top - 0.01, top + params.crop_height_m)


def _look_at(scene: Scene, params: ScanParams) -> FloatArray:
    if params.look_at_m is not None:
        return np.array(params.look_at_m, dtype=float)
    x0, x1, y0, y1 = scene.spec.layout_region
    top = float(_table_aabb(scene)[1, 2])
    return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), top])


def _in_box(points: FloatArray, box: Sequence[float], margin: float = 0.0) -> NDArray[np.bool_]:
    x0, x1, y0, y1, z0, z1 = box
    p = points
    return (
        (p[:, 0] >= x0 - margin)
        & (p[:, 0] <= x1 + margin)
        & (p[:, 1] >= y0 - margin)
        & (p[:, 1] <= y1 + margin)
        & (p[:, 2] >= z0 - margin)
        & (p[:, 2] <= z1 + margin)
    )


# --------------------------------------------------------------------------------------------
# viewpoints (inverse kinematics)
# --------------------------------------------------------------------------------------------
def _arm_geoms(scene: Scene) -> list[int]:
    """Geoms of the gripper arm (every body under its base)."""
    m = scene.mj_model
    root = int(m.body_rootid[m.body(scene.gripper_arm.prefix + "base").id])
    return [g for g in range(m.ngeom) if int(m.body_rootid[m.geom_bodyid[g]]) == root]


def _ik_view(
    arm: ArmModel, pdata: pin.Data, T_s_c: FloatArray, c_des: FloatArray, axis_des: FloatArray, q0: FloatArray
) -> FloatArray | None:
    """DLS IK on the 5-D task: camera centre at ``c_des`` (3,), optical axis along ``axis_des``.

    Rows: ``J_c = J_v − [r]× J_ω`` (camera point, ``r = c − p_S``) and ``[x_C; y_C]ᵀ J_ω``
    (pointing; roll about ``z_C`` free); errors ``c_des − c`` and ``[x_C; y_C]ᵀ (z_C × a)``;
    ``Δq = Jᵀ(JJᵀ + λ²I)⁻¹ e`` clipped to 0.3 rad per step and ``q`` to the joint limits.
    Returns ``q`` (6,) or None if it does not converge (1e-4 m, 1e-3 rad) in 150 steps.
    """
    q = q0.copy()
    fid = arm.tcp_frame_id
    lam2 = 1e-4
    for _ in range(150):
        pin.computeJointJacobians(arm.model, pdata, q)
        pin.updateFramePlacement(arm.model, pdata, fid)
        oMs = pdata.oMf[fid]
        T = np.asarray(oMs.homogeneous) @ T_s_c
        J = pin.getFrameJacobian(arm.model, pdata, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        c, x, y, z = T[:3, 3], T[:3, 0], T[:3, 1], T[:3, 2]
        r = c - np.asarray(oMs.translation)
        Jw = J[3:]
        Jc = J[:3] + np.cross(Jw.T, r).T  # v_c = v + ω × r
        e_p = c_des - c
        e_r = np.cross(z, axis_des)
        if np.linalg.norm(e_p) < 1e-4 and np.linalg.norm(e_r) < 1e-3 and float(z @ axis_des) > 0.0:
            return q
        A = np.vstack([Jc, x @ Jw, y @ Jw])
        e = np.concatenate([e_p, [x @ e_r, y @ e_r]])
        if float(z @ axis_des) < 0.0:  # pointing backwards: turn about x_C first
            e[3] = 1.0
        dq = A.T @ np.linalg.solve(A @ A.T + lam2 * np.eye(5), e)
        n = float(np.linalg.norm(dq))
        if n > 0.3:
            dq *= 0.3 / n
        q = np.clip(q + dq, arm.q_min, arm.q_max)
    return None


class _CollisionChecker:
    """Does the gripper arm at ``q`` penetrate anything else (table, objects, bin, other arm)?

    On a copy of the model the gripper arm's geoms get ``contype = 4``, ``conaffinity = 3``: with
    MuJoCo's rule ``(ct₁ & ca₂) | (ct₂ & ca₁)`` they then collide with every other geom (the
    cell's arms otherwise never collide with each other) but not among themselves. Contacts of
    the arm's base body (it stands on its pedestal) are ignored.
    """

    def __init__(self, scene: Scene, data: mujoco.MjData) -> None:
        self.scene = scene
        m = copy.deepcopy(scene.mj_model)
        arm = _arm_geoms(scene)
        m.geom_contype[arm] = 4
        m.geom_conaffinity[arm] = 3
        self.m = m
        self.d = mujoco.MjData(m)
        self.d.qpos[:] = data.qpos
        base = m.body(scene.gripper_arm.prefix + "base").id
        self.arm_moving = {g for g in arm if int(m.geom_bodyid[g]) != base}
        self.arm = set(arm)

    def free(self, q: FloatArray) -> bool:
        m, d = self.m, self.d
        d.qpos[self.scene.gripper_arm.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            one_moving = (g1 in self.arm_moving) != (g2 in self.arm_moving)
            if one_moving and not (g1 in self.arm and g2 in self.arm) and c.dist < 0.0:
                return False
        return True


def plan_viewpoints(
    scene: Scene, params: ScanParams | None = None, data: mujoco.MjData | None = None
) -> tuple[tuple[Viewpoint, ...], tuple[str, ...]]:
    """The pre-programmed views (seed 001 §3.1) and notes on the replaced or skipped ones.

    ``n_views`` camera centres on ``len(view_elevations_rad)`` rings around the look-at point
    (ring ``k`` of ``n_k`` views at azimuths ``φ = 2π (j + k/2)/n_k``, 0 = +x), each solved by
    :func:`_ik_view` from a few seeds and accepted if collision-free with ``data``'s layout
    (default: home keyframe). An unreachable view is retried at higher elevation (+10°, +20°,
    +30°, at most 85°) and 0.1 m closer; if none works it is skipped. Views are ordered ring by
    ring, by azimuth, so that consecutive views overlap (odometry edges).
    """
    params = params or ScanParams()
    if data is None:
        data = scene.make_data()
    arm = scene.gripper_arm
    pdata = arm.model.createData()
    T_s_c = _tcp_from_camera(scene)
    a = _look_at(scene, params)
    checker = _CollisionChecker(scene, data)
    rings = params.view_elevations_rad
    sizes = [params.n_views // len(rings) + (1 if k < params.n_views % len(rings) else 0) for k in range(len(rings))]
    seeds = [
        np.array(arm.q_home, dtype=float),
        np.array([0.0, -1.2, 2.6, 0.0, 1.2, 0.0]),
        np.array([0.0, -1.8, 2.9, 0.0, 0.6, 0.0]),
    ]
    views: list[Viewpoint] = []
    notes: list[str] = []
    index = 0
    for k, (e0, n_k) in enumerate(zip(rings, sizes, strict=True)):
        for j in range(n_k):
            phi = 2.0 * math.pi * (j + 0.5 * k) / n_k
            phi = math.atan2(math.sin(phi), math.cos(phi))
            found = None
            why = ""  # of the view as planned
            for dr in (0.0, -0.1):
                for de in (0.0, 10.0, 20.0, 30.0):
                    e = min(e0 + math.radians(de), math.radians(85.0))
                    r = max(params.view_distance_m + dr, params.min_range_m + 0.1)
                    c = a + r * np.array([math.cos(e) * math.cos(phi), math.cos(e) * math.sin(phi), math.sin(e)])
                    axis = (a - c) / np.linalg.norm(a - c)
                    for s in seeds:
                        s = s.copy()
                        s[0] = float(np.clip(math.atan2(c[1], c[0]), arm.q_min[0], arm.q_max[0]))
                        q = _ik_view(arm, pdata, T_s_c, c, axis, s)
                        if q is not None and checker.free(q):
                            found = (q, c, e, r)
                            break
                        if q is not None and not why and dr == 0.0 and de == 0.0:
                            why = "in collision"
                    if not why:
                        why = "no IK solution within the joint limits"
                    if found:
                        break
                if found:
                    break
            label = f"view at azimuth {math.degrees(phi):.0f}°, elevation {math.degrees(e0):.0f}°"
            if found is None:
                notes.append(f"{label}: skipped (no reachable collision-free configuration)")
                continue
            q, c, e, r = found
            note = ""
            if abs(e - e0) > 1e-9 or abs(r - params.view_distance_m) > 1e-9:
                note = f"replaced by elevation {math.degrees(e):.0f}°, distance {r:.2f} m (as planned: {why})"
                notes.append(f"{label}: {note}")
            q.setflags(write=False)
            views.append(Viewpoint(index, q, c, phi, e, r, note))
            index += 1
    if len(views) < 2:
        raise ScanError(f"only {len(views)} of {params.n_views} views are reachable: {notes}")
    return tuple(views), tuple(notes)


def viewpoints(scene: Scene, params: ScanParams | None = None) -> list[FloatArray]:
    """Joint configurations (6,) rad of the reachable views (see :func:`plan_viewpoints`)."""
    return [v.q for v in plan_viewpoints(scene, params)[0]]


# --------------------------------------------------------------------------------------------
# depth rendering
# --------------------------------------------------------------------------------------------
class _RayCaster:
    """Ray casting of the cell (``mj_multiRay``) seen by the wrist camera.

    A copy of the model has the gripper arm's geoms moved to a hidden group, except the fingers:
    a ray that hits a finger returns nothing (occlusion by the gripper). ``data`` is copied.
    """

    def __init__(self, scene: Scene, data: mujoco.MjData, params: ScanParams) -> None:
        self.scene = scene
        self.params = params
        self.camera = camera_model(scene, params)
        m = copy.deepcopy(scene.mj_model)
        fingers = set(scene.finger_geom_ids)
        hidden = [g for g in _arm_geoms(scene) if g not in fingers]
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

    def cast(self, q: FloatArray, T_w_c: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.int32]]:
        """Exact z-depth (H, W) m (NaN: no hit or hidden), cos of the incidence angle (H, W), geom ids."""
        d = self.d
        d.qpos[self.scene.gripper_arm.qpos_adr] = q
        mujoco.mj_kinematics(self.m, d)
        vec = np.ascontiguousarray(self.rays @ T_w_c[:3, :3].T)
        n = len(vec)
        mujoco.mj_multiRay(
            self.m,
            d,
            np.ascontiguousarray(T_w_c[:3, 3]),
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

    def render(self, q: FloatArray, T_w_c: FloatArray, rng: np.random.Generator | None) -> FloatArray:
        """Sensor-model depth (H, W) m with NaN for no return (see the module docstring)."""
        z, cos_inc, _ = self.cast(q, T_w_c)
        p = self.params
        ok = np.isfinite(z) & (cos_inc >= math.cos(p.max_incidence_rad))
        if rng is not None:
            eps = rng.standard_normal(z.shape)
            drop = rng.random(z.shape) < p.dropout_prob
            z = z + p.noise_k_per_m * np.where(ok, z, 0.0) ** 2 * eps
            ok &= ~drop
        ok &= (z >= p.min_range_m) & (z <= p.max_range_m)
        return np.where(ok, z, np.nan)


def _check_data(scene: Scene, data: mujoco.MjData) -> None:
    if not isinstance(data, mujoco.MjData) or data.qpos.shape != (scene.mj_model.nq,):
        raise ScanError(f"data must be an MjData of scene {scene.name!r} (nq = {scene.mj_model.nq})")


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
    incidence and finger occlusion still apply). The camera pose is :func:`camera_pose`.
    """
    params = params or ScanParams()
    if data is None:
        data = scene.make_data()
    _check_data(scene, data)
    q = _check_q(scene.gripper_arm, q)
    return _RayCaster(scene, data, params).render(q, camera_pose(scene, q), rng)


# --------------------------------------------------------------------------------------------
# registration
# --------------------------------------------------------------------------------------------
def _cloud(points: FloatArray, normals: FloatArray | None = None) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=float)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=float))
    return pc


def _normal_space_sample(pc: o3d.geometry.PointCloud, per_bin: int, seed: int) -> o3d.geometry.PointCloud:
    """At most ``per_bin`` random points per normal-direction bin (normal components quantised
    to 8 bins each): normal-space sampling (Rusinkiewicz & Levoy, 3DIM 2001), so that the few
    points on object sides weigh as much in ICP as the many on the table."""
    nrm = np.asarray(pc.normals)
    if len(nrm) == 0:
        return pc
    key = np.clip(np.floor((nrm + 1.0) * 4.0), 0, 7).astype(int) @ np.array([64, 8, 1])
    order = np.random.default_rng(seed).permutation(len(key))
    ks = key[order]
    srt = np.argsort(ks, kind="stable")
    ks_sorted = ks[srt]
    first = np.searchsorted(ks_sorted, ks_sorted, side="left")
    rank = np.arange(len(ks_sorted)) - first
    keep = np.sort(order[srt[rank < per_bin]])
    return pc.select_by_index(keep.tolist())


def _preprocess(points_c: FloatArray, voxel_m: float, seed: int = 0) -> _ViewClouds:
    """Clouds of one view in its camera frame (see :class:`_ViewClouds`): ``fine`` at voxel
    ``v`` whose "normals" are the unit vectors toward the camera centre (the origin; averaged
    by the merge's voxel filter they orient the merged normals outward), ``coarse`` at ``2v``
    with normals (radius ``3v``, at most 16 neighbours) oriented toward the camera, and
    ``source``, a normal-space sample of ``coarse``."""
    fine = _cloud(points_c).voxel_down_sample(voxel_m)
    p = np.asarray(fine.points)
    fine.normals = o3d.utility.Vector3dVector(-p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12))
    coarse = _cloud(np.asarray(fine.points)).voxel_down_sample(2.0 * voxel_m)
    coarse.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * voxel_m, max_nn=_NORMAL_NN))
    coarse.orient_normals_towards_camera_location(np.zeros(3))
    return _ViewClouds(fine, coarse, _normal_space_sample(coarse, _NSS_PER_BIN, seed))


def _edge_plan(centres: FloatArray, loop_neighbours: int) -> list[tuple[int, int, bool]]:
    """(i, j, odometry) pairs: ``(i, i+1)`` for all i, plus each view's nearest views."""
    n = len(centres)
    edges = {(i, i + 1): True for i in range(n - 1)}
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    for i in range(n):
        for j in np.argsort(d[i])[1 : loop_neighbours + 1]:
            a, b = sorted((i, int(j)))
            edges.setdefault((a, b), False)
    return [(a, b, odo) for (a, b), odo in sorted(edges.items())]


def _p2l_information(
    src: o3d.geometry.PointCloud, tree: cKDTree, tgt_normals: FloatArray, T: FloatArray, d_max: float
) -> tuple[FloatArray, float]:
    """Point-to-plane information ``Σ_k J_kᵀ J_k`` (6, 6), ``J_k = [(T p_k × n_k)ᵀ, n_kᵀ]``, over
    the correspondences of ``T·src`` within ``d_max`` of the target, and the RMS residual
    ``√mean(((T p_k − q_k)·n_k)²)`` m (NaN if none)."""
    pts = np.asarray(src.points) @ T[:3, :3].T + T[:3, 3]
    dist, idx = tree.query(pts, distance_upper_bound=d_max, workers=-1)
    ok = np.isfinite(dist)
    p, nrm = pts[ok], tgt_normals[idx[ok]]
    J = np.hstack([np.cross(p, nrm), nrm])
    r = np.einsum("ij,ij->i", p - tree.data[idx[ok]], nrm)
    return J.T @ J, float(np.sqrt(np.mean(r**2))) if len(r) else math.nan


def _register(
    clouds: Sequence[_ViewClouds],
    poses: FloatArray,
    params: ScanParams,
    centres: FloatArray,
    reference: int | None,
    progress: Callable[[str], None] | None,
) -> tuple[FloatArray, FloatArray, NDArray[np.int_], int, dict[str, float]]:
    """ICP edges and the pose graph on preprocessed clouds (see :func:`register_views`).

    Returns the poses (V, 4, 4), per view (V, 3) the mean fitness, inlier RMSE and plane RMSE
    of its edges, the kept edges (E, 2), the number of edges tried and the timings.
    """
    n = len(clouds)
    d_c, d_f = params.icp_coarse_m, params.icp_fine_distance_m
    est_c = _reg.TransformationEstimationPointToPlane(_reg.TukeyLoss(k=d_c / 3.0))
    est_f = _reg.TransformationEstimationPointToPlane(_reg.TukeyLoss(k=d_f / 3.0))
    crit = _reg.ICPConvergenceCriteria(relative_fitness=1e-5, relative_rmse=1e-5, max_iteration=params.icp_max_iter)
    t0 = time.perf_counter()
    plan = _edge_plan(centres, params.loop_neighbours)
    trees: dict[int, cKDTree] = {}
    accepted: list[tuple[int, int, bool, FloatArray, FloatArray, float, float, float]] = []
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for k, (i, j, odo) in enumerate(plan):
            init = np.linalg.solve(poses[j], poses[i])
            src, tgt = clouds[i], clouds[j]
            coarse = _reg.registration_icp(src.source, tgt.coarse, d_c, init, est_c, crit)
            fine = _reg.registration_icp(src.source, tgt.coarse, d_f, coarse.transformation, est_f, crit)
            if progress is not None:
                progress(f"ICP {k + 1}/{len(plan)}: views {i}→{j} fitness {fine.fitness:.2f}")
            T = np.asarray(fine.transformation)
            if fine.fitness < params.min_fitness or not np.all(np.isfinite(T)):
                continue
            if j not in trees:
                trees[j] = cKDTree(np.asarray(tgt.coarse.points))
            info, res = _p2l_information(src.source, trees[j], np.asarray(tgt.coarse.normals), T, d_f)
            accepted.append((i, j, odo, T, info, float(fine.fitness), float(fine.inlier_rmse), res))
        t1 = time.perf_counter()
        pg = _reg.PoseGraph()
        for T in poses:
            pg.nodes.append(_reg.PoseGraphNode(T))
        for i, j, odo, T, info, *_ in accepted:
            pg.edges.append(_reg.PoseGraphEdge(i, j, T, info, uncertain=not odo))
        ref = n if reference is None else reference
        if reference is None:
            residuals = [e[7] for e in accepted if math.isfinite(e[7])] or [params.voxel_m]
            s_p2 = float(np.median(residuals)) ** 2
            w_r = 3.0 / max(params.calib_sigma_rad, 1e-4) ** 2
            w_t = 3.0 / max(params.calib_sigma_m, 1e-4) ** 2
            prior = s_p2 * np.diag([w_r, w_r, w_r, w_t, w_t, w_t])
            pg.nodes.append(_reg.PoseGraphNode(np.eye(4)))
            for i in range(n):
                pg.edges.append(_reg.PoseGraphEdge(i, n, poses[i], prior, uncertain=False))
        option = _reg.GlobalOptimizationOption(
            max_correspondence_distance=d_f, edge_prune_threshold=0.25, preference_loop_closure=1.0, reference_node=ref
        )
        _reg.global_optimization(
            pg, _reg.GlobalOptimizationLevenbergMarquardt(), _reg.GlobalOptimizationConvergenceCriteria(), option
        )
    out = np.stack([np.asarray(pg.nodes[i].pose) for i in range(n)])
    sums, count = np.zeros((n, 3)), np.zeros(n)
    for i, j, _, _, _, fit, rm, res in accepted:
        for v in (i, j):
            sums[v] += (fit, rm, res)
            count[v] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        per_view = sums / count[:, None]
    kept = [(e.source_node_id, e.target_node_id) for e in pg.edges if e.target_node_id < n]
    edges = np.array(kept, dtype=int).reshape(-1, 2)
    timings = {"icp": t1 - t0, "pose_graph": time.perf_counter() - t1}
    return out, per_view, edges, len(plan), timings


def register_views(
    points_c: Sequence[FloatArray],
    poses: FloatArray,
    params: ScanParams | None = None,
    *,
    crop_box_m: Sequence[float] | None = None,
    centres: FloatArray | None = None,
    reference: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Registration:
    """Merge views by ICP and a pose graph (seed 001 §3.1; ``references.md`` §6).

    ``points_c``: per view the points (N_i, 3) m in its camera frame; ``poses`` (V, 4, 4) the
    believed ``T̃_W_Ci``. ``reference=None`` adds the prior edges to a fixed world node (module
    docstring); a view index instead keeps that view fixed at its believed pose and adds no
    priors. ``centres`` (V, 3) choose the loop edges (default: the pose translations);
    ``crop_box_m`` ``(x0, x1, y0, y1, z0, z1)`` crops the merged cloud (default: no crop).
    """
    params = params or ScanParams()
    poses = np.asarray(poses, dtype=float)
    n = len(points_c)
    if n < 2 or poses.shape != (n, 4, 4):
        raise ScanError(f"need at least 2 views and poses of shape ({n}, 4, 4), got {poses.shape}")
    if reference is not None and not 0 <= reference < n:
        raise ScanError(f"reference must be None or a view index in [0, {n}), got {reference}")
    for k, p in enumerate(points_c):
        if np.ndim(p) != 2 or np.shape(p)[1] != 3:
            raise ScanError(f"points_c[{k}] must have shape (N, 3), got {np.shape(p)}")
    t = time.perf_counter()
    clouds = [_preprocess(np.asarray(p, dtype=float), params.voxel_m, seed=k) for k, p in enumerate(points_c)]
    t_pre = time.perf_counter() - t
    c = poses[:, :3, 3] if centres is None else np.asarray(centres, dtype=float)
    out, per_view, edges, tried, timings = _register(clouds, poses, params, c, reference, progress)
    out, rejected = _reject_implausible(out, poses, params)
    timings = {**timings, "rejected_views": float(rejected)}
    box = tuple(crop_box_m) if crop_box_m is not None else (-math.inf, math.inf) * 3
    t = time.perf_counter()
    points, normals = _merge([cl.fine for cl in clouds], out, box, params.voxel_m)
    timings = {"preprocess": t_pre, **timings, "merge": time.perf_counter() - t}
    return Registration(out, points, normals, per_view[:, 0], per_view[:, 1], per_view[:, 2], edges, tried, timings)


def _reject_implausible(out: FloatArray, poses: FloatArray, params: ScanParams) -> tuple[FloatArray, int]:
    """Keep the believed pose of a view whose registered pose moved implausibly far from it.

    The calibration error is about ``calib_sigma`` per view; a correction beyond 2.5 σ (at least
    8 mm / 2°) means ICP slid (a scene that is mostly one plane does not fix motion along it:
    seen on a one-object layout, 71 mm / 15.6° off). Such a view falls back to its kinematic pose.
    """
    lim_t = max(2.5 * params.calib_sigma_m, 0.008)
    lim_r = max(2.5 * params.calib_sigma_rad, math.radians(2.0))
    out = out.copy()
    rejected = 0
    for i in range(len(out)):
        D = np.linalg.inv(poses[i]) @ out[i]
        ang = math.acos(max(-1.0, min(1.0, (float(np.trace(D[:3, :3])) - 1.0) / 2.0)))
        if float(np.linalg.norm(D[:3, 3])) > lim_t or ang > lim_r:
            out[i] = poses[i]
            rejected += 1
    return out, rejected


def _merge(
    clouds: Sequence[o3d.geometry.PointCloud],
    poses: FloatArray,
    box: Sequence[float],
    voxel_m: float,
    *,
    with_normals: bool = True,
) -> tuple[FloatArray, FloatArray]:
    """Transform, merge, crop and voxel-downsample the views; normals estimated (radius 2v) and
    oriented like the voxels' averaged "normals" (toward the cameras). Returns (N, 3), (N, 3)."""
    pts, nrm = [], []
    for pc, T in zip(clouds, poses, strict=True):
        p = np.asarray(pc.points) @ T[:3, :3].T + T[:3, 3]
        keep = _in_box(p, box)
        pts.append(p[keep])
        if with_normals:
            nrm.append(np.asarray(pc.normals)[keep] @ T[:3, :3].T)
    merged = _cloud(np.concatenate(pts), np.concatenate(nrm) if with_normals else None).voxel_down_sample(voxel_m)
    if with_normals:
        merged.normalize_normals()
        merged.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel_m, max_nn=_NORMAL_NN))
        merged.normalize_normals()
    else:
        return np.asarray(merged.points).copy(), np.zeros((0, 3))
    return np.asarray(merged.points).copy(), np.asarray(merged.normals).copy()


# --------------------------------------------------------------------------------------------
# evaluation against the true geometry (the simulator's truth; never used to make the cloud)
# --------------------------------------------------------------------------------------------
class _Truth:
    """Unsigned distance to the true surfaces of every geom but the gripper arm's."""

    def __init__(self, scene: Scene, data: mujoco.MjData) -> None:
        m = scene.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = data.qpos
        mujoco.mj_kinematics(m, d)
        arm = set(_arm_geoms(scene))
        self.rc = o3d.t.geometry.RaycastingScene()
        for g in range(m.ngeom):
            if g in arm:
                continue
            mesh = geom_mesh(m, g, segments=48, rings=25, plane_half_m=10.0)
            if mesh is None:
                continue
            R = np.asarray(d.geom_xmat[g], dtype=float).reshape(3, 3)
            v = mesh.vertices @ R.T + np.asarray(d.geom_xpos[g], dtype=float)
            self.rc.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, dtype=np.uint32)),
            )

    def distance(self, points: FloatArray) -> FloatArray:
        if len(points) == 0:
            return np.zeros(0)
        q = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        return self.rc.compute_distance(q).numpy().astype(float)


def _rigid_fit(A: FloatArray, B: FloatArray) -> FloatArray:
    """Kabsch: ``G`` (4, 4) minimising ``Σ ‖R a_k + t − b_k‖²`` over points A, B (N, 3)."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))])
    R = Vt.T @ D @ U.T
    return _pose(R, cb - R @ ca)


def _gauge_free_errors(poses: FloatArray, truth: FloatArray) -> FloatArray:
    """(V, 2) pose errors (m, deg) of ``G · poses`` against ``truth``, ``G`` fitted to the camera
    centres and points 0.2 m along their axes (so that rotations count as well)."""

    def marks(T: FloatArray) -> FloatArray:
        return np.concatenate([T[:, :3, 3]] + [T[:, :3, 3] + 0.2 * T[:, :3, k] for k in range(3)])

    G = _rigid_fit(marks(poses), marks(truth))
    return np.array([_pose_error(G @ P, T) for P, T in zip(poses, truth, strict=True)])


def _stats(prefix: str, dist: FloatArray) -> dict[str, float]:
    if len(dist) == 0:
        return {f"{prefix}_{k}_m": math.nan for k in ("mean", "median", "p95", "max")}
    return {
        f"{prefix}_mean_m": float(np.mean(dist)),
        f"{prefix}_median_m": float(np.median(dist)),
        f"{prefix}_p95_m": float(np.percentile(dist, 95)),
        f"{prefix}_max_m": float(np.max(dist)),
    }


# --------------------------------------------------------------------------------------------
# cache
# --------------------------------------------------------------------------------------------
def default_cache_dir() -> Path:
    """``$TELEOP_CONSOLE_CACHE/scans`` if the variable is set, else ``~/.cache/teleop-console/scans``."""
    root = os.environ.get("TELEOP_CONSOLE_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "teleop-console") / "scans"


_MODEL_FIELDS = (
    "geom_type",
    "geom_size",
    "geom_pos",
    "geom_quat",
    "geom_bodyid",
    "geom_dataid",
    "geom_group",
    "body_pos",
    "body_quat",
    "body_parentid",
    "jnt_type",
    "jnt_bodyid",
    "jnt_pos",
    "jnt_axis",
    "jnt_range",
    "jnt_qposadr",
    "cam_pos",
    "cam_quat",
    "cam_fovy",
    "cam_bodyid",
    "site_pos",
    "site_quat",
    "site_bodyid",
    "mesh_vert",
    "mesh_face",
)


def cache_key(scene: Scene, data: mujoco.MjData, params: ScanParams) -> str:
    """SHA-256 (hex, 32 chars) of what determines a scan.

    Hashes :data:`FORMAT_VERSION`, this module's source, the mujoco and open3d versions, the
    MJCF text of the cell and arm files, the compiled model's geometry and kinematics arrays,
    ``data.qpos`` (rounded to 1e-9; the gripper arm's joints excluded, the scan sets them) and
    the parameters.
    """
    h = hashlib.sha256()
    h.update(f"scan-v{FORMAT_VERSION}|{mujoco.__version__}|{o3d.__version__}|{scene.name}".encode())
    h.update(Path(__file__).read_bytes())
    for path in [scene.xml_path, *(scene.xml_path.parent.parent / f for f in scene.spec.arm_files)]:
        h.update(Path(path).read_bytes())
    m = scene.mj_model
    for name in _MODEL_FIELDS:
        a = np.ascontiguousarray(getattr(m, name))
        h.update(name.encode())
        h.update(a.tobytes())
    qpos = np.array(data.qpos, dtype=float)
    qpos[scene.gripper_arm.qpos_adr] = 0.0
    h.update(np.round(qpos, 9).tobytes())
    h.update(json.dumps(dataclasses.asdict(params), sort_keys=True, default=repr).encode())
    return h.hexdigest()[:32]


_VIEW_FLOATS = (
    "azimuth_rad",
    "elevation_rad",
    "distance_m",
    "fitness",
    "inlier_rmse_m",
    "plane_rmse_m",
    "pose_error_before_m",
    "pose_error_before_deg",
    "pose_error_after_m",
    "pose_error_after_deg",
)


def _save(path: Path, res: ScanResult) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT_VERSION,
        "cache_key": res.cache_key,
        "registration_error": res.registration_error,
        "timings_s": res.timings_s,
        "duration_s": res.duration_s,
        "notes": list(res.notes),
        "view_notes": [v.note for v in res.views],
    }
    arrays = {
        "points": res.points,
        "normals": res.normals,
        "camera_poses": res.camera_poses,
        "view_index": np.array([v.index for v in res.views], dtype=int),
        "view_q": np.array([v.q for v in res.views], dtype=float).reshape(-1, 6),
        "view_n_points": np.array([v.n_points for v in res.views], dtype=int),
        "view_floats": np.array([[getattr(v, f) for f in _VIEW_FLOATS] for v in res.views], dtype=float),
        "meta": np.array(json.dumps(meta)),
    }
    fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _evict(path.parent, keep=path)


def _evict(directory: Path, keep: Path) -> None:
    """Remove the least recently written entries beyond :data:`CACHE_MAX_ENTRIES` (a changed
    module, scene or layout makes a new key; the old entries are never read again)."""
    try:
        entries = sorted(directory.glob("*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in entries[CACHE_MAX_ENTRIES:]:
            if old != keep:
                old.unlink(missing_ok=True)
    except OSError:  # another process evicting at the same time
        pass


def _load(path: Path, key: str) -> ScanResult:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != FORMAT_VERSION or meta.get("cache_key") != key:
            raise ValueError("stale cache entry")
        views = []
        for k in range(len(z["view_index"])):
            fl = dict(zip(_VIEW_FLOATS, (float(x) for x in z["view_floats"][k]), strict=True))
            q = np.array(z["view_q"][k])
            q.setflags(write=False)
            views.append(
                ViewReport(
                    index=int(z["view_index"][k]),
                    q=q,
                    n_points=int(z["view_n_points"][k]),
                    note=meta["view_notes"][k],
                    **fl,  # type: ignore[arg-type]
                )
            )
        return ScanResult(
            points=np.array(z["points"]),
            normals=np.array(z["normals"]),
            views=tuple(views),
            registration_error={k: float(v) for k, v in meta["registration_error"].items()},
            duration_s=float(meta["duration_s"]),
            from_cache=True,
            cache_key=key,
            camera_poses=np.array(z["camera_poses"]),
            timings_s={k: float(v) for k, v in meta["timings_s"].items()},
            notes=tuple(meta["notes"]),
        )


# --------------------------------------------------------------------------------------------
# the scan
# --------------------------------------------------------------------------------------------
def _calibration_error(rng: np.random.Generator, params: ScanParams) -> FloatArray:
    """``Δ`` (4, 4): rotation exp([δθ]×), δθ ~ N(0, σ_θ²/3 I); translation δt ~ N(0, σ_t²/3 I)."""
    dtheta = rng.standard_normal(3) * params.calib_sigma_rad / math.sqrt(3.0)
    dt = rng.standard_normal(3) * params.calib_sigma_m / math.sqrt(3.0)
    return _pose(exp_so3(dtheta), dt)


def scan(
    scene: Scene,
    data: mujoco.MjData | None = None,
    params: ScanParams | None = None,
    *,
    cache_dir: Path | None = None,
    use_cache: bool = True,
    progress: Progress | None = None,
) -> ScanResult:
    """Scan the cell with the wrist camera and merge the views by ICP (seed 001 §3.1).

    ``data``: the object layout (default: ``scene.make_data()``, the home keyframe); it is
    never modified. ``progress(i, n, message)`` is called after each step (views rendered, ICP
    edges, pose graph, merge). With ``use_cache`` the result is read from / written to
    ``cache_dir`` (default :func:`default_cache_dir`) as ``<cache_key>.npz`` (the newest
    :data:`CACHE_MAX_ENTRIES` entries are kept); ``use_cache=False`` neither reads nor writes.
    """
    t_start = time.perf_counter()
    params = params or ScanParams()
    if not isinstance(params, ScanParams):
        raise ScanError(f"params must be a ScanParams, got {type(params).__name__}")
    if data is None:
        data = scene.make_data()
    _check_data(scene, data)
    key = cache_key(scene, data, params)
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / f"{key}.npz"
    if use_cache and path.exists():
        try:
            res = _load(path, key)
        except (OSError, ValueError, KeyError):
            res = None
        if res is not None:
            if progress is not None:
                progress(1, 1, f"loaded from cache {path}")
            return dataclasses.replace(res, duration_s=time.perf_counter() - t_start)
    res = _scan(scene, data, params, key, progress, t_start)
    if use_cache:
        _save(path, res)
    return res


def _scan(
    scene: Scene, data: mujoco.MjData, params: ScanParams, key: str, progress: Progress | None, t_start: float
) -> ScanResult:
    timings: dict[str, float] = {}
    t = time.perf_counter()
    views, notes = plan_viewpoints(scene, params, data)
    timings["plan"] = time.perf_counter() - t
    n = len(views)
    centres = np.array([v.position_m for v in views])
    n_edges = len(_edge_plan(centres, params.loop_neighbours))
    total = n + n_edges + 2
    step = 0

    def report(msg: str) -> None:
        nonlocal step
        step += 1
        if progress is not None:
            progress(step, total, msg)

    box = default_crop_box(scene, params)
    caster = _RayCaster(scene, data, params)
    cam = caster.camera
    rays = cam.rays()
    T_true = np.stack([camera_pose(scene, v.q) for v in views])
    T_bel = np.empty_like(T_true)
    clouds: list[_ViewClouds] = []
    n_pts: list[int] = []
    sigma_sum, sigma_n = 0.0, 0
    t_render = t_pre = 0.0
    for k, v in enumerate(views):
        t = time.perf_counter()
        depth = caster.render(v.q, T_true[k], np.random.default_rng([params.seed, 1, v.index]))
        t_render += time.perf_counter() - t
        t = time.perf_counter()
        T_bel[k] = T_true[k] @ _calibration_error(np.random.default_rng([params.seed, 2, v.index]), params)
        z = depth.reshape(-1)
        valid = np.isfinite(z)
        p_c = rays[valid] * z[valid, None]
        p_w = p_c @ T_bel[k][:3, :3].T + T_bel[k][:3, 3]
        inside = _in_box(p_w, box, margin=0.02)
        p_c = p_c[inside]
        n_pts.append(int(np.count_nonzero(_in_box(p_w, box))))
        sigma_sum += float(np.sum(params.noise_k_per_m * p_c[:, 2] ** 2))
        sigma_n += len(p_c)
        clouds.append(_preprocess(p_c, params.voxel_m, seed=params.seed * 1000 + v.index))
        t_pre += time.perf_counter() - t
        az, el = math.degrees(v.azimuth_rad), math.degrees(v.elevation_rad)
        report(f"view {k + 1}/{n}: az {az:.0f}°, el {el:.0f}°, {n_pts[-1]} points")
    timings["render"] = t_render
    timings["preprocess"] = t_pre

    poses, per_view, edges, tried, reg_t = _register(clouds, T_bel, params, centres, None, report)
    poses, rejected = _reject_implausible(poses, T_bel, params)
    reg_t = {**reg_t, "rejected_views": float(rejected)}
    timings.update(reg_t)
    report(f"pose graph: {len(edges)}/{tried} edges")

    t = time.perf_counter()
    fine = [c.fine for c in clouds]
    points, normals = _merge(fine, poses, box, params.voxel_m)
    timings["merge"] = time.perf_counter() - t
    report(f"merged: {len(points)} points")

    t = time.perf_counter()
    truth = _Truth(scene, data)
    err: dict[str, float] = {}
    err.update(_stats("surface", truth.distance(points)))
    before, _ = _merge(fine, T_bel, box, params.voxel_m, with_normals=False)
    err.update(_stats("surface_before", truth.distance(before)))
    ideal, _ = _merge(fine, T_true, box, params.voxel_m, with_normals=False)
    err.update(_stats("surface_true_pose", truth.distance(ideal)))
    reports = []
    e_before, e_after = [], []
    for k, v in enumerate(views):
        b = _pose_error(T_bel[k], T_true[k])
        a = _pose_error(poses[k], T_true[k])
        e_before.append(b)
        e_after.append(a)
        reports.append(
            ViewReport(
                index=v.index,
                q=v.q,
                azimuth_rad=v.azimuth_rad,
                elevation_rad=v.elevation_rad,
                distance_m=v.distance_m,
                fitness=float(per_view[k, 0]),
                inlier_rmse_m=float(per_view[k, 1]),
                plane_rmse_m=float(per_view[k, 2]),
                n_points=n_pts[k],
                pose_error_before_m=b[0],
                pose_error_before_deg=b[1],
                pose_error_after_m=a[0],
                pose_error_after_deg=a[1],
                note=v.note,
            )
        )
    eb, ea = np.array(e_before), np.array(e_after)
    er = _gauge_free_errors(poses, T_true)
    err.update(
        {
            "pose_before_mean_m": float(eb[:, 0].mean()),
            "pose_before_max_m": float(eb[:, 0].max()),
            "pose_before_mean_deg": float(eb[:, 1].mean()),
            "pose_before_max_deg": float(eb[:, 1].max()),
            "pose_after_mean_m": float(ea[:, 0].mean()),
            "pose_after_max_m": float(ea[:, 0].max()),
            "pose_after_mean_deg": float(ea[:, 1].mean()),
            "pose_after_max_deg": float(ea[:, 1].max()),
            "pose_relative_mean_m": float(er[:, 0].mean()),
            "pose_relative_mean_deg": float(er[:, 1].mean()),
            "noise_sigma_mean_m": sigma_sum / max(sigma_n, 1),
            "n_views": float(n),
            "n_edges": float(len(edges)),
            "n_edges_tried": float(tried),
        }
    )
    timings["evaluate"] = time.perf_counter() - t
    points.setflags(write=False)
    normals.setflags(write=False)
    return ScanResult(
        points=points,
        normals=normals,
        views=tuple(reports),
        registration_error=err,
        duration_s=time.perf_counter() - t_start,
        from_cache=False,
        cache_key=key,
        camera_poses=poses,
        timings_s=timings,
        notes=notes,
    )


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------
def format_report(res: ScanResult) -> str:
    """A plain-text report of a scan: per-view table, registration errors, timings, notes."""
    lines = [
        f"scan {res.cache_key}: {len(res.points)} points, {len(res.views)} views, "
        f"{res.duration_s:.2f} s{' (from cache)' if res.from_cache else ''}",
        " view   az°   el°  fitness  rmse mm  plane mm  points  before mm/°     after mm/°",
    ]
    for v in res.views:
        lines.append(
            f"{v.index:5d} {math.degrees(v.azimuth_rad):5.0f} {math.degrees(v.elevation_rad):5.0f}"
            f"  {v.fitness:7.3f}  {v.inlier_rmse_m * 1e3:7.2f}  {v.plane_rmse_m * 1e3:8.2f}  {v.n_points:6d}"
            f"  {v.pose_error_before_m * 1e3:5.2f}/{v.pose_error_before_deg:5.2f}"
            f"   {v.pose_error_after_m * 1e3:5.2f}/{v.pose_error_after_deg:5.2f}"
        )
    e = res.registration_error
    for name in ("surface", "surface_before", "surface_true_pose"):
        lines.append(
            f"{name:18s} mean {e[name + '_mean_m'] * 1e3:6.2f} mm  median {e[name + '_median_m'] * 1e3:6.2f} mm"
            f"  p95 {e[name + '_p95_m'] * 1e3:6.2f} mm  max {e[name + '_max_m'] * 1e3:6.2f} mm"
        )
    lines.append(
        f"pose before: mean {e['pose_before_mean_m'] * 1e3:.2f} mm / {e['pose_before_mean_deg']:.3f}°"
        f"  after: mean {e['pose_after_mean_m'] * 1e3:.2f} mm / {e['pose_after_mean_deg']:.3f}°"
        f"  relative: {e['pose_relative_mean_m'] * 1e3:.2f} mm / {e['pose_relative_mean_deg']:.3f}°"
        f"  (noise σ mean {e['noise_sigma_mean_m'] * 1e3:.2f} mm, edges {e['n_edges']:.0f}/{e['n_edges_tried']:.0f})"
    )
    lines.append("timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in res.timings_s.items()))
    lines.extend(f"note: {s}" for s in res.notes)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m perception.scan``: scan a scene, print progress (stderr) and the report."""
    ap = argparse.ArgumentParser(prog="python -m perception.scan", description="Virtual RGB-D scan (seed 001 §3.1).")
    ap.add_argument("--scene", default="romans_cell", help=f"scene name ({', '.join(scenes.names())})")
    ap.add_argument("--layout-seed", type=int, default=0, help="0: authored layout; other: scenes.relayout(seed)")
    ap.add_argument("--seed", type=int, default=0, help="noise and calibration-error seed")
    ap.add_argument("--views", type=int, default=18)
    ap.add_argument("--voxel-mm", type=float, default=4.0)
    ap.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    ap.add_argument("--cache-dir", type=Path, default=None, help=f"default {default_cache_dir()}")
    ap.add_argument("--save-ply", type=Path, default=None, help="write the merged cloud to this .ply")
    args = ap.parse_args(argv)
    try:
        scene = scenes.load(args.scene)
        params = ScanParams(n_views=args.views, voxel_m=args.voxel_mm * 1e-3, seed=args.seed)
    except (scenes.UnknownSceneError, ScanError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    data = scene.make_data()
    if args.layout_seed:
        scenes.relayout(scene, data, args.layout_seed)
        mujoco.mj_forward(scene.mj_model, data)

    def show(i: int, n: int, msg: str) -> None:
        print(f"[{i:3d}/{n}] {msg}", file=sys.stderr, flush=True)

    res = scan(scene, data, params, cache_dir=args.cache_dir, use_cache=not args.no_cache, progress=show)
    print(format_report(res))
    if args.save_ply is not None:
        o3d.io.write_point_cloud(args.save_ply, _cloud(res.points, res.normals))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
