"""Parallel-jaw grasp candidates on the merged point cloud (seed 001 §3.1; GPD, ten Pas et al. 2017).

Seed 001 §3.1 generates 6-DoF grasp candidates on the scanned cloud with the grasp pose detection
(GPD) algorithm and then filters them: (a) inside the robot's workspace, (b) the best GPD scores,
(c) spread over the objects (no two candidates too close), leaving N_g = 9 poses
``x_i = (p_i, R_i)``. This module is a geometric (non-learned) GPD for the gripper of arm 1,
following ``shared/notes/references.md`` §2 (atenpas/gpd ``candidate/*.cpp``):

1. **Table.** The dominant horizontal plane (RANSAC restricted to normals within
   ``table_max_tilt_rad`` of +z, least-squares refit) is the table; its inliers and everything
   below it are removed. The plane is kept for a hand-vs-table check.
2. **Objects.** The rest is split into clusters (connected components of the ``cluster_eps_m``
   neighbour graph, a DBSCAN with ``min_samples = 1``); tiny clusters are noise.
3. **Samples and local frames.** ``num_samples`` points, spread over the clusters. Over the
   normals within ``frame_radius_m`` of a sample, ``M = Σ n nᵀ``: the largest eigenvector is the
   surface normal n (flipped to agree with the mean normal), the smallest the curvature axis a.
   On a flat patch (middle eigenvalue below ``flat_ratio`` of the largest) the axis is
   undefined, so ``n_flat_axes`` axes are spread over the tangent plane from its horizontal
   direction (an addition to GPD, which takes an arbitrary eigenvector there).
4. **Hand orientations.** With ``b = a × n`` (sign chosen so that b points up), the hand is
   rotated about the axis: ``θ ∈ linspace(−π/2, π/2, n_rotations + 1)[:-1]``,
   approach ``z = −cos θ n + sin θ b``, closing ``x = sin θ n + cos θ b``, ``y = z × x`` (GPD's
   ``F·Ry(π)·Rz(θ)`` written in the TCP convention below). Orientations whose approach is more
   than ``max_approach_tilt_rad`` from straight down are dropped (arm 1 reaches from above).
5. **Collision-free depth.** In the hand frame at the sample, ``n_placements`` shifts ``c`` of the
   open hand along the closing axis keep the sample between the fingers. The fingers sweep in
   along the approach axis and the palm/wrist footprint sweeps behind them, so the deepest
   collision-free fingertip position is closed-form (GPD's "deepen" loop):
   ``t* = min(z_min(left finger column), z_min(right finger column), z_min(palm footprint) + L) − m``
   with ``L`` the finger length and ``m = collision_margin_m``; it is further bounded so that
   no part of the hand comes closer than ``table_clearance_m`` to the table plane.
6. **Closing region.** Points between the fingers, within the finger breadth, with
   ``t* − L < z < t*``; at least ``min_depth_m`` of object between the fingers and no point of
   another cluster (a hand around two objects). Width = its extent along the closing axis.
7. **Antipodal test and score** (references §2, non-learned score): FULL needs at least
   ``min_contact_points`` points within ``contact_band_m`` of each extreme whose normals are
   within ``contact_cone_rad`` of ∓x, with overlapping extents, and force closure
   (``max(θ_l, θ_r) < atan μ``); then
   ``score = 0.4 q_ap + 0.2 q_n + 0.15 q_d + 0.1 q_c + 0.05 q_w + 0.1 q_a`` with
   ``q_ap = clip(1 − max(θ_l, θ_r)/atan μ)`` (friction cone, ``θ_l = ∠(−n_l, d)``,
   ``θ_r = ∠(−n_r, −d)``, ``d`` between the mean contacts), ``q_n = min(n_l, n_r)/30``
   (support), ``q_d`` depth, ``q_c`` centring, ``q_w`` width and ``q_a = −z·ĝ_up`` the
   top-down approach prior. HALF (GPD's one-sided candidates: the other face unseen, its extent
   a straight edge of the points) are scored × ``half_score_factor`` and kept only on clusters
   without any FULL candidate (a scan that missed a face).
8. **Refinement** (an addition to GPD): the best placement of each orientation is re-centred
   on the closing region (symmetric closing), turned about its approach axis onto the mean
   contact normals (at most ``contact_cone_rad``), re-centred, and shifted along y so that the
   finger breadth lies on the object; each step is kept only where the hand still passes every
   test. Near-duplicates (within ``nms_distance_m`` and ``nms_angle_rad``) are suppressed.

:func:`filter_grasps` then applies seed 001 §3.1: (a) inverse kinematics
(:func:`control.ik.solve_ik`) within the joint limits and constraint cost ``H(q)``
(:func:`control.constraints.constraint_cost`, seed 001 eq. 4-6) below ``max_constraint_cost`` at
the grasp and at a pre-grasp ``pregrasp_distance_m`` back along the approach axis; (b) best
scores first; (c) a greedy round-robin over the object clusters that keeps a candidate only if
its roto-translational distance (seed 001 eq. 16, ``|x_i − x_j| = d_ij + μ θ_ij``) to every kept
one is at least ``2 (d_0 + μ θ_0)``.

Conventions (``docs/conventions.md``): world W, +z up, metres and radians. A grasp is the TCP
pose ``(p, R)`` world-from-TCP of frame S: column x = closing direction of the fingers, z =
approach direction pointing into the object, y = z × x. A parallel-jaw grasp and its rotation by
π about z are the same grasp; the one closer to a reference orientation (the home TCP, z down)
is kept, and the spread check treats the two as one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from control import constraints
from control.ik import IkParams, solve_ik
from control.rotations import quat_to_matrix
from perception.errors import GraspError
from scenes import Scene

__all__ = [
    "GraspParams",
    "GraspSet",
    "HandGeometry",
    "TablePlane",
    "cluster_objects",
    "detect_grasps",
    "filter_grasps",
    "grasp_candidates",
    "grasp_distance",
    "segment_table",
    "workspace_crop",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int_]

#: TCP orientation with z pointing down and x along −x_W (rotation of π about world y): the home
#: pose of arm 1 and the reference for the π-flip of a parallel-jaw grasp.
R_TOP_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
R_TOP_DOWN.setflags(write=False)
_RZ_PI = np.diag([-1.0, -1.0, 1.0])
_UP = np.array([0.0, 0.0, 1.0])
_FAR = 1e3  # coordinate of the padding point: outside every region of the hand


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandGeometry:
    """Parallel-jaw hand in the TCP frame S (m); the fingers close along x, approach along +z.

    - ``finger_width_m``: finger thickness along x; ``finger_breadth_m``: along y.
    - ``finger_length_m``: from the palm face to the fingertips (GPD's hand depth).
    - ``tip_offset_m``: fingertips beyond the TCP along z (the palm face is at
      ``tip_offset_m − finger_length_m``).
    - ``max_opening_m``: distance between the fingers' inner faces when fully open.
    - ``palm_half_width_m`` (x), ``palm_half_breadth_m`` (y): half extents of the palm and wrist
      footprint, swept backwards from the palm face for the collision check (made symmetric in
      y, so that a grasp and its π-flip collide alike).
    - ``palm_depth_m``: palm thickness along z (only for the table-clearance check).
    """

    finger_width_m: float = 0.012
    finger_breadth_m: float = 0.024
    finger_length_m: float = 0.07
    tip_offset_m: float = 0.02
    max_opening_m: float = 0.10
    palm_half_width_m: float = 0.06
    palm_half_breadth_m: float = 0.049
    palm_depth_m: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "finger_width_m",
            "finger_breadth_m",
            "finger_length_m",
            "max_opening_m",
            "palm_half_width_m",
            "palm_half_breadth_m",
            "palm_depth_m",
        ):
            _positive(self, name)
        if not math.isfinite(self.tip_offset_m):
            raise GraspError(f"tip_offset_m must be finite, got {self.tip_offset_m!r}")

    @classmethod
    def from_scene(cls, scene: Scene) -> HandGeometry:
        """The gripper of ``scene.gripper_arm``, measured on the compiled MJCF.

        Fingers: the axis-aligned bounding boxes (in S) of the finger geoms at zero opening;
        opening: ``scene.gripper_max_width_m``; palm/wrist: the bounding box of the other geoms of
        the TCP's body and of its parent body (the last link), which sweep behind the palm.
        """
        mj = scene.mj_model
        arm = scene.gripper_arm
        site = arm.tcp_site_id
        tcp_body = int(mj.site_bodyid[site])
        # pose of S in its body frame
        R_bs = quat_to_matrix(np.array(mj.site_quat[site], dtype=float))
        p_bs = np.array(mj.site_pos[site], dtype=float)

        def body_in_tcp_body(b: int) -> tuple[FloatArray, FloatArray]:
            """Pose (R, p) of body ``b`` in the TCP body's frame (b: the TCP body, a child or its parent)."""
            if b == tcp_body:
                return np.eye(3), np.zeros(3)
            if int(mj.body_parentid[b]) == tcp_body:
                return quat_to_matrix(np.array(mj.body_quat[b], dtype=float)), np.array(mj.body_pos[b], dtype=float)
            if b == int(mj.body_parentid[tcp_body]):
                R = quat_to_matrix(np.array(mj.body_quat[tcp_body], dtype=float))
                p = np.array(mj.body_pos[tcp_body], dtype=float)
                return R.T, -R.T @ p
            raise GraspError(f"body {b} is not rigidly next to the TCP body")

        def aabb(geoms: list[int]) -> tuple[FloatArray, FloatArray]:
            lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
            for g in geoms:
                R_b, p_b = body_in_tcp_body(int(mj.geom_bodyid[g]))
                R_g = R_b @ quat_to_matrix(np.array(mj.geom_quat[g], dtype=float))
                p_g = R_b @ np.array(mj.geom_pos[g], dtype=float) + p_b
                # in S: p_s = R_bsᵀ (p − p_bs)
                c = R_bs.T @ (p_g - p_bs)
                if int(mj.geom_type[g]) == 6:  # mjGEOM_BOX: exact extents
                    half = np.abs(R_bs.T @ R_g) @ np.array(mj.geom_size[g], dtype=float)
                else:  # any other shape: its bounding sphere
                    half = np.full(3, float(mj.geom_rbound[g]))
                lo, hi = np.minimum(lo, c - half), np.maximum(hi, c + half)
            return lo, hi

        fingers = list(scene.finger_geom_ids)
        if len(fingers) < 2:
            raise GraspError(f"the gripper needs two finger geoms, got {fingers}")
        lo_f, hi_f = [], []
        for g in fingers:
            lo, hi = aabb([g])
            lo_f.append(lo)
            hi_f.append(hi)
        lo_fa, hi_fa = np.array(lo_f), np.array(hi_f)
        width = float(np.max(hi_fa[:, 0] - lo_fa[:, 0]))
        breadth = float(np.max(hi_fa[:, 1] - lo_fa[:, 1]))
        tip = float(np.max(hi_fa[:, 2]))
        length = tip - float(np.min(lo_fa[:, 2]))
        parent = int(mj.body_parentid[tcp_body])
        finger_set = set(fingers)
        palm = [g for g in range(mj.ngeom) if int(mj.geom_bodyid[g]) in (tcp_body, parent) and g not in finger_set]
        if not palm:
            raise GraspError("the gripper has no palm geoms next to its TCP")
        lo_p, hi_p = aabb(palm)
        return cls(
            finger_width_m=width,
            finger_breadth_m=breadth,
            finger_length_m=length,
            tip_offset_m=tip,
            max_opening_m=float(scene.gripper_max_width_m),
            palm_half_width_m=float(max(abs(lo_p[0]), abs(hi_p[0]))),
            palm_half_breadth_m=float(max(abs(lo_p[1]), abs(hi_p[1]))),
            palm_depth_m=float(max(tip - length - lo_p[2], 1e-3)),
        )


@dataclass(frozen=True)
class GraspParams:
    """Parameters of :func:`detect_grasps` and :func:`filter_grasps` (module docstring, steps 1-8).

    Detection: ``num_samples`` points; ``frame_radius_m`` (references §2: 1 cm) for the local
    frames; ``n_rotations`` hand rotations about the axis (GPD: 8) and ``n_flat_axes`` axes on
    flat patches (``flat_ratio``); ``n_placements`` finger placements (GPD: 10);
    ``max_approach_tilt_rad`` from straight down; ``collision_margin_m`` around fingers and palm;
    ``min_depth_m`` of object between the fingers (GPD's initial bite, 1 cm);
    ``contact_band_m`` (3 mm), ``contact_cone_rad`` (20°), ``min_contact_points`` (6) of the
    antipodal test; ``friction_coef`` (μ ≈ 0.4) of ``q_ap``; ``support_points`` (30) of ``q_n``;
    ``half_grasps``, ``half_score_factor`` for one-sided (HALF) candidates;
    ``score_weights`` of (q_ap, q_n, q_d, q_c, q_w, q_a); ``nms_distance_m``, ``nms_angle_rad``
    for near-duplicates (1 cm, 15°). Table: ``detect_table``; RANSAC ``table_threshold_m``,
    ``table_max_tilt_rad``, ``table_iterations``, ``table_min_fraction`` (of the cloud, else there
    is no table); ``table_clearance_m`` of the hand above it (≥ 5 mm). Clusters:
    ``cluster_eps_m``, ``min_cluster_points``. ``crop_radius_m``: neighbourhood of a sample in
    which the hand is checked for collisions.

    Filter (seed 001 §3.1): ``pregrasp_distance_m`` back along the approach (5-8 cm);
    ``max_constraint_cost`` on ``H(q)`` (eq. 4-6) at grasp and pre-grasp; the spread distance of
    eq. 16 with ``d0_m`` (0.005 m), ``theta0_rad`` (5°), ``mu_m_per_rad`` (μ); at most
    ``max_candidates`` in all and ``max_per_cluster`` per object; candidates below
    ``min_relative_score`` × their cluster's best score are not kept; ``ik`` the IK parameters.
    """

    num_samples: int = 200
    frame_radius_m: float = 0.01
    n_rotations: int = 8
    n_flat_axes: int = 6
    flat_ratio: float = 0.1
    n_placements: int = 10
    max_approach_tilt_rad: float = math.radians(45.0)
    collision_margin_m: float = 0.003
    min_depth_m: float = 0.01
    contact_band_m: float = 0.003
    contact_cone_rad: float = math.radians(20.0)
    min_contact_points: int = 6
    friction_coef: float = 0.4
    support_points: int = 30
    half_grasps: bool = True
    half_score_factor: float = 0.5
    score_weights: tuple[float, float, float, float, float, float] = (0.4, 0.2, 0.15, 0.1, 0.05, 0.1)
    nms_distance_m: float = 0.01
    nms_angle_rad: float = math.radians(15.0)
    crop_radius_m: float = 0.15
    detect_table: bool = True
    table_threshold_m: float = 0.004
    table_max_tilt_rad: float = math.radians(15.0)
    table_iterations: int = 200
    table_min_fraction: float = 0.25
    table_clearance_m: float = 0.008
    cluster_eps_m: float = 0.01
    min_cluster_points: int = 30
    pregrasp_distance_m: float = 0.06
    max_constraint_cost: float = 1.0
    d0_m: float = 0.005
    theta0_rad: float = math.radians(5.0)
    mu_m_per_rad: float = 0.05
    max_candidates: int = 12
    max_per_cluster: int = 3
    min_relative_score: float = 0.5
    ik: IkParams = field(default_factory=IkParams)

    def __post_init__(self) -> None:
        for name in (
            "frame_radius_m",
            "flat_ratio",
            "max_approach_tilt_rad",
            "contact_band_m",
            "contact_cone_rad",
            "friction_coef",
            "half_score_factor",
            "nms_distance_m",
            "nms_angle_rad",
            "crop_radius_m",
            "table_threshold_m",
            "table_max_tilt_rad",
            "table_min_fraction",
            "table_clearance_m",
            "cluster_eps_m",
            "pregrasp_distance_m",
            "max_constraint_cost",
            "d0_m",
            "theta0_rad",
            "mu_m_per_rad",
        ):
            _positive(self, name)
        for name in ("collision_margin_m", "min_depth_m", "min_relative_score"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise GraspError(f"{name} must be finite and in [0, inf), got {value!r}")
        for name in (
            "num_samples",
            "n_rotations",
            "n_flat_axes",
            "n_placements",
            "min_contact_points",
            "support_points",
            "table_iterations",
            "min_cluster_points",
            "max_candidates",
            "max_per_cluster",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise GraspError(f"{name} must be an int >= 1, got {value!r}")
        if not self.max_approach_tilt_rad < 0.5 * math.pi:
            raise GraspError(f"max_approach_tilt_rad must be below π/2, got {self.max_approach_tilt_rad!r}")
        if len(self.score_weights) != 6 or not all(math.isfinite(w) and w >= 0.0 for w in self.score_weights):
            raise GraspError(f"score_weights must be 6 finite weights >= 0, got {self.score_weights!r}")
        if not isinstance(self.ik, IkParams):
            raise GraspError(f"ik must be a control.ik.IkParams, got {type(self.ik).__name__}")

    @property
    def spread_distance_m(self) -> float:
        """Minimum distance between kept candidates, ``2 (d_0 + μ θ_0)`` (seed 001 eq. 16, 18)."""
        return 2.0 * (self.d0_m + self.mu_m_per_rad * self.theta0_rad)


def _positive(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise GraspError(f"{name} must be finite and in (0, inf), got {value!r}")


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GraspSet:
    """N grasp candidates, TCP poses in W (module docstring for the frame).

    ``positions`` (N, 3) m; ``rotations`` (N, 3, 3) world-from-TCP (x closing, z approach into
    the object); ``widths_m`` (N,) object width between the fingers; ``scores`` (N,) in [0, 1];
    ``cluster`` (N,) object cluster index; ``q`` (N, 6) rad IK solution at the grasp and
    ``pregrasp_q`` (N, 6) rad at the pre-grasp (``None`` on a raw, unfiltered set);
    ``pregrasp_distance_m`` the pre-grasp offset along −z used for ``pregrasp_q`` (0 on a raw set);
    ``cluster_centroids`` (C, 3) m of the clusters the indices refer to.
    """

    positions: FloatArray
    rotations: FloatArray
    widths_m: FloatArray
    scores: FloatArray
    cluster: IntArray
    q: FloatArray | None = None
    pregrasp_q: FloatArray | None = None
    pregrasp_distance_m: float = 0.0
    cluster_centroids: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        n = len(self.positions)
        checks: list[tuple[str, npt.NDArray[np.generic], tuple[int, ...]]] = [
            ("positions", self.positions, (n, 3)),
            ("rotations", self.rotations, (n, 3, 3)),
            ("widths_m", self.widths_m, (n,)),
            ("scores", self.scores, (n,)),
            ("cluster", self.cluster, (n,)),
        ]
        if self.q is not None:
            checks.append(("q", self.q, (n, 6)))
        if self.pregrasp_q is not None:
            checks.append(("pregrasp_q", self.pregrasp_q, (n, 6)))
        for name, arr, shape in checks:
            if np.shape(arr) != shape:
                raise GraspError(f"GraspSet.{name} must have shape {shape}, got {np.shape(arr)}")

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def approach(self) -> FloatArray:
        """(N, 3) approach directions (TCP z) in W."""
        return self.rotations[:, :, 2]

    @property
    def pregrasp_positions(self) -> FloatArray:
        """(N, 3) m TCP positions of the pre-grasp poses (``pregrasp_distance_m`` back along z)."""
        return self.positions - self.pregrasp_distance_m * self.approach

    def poses(self) -> FloatArray:
        """(N, 4, 4) homogeneous world-from-TCP transforms ``T_world_tcp``."""
        T = np.zeros((len(self), 4, 4))
        T[:, :3, :3] = self.rotations
        T[:, :3, 3] = self.positions
        T[:, 3, 3] = 1.0
        return T

    def subset(self, idx: npt.ArrayLike) -> GraspSet:
        """The candidates at indices ``idx`` (in that order)."""
        i = np.asarray(idx, dtype=np.int_)
        return GraspSet(
            positions=self.positions[i],
            rotations=self.rotations[i],
            widths_m=self.widths_m[i],
            scores=self.scores[i],
            cluster=self.cluster[i],
            q=None if self.q is None else self.q[i],
            pregrasp_q=None if self.pregrasp_q is None else self.pregrasp_q[i],
            pregrasp_distance_m=self.pregrasp_distance_m,
            cluster_centroids=self.cluster_centroids,
        )


class TablePlane(NamedTuple):
    """The table: ``normal`` (3,) unit, pointing up; ``offset_m`` with ``normal·p + offset_m = 0``
    on the plane (signed height ``h(p) = normal·p + offset_m``); ``inliers`` (N,) bool."""

    normal: FloatArray
    offset_m: float
    inliers: npt.NDArray[np.bool_]


# --------------------------------------------------------------------------------------------
# Validation and preprocessing
# --------------------------------------------------------------------------------------------
def _check_cloud(points: npt.ArrayLike, normals: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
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
    points: npt.ArrayLike, scene: Scene, *, height_m: float = 0.30, margin_m: float = 0.02
) -> npt.NDArray[np.bool_]:
    """(N,) mask of the points of ``points`` (N, 3) in the scene's workspace.

    Above the table top (within ``height_m``, from 2 cm below it) and inside its footprint, and
    outside the bin (its region site expanded by ``margin_m``): the fixed furniture of the cell,
    not the objects.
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
    centre = R_b @ np.array(mj.site_pos[s], dtype=float) + np.array(mj.body_pos[b], dtype=float)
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


# --------------------------------------------------------------------------------------------
# Detection
# --------------------------------------------------------------------------------------------
def _local_frames(
    P: FloatArray, Nm: FloatArray, tree: cKDTree, samples: IntArray, radius: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normals (S, 3), curvature axes (S, 3) and eigenvalue ratio λ2/λ1 (S,) at the samples (step 3)."""
    nbrs = tree.query_ball_point(P[samples], radius, return_sorted=False)
    lens = np.array([len(x) for x in nbrs])
    flat = np.concatenate([np.asarray(x, dtype=np.int_) for x in nbrs])
    owner = np.repeat(np.arange(len(samples)), lens)
    Nn = Nm[flat]
    S = len(samples)
    M = np.zeros((S, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            v = np.bincount(owner, weights=Nn[:, a] * Nn[:, b], minlength=S)
            M[:, a, b] = v
            M[:, b, a] = v
    mean = np.stack([np.bincount(owner, weights=Nn[:, a], minlength=S) for a in range(3)], axis=1)
    w, V = np.linalg.eigh(M)  # ascending
    normal = V[:, :, 2]
    normal *= np.where(np.einsum("sj,sj->s", normal, mean) < 0.0, -1.0, 1.0)[:, None]
    axis = V[:, :, 0]
    ratio = w[:, 1] / np.maximum(w[:, 2], 1e-12)
    return normal, axis, ratio


def _orientations(normal: FloatArray, axis: FloatArray, flat: bool, prm: GraspParams, up: FloatArray) -> FloatArray:
    """Hand rotations (O, 3, 3) world-from-TCP at one sample (step 4), before the tilt filter."""
    n = normal
    if flat:
        t0 = np.cross(up, n)
        if np.linalg.norm(t0) < 1e-6:
            t0 = np.cross(n, np.array([1.0, 0.0, 0.0]))
        t0 /= np.linalg.norm(t0)
        t1 = np.cross(n, t0)
        phi = np.arange(prm.n_flat_axes) * (math.pi / prm.n_flat_axes)
        axes = np.cos(phi)[:, None] * t0 + np.sin(phi)[:, None] * t1
    else:
        a = axis - (axis @ n) * n
        axes = (a / max(float(np.linalg.norm(a)), 1e-12))[None, :]
    b = np.cross(axes, n)
    b *= np.where(b @ up < 0.0, -1.0, 1.0)[:, None]  # b up: θ = −π/2 approaches from above
    theta = np.linspace(-0.5 * math.pi, 0.5 * math.pi, prm.n_rotations + 1)[:-1]
    ct, st = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
    z = -ct * n + st * b[:, None, :]
    x = st * n + ct * b[:, None, :]
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-1).reshape(-1, 3, 3)
    return R


class _HandEval(NamedTuple):
    """Per (orientation, placement) results of :func:`_evaluate_hands` (O, K) each."""

    ok: npt.NDArray[np.bool_]  # FULL or HALF
    full: npt.NDArray[np.bool_]
    score: FloatArray
    t: FloatArray  # fingertip position along z (m, from the sample)
    width: FloatArray
    mid: FloatArray  # middle of the closing region along x (m, from the hand centre c)
    y_lo: FloatArray  # extent along y of the object between the fingers, over the palm's breadth
    y_hi: FloatArray
    psi: FloatArray  # angle about z from x to the mean antipodal contact-normal direction (rad)


def _evaluate_hands(
    X: FloatArray,
    Y: FloatArray,
    Z: FloatArray,
    NX: FloatArray,
    NY: FloatArray,
    NZ: FloatArray,
    LAB: IntArray,
    own: int,
    c: FloatArray,
    t_table: FloatArray,
    hand: HandGeometry,
    prm: GraspParams,
    up_z: FloatArray,
) -> _HandEval:
    """Hands at placements ``c`` (O, K) on the points (O, n) in the sample's hand axes (steps 5-7).

    ``X, Y, Z`` (O, n) m point coordinates and ``NX, NY, NZ`` (O, n) unit normals in the hand
    axes (origin at the sample); ``LAB`` (O, n) their cluster labels and ``own`` the sample's (a
    hand whose closing region holds points of another object is rejected: it would grasp two);
    ``t_table`` (O, K) the table bound on the fingertip position; ``up_z`` (O,) the cosine of the
    approach with straight down.
    """
    m = prm.collision_margin_m
    h = 0.5 * hand.max_opening_m
    fw, L = hand.finger_width_m, hand.finger_length_m
    half_b = 0.5 * hand.finger_breadth_m
    inf = np.inf
    O, K = c.shape
    # stage 1 on every (orientation, placement): collision-free depth and the closing region
    # (float32 here: this stage is most of the detector's time; 1e-7 relative is far below 1 mm)
    x = X.astype(np.float32)[:, None, :] - c.astype(np.float32)[:, :, None]  # (O, K, n)
    ax = np.abs(x)
    ay = np.abs(Y)[:, None, :]
    z = Z.astype(np.float32)[:, None, :]
    zf = np.where(ay < half_b + m, z, np.float32(inf))  # z of the points in the finger slab
    # both finger columns at once: |x| within [h − m, h + fw + m]
    z_fingers = np.where((ax >= h - m) & (ax <= h + fw + m), zf, np.float32(inf)).min(axis=2)
    zp = np.where(ay < hand.palm_half_breadth_m + m, z, np.float32(inf))
    z_palm = np.where(ax <= hand.palm_half_width_m + m, zp, np.float32(inf)).min(axis=2)
    t = np.minimum(np.minimum(z_fingers, z_palm + L) - m, t_table)
    t32 = t.astype(np.float32)[:, :, None]
    closing = (ay < half_b) & (ax < h - m) & (z > t32 - L) & (z < t32)
    count = closing.sum(axis=2)
    z_top = np.where(closing, z, np.float32(inf)).min(axis=2).astype(np.float64)
    depth = t - z_top
    ok = np.isfinite(t) & (count >= prm.min_contact_points) & (depth >= prm.min_depth_m)
    score = np.full((O, K), -1.0)
    width = np.zeros((O, K))
    mid = np.zeros((O, K))
    y_lo = np.zeros((O, K))
    y_hi = np.zeros((O, K))
    psi = np.zeros((O, K))
    is_full = np.zeros((O, K), dtype=bool)
    oi, ki = np.nonzero(ok)
    if len(oi) == 0:
        return _HandEval(ok=ok, full=is_full, score=score, t=t, width=width, mid=mid, y_lo=y_lo, y_hi=y_hi, psi=psi)
    # stage 2 on the hands that hold something: antipodal test and score (F rows)
    xs, cs = X[oi] - c[oi, ki][:, None], closing[oi, ki]  # (F, n)
    ys, zs = Y[oi], Z[oi]
    nxs, nys, nzs = NX[oi], NY[oi], NZ[oi]
    cnt = count[oi, ki]
    xmin = np.where(cs, xs, inf).min(axis=1)
    xmax = np.where(cs, xs, -inf).max(axis=1)
    cos_c = math.cos(prm.contact_cone_rad)
    cl = cs & (xs < (xmin + prm.contact_band_m)[:, None]) & (nxs < -cos_c)
    cr = cs & (xs > (xmax - prm.contact_band_m)[:, None]) & (nxs > cos_c)
    n_l, n_r = cl.sum(axis=1), cr.sum(axis=1)

    def extent(mask: npt.NDArray[np.bool_], v: FloatArray) -> tuple[FloatArray, FloatArray]:
        return np.where(mask, v, inf).min(axis=1), np.where(mask, v, -inf).max(axis=1)

    yl0, yl1 = extent(cl, ys)
    yr0, yr1 = extent(cr, ys)
    zl0, zl1 = extent(cl, zs)
    zr0, zr1 = extent(cr, zs)
    overlap = (np.minimum(yl1, yr1) >= np.maximum(yl0, yr0)) & (np.minimum(zl1, zr1) >= np.maximum(zl0, zr0))
    foreign = (cs & (LAB[oi] != own) & (LAB[oi] >= 0)).any(axis=1)
    side_l, side_r = n_l >= prm.min_contact_points, n_r >= prm.min_contact_points
    full = side_l & side_r & overlap & ~foreign
    fl, fr = cl.astype(np.float64), cr.astype(np.float64)
    inv_l, inv_r = 1.0 / np.maximum(n_l, 1), 1.0 / np.maximum(n_r, 1)

    def row_sums(wt: FloatArray, *cols: FloatArray) -> FloatArray:
        return np.stack([np.einsum("fn,fn->f", wt, v) for v in cols], axis=1)  # (F, len(cols))

    # mean contact points and mean normals of each side (F, 3)
    c_l = row_sums(fl, xs, ys, zs) * inv_l[:, None]
    c_r = row_sums(fr, xs, ys, zs) * inv_r[:, None]
    m_l = row_sums(fl, nxs, nys, nzs)
    m_r = row_sums(fr, nxs, nys, nzs)
    m_l /= np.maximum(np.linalg.norm(m_l, axis=1), 1e-12)[:, None]
    m_r /= np.maximum(np.linalg.norm(m_r, axis=1), 1e-12)[:, None]
    # d = (c_r − c_l)/‖·‖ between the mean contacts, θ_l = ∠(−n_l, d), θ_r = ∠(−n_r, −d)
    d = c_r - c_l
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    cos_l = np.clip(-np.einsum("fj,fj->f", m_l, d), -1.0, 1.0)
    cos_r = np.clip(np.einsum("fj,fj->f", m_r, d), -1.0, 1.0)
    theta = np.maximum(np.arccos(cos_l), np.arccos(cos_r))
    cone = math.atan(prm.friction_coef)
    full &= theta < cone  # force closure: q_ap > 0
    # HALF (GPD): one side antipodal, the other side unobserved (its extent from the points,
    # e.g. a top face); the observed mean normal against the closing axis
    theta_half = np.arccos(np.clip(np.where(side_l, -m_l[:, 0], m_r[:, 0]), -1.0, 1.0))
    # and on the unseen side a straight edge across the finger breadth (not a corner)
    band_l = cs & (xs < (xmin + prm.contact_band_m)[:, None])
    band_r = cs & (xs > (xmax - prm.contact_band_m)[:, None])
    bl0, bl1 = extent(band_l, ys)
    br0, br1 = extent(band_r, ys)
    edge = np.where(side_l, br1 - br0, bl1 - bl0) >= 0.75 * hand.finger_breadth_m - 2.0 * prm.contact_band_m
    # ... that ends inside the gap (not where the closing region is cut off under a finger)
    inner = h - m - 2.0 * prm.contact_band_m
    edge &= np.where(side_l, xmax < inner, xmin > -inner)
    # ... and not where the tilted fingertip plane cuts the object (the edge well behind the tips)
    zbl = np.where(band_l, zs, -inf).max(axis=1)
    zbr = np.where(band_r, zs, -inf).max(axis=1)
    edge &= np.where(side_l, zbr, zbl) <= t[oi, ki] - prm.min_depth_m
    half = prm.half_grasps & (side_l ^ side_r) & ~foreign & (theta_half < cone) & edge
    theta = np.where(full, theta, theta_half)
    good = full | half
    wid = np.where(good, xmax - xmin, 0.0)
    q_ap = np.clip(1.0 - theta / cone, 0.0, 1.0)
    q_n = np.clip(np.minimum(n_l, n_r) / prm.support_points, 0.0, 1.0)
    q_d = np.clip((depth[oi, ki] - prm.min_depth_m) / max(L - prm.min_depth_m, 1e-9), 0.0, 1.0)
    centroid = np.einsum("fn,fn->f", cs.astype(np.float64), xs) / np.maximum(cnt, 1)
    q_c = np.clip(1.0 - np.abs(centroid) / h, 0.0, 1.0)
    q_w = np.clip(1.0 - wid / hand.max_opening_m, 0.0, 1.0)
    q_a = np.clip(up_z[oi], 0.0, 1.0)
    w = prm.score_weights
    sc = w[0] * q_ap + w[1] * q_n + w[2] * q_d + w[3] * q_c + w[4] * q_w + w[5] * q_a
    ok[oi, ki] = good
    score[oi, ki] = np.where(full, sc, np.where(half, prm.half_score_factor * sc, -1.0))
    is_full[oi, ki] = full
    width[oi, ki] = wid
    mid[oi, ki] = np.where(good, 0.5 * (xmin + xmax), 0.0)
    tf = t[oi, ki][:, None]
    wide = (np.abs(xs) < h - m) & (zs > tf - L) & (zs < tf) & (np.abs(ys) < hand.palm_half_breadth_m) & (LAB[oi] == own)
    y_lo[oi, ki] = np.where(good, np.where(wide, ys, inf).min(axis=1), 0.0)
    y_hi[oi, ki] = np.where(good, np.where(wide, ys, -inf).max(axis=1), 0.0)
    n_dir = m_r - m_l  # +x for a perfectly antipodal pair
    psi[oi, ki] = np.where(good, np.arctan2(n_dir[:, 1], n_dir[:, 0]), 0.0)
    return _HandEval(ok=ok, full=is_full, score=score, t=t, width=width, mid=mid, y_lo=y_lo, y_hi=y_hi, psi=psi)


def _table_bound(
    R: FloatArray,
    hs: float,
    plane_n: FloatArray,
    c: FloatArray,
    hand: HandGeometry,
    clearance: float,
    sy: FloatArray | float = 0.0,
) -> FloatArray:
    """Largest fingertip position t (O, K) keeping the whole hand ``clearance`` above the table.

    ``R`` (O, 3, 3) hand rotations; ``hs`` the sample's height above the plane (m); ``c`` (O, K)
    placements along x and ``sy`` shifts along y. The hand's lowest point is linear in ``t``
    along the approach (which points down).
    """
    u = np.einsum("oji,j->oi", R, plane_n)  # plane normal in hand axes (O, 3)
    h = 0.5 * hand.max_opening_m
    fw, L, tip = hand.finger_width_m, hand.finger_length_m, hand.tip_offset_m
    # boxes in TCP coordinates: left finger, right finger (open), palm
    centres = np.array(
        [
            [-h - 0.5 * fw, 0.0, tip - 0.5 * L],
            [h + 0.5 * fw, 0.0, tip - 0.5 * L],
            [0.0, 0.0, tip - L - 0.5 * hand.palm_depth_m],
        ]
    )
    halves = np.array(
        [
            [0.5 * fw, 0.5 * hand.finger_breadth_m, 0.5 * L],
            [0.5 * fw, 0.5 * hand.finger_breadth_m, 0.5 * L],
            [hand.palm_half_width_m, hand.palm_half_breadth_m, 0.5 * hand.palm_depth_m],
        ]
    )
    low = (centres @ u.T - np.abs(halves) @ np.abs(u).T).min(axis=0)  # (O,): min over the boxes of u·q
    # height(q) = hs + u·((c, 0, t − tip) + q) ≥ clearance, with u_z < 0
    uz = u[:, 2]
    return tip + (hs + u[:, 0][:, None] * c + u[:, 1][:, None] * sy + low[:, None] - clearance) / (-uz[:, None])


def _rotation_angle(Ra: FloatArray, Rb: FloatArray) -> FloatArray:
    """Angle (rad) of ``Raᵀ Rb`` for stacks (..., 3, 3)."""
    cos = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) * 0.5
    return np.arccos(np.clip(cos, -1.0, 1.0))


def _canonical(R: FloatArray, R_ref: FloatArray) -> FloatArray:
    """Each rotation of ``R`` (N, 3, 3) or its π-flip about z, whichever is closer to ``R_ref``."""
    flipped = R @ _RZ_PI
    use_flip = _rotation_angle(flipped, R_ref[None]) < _rotation_angle(R, R_ref[None])
    return np.where(use_flip[:, None, None], flipped, R)


def grasp_distance(
    p_a: FloatArray, R_a: FloatArray, p_b: FloatArray, R_b: FloatArray, mu_m_per_rad: float
) -> FloatArray:
    """Roto-translational distance of seed 001 eq. 16, ``d + μ θ``, between parallel-jaw grasps.

    ``p_a`` (..., 3), ``R_a`` (..., 3, 3) against ``p_b``, ``R_b`` (broadcast); θ is the smaller
    of the angles of ``R_aᵀ R_b`` and ``R_aᵀ R_b Rz(π)`` (a grasp and its π-flip are one grasp).
    """
    d = np.linalg.norm(np.asarray(p_a) - np.asarray(p_b), axis=-1)
    th = np.minimum(_rotation_angle(R_a, R_b), _rotation_angle(R_a, np.asarray(R_b) @ _RZ_PI))
    return d + mu_m_per_rad * th


def _nms(pos: FloatArray, rot: FloatArray, score: FloatArray, dist: float, ang: float) -> IntArray:
    """Indices kept by greedy suppression of near-duplicates (within ``dist`` and ``ang``), best first."""
    order = np.argsort(-score, kind="stable")
    tree = cKDTree(pos)
    removed = np.zeros(len(pos), dtype=bool)
    keep: list[int] = []
    for i in order:
        if removed[i]:
            continue
        keep.append(int(i))
        nb = np.asarray(tree.query_ball_point(pos[i], dist), dtype=np.int_)
        nb = nb[~removed[nb]]
        if len(nb):
            th = np.minimum(_rotation_angle(rot[i][None], rot[nb]), _rotation_angle(rot[i][None], rot[nb] @ _RZ_PI))
            removed[nb[th < ang]] = True
    return np.array(keep, dtype=np.int_)


def _allocate_samples(labels: IntArray, num: int, gen: np.random.Generator) -> IntArray:
    """Sample indices spread over the clusters: proportional to size, at least a fair share each."""
    ids = [int(k) for k in np.unique(labels) if k >= 0]
    if not ids:
        return np.zeros(0, dtype=np.int_)
    sizes = np.array([(labels == k).sum() for k in ids], dtype=float)
    share = np.maximum(np.round(num * sizes / sizes.sum()), math.ceil(num / (2 * len(ids))))
    out = []
    for k, s in zip(ids, share, strict=True):
        members = np.flatnonzero(labels == k)
        out.append(gen.choice(members, size=int(min(s, len(members))), replace=False))
    return np.sort(np.concatenate(out))


class _Nearby(NamedTuple):
    """The points around one sample in the axes of O hand orientations, padded to n (O, n) each:
    coordinates ``X, Y, Z`` (m, from the sample), unit normals ``NX, NY, NZ``, cluster ``LAB``."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    NX: FloatArray
    NY: FloatArray
    NZ: FloatArray
    LAB: IntArray

    def rows(self, i: IntArray) -> _Nearby:
        return _Nearby(self.X[i], self.Y[i], self.Z[i], self.NX[i], self.NY[i], self.NZ[i], self.LAB[i])


def _gather(Pc: FloatArray, Nc: FloatArray, Lc: IntArray, R: FloatArray, reach: tuple[float, float, float]) -> _Nearby:
    """``Pc`` (n, 3) points relative to the sample, ``Nc`` (n, 3) normals, ``Lc`` (n,) labels, in
    the axes of ``R`` (O, 3, 3), keeping those within ``reach`` = (|x|, |y|, z max), padded per
    orientation with a far point (label −1)."""
    L_ = Pc @ R  # (O, n, 3): p_h = Rᵀ (p − s)
    NL = Nc @ R
    rx, ry, rz = reach
    relevant = (np.abs(L_[:, :, 0]) < rx) & (np.abs(L_[:, :, 1]) < ry) & (L_[:, :, 2] < rz)
    cnt = relevant.sum(axis=1)
    width = max(int(cnt.max()), 1)
    order = np.argsort(~relevant, axis=1, kind="stable")[:, :width]
    pad = np.arange(width)[None, :] >= cnt[:, None]
    G = np.take_along_axis(L_, order[:, :, None], axis=1)
    G[pad] = _FAR
    GN = np.take_along_axis(NL, order[:, :, None], axis=1)
    GN[pad] = 0.0
    LAB = Lc[order]
    LAB[pad] = -1
    return _Nearby(G[:, :, 0], G[:, :, 1], G[:, :, 2], GN[:, :, 0], GN[:, :, 1], GN[:, :, 2], LAB)


def _select_nearby(use: npt.NDArray[np.bool_], new: _Nearby, old: _Nearby) -> _Nearby:
    """Rows of ``new`` where ``use`` (O,), else of ``old``, padded to a common width."""
    n = max(new.X.shape[1], old.X.shape[1])
    out = []
    for a1, a0, fill in zip(new, old, (_FAR, _FAR, _FAR, 0.0, 0.0, 0.0, -1), strict=True):
        p1 = np.pad(a1, ((0, 0), (0, n - a1.shape[1])), constant_values=fill)
        p0 = np.pad(a0, ((0, 0), (0, n - a0.shape[1])), constant_values=fill)
        out.append(np.where(use[:, None], p1, p0))
    return _Nearby(*out)


def _evaluate_at(
    near: _Nearby,
    R: FloatArray,
    c: FloatArray,
    sy: FloatArray,
    down: FloatArray,
    own: int,
    hs: float,
    plane: TablePlane | None,
    hand: HandGeometry,
    prm: GraspParams,
) -> _HandEval:
    """:func:`_evaluate_hands` at x-placements ``c`` (O, K) and y-shifts ``sy`` (O,) of the hands
    ``R`` (O, 3, 3) at a sample ``hs`` m above the table ``plane`` (None: no table)."""
    if plane is not None:
        t_tab = _table_bound(R, hs, plane.normal, c, hand, prm.table_clearance_m, sy[:, None])
    else:
        t_tab = np.full(c.shape, np.inf)
    Y = near.Y - sy[:, None]
    return _evaluate_hands(near.X, Y, near.Z, near.NX, near.NY, near.NZ, near.LAB, own, c, t_tab, hand, prm, down)


def detect_grasps(
    points: npt.ArrayLike,
    normals: npt.ArrayLike,
    hand: HandGeometry,
    params: GraspParams | None = None,
    rng: np.random.Generator | int | None = None,
) -> GraspSet:
    """Raw GPD-style grasp candidates on a cloud (module docstring, steps 1-8; GPD, ten Pas et al. 2017).

    ``points`` (N, 3) m and ``normals`` (N, 3) (outward, any length > 0) in W, +z up;
    ``hand`` the gripper; ``rng`` a generator or seed (default 0: deterministic). Returns the
    candidates sorted by decreasing score, π-flips canonicalised toward :data:`R_TOP_DOWN`, with
    ``q = None``. Raises :class:`GraspError` on invalid input.
    """
    prm = params or GraspParams()
    if not isinstance(hand, HandGeometry):
        raise GraspError(f"hand must be a HandGeometry, got {type(hand).__name__}")
    P_all, N_all = _check_cloud(points, normals)
    if len(P_all) < prm.min_contact_points:
        raise GraspError(f"the cloud needs at least {prm.min_contact_points} points, got {len(P_all)}")
    gen = np.random.default_rng(0 if rng is None else rng)

    plane = segment_table(P_all, prm, gen) if prm.detect_table else None
    if plane is not None:
        height = P_all @ plane.normal + plane.offset_m
        obj = height > prm.table_threshold_m
        up = plane.normal
    else:
        obj = np.ones(len(P_all), dtype=bool)
        up = _UP
    P, Nm = P_all[obj], N_all[obj]
    labels = cluster_objects(P, prm)
    n_clusters = int(labels.max()) + 1 if len(labels) else 0
    centroids = np.array([P[labels == k].mean(axis=0) for k in range(n_clusters)]).reshape(-1, 3)
    empty = GraspSet(
        positions=np.zeros((0, 3)),
        rotations=np.zeros((0, 3, 3)),
        widths_m=np.zeros(0),
        scores=np.zeros(0),
        cluster=np.zeros(0, dtype=np.int_),
        cluster_centroids=centroids,
    )
    samples = _allocate_samples(labels, prm.num_samples, gen)
    if len(samples) == 0:
        return empty
    tree = cKDTree(P)
    normal, axis, ratio = _local_frames(P, Nm, tree, samples, prm.frame_radius_m)
    crops = tree.query_ball_point(P[samples], prm.crop_radius_m, return_sorted=False)

    h = 0.5 * hand.max_opening_m
    half_b = 0.5 * hand.finger_breadth_m
    m = prm.collision_margin_m
    shift = h - 0.5 * hand.finger_width_m - m  # largest placement |c|: the sample stays between the fingers
    max_sy = half_b  # largest shift of the hand along y in the refinement
    reach = (
        shift + h + hand.finger_width_m + m,
        max(hand.palm_half_breadth_m, half_b) + m + max_sy,
        hand.finger_length_m,
    )
    c_grid = np.linspace(-shift, shift, prm.n_placements)
    cos_tilt = math.cos(prm.max_approach_tilt_rad)
    max_psi = prm.contact_cone_rad

    out_p: list[FloatArray] = []
    out_R: list[FloatArray] = []
    out_w: list[FloatArray] = []
    out_s: list[FloatArray] = []
    out_c: list[IntArray] = []
    out_f: list[npt.NDArray[np.bool_]] = []
    for k, si in enumerate(samples):
        R = _orientations(normal[k], axis[k], bool(ratio[k] < prm.flat_ratio), prm, up)
        down = -(R[:, :, 2] @ up)  # cosine of the approach with straight down
        keep = down >= cos_tilt
        if not np.any(keep):
            continue
        R, down = R[keep], down[keep]
        idx = np.asarray(crops[k], dtype=np.int_)
        s = P[si]
        Pc, Nc, Lc = P[idx] - s, Nm[idx], labels[idx]
        own = int(labels[si])
        hs = float(s @ plane.normal + plane.offset_m) if plane is not None else 0.0
        ctx = (own, hs, plane, hand, prm)

        near = _gather(Pc, Nc, Lc, R, reach)
        O = len(R)
        ev = _evaluate_at(near, R, np.broadcast_to(c_grid, (O, prm.n_placements)), np.zeros(O), down, *ctx)
        good = ev.ok.any(axis=1)
        if not np.any(good):
            continue
        o_idx = np.flatnonzero(good)
        best = np.argmax(ev.score[o_idx], axis=1)
        F = len(o_idx)
        # the current hand of each candidate: rotation, centre (c, sy), and its evaluation
        Rf, near_f, dz = R[o_idx], near.rows(o_idx), down[o_idx]
        cf, syf = c_grid[best].copy(), np.zeros(F)
        tf, wf, sf = ev.t[o_idx, best], ev.width[o_idx, best], ev.score[o_idx, best]
        ff = ev.full[o_idx, best]
        mid, psi = ev.mid[o_idx, best], ev.psi[o_idx, best]
        ylo, yhi = ev.y_lo[o_idx, best], ev.y_hi[o_idx, best]
        # refinement: re-centre along x (symmetric closing), turn about the approach axis onto
        # the contact normals, re-centre along x, shift along y to put the fingers' breadth on
        # the object; each step is kept only where the new hand passes every test
        for step in ("x", "yaw", "x", "y"):
            R1, near1, c1, sy1 = Rf, near_f, cf, syf
            if step == "x":
                c1 = np.clip(cf + mid, -shift, shift)
            elif step == "y":
                broad = yhi - ylo >= 2.0 * half_b
                target = np.where(
                    broad, np.clip(0.0, ylo + half_b, np.maximum(yhi - half_b, ylo + half_b)), 0.5 * (ylo + yhi)
                )
                sy1 = np.clip(syf + target, -max_sy, max_sy)
            else:
                a = np.clip(psi, -max_psi, max_psi)
                ca, sa = np.cos(a), np.sin(a)
                Rz = np.zeros((F, 3, 3))
                Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = ca, -sa, sa, ca, 1.0
                R1 = Rf @ Rz
                # the same hand centre, in the turned axes
                c1 = np.clip(ca * cf + sa * syf, -shift, shift)
                sy1 = np.clip(-sa * cf + ca * syf, -max_sy, max_sy)
                near1 = _gather(Pc, Nc, Lc, R1, reach)
            e1 = _evaluate_at(near1, R1, c1[:, None], sy1, dz, *ctx)
            use = e1.ok[:, 0] & (e1.full[:, 0] | ~ff)  # never trade a FULL hand for a HALF one
            if not np.any(use):
                continue
            u3 = use[:, None, None]
            Rf = np.where(u3, R1, Rf)
            if step == "yaw":
                near_f = _select_nearby(use, near1, near_f)
            cf, syf = np.where(use, c1, cf), np.where(use, sy1, syf)
            tf, wf, sf = (
                np.where(use, e1.t[:, 0], tf),
                np.where(use, e1.width[:, 0], wf),
                np.where(use, e1.score[:, 0], sf),
            )
            mid, psi = np.where(use, e1.mid[:, 0], mid), np.where(use, e1.psi[:, 0], psi)
            ff = np.where(use, e1.full[:, 0], ff)
            ylo, yhi = np.where(use, e1.y_lo[:, 0], ylo), np.where(use, e1.y_hi[:, 0], yhi)
        local_tcp = np.stack([cf, syf, tf - hand.tip_offset_m], axis=1)
        out_p.append(s + np.einsum("oij,oj->oi", Rf, local_tcp))
        out_R.append(Rf)
        out_w.append(wf)
        out_s.append(sf)
        out_c.append(np.full(F, own, dtype=np.int_))
        out_f.append(ff)
    if not out_p:
        return empty
    pos = np.concatenate(out_p)
    rot = _canonical(np.concatenate(out_R), R_TOP_DOWN)
    wid = np.concatenate(out_w)
    sco = np.concatenate(out_s)
    clu = np.concatenate(out_c)
    full = np.concatenate(out_f)
    # HALF candidates only on clusters without a FULL one (e.g. an object seen from one side)
    keep = full | ~np.isin(clu, np.unique(clu[full]))
    pos, rot, wid, sco, clu = pos[keep], rot[keep], wid[keep], sco[keep], clu[keep]
    keep_idx = _nms(pos, rot, sco, prm.nms_distance_m, prm.nms_angle_rad)
    return GraspSet(
        positions=pos[keep_idx],
        rotations=rot[keep_idx],
        widths_m=wid[keep_idx],
        scores=sco[keep_idx],
        cluster=clu[keep_idx],
        cluster_centroids=centroids,
    )


# --------------------------------------------------------------------------------------------
# Filter (seed 001 §3.1)
# --------------------------------------------------------------------------------------------
def filter_grasps(raw: GraspSet, scene: Scene, params: GraspParams | None = None) -> GraspSet:
    """Seed 001 §3.1 filter of raw candidates for the gripper arm of ``scene``.

    (a) workspace: IK (:func:`control.ik.solve_ik`, from the home configuration to the pre-grasp,
    then from there to the grasp) within the joint limits, and ``H(q) < max_constraint_cost``
    (seed 001 eq. 4-6 with the arm's limits) at both; (b) best scores first; (c) spread: a greedy
    round-robin over the clusters (best cluster first) keeps a candidate when its eq. 16 distance
    (:func:`grasp_distance`) to every kept one is at least ``2 (d_0 + μ θ_0)``, up to
    ``max_per_cluster`` per cluster and ``max_candidates`` in all. Reachability is checked lazily,
    only for candidates that would otherwise be kept (the result equals filtering all first).
    π-flips are re-canonicalised toward the home TCP orientation first.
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
    rot = _canonical(raw.rotations, R_home) if n else raw.rotations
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
) -> GraspSet:
    """Seed 001 §3.1 grasp candidates: :func:`workspace_crop`, :func:`detect_grasps` with
    :meth:`HandGeometry.from_scene`, then :func:`filter_grasps`. ``points``, ``normals`` (N, 3) in W."""
    P, Nm = _check_cloud(points, normals)
    mask = workspace_crop(P, scene)
    raw = detect_grasps(P[mask], Nm[mask], HandGeometry.from_scene(scene), params, rng)
    return filter_grasps(raw, scene, params)
