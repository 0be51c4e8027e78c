"""Scoring the scan of seed 001 §3.1 against the simulator's truth (never used to make the cloud).

This module owns how good a scan is: the unsigned distances of the merged points to the true
surfaces (:class:`TrueSurfaces`: the meshes of the MuJoCo geoms, :mod:`perception.geom_mesh`, in
an Open3D ray-casting scene), their statistics (:func:`distance_stats`), the pose errors
``‖t̂ − t‖`` (m) and ``∠(R̂ᵀR)`` (deg) of the registered and of the believed camera poses
(:func:`pose_error`), and the registered poses' errors after removing their best common rigid
offset ``G`` (:func:`gauge_free_errors`, ``pose_relative_*``: what ICP fixes; the gauge ``G``
itself is only known to about σ/√n from the priors of :mod:`perception.registration`);
:func:`score_registration` computes the scores of :attr:`perception.scan_result.ScanResult.registration_error`.
Seed 001 §3.1 gives no accuracy measure; these are the console's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from control.rotations import homogeneous, log_so3
from perception.geom_mesh import geom_mesh
from perception.registration import merge_views
from perception.workspace import arm_geoms
from scenes import Scene

__all__ = ["TrueSurfaces", "distance_stats", "gauge_free_errors", "pose_error", "score_registration"]

FloatArray = NDArray[np.float64]


def pose_error(T_a: FloatArray, T_b: FloatArray) -> tuple[float, float]:
    """(‖t_a − t_b‖ m, ∠(R_aᵀ R_b) deg) of two poses (4, 4)."""
    dt = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    dr = float(np.linalg.norm(log_so3(T_a[:3, :3].T @ T_b[:3, :3])))
    return dt, math.degrees(dr)


class TrueSurfaces:
    """Unsigned distance (:meth:`distance`) to the true surfaces of every geom but the gripper arm's."""

    def __init__(self, scene: Scene, data: mujoco.MjData) -> None:
        m = scene.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = data.qpos
        mujoco.mj_kinematics(m, d)
        arm = set(arm_geoms(scene))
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
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(v, dtype=np.float32)),
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.triangles, dtype=np.uint32)),
            )

    def distance(self, points: FloatArray) -> FloatArray:
        """(N,) m: the distance of each point (N, 3) m in W to the nearest true surface (float32 ray casting)."""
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
    return homogeneous(R, cb - R @ ca)


def gauge_free_errors(poses: FloatArray, truth: FloatArray) -> FloatArray:
    """(V, 2) pose errors (m, deg) of ``G · poses`` against ``truth``, ``G`` fitted to the camera
    centres and points 0.2 m along their axes (so that rotations count as well)."""

    def marks(T: FloatArray) -> FloatArray:
        return np.concatenate([T[:, :3, 3]] + [T[:, :3, 3] + 0.2 * T[:, :3, k] for k in range(3)])

    G = _rigid_fit(marks(poses), marks(truth))
    return np.array([pose_error(G @ P, T) for P, T in zip(poses, truth, strict=True)])


def distance_stats(prefix: str, dist: FloatArray) -> dict[str, float]:
    """``{prefix}_{mean,median,p95,max}_m`` of distances ``dist`` (N,) m (NaN for none)."""
    if len(dist) == 0:
        return {f"{prefix}_{k}_m": math.nan for k in ("mean", "median", "p95", "max")}
    return {
        f"{prefix}_mean_m": float(np.mean(dist)),
        f"{prefix}_median_m": float(np.median(dist)),
        f"{prefix}_p95_m": float(np.percentile(dist, 95)),
        f"{prefix}_max_m": float(np.max(dist)),
    }


def score_registration(
    truth: TrueSurfaces,
    fine: Sequence[o3d.geometry.PointCloud],
    T_believed: FloatArray,
    T_true: FloatArray,
    T_registered: FloatArray,
    box: Sequence[float],
    voxel_m: float,
    points: FloatArray,
) -> tuple[dict[str, float], list[tuple[float, float]], list[tuple[float, float]]]:
    """The registration's scores against the truth (module docstring) and each view's pose errors.

    ``fine`` the views' ``v`` clouds (:class:`perception.registration.ViewClouds`), the poses
    (V, 4, 4) believed, true and registered, ``box`` the crop box, ``points`` (N, 3) the merged
    cloud. Returns the scores ``surface_*``, ``surface_before_*`` (the views merged at the believed
    poses), ``surface_true_pose_*`` (at the true poses: the floor of noise and voxels),
    ``pose_{before,after}_{mean,max}_{m,deg}`` and ``pose_relative_mean_{m,deg}``, and the
    (m, deg) errors of each view's believed and registered poses.
    """
    err: dict[str, float] = {}
    err.update(distance_stats("surface", truth.distance(points)))
    before, _ = merge_views(fine, T_believed, box, voxel_m, with_normals=False)
    err.update(distance_stats("surface_before", truth.distance(before)))
    ideal, _ = merge_views(fine, T_true, box, voxel_m, with_normals=False)
    err.update(distance_stats("surface_true_pose", truth.distance(ideal)))
    e_before = [pose_error(T_believed[k], T_true[k]) for k in range(len(T_true))]
    e_after = [pose_error(T_registered[k], T_true[k]) for k in range(len(T_true))]
    eb, ea = np.array(e_before), np.array(e_after)
    er = gauge_free_errors(T_registered, T_true)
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
        }
    )
    return err, e_before, e_after
