"""The result of a scan of seed 001 §3.1 and its plain-text report.

This module owns what a scan returns and stores: :class:`ScanResult` (the merged cloud with
outward normals, the registered camera poses, the registration's scores against the simulator's
truth, the timings) and one :class:`ViewReport` per view, and :func:`format_report`, the text the
CLI prints (``python -m perception.scan``). No equation: the scores are defined in
:mod:`perception.scoring`, the poses ``T_wc`` (OpenCV optical frames) in :mod:`perception.cameras`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ScanResult", "ViewReport", "format_report"]

FloatArray = NDArray[np.float64]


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
    registered ``T_wc`` (OpenCV optical frames) of the views in ``views``;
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
