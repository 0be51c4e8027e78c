"""The virtual RGB-D scan of the cell (seed 001 §3.1): the pipeline from the viewpoints to the merged cloud.

Seed 001 §3.1 (``shared/seeds/001_3c3a64885f4bcf6f.txt``): "we attached a RGB-D camera to the
end-effector of our robotic manipulator [...] and we performed an automated scanning of the
scene. The scanning routine iteratively builds a point cloud by driving the robot to 18
different pre-programmed positions around the scene. At each position, a new point cloud is
recorded and merged with the previous ones using the Iterative Closest Point (ICP) algorithm."
This module owns that routine, :func:`scan` (cached, :mod:`perception.scan_cache`), and the
believed camera poses it back-projects the views with; the robot is the gripper arm of the
MuJoCo cell, the camera its wrist camera ``a1_wrist_rgbd``. The stages are their own modules:
the settings :mod:`perception.scan_params`, the views :mod:`perception.viewpoints`, the depth
images :mod:`perception.depth`, the registration :mod:`perception.registration`, the scores
against the simulator's truth :mod:`perception.scoring`, the result :mod:`perception.scan_result`.
``python -m perception.scan`` scans a scene and prints the report (:func:`main`).

Frames (``docs/conventions.md``, :mod:`control`): ``W`` the world (+z up, table top z = 0), ``S``
the gripper's TCP, ``C_i`` the camera at view ``i`` in the OpenCV optical convention; the true
pose ``T_wc,i = T_ws(q_i) T_sc`` (:func:`perception.cameras.arm_camera_pose`: Pinocchio's forward
kinematics at the view's ``q_i`` (6,) rad times the fixed mount read from the MJCF).

Calibration error: the views are back-projected with the believed pose
``T̃_wc,i = T_wc,i · Δ_i``, ``Δ_i = (exp([δθ_i]×), δt_i)``, ``δθ_i ~ N(0, σ_θ²/3 · I)``,
``δt_i ~ N(0, σ_t²/3 · I)`` (so ``E‖δt‖² = σ_t²``), seeded per view; the registration corrects them.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numpy as np
import open3d as o3d
from numpy.typing import NDArray

import scenes
from control.rotations import exp_so3, homogeneous
from perception.cameras import arm_camera_pose, wrist_camera
from perception.depth import RayCaster
from perception.errors import ScanError
from perception.registration import (
    ViewClouds,
    edge_plan,
    merge_views,
    point_cloud,
    preprocess_view,
    register_clouds,
    reject_implausible,
)
from perception.scan_cache import cache_key, default_cache_dir, load_scan, save_scan
from perception.scan_params import ScanParams
from perception.scan_result import ScanResult, ViewReport, format_report
from perception.scoring import TrueSurfaces, score_registration
from perception.viewpoints import plan_viewpoints
from perception.workspace import check_data, default_crop_box, in_box
from scenes import Scene

__all__ = ["main", "scan"]

FloatArray = NDArray[np.float64]
Progress = Callable[[int, int, str], None]


def _calibration_error(rng: np.random.Generator, params: ScanParams) -> FloatArray:
    """``Δ`` (4, 4): rotation exp([δθ]×), δθ ~ N(0, σ_θ²/3 I); translation δt ~ N(0, σ_t²/3 I)."""
    dtheta = rng.standard_normal(3) * params.calib_sigma_rad / math.sqrt(3.0)
    dt = rng.standard_normal(3) * params.calib_sigma_m / math.sqrt(3.0)
    return homogeneous(exp_so3(dtheta), dt)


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
    ``cache_dir`` (default :func:`perception.scan_cache.default_cache_dir`) as ``<cache_key>.npz``
    (the newest :data:`~perception.scan_cache.CACHE_MAX_ENTRIES` entries are kept);
    ``use_cache=False`` neither reads nor writes.
    """
    t_start = time.perf_counter()
    params = params or ScanParams()
    if not isinstance(params, ScanParams):
        raise ScanError(f"params must be a ScanParams, got {type(params).__name__}")
    if data is None:
        data = scene.make_data()
    check_data(scene, data)
    key = cache_key(scene, data, params)
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / f"{key}.npz"
    if use_cache and path.exists():
        try:
            res = load_scan(path, key)
        except (OSError, ValueError, KeyError):
            res = None
        if res is not None:
            if progress is not None:
                progress(1, 1, f"loaded from cache {path}")
            return dataclasses.replace(res, duration_s=time.perf_counter() - t_start)
    res = _scan(scene, data, params, key, progress, t_start)
    if use_cache:
        save_scan(path, res)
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
    n_edges = len(edge_plan(centres, params.loop_neighbours))
    total = n + n_edges + 2
    step = 0

    def report(msg: str) -> None:
        nonlocal step
        step += 1
        if progress is not None:
            progress(step, total, msg)

    box = default_crop_box(scene, params)
    caster = RayCaster(scene, data, params)
    cam = caster.camera
    rays = cam.rays()
    camera = wrist_camera(scene)
    T_true = np.stack([arm_camera_pose(scene, v.q, camera) for v in views])
    T_bel = np.empty_like(T_true)
    clouds: list[ViewClouds] = []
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
        inside = in_box(p_w, box, margin=0.02)
        p_c = p_c[inside]
        n_pts.append(int(np.count_nonzero(in_box(p_w, box))))
        sigma_sum += float(np.sum(params.noise_k_per_m * p_c[:, 2] ** 2))
        sigma_n += len(p_c)
        clouds.append(preprocess_view(p_c, params.voxel_m, seed=params.seed * 1000 + v.index))
        t_pre += time.perf_counter() - t
        az, el = math.degrees(v.azimuth_rad), math.degrees(v.elevation_rad)
        report(f"view {k + 1}/{n}: az {az:.0f}°, el {el:.0f}°, {n_pts[-1]} points")
    timings["render"] = t_render
    timings["preprocess"] = t_pre

    poses, per_view, edges, tried, reg_t = register_clouds(clouds, T_bel, params, centres, None, report)
    poses, rejected = reject_implausible(poses, T_bel, params)
    reg_t = {**reg_t, "rejected_views": float(rejected)}
    timings.update(reg_t)
    report(f"pose graph: {len(edges)}/{tried} edges")

    t = time.perf_counter()
    fine = [c.fine for c in clouds]
    points, normals = merge_views(fine, poses, box, params.voxel_m)
    timings["merge"] = time.perf_counter() - t
    report(f"merged: {len(points)} points")

    t = time.perf_counter()
    err, e_before, e_after = score_registration(
        TrueSurfaces(scene, data), fine, T_bel, T_true, poses, box, params.voxel_m, points
    )
    reports = []
    for k, v in enumerate(views):
        b, a = e_before[k], e_after[k]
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
    err.update(
        {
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
        o3d.io.write_point_cloud(args.save_ply, point_cloud(res.points, res.normals))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


if __name__ == "__main__":
    raise SystemExit(main())
