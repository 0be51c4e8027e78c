"""The parallel-jaw hand and the settings of the grasp pipeline of seed 001 §3.1: frozen, validated dataclasses.

This module owns :class:`HandGeometry`, the gripper of arm 1 in its TCP frame S (measured on the
scene's MJCF by :meth:`HandGeometry.from_scene`), and :class:`GraspParams`, the parameters every
stage of the grasp pipeline reads: the cloud's segmentation (steps 1-2,
:mod:`perception.segmentation`), the GPD-style detector (steps 3-8, :mod:`perception.grasp_detection`)
and the seed 001 §3.1 filter (:mod:`perception.grasps`). Seed 001 is
``shared/seeds/001_3c3a64885f4bcf6f.txt``; the only equation here is the spread distance
``2 (d_0 + μ θ_0)`` of eq. 16, 18 (:attr:`GraspParams.spread_distance_m`). SI units, named in the
fields (frame S: :mod:`perception.grasp_set`); an invalid value raises
:class:`~perception.errors.GraspError` naming the field and the allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from control.ik import IkParams
from control.rotations import quat_to_matrix
from perception.errors import GraspError
from scenes import Scene

__all__ = ["GraspParams", "HandGeometry"]

FloatArray = npt.NDArray[np.float64]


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
    """Parameters of :func:`~perception.grasp_detection.detect_grasps` and
    :func:`~perception.grasps.filter_grasps` (steps 1-2 in :mod:`perception.segmentation`, 3-8 in
    :mod:`perception.grasp_detection`).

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
