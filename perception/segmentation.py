"""The scanned cloud split into table and objects before grasp detection (seed 001 §3.1, steps 1-2).

This module owns what the grasp detector (:mod:`perception.grasp_detection`) is given to work on:
the check of a cloud with normals (:func:`check_cloud`), the crop to the cell's workspace
without its furniture (:func:`workspace_crop`), the table plane (:func:`segment_table`,
:class:`TablePlane`) and the object clusters (:func:`cluster_objects`). Seed 001 §3.1
(``shared/seeds/001_3c3a64885f4bcf6f.txt``) runs GPD on the scanned cloud; these are the first two
steps of the geometric GPD of ``shared/notes/references.md`` §2 (steps 3-8 are in
:mod:`perception.grasp_detection`). World W, +z up, metres and radians (``docs/conventions.md``).

1. **Table.** The dominant horizontal plane (RANSAC restricted to normals within
   ``table_max_tilt_rad`` of +z, least-squares refit) is the table; its inliers and everything
   below it are removed. The plane is kept for a hand-vs-table check.
2. **Objects.** The rest is split into clusters (connected components of the ``cluster_eps_m``
   neighbour graph, a DBSCAN with ``min_samples = 1``); tiny clusters are noise.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from control.rotations import quat_to_matrix
from perception.errors import GraspError
from perception.grasp_params import GraspParams
from scenes import Scene

__all__ = ["TablePlane", "check_cloud", "cluster_objects", "segment_table", "workspace_crop"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int_]


class TablePlane(NamedTuple):
    """The table: ``normal`` (3,) unit, pointing up; ``offset_m`` with ``normal·p + offset_m = 0``
    on the plane (signed height ``h(p) = normal·p + offset_m``); ``inliers`` (N,) bool."""

    normal: FloatArray
    offset_m: float
    inliers: npt.NDArray[np.bool_]


def check_cloud(points: npt.ArrayLike, normals: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``points`` (N, 3) m and ``normals`` (N, 3) as float64 arrays, the normals made unit.

    Raises :class:`~perception.errors.GraspError` unless both are finite numeric (N, 3) arrays of
    the same shape with non-zero normals.
    """
    try:
        P = np.asarray(points, dtype=np.float64)
        Nm = np.asarray(normals, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GraspError(f"points and normals must be numeric (N, 3) arrays: {exc}") from exc
    if P.ndim != 2 or P.shape[1] != 3:
        raise GraspError(f"points must have shape (N, 3), got {P.shape}")
    if Nm.shape != P.shape:
        raise GraspError(f"normals must have the shape of points {P.shape}, got {Nm.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Nm))):
        raise GraspError("points and normals must be finite (no NaN or Inf)")
    norm = np.linalg.norm(Nm, axis=1)
    if np.any(norm < 1e-9):
        raise GraspError("normals must be non-zero vectors")
    return P, Nm / norm[:, None]


def workspace_crop(
    points: npt.ArrayLike,
    scene: Scene,
    *,
    height_m: float = 0.30,
    margin_m: float = 0.02,
    bin_centre_m: npt.ArrayLike | None = None,
) -> npt.NDArray[np.bool_]:
    """(N,) mask of the points of ``points`` (N, 3) in the scene's workspace.

    Above the table top (within ``height_m``, from 2 cm below it) and inside its footprint, and
    outside the bin (its region site expanded by ``margin_m``; centred at ``bin_centre_m`` when a
    reset moved the bin, else where the scene puts it): the fixed furniture of the cell, not the
    objects.
    """
    P = np.asarray(points, dtype=np.float64)
    mj = scene.mj_model
    g = scene.table_geom_id
    # static geoms: the model's pose is the world pose (the table is a world geom)
    c = np.array(mj.geom_pos[g], dtype=float)
    R = quat_to_matrix(np.array(mj.geom_quat[g], dtype=float))
    half = np.abs(R) @ np.array(mj.geom_size[g], dtype=float)
    top = c[2] + half[2]
    keep = (np.abs(P[:, 0] - c[0]) <= half[0]) & (np.abs(P[:, 1] - c[1]) <= half[1])
    keep &= (P[:, 2] >= top - 0.02) & (P[:, 2] <= top + height_m)
    s = scene.bin_site_id
    b = int(mj.site_bodyid[s])
    R_b = quat_to_matrix(np.array(mj.body_quat[b], dtype=float))
    centre = (
        R_b @ np.array(mj.site_pos[s], dtype=float) + np.array(mj.body_pos[b], dtype=float)
        if bin_centre_m is None
        else np.asarray(bin_centre_m, dtype=float)
    )
    half_b = np.abs(R_b @ quat_to_matrix(np.array(mj.site_quat[s], dtype=float))) @ np.array(
        mj.site_size[s], dtype=float
    )
    in_bin = np.all(np.abs(P - centre) <= half_b + margin_m, axis=1)
    return keep & ~in_bin


def segment_table(
    points: npt.ArrayLike, params: GraspParams | None = None, rng: np.random.Generator | int | None = None
) -> TablePlane | None:
    """The dominant horizontal plane of ``points`` (N, 3) m by RANSAC, or None (module step 1).

    Hypotheses are planes through 3 random points with a normal within ``table_max_tilt_rad`` of
    +z; inliers are within ``table_threshold_m``; the best is refitted by least squares. None when
    its inliers are fewer than ``table_min_fraction`` of the cloud (e.g. an object alone).
    """
    prm = params or GraspParams()
    gen = np.random.default_rng(rng)
    P = np.asarray(points, dtype=np.float64)
    n = len(P)
    if n < 3:
        return None
    sub = P if n <= 5000 else P[gen.choice(n, 5000, replace=False)]
    tri = P[gen.integers(0, n, size=(prm.table_iterations, 3))]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 1e-12
    nrm = nrm[ok] / length[ok, None]
    nrm *= np.sign(nrm[:, 2:3] + 1e-300)
    horizontal = nrm[:, 2] >= math.cos(prm.table_max_tilt_rad)
    if not np.any(horizontal):
        return None
    nrm = nrm[horizontal]
    off = -np.einsum("kj,kj->k", nrm, tri[ok][horizontal][:, 0])
    counts = (np.abs(sub @ nrm.T + off) < prm.table_threshold_m).sum(axis=0)
    k = int(np.argmax(counts))
    normal, offset = nrm[k], float(off[k])
    for _ in range(2):  # least-squares refit on the inliers
        inl = np.abs(P @ normal + offset) < prm.table_threshold_m
        if inl.sum() < 3:
            return None
        Q = P[inl]
        centre = Q.mean(axis=0)
        _, _, vt = np.linalg.svd(Q - centre, full_matrices=False)
        normal = vt[2] * (1.0 if vt[2][2] >= 0.0 else -1.0)
        offset = -float(normal @ centre)
    inl = np.abs(P @ normal + offset) < prm.table_threshold_m
    if normal[2] < math.cos(prm.table_max_tilt_rad) or inl.sum() < prm.table_min_fraction * n:
        return None
    return TablePlane(normal=normal, offset_m=offset, inliers=inl)


def cluster_objects(points: npt.ArrayLike, params: GraspParams | None = None) -> IntArray:
    """Object labels (N,) of ``points`` (N, 3) m: connected components of the ``cluster_eps_m`` graph.

    Labels are 0..C-1 by decreasing size; components with fewer than ``min_cluster_points`` points
    are noise, labelled −1.
    """
    prm = params or GraspParams()
    P = np.asarray(points, dtype=np.float64)
    n = len(P)
    if n == 0:
        return np.zeros(0, dtype=np.int_)
    pairs = cKDTree(P).query_pairs(prm.cluster_eps_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[comp].astype(np.int_)
    big = sizes[order] >= prm.min_cluster_points
    labels[~big[labels]] = -1
    return labels
