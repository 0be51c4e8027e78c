"""Multi-view registration of the scan of seed 001 §3.1: ICP, a pose graph and the merged cloud.

This module owns how the views become one cloud, "at each position, a new point cloud is
recorded and merged with the previous ones using the Iterative Closest Point (ICP) algorithm"
(seed 001 §3.1, ``shared/seeds/001_3c3a64885f4bcf6f.txt``; ``shared/notes/references.md`` §6):
the per-view preprocessing (:func:`preprocess_view`), the pairwise point-to-plane ICP edges and
the pose graph (:func:`register_clouds`, :func:`register_views`), the rejection of implausible
corrections (:func:`reject_implausible`) and the merge (:func:`merge_views`). The seed gives no
equation beyond "ICP"; what follows is the registration here. ``T̃_wc,i`` the believed pose of
view ``i`` (OpenCV frame), ``X_i`` its registered pose, ``v`` the voxel size.

- Per view: voxel-downsample to ``v`` (for the merge) and ``2v`` (for registration: at ``2v`` it
  was as accurate here and 2.5 times cheaper), normals of the ``2v`` cloud (radius ``3v``)
  oriented toward the camera.
- Pairwise point-to-plane ICP ``min_T Σ ρ((T p − q) · n_q)`` with Tukey's ``ρ`` (``k = d/3``), the
  source a normal-space sample of the ``2v`` cloud (at most 300 points per normal bin, so that
  the table does not drown the objects), coarse (``d_c``) then fine (``d_f = 1.5v``),
  initialised with ``T̃_wc,j⁻¹ T̃_wc,i``; odometry edges ``(i, i+1)`` and loop edges to the
  nearest views. Edge information ``Λ_ij = Σ_k J_kᵀ J_k``, ``J_k = [(T p_k × n_k)ᵀ, n_kᵀ]``
  over the fine correspondences (point-to-plane, in Open3D's ``[ω; v]`` order: unlike Open3D's
  point-to-point ``get_information_matrix_from_point_clouds`` it does not claim that a plane
  fixes the translation along itself).
- Pose graph ``min_X Σ e_ijᵀ Λ_ij e_ij``, ``e_ij ≈ log(T_ij⁻¹ X_j⁻¹ X_i)``, Levenberg–Marquardt
  (``global_optimization``). Every view also has a prior edge to a fixed world node,
  ``X_i ≈ T̃_wc,i`` with ``Λ = σ_p² diag(3/σ_θ² I₃, 3/σ_t² I₃)`` (``σ_p`` the median
  point-to-plane ICP residual, as ``Λ_ij`` is in units of correspondences): the forward
  kinematics are unbiased measurements of the absolute poses, so the priors fix the gauge (their
  information-weighted mean, an error of about σ/√n) and the directions that the mostly planar
  scene leaves unobserved.
- Merge: ``X_i`` applied to the ``v`` clouds, crop box, voxel-downsample (``v``), normals
  estimated (radius ``2v``, at most 16 neighbours) and oriented outward: toward the mean
  direction to the cameras that saw the voxel.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from perception.errors import ScanError
from perception.scan_params import ScanParams
from perception.workspace import in_box

__all__ = [
    "Registration",
    "ViewClouds",
    "edge_plan",
    "merge_views",
    "point_cloud",
    "preprocess_view",
    "register_clouds",
    "register_views",
    "reject_implausible",
]

FloatArray = NDArray[np.float64]

_NORMAL_NN = 16
_NSS_PER_BIN = 300


class ViewClouds(NamedTuple):
    """The clouds of one view in its camera frame (:func:`preprocess_view`)."""

    fine: o3d.geometry.PointCloud  # voxel v, "normals" toward the camera: the merge
    coarse: o3d.geometry.PointCloud  # voxel 2v with normals: the ICP target
    source: o3d.geometry.PointCloud  # normal-space sample of coarse: the ICP source


_reg = o3d.pipelines.registration


@dataclass(frozen=True, eq=False)
class Registration:
    """Output of :func:`register_views`.

    ``poses`` (V, 4, 4) the registered ``T_wc`` of the views; ``points`` / ``normals`` (N, 3) the merged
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


def point_cloud(points: FloatArray, normals: FloatArray | None = None) -> o3d.geometry.PointCloud:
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


def preprocess_view(points_c: FloatArray, voxel_m: float, seed: int = 0) -> ViewClouds:
    """Clouds of one view in its camera frame (see :class:`ViewClouds`): ``fine`` at voxel
    ``v`` whose "normals" are the unit vectors toward the camera centre (the origin; averaged
    by the merge's voxel filter they orient the merged normals outward), ``coarse`` at ``2v``
    with normals (radius ``3v``, at most 16 neighbours) oriented toward the camera, and
    ``source``, a normal-space sample of ``coarse``."""
    fine = point_cloud(points_c).voxel_down_sample(voxel_m)
    p = np.asarray(fine.points)
    fine.normals = o3d.utility.Vector3dVector(-p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12))
    coarse = point_cloud(np.asarray(fine.points)).voxel_down_sample(2.0 * voxel_m)
    coarse.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * voxel_m, max_nn=_NORMAL_NN))
    coarse.orient_normals_towards_camera_location(np.zeros(3))
    return ViewClouds(fine, coarse, _normal_space_sample(coarse, _NSS_PER_BIN, seed))


def edge_plan(centres: FloatArray, loop_neighbours: int) -> list[tuple[int, int, bool]]:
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


def register_clouds(
    clouds: Sequence[ViewClouds],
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
    plan = edge_plan(centres, params.loop_neighbours)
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
    believed ``T̃_wc,i``. ``reference=None`` adds the prior edges to a fixed world node (module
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
    clouds = [preprocess_view(np.asarray(p, dtype=float), params.voxel_m, seed=k) for k, p in enumerate(points_c)]
    t_pre = time.perf_counter() - t
    c = poses[:, :3, 3] if centres is None else np.asarray(centres, dtype=float)
    out, per_view, edges, tried, timings = register_clouds(clouds, poses, params, c, reference, progress)
    out, rejected = reject_implausible(out, poses, params)
    timings = {**timings, "rejected_views": float(rejected)}
    box = tuple(crop_box_m) if crop_box_m is not None else (-math.inf, math.inf) * 3
    t = time.perf_counter()
    points, normals = merge_views([cl.fine for cl in clouds], out, box, params.voxel_m)
    timings = {"preprocess": t_pre, **timings, "merge": time.perf_counter() - t}
    return Registration(out, points, normals, per_view[:, 0], per_view[:, 1], per_view[:, 2], edges, tried, timings)


def reject_implausible(out: FloatArray, poses: FloatArray, params: ScanParams) -> tuple[FloatArray, int]:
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


def merge_views(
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
        keep = in_box(p, box)
        pts.append(p[keep])
        if with_normals:
            nrm.append(np.asarray(pc.normals)[keep] @ T[:3, :3].T)
    merged = point_cloud(np.concatenate(pts), np.concatenate(nrm) if with_normals else None).voxel_down_sample(voxel_m)
    if with_normals:
        merged.normalize_normals()
        merged.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel_m, max_nn=_NORMAL_NN))
        merged.normalize_normals()
    else:
        return np.asarray(merged.points).copy(), np.zeros((0, 3))
    return np.asarray(merged.points).copy(), np.asarray(merged.normals).copy()
