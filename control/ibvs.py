"""Image-based visual servoing (IBVS) of the camera arm: keep the gripper and the object in view.

Seed 000 (``shared/seeds/000_80c938c3b46de820.txt``) §III-E: the camera manipulator is
"controlled using an IBVS approach so as to keep a suitable vantage point w.r.t. the observed
scene, i.e., both the gripper and the object"; the seed gives no equations. This module follows
Chaumette & Hutchinson, "Visual servo control, Part I: basic approaches", IEEE RAM 13(4), 2006
("C&H") and ViSP's conventions (``vpFeaturePoint``, ``vpServo``), summarised in
``shared/notes/references.md`` §7.

Camera frame C (OpenCV / ViSP convention)
-----------------------------------------
``z`` is the optical axis pointing *forward* into the scene, ``x`` points right in the image and
``y`` down. ``T_wc`` (4, 4) is world-from-camera: ``p_w = R_wc p_c + t_wc``. A MuJoCo camera
looks along its own ``−z`` with ``y`` up, so ``R_wc = R_mj · diag(1, −1, −1)`` with ``R_mj`` its
``cam_xmat`` (the x axes agree, y and z flip). For ``a2_camera`` (``xyaxes="1 0 0 0 -1 0"`` in
``a2_camera_body``) C coincides with the ``a2_tcp`` frame of the Pinocchio arm model: the
constant ``T_fc`` below is the identity (:func:`perception.cameras.camera_mount` reads it from
the MJCF).

Image points (C&H eq. 6-11)
---------------------------
A point ``p_c = (X, Y, Z)`` projects to normalised coordinates ``(x, y) = (X/Z, Y/Z)``; pixels
are ``u = c_x + f_x x``, ``v = c_y + f_y y`` (:class:`control.camera_model.CameraIntrinsics`). For the camera twist
``v_c = [v; ω]`` (6,) (m/s, rad/s) in C and a point fixed in W, ``ṗ_c = −v − ω × p_c`` (eq. 8)
and ``(ẋ, ẏ) = L(x, y, Z) v_c`` with the interaction matrix (eq. 11)

    L = [[−1/Z,    0,  x/Z,    x y,  −(1 + x²),   y],
         [   0, −1/Z,  y/Z, 1 + y², −x y,        −x]]                                 (2, 6)

(:func:`interaction_matrix`, stacked for N points). ``x = X/Z`` is undefined at ``Z = 0`` and
meaningless behind the camera, and at the home pose of the cell the gripper is level with the
camera (``Z ≈ 0.015`` m, ``x ≈ −23``): the visibility task therefore uses the *spherical*
projection ``u = p_c/ρ``, ``ρ = ‖p_c‖`` (Hamel & Mahony, IEEE TRA 18(2), 2002), defined
everywhere but at the optical centre, with

    u̇ = L_u v_c,   L_u = [−(I − u uᵀ)/ρ, [u]×]                                         (3, 6)

(:func:`direction_interaction_matrix`); a point moving itself with ``ṗ_c`` (its world velocity
rotated into C) adds ``∂u/∂t = (I − u uᵀ) ṗ_c / ρ``. The image constraints are linear in ``u``:
``|x| ≤ b ⇔ |u_x| − b u_z ≤ 0`` for ``u_z > 0``, and on the box edge the derivative of
``g = |u_x| − b u_z`` is ``u_z sign(x) ẋ``, i.e. ``u_z`` times a row of ``L(x, y, Z)`` (checked
in the tests).

Visibility task
---------------
The gripper and the object are given as N points (one centre each, or a centre plus an offset
each). The task keeps them in view rather than regulating them to fixed image positions
(references §7, "How to implement here"). Its rows, each with a weight (inactive rows have
weight 0 and stay, so that the shapes are fixed: ``k = 2N + 4``), are

1. centroid, 2 rows: ``e_c = (ū_x − c_x ū_z, ū_y − c_y ū_z)`` with ``ū = (1/N) Σ u_i`` and
   ``c = s*`` the target image point (zero iff ``ū`` points at ``s*``; the midpoint feature of
   references §7 weighted by ``u_z``), weight ``w_centroid``;
2. margin, 2 rows per point: the margin box is ``|x| ≤ b_x = h_x − m``, ``|y| ≤ b_y = h_y − m``
   (``h`` the image half-extent, ``m`` the margin, normalised). With the inner bound
   ``b' = b − β`` the error is ``e = max(|u_x| − b' u_z, 0)`` (``= u_z (|x| − b')`` in front of
   the camera), activated smoothly by ``h = min(e / (β u_z), 1)`` (0 inside the inner box, 1 at
   the margin-box edge and behind the camera; the weighted error ``h e`` is C¹), weight
   ``w_margin h``;
3. distance, 1 row: the mean log-distance ``ζ = (1/N) Σ ln ρ_i`` (``ζ̇ = −(1/N) Σ u_iᵀ v / ρ_i``)
   must stay in ``[ln d_min, ln d_max]``: dead zone with the same activation, band ``β_d``
   (log units), weight ``w_distance h_d``;
4. roll, 1 row: ``ω_z = 0`` with weight ``w_roll`` when ``roll == "hold"``, weight 0 when free.

With ``W`` the diagonal of the row weights, ``A = W L`` (k, 6) and ``b = W (λ e + ∂e/∂t)`` the
camera twist is the damped least-squares solution of ``A v_c = −b`` (C&H eq. 5 with a damped
pseudo-inverse; the ``∂e/∂t`` term of a moving target as in their Part II, IEEE RAM 14(1), 2007),

    v_c = −(AᵀA + μ² I)⁻¹ Aᵀ b,

scaled by one common factor so that ``‖v‖ ≤ v_max`` and ``‖ω‖ ≤ ω_max``.

Arm 2 joint velocities
----------------------
``J_c`` (6, 6) is the Jacobian of the camera frame, ``v_c = J_c q̇`` in C
(``J_c = Ad(T_fc⁻¹) J_f`` with ``J_f`` Pinocchio's LOCAL Jacobian of the TCP frame F: ViSP's
``ᶜVₑ ᵉJₑ``), and ``A_q = A J_c`` (k, 6) the task rows over ``q̇``. Two solvers
(``IbvsParams.arm_solver``):

- ``"joint"`` (default; references §7's control law ``q̇ = (L ᶜVₑ ᵉJₑ)⁺(−λe − ∂e/∂t)``, as in
  ViSP): the damped least squares of the task in joint space,

      q̇₁ = −(A_qᵀA_q + μ² I + D)⁻¹ A_qᵀ b,

  ``μ² = μ_t² + λ_DLS²(σ_min(J_c))`` with the singularity schedule of
  :func:`control.dls.dls_damping`, and a joint-limit damping ``D = diag(k_D (e_i/q_th)²)`` on
  the joints that the undamped solution moves toward their limit (``e_i`` the excess into the
  band of seed 000 §IV, below). The visibility task fixes only 3 to 5 of the camera's 6 DoF:
  this solver spends the rest on the joints that are far from their limits.
- ``"twist"``: the camera twist first (``v_c`` above), then
  ``q̇₁ = DLS(J_c, v_c)`` by :func:`control.dls.dls_joint_velocity` — the minimum-norm twist
  ignores the arm, and from the cell's home pose it drives the wrist and elbow into their
  limits more often (``tests/control/test_ibvs.py`` compares them).

Both add the secondary task in the null space of the *active* rows,

    q̇ = q̇₁ + P q̇₂,   P = I − (A_qᵀA_q + μ_n² I)⁻¹ A_qᵀ A_q   (a damped projector, continuous
    as rows fade in and out),

with joint-limit avoidance by the projected gradient ``q̇₂ = −k_JL ∇H_JL`` of seed 000 §IV's
quadratic penalty (with its ``k_JL = ½``; :func:`control.plan_cost.joint_limit_penalty`):

    H_JL = ½ Σ_i h_i,  h_i = (q_i − (q_max,i − q_th))²  if q_i ≥ q_max,i − q_th,
                        h_i = (q_min,i + q_th − q_i)²    if q_i ≤ q_min,i + q_th,   0 otherwise,

and ``e_i = ∂H_JL/∂q_i`` the signed excess. ``q̇`` is then scaled by one common factor into the
joint speed limits and the camera speed limits (``‖J_c q̇‖`` linear and angular); the joint
*position* limits of the next step are the caller's (:func:`control.dls.limit_joint_velocity`
with its ``dt``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg import lapack

from control.camera_model import CameraIntrinsics
from control.dls import VIPER_QDOT_MAX_RAD_S, dls_damping, dls_joint_velocity
from control.errors import ParameterError, ShapeError
from control.plan_cost import joint_limit_penalty

__all__ = [
    "CameraArmCommand",
    "IbvsParams",
    "VisibilityTask",
    "camera_arm_qdot",
    "camera_jacobian",
    "direction_interaction_matrix",
    "ibvs_camera_twist",
    "interaction_matrix",
    "project",
    "visibility_task",
]

FloatArray = npt.NDArray[np.float64]
RollMode = Literal["free", "hold"]
ArmSolver = Literal["joint", "twist"]

_TAN_30 = math.tan(math.radians(30.0))


# -- image points --------------------------------------------------------------------------------


def project(
    points_w: npt.ArrayLike, T_wc: npt.ArrayLike | pin.SE3, *, z_min_m: float | None = None
) -> tuple[FloatArray, FloatArray]:
    """Normalised image coordinates ``xy`` (N, 2) and depths ``Z`` (N,) m of world points.

    ``points_w`` (N, 3) m in W; ``T_wc`` (4, 4) or ``pin.SE3``, world-from-camera, camera frame C
    in the OpenCV convention (module docstring). ``p_c = R_wcᵀ (p_w − t_wc) = (X, Y, Z)``,
    ``(x, y) = (X, Y) / max(Z, z_min)`` (plain ``X/Z`` when ``z_min_m`` is None); ``Z`` is the
    true depth (negative behind the camera).
    """
    P = _points3(points_w, "points_w")
    R, t = _rt(T_wc)
    pc = (P - t) @ R  # rows: R_wcᵀ (p_w − t_wc)
    Z = pc[:, 2].copy()
    denom = Z if z_min_m is None else np.maximum(Z, z_min_m)
    xy = pc[:, :2] / denom[:, None]
    return xy, Z


# -- interaction matrices (C&H 2006, eq. 11) ------------------------------------------------


def interaction_matrix(x: npt.ArrayLike, y: npt.ArrayLike, Z: npt.ArrayLike) -> FloatArray:
    """Stacked interaction matrix (2N, 6) of N image points (C&H 2006, eq. 11).

    ``x``, ``y`` (N,) normalised coordinates, ``Z`` (N,) m (scalars broadcast to N = 1). Rows
    ``2i`` and ``2i + 1`` are ``ẋ_i`` and ``ẏ_i`` for the camera twist ``[v; ω]`` in C:
    ``[[−1/Z, 0, x/Z, xy, −(1+x²), y], [0, −1/Z, y/Z, 1+y², −xy, −x]]``. Units: 1/m on the
    translational columns, 1/rad on the rotational ones.
    """
    xa, ya, Za = _broadcast3(x, y, Z)
    if np.any(Za == 0.0):
        raise ParameterError("Z must be non-zero (the depth of each point, m)")
    n = xa.shape[0]
    iz = 1.0 / Za
    L = np.empty((n, 2, 6))
    L[:, 0, 0] = -iz
    L[:, 0, 1] = 0.0
    L[:, 0, 2] = xa * iz
    L[:, 0, 3] = xa * ya
    L[:, 0, 4] = -(1.0 + xa * xa)
    L[:, 0, 5] = ya
    L[:, 1, 0] = 0.0
    L[:, 1, 1] = -iz
    L[:, 1, 2] = ya * iz
    L[:, 1, 3] = 1.0 + ya * ya
    L[:, 1, 4] = -xa * ya
    L[:, 1, 5] = -xa
    return L.reshape(2 * n, 6)


# -- parameters --------------------------------------------------------------------------------


def _six(values: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
    a, b, c, d, e, f = values
    return (a, b, c, d, e, f)


@dataclass(frozen=True)
class IbvsParams:
    """Parameters of the visibility task and of the camera-arm law (module docstring).

    - ``gain_per_s`` (λ, 1/s, > 0): error decay rate of the active rows.
    - ``half_width_norm``, ``half_height_norm`` (> 0): image half-extent in normalised
      coordinates (defaults: MuJoCo ``fovy = 60°`` at 4:3, i.e. ``tan 30° · 4/3``, ``tan 30°``;
      :meth:`from_intrinsics` sets them from a camera).
    - ``margin_norm`` (m ≥ 0): distance of the margin box from the image border (0.12 ≈ 25 px
      at 320×240, fovy 60°); ``band_norm`` (β > 0): activation band inside the margin box.
    - ``centre_norm``: desired centroid ``s*`` (normalised), inside the margin box.
    - ``distance_min_m`` < ``distance_max_m`` (m, > 0): range of the geometric mean of the
      points' distances to the optical centre; ``distance_band_log`` (β_d > 0, log units,
      ``2 β_d < ln(d_max/d_min)``).
    - ``rho_min_m`` (> 0): distance floor (a point nearer than that counts as that far).
    - ``w_centroid``, ``w_margin``, ``w_distance``, ``w_roll`` (≥ 0): row weights; ``roll``:
      ``"hold"`` (``ω_z = 0``: the image stays upright for the operator and the wrist does not
      wind up) or ``"free"``.
    - ``twist_damping`` (μ_t > 0) of both least squares; ``nullspace_damping`` (μ_n > 0) of
      the projector.
    - ``max_linear_speed_m_s``, ``max_angular_speed_rad_s`` (> 0): camera speed saturation.
    - ``k_joint_limits_per_s`` (≥ 0, 1/s), ``q_th_rad`` (> 0): secondary task, seed 000 §IV.
    - ``joint_limit_damping`` (k_D ≥ 0): joint-limit damping of the ``"joint"`` solver at a
      limit (the task rows' Gram matrix has eigenvalues of order 0.1-3 here).
    - ``arm_solver``: ``"joint"`` or ``"twist"`` (module docstring).
    - ``qdot_max_rad_s`` (6,) rad/s: joint speed limits (Viper s850).

    The defaults suit ``a2_camera`` in ``romans_cell`` (320×240 or any 4:3 size).
    """

    gain_per_s: float = 1.5
    half_width_norm: float = _TAN_30 * 4.0 / 3.0
    half_height_norm: float = _TAN_30
    margin_norm: float = 0.12
    band_norm: float = 0.06
    centre_norm: tuple[float, float] = (0.0, 0.0)
    distance_min_m: float = 0.65
    distance_max_m: float = 1.4
    distance_band_log: float = 0.08
    rho_min_m: float = 0.02
    w_centroid: float = 1.0
    w_margin: float = 3.0
    w_distance: float = 1.0
    w_roll: float = 1.0
    roll: RollMode = "hold"
    twist_damping: float = 0.01
    nullspace_damping: float = 0.01
    max_linear_speed_m_s: float = 0.3
    max_angular_speed_rad_s: float = 1.0
    k_joint_limits_per_s: float = 1.0
    q_th_rad: float = math.radians(20.0)
    joint_limit_damping: float = 3.0
    arm_solver: ArmSolver = "joint"
    qdot_max_rad_s: tuple[float, float, float, float, float, float] = _six(VIPER_QDOT_MAX_RAD_S)

    _box: tuple[float, float] = field(init=False, repr=False, compare=False)
    _log_distance_inner: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        positive = (
            "gain_per_s",
            "half_width_norm",
            "half_height_norm",
            "band_norm",
            "distance_min_m",
            "distance_max_m",
            "distance_band_log",
            "rho_min_m",
            "twist_damping",
            "nullspace_damping",
            "max_linear_speed_m_s",
            "max_angular_speed_rad_s",
            "q_th_rad",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {v!r}")
        for name in (
            "margin_norm",
            "w_centroid",
            "w_margin",
            "w_distance",
            "w_roll",
            "k_joint_limits_per_s",
            "joint_limit_damping",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be finite and in [0, inf), got {v!r}")
        if self.roll not in ("free", "hold"):
            raise ParameterError(f"roll must be one of 'free', 'hold', got {self.roll!r}")
        if self.arm_solver not in ("joint", "twist"):
            raise ParameterError(f"arm_solver must be one of 'joint', 'twist', got {self.arm_solver!r}")
        bx = self.half_width_norm - self.margin_norm
        by = self.half_height_norm - self.margin_norm
        if not min(bx, by) > self.band_norm:
            raise ParameterError(
                f"margin_norm + band_norm must be < the image half-extents "
                f"({self.half_width_norm:.4g}, {self.half_height_norm:.4g}), got "
                f"{self.margin_norm!r} + {self.band_norm!r}"
            )
        cx, cy = (float(c) for c in self.centre_norm)
        if not (abs(cx) < bx - self.band_norm and abs(cy) < by - self.band_norm):
            raise ParameterError(
                f"centre_norm must lie inside the inner margin box |x| < {bx - self.band_norm:.4g}, "
                f"|y| < {by - self.band_norm:.4g}, got {self.centre_norm!r}"
            )
        if not math.log(self.distance_max_m / self.distance_min_m) > 2.0 * self.distance_band_log:
            raise ParameterError(
                f"ln(distance_max_m / distance_min_m) must exceed 2 * distance_band_log = "
                f"{2.0 * self.distance_band_log:.4g}, got [{self.distance_min_m!r}, {self.distance_max_m!r}] m"
            )
        if len(self.qdot_max_rad_s) != 6 or not all(math.isfinite(v) and v > 0.0 for v in self.qdot_max_rad_s):
            raise ParameterError(f"qdot_max_rad_s must be 6 finite values > 0 rad/s, got {self.qdot_max_rad_s!r}")
        object.__setattr__(self, "_box", (bx, by))
        object.__setattr__(
            self,
            "_log_distance_inner",
            (
                math.log(self.distance_min_m) + self.distance_band_log,
                math.log(self.distance_max_m) - self.distance_band_log,
            ),
        )

    @property
    def margin_box_norm(self) -> tuple[float, float]:
        """Half-sizes ``(b_x, b_y)`` of the margin box (normalised): image half-extent − margin."""
        return self._box

    @classmethod
    def from_intrinsics(cls, intrinsics: CameraIntrinsics, *, margin_px: float = 25.0, **kwargs: object) -> IbvsParams:
        """Parameters for a camera: image half-extents from ``intrinsics``, margin in pixels
        (``margin_norm = margin_px / f_y``); other fields from ``kwargs``."""
        hx, hy = intrinsics.half_extent_norm
        return cls(half_width_norm=hx, half_height_norm=hy, margin_norm=margin_px / intrinsics.fy_px, **kwargs)  # type: ignore[arg-type]


# -- the task ---------------------------------------------------------------------------------


class VisibilityTask(NamedTuple):
    """The weighted visibility task at one instant (module docstring), ``k = 2N + 4`` rows.

    Rows: centroid (2), margin (2N: ``x_1, y_1, …``), distance (1), roll (1).
    ``error`` (k,) the raw errors ``e``; ``rate`` (k,) the feed-forward ``∂e/∂t`` of moving
    points (0 for static ones); ``weights`` (k,) ``W``; ``L`` (k, 6) the unweighted interaction
    rows (``ė = L v_c + ∂e/∂t``); ``in_margin``: every point in front of the camera and inside
    the margin box; ``distance_log_mean``: ``ζ`` (ln m).
    """

    error: FloatArray
    rate: FloatArray
    weights: FloatArray
    L: FloatArray
    in_margin: bool
    distance_log_mean: float


def direction_interaction_matrix(points_c: npt.ArrayLike) -> FloatArray:
    """Interaction matrices (N, 3, 6) of the point directions ``u_i = p_i/‖p_i‖`` (module docstring).

    ``u̇ = L_u [v; ω]`` with ``L_u = [−(I − u uᵀ)/ρ, [u]×]``, ``ρ = ‖p‖`` m; ``points_c`` (N, 3)
    m in C, none at the optical centre.
    """
    P = _points3(points_c, "points_c")
    rho = np.sqrt(np.einsum("ij,ij->i", P, P))
    if not np.all(rho > 0.0):
        raise ParameterError("points_c must not be at the optical centre (‖p‖ = 0)")
    u = P / rho[:, None]
    n = P.shape[0]
    Lu = np.zeros((n, 3, 6))
    Lu[:, :, :3] = (u[:, :, None] * u[:, None, :] - np.eye(3)) / rho[:, None, None]
    Lu[:, 0, 4], Lu[:, 0, 5] = -u[:, 2], u[:, 1]
    Lu[:, 1, 3], Lu[:, 1, 5] = u[:, 2], -u[:, 0]
    Lu[:, 2, 3], Lu[:, 2, 4] = -u[:, 1], u[:, 0]
    return Lu


def visibility_task(
    params: IbvsParams,
    points_c: npt.ArrayLike,
    *,
    velocity_c: npt.ArrayLike | None = None,
    desired_xy: npt.ArrayLike | None = None,
) -> VisibilityTask:
    """The rows of the visibility task (module docstring) for N ≥ 1 points.

    ``points_c`` (N, 3) m the points in C (``R_wcᵀ (p_w − t_wc)``); ``velocity_c`` (N, 3) m/s
    their own velocities rotated into C (None: static); ``desired_xy`` (2,) normalised centroid
    target (None: ``params.centre_norm``). A point at the optical centre gets ``u = (0, 0, 1)``.

    A float kernel (N is a handful): about 15 µs for two points.
    """
    P = _points3(points_c, "points_c")
    n = P.shape[0]
    V = None
    if velocity_c is not None:
        V = _points3(velocity_c, "velocity_c")
        if V.shape[0] != n:
            raise ShapeError(f"velocity_c must have shape ({n}, 3), got {V.shape}")
    target = params.centre_norm if desired_xy is None else _vec(desired_xy, 2, "desired_xy").tolist()
    cx, cy = float(target[0]), float(target[1])
    bx, by = params.margin_box_norm
    beta = params.band_norm
    rho_min = params.rho_min_m
    w_margin = params.w_margin
    k = 2 * n + 4
    L: list[list[float]] = [[]] * k
    err = [0.0] * k
    rate = [0.0] * k
    w = [0.0] * k
    sum_u = [0.0, 0.0, 0.0]
    sum_L = [[0.0] * 6 for _ in range(3)]
    sum_du = [0.0, 0.0, 0.0]
    sum_Ld = [0.0, 0.0, 0.0]
    sum_log = 0.0
    sum_dlog = 0.0
    inside = True
    vel = V.tolist() if V is not None else None
    for i, (X, Y, Z) in enumerate(P.tolist()):
        norm = math.sqrt(X * X + Y * Y + Z * Z)
        if norm > 0.0:
            ux, uy, uz = X / norm, Y / norm, Z / norm
        else:
            ux, uy, uz = 0.0, 0.0, 1.0
        r = norm if norm > rho_min else rho_min
        ir = 1.0 / r
        # L_u = [−(I − u uᵀ)/ρ, [u]×]
        Lx = [(ux * ux - 1.0) * ir, ux * uy * ir, ux * uz * ir, 0.0, -uz, uy]
        Ly = [uy * ux * ir, (uy * uy - 1.0) * ir, uy * uz * ir, uz, 0.0, -ux]
        Lz = [uz * ux * ir, uz * uy * ir, (uz * uz - 1.0) * ir, -uy, ux, 0.0]
        if vel is not None:  # ∂u/∂t = (I − u uᵀ) ṗ / ρ
            vx, vy, vz = vel[i]
            uv = ux * vx + uy * vy + uz * vz
            dux, duy, duz = (vx - ux * uv) * ir, (vy - uy * uv) * ir, (vz - uz * uv) * ir
            sum_du[0] += dux
            sum_du[1] += duy
            sum_du[2] += duz
            sum_dlog += uv * ir
        sum_u[0] += ux
        sum_u[1] += uy
        sum_u[2] += uz
        for row, Lr in zip(sum_L, (Lx, Ly, Lz), strict=True):
            for j in range(6):
                row[j] += Lr[j]
        sum_Ld[0] -= ux * ir
        sum_Ld[1] -= uy * ir
        sum_Ld[2] -= uz * ir
        sum_log += math.log(r)
        # margin rows of this point: e = max(|u_a| − b' u_z, 0), h = min(e / (β u_z), 1)
        for a, (ua, b, La) in enumerate(((ux, bx, Lx), (uy, by, Ly))):
            sgn = 1.0 if ua >= 0.0 else -1.0
            b_in = b - beta
            g = sgn * ua - b_in * uz
            if g > beta * uz:  # beyond the margin box edge (or at/behind the optical centre)
                inside = False
            r_i = 2 + 2 * i + a
            L[r_i] = [sgn * La[j] - b_in * Lz[j] for j in range(6)]
            if g > 0.0:
                err[r_i] = g
                w[r_i] = w_margin * (min(g / (beta * uz), 1.0) if uz > 0.0 else 1.0)
                if vel is not None:
                    rate[r_i] = sgn * (dux, duy)[a] - b_in * duz
        if not uz > 0.0:
            inside = False
    inv_n = 1.0 / n
    # 1. centroid: ū_x − c_x ū_z, ū_y − c_y ū_z
    ubx, uby, ubz = (s * inv_n for s in sum_u)
    err[0], err[1] = ubx - cx * ubz, uby - cy * ubz
    L[0] = [(sum_L[0][j] - cx * sum_L[2][j]) * inv_n for j in range(6)]
    L[1] = [(sum_L[1][j] - cy * sum_L[2][j]) * inv_n for j in range(6)]
    w[0] = w[1] = params.w_centroid
    if vel is not None:
        rate[0] = (sum_du[0] - cx * sum_du[2]) * inv_n
        rate[1] = (sum_du[1] - cy * sum_du[2]) * inv_n
    # 3. distance: ζ = mean ln ρ in [ln d_min, ln d_max], ζ̇ = −(1/N) Σ uᵀ v / ρ
    zeta = sum_log * inv_n
    lo, hi = params._log_distance_inner
    ed = zeta - hi if zeta > hi else (zeta - lo if zeta < lo else 0.0)
    L[k - 2] = [sum_Ld[0] * inv_n, sum_Ld[1] * inv_n, sum_Ld[2] * inv_n, 0.0, 0.0, 0.0]
    err[k - 2] = ed
    w[k - 2] = params.w_distance * min(abs(ed) / params.distance_band_log, 1.0)
    if vel is not None and ed != 0.0:
        rate[k - 2] = sum_dlog * inv_n
    # 4. roll
    L[k - 1] = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    w[k - 1] = params.w_roll if params.roll == "hold" else 0.0
    return VisibilityTask(np.array(err), np.array(rate), np.array(w), np.array(L), inside, zeta)


def _solve_twist(params: IbvsParams, task: VisibilityTask) -> FloatArray:
    A = task.weights[:, None] * task.L
    b = task.weights * (params.gain_per_s * task.error + task.rate)
    H = A.T @ A
    H.flat[::7] += params.twist_damping**2
    v = -_spd_solve(H, A.T @ b)
    lin = math.sqrt(float(v[:3] @ v[:3]))
    ang = math.sqrt(float(v[3:] @ v[3:]))
    if not math.isfinite(lin + ang):
        return np.zeros(6)
    scale = 1.0
    if lin > params.max_linear_speed_m_s:
        scale = params.max_linear_speed_m_s / lin
    if ang * scale > params.max_angular_speed_rad_s:
        scale = params.max_angular_speed_rad_s / ang
    out: FloatArray = v * scale
    return out


def ibvs_camera_twist(
    params: IbvsParams,
    points_c: npt.ArrayLike,
    *,
    velocity_c: npt.ArrayLike | None = None,
    desired_xy: npt.ArrayLike | None = None,
) -> FloatArray:
    """Camera twist ``v_c = [v; ω]`` (6,) (m/s, rad/s, in C) of the visibility task.

    ``v_c = −(AᵀA + μ² I)⁻¹ Aᵀ W (λ e + ∂e/∂t)``, ``A = W L``, saturated (module docstring;
    C&H 2006 eq. 4 with a damped ``L̂⁺``). Arguments as in :func:`visibility_task`. Zero when
    every row is inactive (the points inside the inner margin box, centred, distance in range).
    """
    return _solve_twist(params, visibility_task(params, points_c, velocity_c=velocity_c, desired_xy=desired_xy))


# -- arm 2 --------------------------------------------------------------------------------------


class CameraArmCommand(NamedTuple):
    """Output of :func:`camera_arm_qdot`.

    ``qdot`` (6,) rad/s; ``twist_c`` (6,) the camera twist ``[v; ω]`` in C (m/s, rad/s);
    ``T_wc`` (4, 4) world-from-camera at ``q``; ``xy`` (N, 2), ``Z`` (N,) m the projected
    points; ``in_margin`` as in :class:`VisibilityTask`; ``joint_limit_cost`` ``H_JL`` (rad²).
    """

    qdot: FloatArray
    twist_c: FloatArray
    T_wc: FloatArray
    xy: FloatArray
    Z: FloatArray
    in_margin: bool
    joint_limit_cost: float


def camera_jacobian(
    model: pin.Model, data: pin.Data, frame_id: int, q: npt.ArrayLike, T_fc: npt.ArrayLike | pin.SE3 | None = None
) -> tuple[FloatArray, FloatArray]:
    """``(T_wc (4, 4), J_c (6, 6))``: camera pose and Jacobian with ``v_c = J_c q̇`` in C.

    ``frame_id`` is the Pinocchio frame F the camera is bolted to (arm 2's TCP frame) and
    ``T_fc`` (4, 4) the constant F-from-C transform (None: identity). ``J_c = Ad(T_fc⁻¹) J_f``
    with ``J_f`` the LOCAL Jacobian of F. Runs FK on ``data`` (``model.nq == model.nv == 6``).
    """
    qa = _vec6(q, "q")
    pin.computeJointJacobians(model, data, qa)
    pin.updateFramePlacement(model, data, frame_id)
    oMf = data.oMf[frame_id]
    J_f = pin.getFrameJacobian(model, data, frame_id, pin.ReferenceFrame.LOCAL)
    if J_f.shape != (6, 6):
        raise ShapeError(f"the camera arm must have nv = 6, got a Jacobian of shape {J_f.shape}")
    if T_fc is None:
        return oMf.homogeneous.copy(), np.array(J_f)
    fMc = T_fc if isinstance(T_fc, pin.SE3) else pin.SE3(np.asarray(T_fc, dtype=np.float64))
    return (oMf * fMc).homogeneous, fMc.inverse().action @ J_f


def camera_arm_qdot(
    params: IbvsParams,
    model: pin.Model,
    data: pin.Data,
    frame_id: int,
    q: npt.ArrayLike,
    points_w: npt.ArrayLike,
    *,
    T_fc: npt.ArrayLike | pin.SE3 | None = None,
    velocity_w: npt.ArrayLike | None = None,
    desired_xy: npt.ArrayLike | None = None,
) -> CameraArmCommand:
    """Joint velocities of the camera arm that keep ``points_w`` in view (module docstring).

    ``q`` (6,) rad of arm 2; ``points_w`` (N, 3) m in W (e.g. gripper and object centres, from
    the tracker's estimates); ``velocity_w`` (N, 3) m/s their velocities in W (None: static);
    ``T_fc``, ``frame_id`` as in :func:`camera_jacobian`; joint limits from ``model``
    (``lowerPositionLimit``/``upperPositionLimit``).

    ``q̇ = q̇₁ + P (−k_JL ∇H_JL)`` with ``q̇₁`` from ``params.arm_solver`` (module docstring),
    scaled into ``params.qdot_max_rad_s`` and the camera speed limits; ``twist_c = J_c q̇``.
    About 100 µs for two points.
    """
    T_wc, J_c = camera_jacobian(model, data, frame_id, q, T_fc)
    R_wc, t_wc = T_wc[:3, :3], T_wc[:3, 3]
    points_c = (_points3(points_w, "points_w") - t_wc) @ R_wc
    vel_c = None if velocity_w is None else _points3(velocity_w, "velocity_w") @ R_wc
    task = visibility_task(params, points_c, velocity_c=vel_c, desired_xy=desired_xy)
    qa = np.asarray(q, dtype=np.float64)
    H_jl, grad_jl = joint_limit_penalty(qa, model.lowerPositionLimit, model.upperPositionLimit, params.q_th_rad, 0.5)
    excess = np.array(grad_jl)  # ∇H_JL with k_JL = ½: the signed excess into the band
    A_q = (task.weights[:, None] * task.L) @ J_c  # (k, 6) rows of the task over q̇
    G = A_q.T @ A_q
    if params.arm_solver == "twist":
        v_c = _solve_twist(params, task)
        qdot = dls_joint_velocity(J_c, v_c)
    else:
        # min ‖A_q q̇ + b‖² + μ² q̇ᵀ W_q q̇: the W_q-weighted least-norm solution as μ → 0
        b = task.weights * (params.gain_per_s * task.error + task.rate)
        sigma_min = math.sqrt(max(float(np.linalg.eigvalsh(J_c @ J_c.T)[0]), 0.0))
        mu2 = params.twist_damping**2 + dls_damping(sigma_min, 0.05, 0.05)
        rhs = A_q.T @ b
        M = G.copy()
        M.flat[::7] += mu2
        qdot = -_spd_solve(M, rhs)
        # joint-limit damping, only on the joints that this solution moves toward their limit
        toward = excess * qdot > 0.0
        if toward.any():
            M = G.copy()
            M.flat[::7] += mu2 + params.joint_limit_damping * np.where(toward, excess / params.q_th_rad, 0.0) ** 2
            qdot = -_spd_solve(M, rhs)
    if params.k_joint_limits_per_s > 0.0 and H_jl > 0.0:
        M = G.copy()
        M.flat[::7] += params.nullspace_damping**2
        q2 = -params.k_joint_limits_per_s * excess
        qdot = qdot + q2 - _spd_solve(M, G @ q2)
    if not np.all(np.isfinite(qdot)):
        qdot = np.zeros(6)
    # one common factor into the joint speed limits and the camera speed limits
    v = J_c @ qdot
    scale = min(
        1.0,
        float(np.min(np.asarray(params.qdot_max_rad_s) / np.maximum(np.abs(qdot), 1e-300))),
        params.max_linear_speed_m_s / max(float(np.linalg.norm(v[:3])), 1e-300),
        params.max_angular_speed_rad_s / max(float(np.linalg.norm(v[3:])), 1e-300),
    )
    qdot = qdot * scale
    v_c = v * scale
    Z = points_c[:, 2].copy()
    xy = points_c[:, :2] / np.maximum(Z, params.rho_min_m)[:, None]
    return CameraArmCommand(qdot, v_c, T_wc, xy, Z, task.in_margin, H_jl)


# -- helpers -----------------------------------------------------------------------------------


def _spd_solve(M: FloatArray, b: FloatArray) -> FloatArray:
    """``M⁻¹ b`` for a symmetric positive definite ``M`` (LAPACK ``dposv``); NaN if it fails."""
    _, x, info = lapack.dposv(M, b)
    if info != 0:
        return np.full(b.shape, np.nan)
    out: FloatArray = x
    return out


def _rt(T: npt.ArrayLike | pin.SE3) -> tuple[FloatArray, FloatArray]:
    if isinstance(T, pin.SE3):
        return np.asarray(T.rotation), np.asarray(T.translation)
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise ShapeError(f"T_wc must have shape (4, 4) or be a pin.SE3, got {M.shape}")
    return M[:3, :3], M[:3, 3]


def _points3(a: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise ShapeError(f"{name} must have shape (N, 3) with N >= 1, got {np.shape(a)}")
    return arr


def _broadcast3(x: npt.ArrayLike, y: npt.ArrayLike, Z: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    try:
        xa, ya, Za = np.broadcast_arrays(
            np.atleast_1d(np.asarray(x, dtype=np.float64)),
            np.atleast_1d(np.asarray(y, dtype=np.float64)),
            np.atleast_1d(np.asarray(Z, dtype=np.float64)),
        )
    except ValueError as exc:
        raise ShapeError(
            f"x, y and Z must broadcast to one shape (N,), got {np.shape(x)}, {np.shape(y)}, {np.shape(Z)}"
        ) from exc
    if xa.ndim != 1:
        raise ShapeError(f"x, y and Z must be 1-D (N,), got shape {xa.shape}")
    return xa, ya, Za


def _vec(a: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def _vec6(a: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (6,):
        raise ShapeError(f"{name} must have shape (6,), got {arr.shape}")
    return arr
