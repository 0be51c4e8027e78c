"""Parallel-jaw grasp candidates on the merged point cloud (seed 001 §3.1; GPD, ten Pas et al. 2017).

This module owns the seed 001 §3.1 filter (:func:`filter_grasps`: reachability and constraint
cost, seed 001 eq. 4-6; best scores; spread, eq. 16) and the pipeline that produces the
candidates of a scanned cell (:func:`grasp_candidates`): the workspace crop
(:mod:`perception.segmentation`), the GPD-style detector (:mod:`perception.grasp_detection`,
whose steps 1-8 are in the docstrings of those two modules) with the hand and the parameters of
:mod:`perception.grasp_params`, then the filter; the result is a
:class:`~perception.grasp_set.GraspSet` (frame S and the π-flip in :mod:`perception.grasp_set`).
Seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``.

Seed 001 §3.1 generates 6-DoF grasp candidates on the scanned cloud with the grasp pose detection
(GPD) algorithm and then filters them: (a) inside the robot's workspace, (b) the best GPD scores,
(c) spread over the objects (no two candidates too close), leaving N_g = 9 poses
``x_i = (p_i, R_i)``. The detector (:mod:`perception.grasp_detection`) is a geometric
(non-learned) GPD for the gripper of arm 1, following ``shared/notes/references.md`` §2
(atenpas/gpd ``candidate/*.cpp``).

:func:`filter_grasps` then applies seed 001 §3.1: (a) inverse kinematics
(:func:`control.ik.solve_ik`) within the joint limits and constraint cost ``H(q)``
(:func:`control.constraints.constraint_cost`, seed 001 eq. 4-6) below ``max_constraint_cost`` at
the grasp and at a pre-grasp ``pregrasp_distance_m`` back along the approach axis; (b) best
scores first; (c) a greedy round-robin over the object clusters that keeps a candidate only if
its roto-translational distance (seed 001 eq. 16, ``|x_i − x_j| = d_ij + μ θ_ij``) to every kept
one is at least ``2 (d_0 + μ θ_0)``.
"""

from __future__ import annotations

from dataclasses import replace as dc_replace

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from control import constraints
from control.ik import solve_ik
from perception.errors import GraspError
from perception.grasp_detection import detect_grasps
from perception.grasp_params import GraspParams, HandGeometry
from perception.grasp_set import GraspSet, canonical_flip, grasp_distance
from perception.segmentation import check_cloud, workspace_crop
from scenes import Scene

__all__ = ["filter_grasps", "grasp_candidates"]

FloatArray = npt.NDArray[np.float64]


def filter_grasps(raw: GraspSet, scene: Scene, params: GraspParams | None = None) -> GraspSet:
    """Seed 001 §3.1 filter of raw candidates for the gripper arm of ``scene``.

    (a) workspace: IK (:func:`control.ik.solve_ik`, from the home configuration to the pre-grasp,
    then from there to the grasp) within the joint limits, and ``H(q) < max_constraint_cost``
    (seed 001 eq. 4-6 with the arm's limits) at both; (b) best scores first; (c) spread: a greedy
    round-robin over the clusters (best cluster first) keeps a candidate when its eq. 16 distance
    (:func:`~perception.grasp_set.grasp_distance`) to every kept one is at least
    ``2 (d_0 + μ θ_0)``, up to ``max_per_cluster`` per cluster and ``max_candidates`` in all.
    Reachability is checked lazily, only for candidates that would otherwise be kept (the result
    equals filtering all first). π-flips are re-canonicalised toward the home TCP orientation first.
    """
    prm = params or GraspParams()
    if not isinstance(raw, GraspSet):
        raise GraspError(f"raw must be a GraspSet, got {type(raw).__name__}")
    arm = scene.gripper_arm
    model = arm.model
    data = model.createData()
    q_home = np.array(arm.q_home, dtype=float)
    pin.framesForwardKinematics(model, data, q_home)
    R_home = data.oMf[arm.tcp_frame_id].rotation.copy()
    cparams = dc_replace(
        constraints.ConstraintParams(),
        q_min_rad=tuple(float(x) for x in arm.q_min),  # type: ignore[arg-type]
        q_max_rad=tuple(float(x) for x in arm.q_max),  # type: ignore[arg-type]
    )
    n = len(raw)
    rot = canonical_flip(raw.rotations, R_home) if n else raw.rotations
    pos = raw.positions
    approach = rot[:, :, 2] if n else np.zeros((0, 3))
    pre = pos - prm.pregrasp_distance_m * approach

    def reachable(i: int) -> tuple[FloatArray, FloatArray] | None:
        kw = {"q_min": arm.q_min, "q_max": arm.q_max, "params": prm.ik}
        r_pre = solve_ik(model, data, arm.tcp_frame_id, pre[i], rot[i], q_home, **kw)  # type: ignore[arg-type]
        if not r_pre.success:
            return None
        r_g = solve_ik(model, data, arm.tcp_frame_id, pos[i], rot[i], r_pre.q, **kw)  # type: ignore[arg-type]
        if not r_g.success:
            return None
        for q in (r_pre.q, r_g.q):
            if constraints.constraint_cost(cparams, model, data, q, arm.tcp_frame_id).H >= prm.max_constraint_cost:
                return None
        return r_g.q, r_pre.q

    order = np.argsort(-raw.scores, kind="stable")
    queues: dict[int, list[int]] = {}
    for i in order:
        queues.setdefault(int(raw.cluster[i]), []).append(int(i))
    best = {k: float(raw.scores[v[0]]) for k, v in queues.items()}
    cluster_order = sorted(queues, key=lambda k: -best[k])
    kept: list[int] = []
    q_kept: list[FloatArray] = []
    q_pre_kept: list[FloatArray] = []
    per: dict[int, int] = dict.fromkeys(queues, 0)
    spread = prm.spread_distance_m
    progress = True
    while progress and len(kept) < prm.max_candidates:
        progress = False
        for k in cluster_order:
            if len(kept) >= prm.max_candidates:
                break
            if per[k] >= prm.max_per_cluster:
                continue
            queue = queues[k]
            while queue:
                i = queue.pop(0)
                if raw.scores[i] < prm.min_relative_score * best[k]:
                    queue.clear()
                    break
                if kept:
                    idx = np.array(kept)
                    d = grasp_distance(pos[idx], rot[idx], pos[i][None], rot[i][None], prm.mu_m_per_rad)
                    if np.any(d < spread):
                        continue
                sol = reachable(i)
                if sol is None:
                    continue
                kept.append(i)
                q_kept.append(sol[0])
                q_pre_kept.append(sol[1])
                per[k] += 1
                progress = True
                break
    sel = np.array(kept, dtype=np.int_)
    return GraspSet(
        positions=pos[sel],
        rotations=rot[sel],
        widths_m=raw.widths_m[sel],
        scores=raw.scores[sel],
        cluster=raw.cluster[sel],
        q=np.array(q_kept).reshape(-1, 6),
        pregrasp_q=np.array(q_pre_kept).reshape(-1, 6),
        pregrasp_distance_m=prm.pregrasp_distance_m,
        cluster_centroids=raw.cluster_centroids,
    )


def grasp_candidates(
    points: npt.ArrayLike,
    normals: npt.ArrayLike,
    scene: Scene,
    params: GraspParams | None = None,
    rng: np.random.Generator | int | None = None,
    *,
    bin_centre_m: npt.ArrayLike | None = None,
) -> GraspSet:
    """Seed 001 §3.1 grasp candidates: :func:`~perception.segmentation.workspace_crop`,
    :func:`~perception.grasp_detection.detect_grasps` with
    :meth:`~perception.grasp_params.HandGeometry.from_scene`, then :func:`filter_grasps`.
    ``points``, ``normals`` (N, 3) in W; ``bin_centre_m`` the bin region's centre where a reset
    moved it (default: its place in the scene)."""
    P, Nm = check_cloud(points, normals)
    mask = workspace_crop(P, scene, bin_centre_m=bin_centre_m)
    raw = detect_grasps(P[mask], Nm[mask], HandGeometry.from_scene(scene), params, rng)
    return filter_grasps(raw, scene, params)
