"""Parallel-jaw grasp poses: the candidate set, the π-flip symmetry and the distance of seed 001 eq. 16.

This module owns :class:`GraspSet`, the N candidates that the detector (:mod:`perception.grasp_detection`)
proposes and the filter (:mod:`perception.grasps`) keeps, and the geometry of a parallel-jaw grasp
that both use: the reference orientation :data:`R_TOP_DOWN`, the choice between a grasp and its
π-flip (:func:`canonical_flip`), the flip-symmetric angle :func:`grasp_angle` and the
roto-translational distance :func:`grasp_distance` of seed 001 eq. 16 (``|x_i − x_j| = d_ij + μ θ_ij``;
seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``).

Conventions (``docs/conventions.md``): world W, +z up, metres and radians. A grasp is the TCP
pose ``(p, R)`` world-from-TCP of frame S: column x = closing direction of the fingers, z =
approach direction pointing into the object, y = z × x. A parallel-jaw grasp and its rotation by
π about z are the same grasp; the one closer to a reference orientation (the home TCP, z down)
is kept, and the spread check treats the two as one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from perception.errors import GraspError

__all__ = ["R_TOP_DOWN", "GraspSet", "canonical_flip", "grasp_angle", "grasp_distance"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int_]

#: TCP orientation with z pointing down and x along −x_W (rotation of π about world y): the home
#: pose of arm 1 and the reference for the π-flip of a parallel-jaw grasp.
R_TOP_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
R_TOP_DOWN.setflags(write=False)
_RZ_PI = np.diag([-1.0, -1.0, 1.0])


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


def _rotation_angle(Ra: FloatArray, Rb: FloatArray) -> FloatArray:
    """Angle (rad) of ``Raᵀ Rb`` for stacks (..., 3, 3)."""
    cos = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) * 0.5
    return np.arccos(np.clip(cos, -1.0, 1.0))


def canonical_flip(R: FloatArray, R_ref: FloatArray) -> FloatArray:
    """Each rotation of ``R`` (N, 3, 3) or its π-flip about z, whichever is closer to ``R_ref`` (3, 3)."""
    flipped = R @ _RZ_PI
    use_flip = _rotation_angle(flipped, R_ref[None]) < _rotation_angle(R, R_ref[None])
    return np.where(use_flip[:, None, None], flipped, R)


def grasp_angle(R_a: FloatArray, R_b: FloatArray) -> FloatArray:
    """Angle θ (rad) of seed 001 eq. 16 between parallel-jaw grasps ``R_a``, ``R_b`` (..., 3, 3), broadcast.

    The smaller of the angles of ``R_aᵀ R_b`` and ``R_aᵀ R_b Rz(π)`` (a grasp and its π-flip are
    one grasp).
    """
    return np.minimum(_rotation_angle(R_a, R_b), _rotation_angle(R_a, np.asarray(R_b) @ _RZ_PI))


def grasp_distance(
    p_a: FloatArray, R_a: FloatArray, p_b: FloatArray, R_b: FloatArray, mu_m_per_rad: float
) -> FloatArray:
    """Roto-translational distance of seed 001 eq. 16, ``d + μ θ``, between parallel-jaw grasps.

    ``p_a`` (..., 3), ``R_a`` (..., 3, 3) against ``p_b``, ``R_b`` (broadcast); θ is the smaller
    of the angles of ``R_aᵀ R_b`` and ``R_aᵀ R_b Rz(π)`` (:func:`grasp_angle`: a grasp and its
    π-flip are one grasp).
    """
    d = np.linalg.norm(np.asarray(p_a) - np.asarray(p_b), axis=-1)
    return d + mu_m_per_rad * grasp_angle(R_a, R_b)
