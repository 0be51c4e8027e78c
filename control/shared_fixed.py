"""Condition SF: autonomous pointing at the object, operator in the null space (seed 001, eq. 20-25).

Seed 001, §4.3.1.2 (the shared-control scheme of Abi-Farraj et al., the paper's ref. [37]). An
autonomous controller keeps the gripper's approach axis ``z_s`` pointed at the object (2 DoF);
the operator commands the 4 remaining DoF through ``Λ`` (4,).

Notation (:mod:`control`): gripper (frame S) at ``p_s`` (3,) m, orientation ``R_s`` (3, 3)
world-from-S; object centre ``p_o`` (3,) m in W. Vectors without a frame prefix below are in S.

- eq. 20: ``ˢp_o = R_sᵀ (p_o − p_s)``, ``d = ‖ˢp_o‖`` (m), ``p = ˢp_o / d`` ∈ S².
- eq. 21-22: ``ṗ = J_p v_s`` with ``J_p = [−(1/d) P_p, [p]×]`` (3, 6), ``P_p = I − p pᵀ``.
- eq. 23: primary task ``v_s = k J_p† (p_d − p)``, ``p_d = z_s = e_z``.
- eq. 24: null-space basis ``N = [n1 … n4]`` (6, 4),
  ``n1 = [p; 0]``, ``n2 = [0; p]``, ``n3 = [−[p]× e_y; −P_p e_y/d]``, ``n4 = [[p]× e_x; P_p e_x/d]``.
- eq. 25: ``u_A = k J_p† (p_d − p) + N Λ``.

Frame of ``v_s`` (checked against finite differences in the tests). ``v_s = [v; ω]`` is the
gripper's twist *expressed in S* at the TCP (body twist: ``ṗ_s = R_s v``, ``Ṙ_s = R_s [ω]×``).
Then ``d/dt ˢp_o = −R_sᵀ ṗ_s + Ṙ_sᵀ (p_o − p_s) = −v − ω × ˢp_o`` and
``ṗ = P_p (d/dt ˢp_o)/d = −(1/d) P_p v + p × ω`` (``P_p (p × ω) = p × ω``): eq. 22 exactly, signs
included. The world-frame twist of the rest of the console is ``[R_s v; R_s ω]`` (same point).

Pseudo-inverse (eq. 23). ``J_p J_pᵀ = (1/d² + 1) P_p`` (``[p]×[p]×ᵀ = P_p``) and
``J_pᵀ P_p = J_pᵀ``, so ``J_p† = d²/(1 + d²) J_pᵀ`` in closed form. This is the *unweighted*
pseudo-inverse of the paper, which adds m/s and rad/s: at d = 0.3 m it corrects 92 % of the
pointing error by translating sideways and 8 % by rotating. :class:`SFParams` has
``length_scale_m`` ``L`` for the weighted pseudo-inverse minimising ``‖v‖²/L² + ‖ω‖²``:
``J_p†_L = diag(L² I, I) J_pᵀ / (1 + L²/d²)`` (``L = 1`` m is the paper). For every ``L``,
``ṗ = k P_p e_z``: with ``φ`` the angle between ``z_s`` and ``p``, ``φ̇ = −k sin φ``, i.e.
``tan(φ/2) = tan(φ0/2) e^{−kt}`` (≈ e^{−kt} once small); ``d`` is constant (``v ⊥ p``).
``φ = π`` (object straight behind) is an unstable equilibrium.

Null space (eq. 24) — checked: ``J_p n_i = 0`` for the four columns as printed.

- ``n1`` translates along ``p`` (approach/retreat: ``d`` changes, ``p`` does not);
- ``n2`` rotates about ``p`` (roll about the line of sight);
- ``n3`` is the rigid rotation with angular velocity ``−P_p e_y/d`` about the *object centre*
  (gripper velocity ``ω × (−d p) = −p × e_y``): the gripper orbits on the sphere of radius d,
  ``p`` and ``d`` constant; when aligned (``p = e_z``) the TCP moves along ``+x_s`` at ``λ3``
  m/s while turning about ``−y_s`` at ``λ3/d`` rad/s;
- ``n4``: angular velocity ``P_p e_x/d`` about the object centre, gripper velocity ``p × e_x``
  (``+y_s`` when aligned), turning about ``+x_s``.

``n3`` vanishes when ``p = ±e_y`` and ``n4`` when ``p = ±e_x`` (object 90° off the approach axis
sideways); the primary task keeps ``p`` near ``e_z``, far from there.

Near the object (``d < d_min``). The ``1/d`` terms blow up as ``d → 0`` (the TCP at the object
centre, i.e. grasping). Below ``d_min_m`` the Jacobian, its pseudo-inverse and ``N`` use
``d_min`` in place of ``d``, and the primary task is scaled by ``d/d_min`` (so it fades out at
the object and its effect on ``p``, which grows like ``1/d``, stays bounded by ``k``); ``n3``
and ``n4`` then orbit at most at ``λ/d_min`` rad/s and no longer keep ``p`` exactly constant.
At ``d = 0`` ``p`` is undefined; ``p = e_z`` is used (aligned, no primary task).

Master axes (:func:`master_to_lambda`; the paper's Fig. 10 shows the directions, not a
mapping). The rest of the console couples master and slave world-to-world
(:mod:`control.coupling`), so the operator's hand motion is read along the gripper's axes in W
(``x_s, y_s, z_s`` = the columns of ``R_s``), scaled like the coupling (``s_t``, ``s_r``).
``v_m = [ṗ_m; ω_m]`` is the master twist in W.

========  =====  ==============================================  ==============================================
Λ         unit   master input (world frame)                      slave motion (eq. 24)
========  =====  ==============================================  ==============================================
λ1        m/s    ``s_t z_sᵀ ṗ_m``: push/pull along the approach   ``n1``: translate along ``p`` (toward the object
                 axis                                            for λ1 > 0)
λ2        rad/s  ``s_r z_sᵀ ω_m``: twist about the approach axis  ``n2``: roll about the line of sight ``p``
λ3        m/s    ``s_t x_sᵀ ṗ_m``: move along x_s (the fingers'   ``n3``: orbit about the object, moving along
                 closing direction)                              ``+x_s`` (turning about ``−y_s``)
λ4        m/s    ``s_t y_sᵀ ṗ_m``: move along y_s                 ``n4``: orbit about the object, moving along
                                                                 ``+y_s`` (turning about ``+x_s``)
blocked          ``ω_m`` about ``x_s`` and ``y_s`` (2 DoF):      (owned by the primary task, eq. 23)
                 the device holds them with a stiff spring
========  =====  ==============================================  ==============================================

Master translation drives the orbit (not master rotation): the hand moves the way the gripper
moves, and the autonomy adds the turn that keeps pointing at the object. The two blocked master
directions are returned as an orthonormal (6, 2) basis of master twists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError
from control.params import PageWidget, tunable

__all__ = [
    "MasterMapping",
    "SFParams",
    "SFResult",
    "jacobian_p",
    "lambda_to_master",
    "line_of_sight",
    "master_to_lambda",
    "null_space_basis",
    "pinv_jacobian_p",
    "sf_twist",
]

FloatArray = npt.NDArray[np.float64]
_E_X = np.array([1.0, 0.0, 0.0])
_E_Y = np.array([0.0, 1.0, 0.0])
_E_Z = np.array([0.0, 0.0, 1.0])
#: Below this distance (m) the object centre is taken to be at the TCP (p undefined, p := e_z).
_D_ZERO_M = 1e-12


@dataclass(frozen=True)
class SFParams:
    """Parameters of condition SF (seed 001, eq. 23-25) and of its master mapping.

    - ``k_per_s`` (1/s, ≥ 0): gain k of the primary task (eq. 23); the pointing error decays
      like ``e^{−kt}`` (default 2 /s: time constant 0.5 s).
    - ``d_min_m`` (m, > 0): distance below which the ``1/d`` terms are capped and the primary
      task fades out (module docstring).
    - ``length_scale_m`` (m, > 0): ``L`` of the weighted pseudo-inverse; 1 m is the paper's
      plain ``J_p†``; smaller values make the primary task rotate rather than translate.
    - ``scale_translation``, ``scale_rotation`` (> 0): ``s_t``, ``s_r`` from master to ``Λ``
      (use :class:`control.coupling.CouplingParams`' values: 2 and 1 by default).

    ``k_per_s`` is live-tunable as ``k_sf_per_s`` (mode ``fixed``; :func:`control.params.tunable`).
    """

    k_per_s: float = tunable(
        2.0,
        name="k_sf_per_s",
        lo=0.0,
        hi=20.0,
        unit="1/s",
        doc="gain k of the SF primary task (eq. 23)",
        page=PageWidget("k SF gain (1/s)", lo=0.0, hi=10.0, step=0.1),
    )
    d_min_m: float = 0.03
    length_scale_m: float = 1.0
    scale_translation: float = 2.0
    scale_rotation: float = 1.0

    def __post_init__(self) -> None:
        k = self.k_per_s
        if not (_is_real(k) and math.isfinite(k) and k >= 0.0):
            raise ParameterError(f"k_per_s must be finite and in [0, inf), got {k!r}")
        for name in ("d_min_m", "length_scale_m", "scale_translation", "scale_rotation"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {value!r}")


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, (bool, np.bool_))


class SFResult(NamedTuple):
    """Result of :func:`sf_twist`.

    - ``twist`` (6,): ``[ṗ_s; ω_s]`` (m/s, rad/s) in W at the TCP: the slave command.
    - ``twist_s`` (6,): ``u_A`` of eq. 25, ``[v; ω]`` in S.
    - ``primary_s`` (6,): the eq. 23 part ``k J_p† (p_d − p)`` in S (faded below ``d_min``).
    - ``p`` (3,): line of sight in S (eq. 20); ``d`` (m): ``‖ˢp_o‖``.
    - ``alignment_rad``: angle between ``z_s`` and ``p`` (0 when pointing at the object).
    - ``d_eff`` (m): ``max(d, d_min)``, the distance used in ``J_p``, ``J_p†`` and ``N``
      (``jacobian_p(p, d_eff)``, ``null_space_basis(p, d_eff)`` rebuild them).
    - ``clamped``: ``d < d_min`` (the 1/d terms are capped; module docstring).
    """

    twist: FloatArray
    twist_s: FloatArray
    primary_s: FloatArray
    p: FloatArray
    d: float
    alignment_rad: float
    d_eff: float
    clamped: bool


class MasterMapping(NamedTuple):
    """Result of :func:`master_to_lambda`.

    - ``lam`` (4,): ``Λ = A v_m`` (m/s, rad/s, m/s, m/s), the operator's commands of eq. 25.
    - ``A`` (4, 6): the linear map from the master twist (W) to ``Λ`` (module docstring table).
    - ``blocked`` (6, 2): orthonormal master twists (W) that drive nothing, ``A @ blocked = 0``:
      ``[0; x_s]`` and ``[0; y_s]`` (rotations about the gripper's x and y axes); the device
      should hold them with a stiff spring.
    """

    lam: FloatArray
    A: FloatArray
    blocked: FloatArray


def _arr(name: str, a: npt.ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ParameterError(f"{name} must be finite (no NaN or Inf)")
    return arr


def _floats(name: str, a: npt.ArrayLike, shape: tuple[int, ...]) -> list[float]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    values: list[float] = arr.ravel().tolist()
    if not all(map(math.isfinite, values)):
        raise ParameterError(f"{name} must be finite (no NaN or Inf)")
    return values


def _skew(p: FloatArray) -> FloatArray:
    x, y, z = p.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _unit_and_distance(name: str, p: npt.ArrayLike, d: float) -> tuple[FloatArray, float]:
    pa = _arr(name, p, (3,))
    n = math.sqrt(float(pa @ pa))
    if abs(n - 1.0) > 1e-6:
        raise ParameterError(f"{name} must be a unit vector, got norm {n!r}")
    dd = float(d)
    if not (math.isfinite(dd) and dd > 0.0):
        raise ParameterError(f"d must be finite and in (0, inf) m, got {d!r}")
    return pa / n, dd


def line_of_sight(p_s: npt.ArrayLike, R_s: npt.ArrayLike, p_o: npt.ArrayLike) -> tuple[FloatArray, float]:
    """``(p, d)``: the unit direction ``p`` (3,) in S toward the object and ``d`` (m) (seed 001, eq. 20).

    ``p = ˢp_o/‖ˢp_o‖`` with ``ˢp_o = R_sᵀ (p_o − p_s)``; ``p_s``, ``p_o`` (3,) m and ``R_s``
    (3, 3) world-from-S. When the object centre is at the TCP (``d < 1e-12`` m) ``p = e_z``.
    """
    ps = _arr("p_s", p_s, (3,))
    Rs = _arr("R_s", R_s, (3, 3))
    po = _arr("p_o", p_o, (3,))
    spo = Rs.T @ (po - ps)
    d = math.sqrt(float(spo @ spo))
    if d < _D_ZERO_M:
        return _E_Z.copy(), d
    return spo / d, d


def jacobian_p(p: npt.ArrayLike, d: float) -> FloatArray:
    """``J_p = [−(1/d) P_p, [p]×]`` (3, 6) with ``ṗ = J_p v_s``, ``v_s`` in S (seed 001, eq. 21-22).

    ``p`` (3,) unit, in S; ``d`` (m, > 0). Rows: ``ṗ`` (1/s); columns: ``[v (m/s); ω (rad/s)]``.
    """
    pa, dd = _unit_and_distance("p", p, d)
    return _jacobian(pa, dd)


def _jacobian(p: FloatArray, d: float) -> FloatArray:
    P_p = np.eye(3) - np.outer(p, p)
    return np.hstack((-P_p / d, _skew(p)))


def pinv_jacobian_p(p: npt.ArrayLike, d: float, length_scale_m: float = 1.0) -> FloatArray:
    """``J_p†`` (6, 3): ``diag(L² I, I) J_pᵀ / (1 + L²/d²)`` (seed 001, eq. 23; module docstring).

    ``L = length_scale_m``: 1 m (default) is the Moore-Penrose pseudo-inverse of the paper; other
    values minimise ``‖v‖²/L² + ‖ω‖²``. ``J_p J_p† = P_p`` for every ``L``.
    """
    pa, dd = _unit_and_distance("p", p, d)
    L = float(length_scale_m)
    if not (math.isfinite(L) and L > 0.0):
        raise ParameterError(f"length_scale_m must be finite and in (0, inf), got {length_scale_m!r}")
    return _pinv(_jacobian(pa, dd), dd, L)


def _pinv(J: FloatArray, d: float, L: float) -> FloatArray:
    out = J.T / (1.0 + (L * L) / (d * d))
    out[:3] *= L * L
    return out


def null_space_basis(p: npt.ArrayLike, d: float) -> FloatArray:
    """``N = [n1 n2 n3 n4]`` (6, 4) in S with ``J_p N = 0`` (seed 001, eq. 24).

    ``n1 = [p; 0]`` (m/s per λ1), ``n2 = [0; p]`` (rad/s per λ2), ``n3 = [−[p]× e_y; −P_p e_y/d]``
    and ``n4 = [[p]× e_x; P_p e_x/d]`` (m/s of the TCP per λ3, λ4 when aligned): see the module
    docstring for the motions. ``p`` (3,) unit in S, ``d`` (m, > 0).
    """
    pa, dd = _unit_and_distance("p", p, d)
    return _null_space(pa, dd)


def _null_space(p: FloatArray, d: float) -> FloatArray:
    P_p = np.eye(3) - np.outer(p, p)
    N = np.zeros((6, 4))
    N[:3, 0] = p
    N[3:, 1] = p
    N[:3, 2] = -np.cross(p, _E_Y)
    N[3:, 2] = -P_p[:, 1] / d  # P_p e_y
    N[:3, 3] = np.cross(p, _E_X)
    N[3:, 3] = P_p[:, 0] / d  # P_p e_x
    return N


def sf_twist(
    params: SFParams,
    p_s: npt.ArrayLike,
    R_s: npt.ArrayLike,
    p_o: npt.ArrayLike,
    lam: npt.ArrayLike,
) -> SFResult:
    """Slave twist of condition SF in W, ``[R_s v; R_s ω]`` of ``u_A`` (seed 001, eq. 20-25).

    ``p_s`` (3,) m, ``R_s`` (3, 3) world-from-S: the gripper pose; ``p_o`` (3,) m: the object
    centre in W; ``lam`` (4,): ``Λ`` (m/s, rad/s, m/s, m/s; :func:`master_to_lambda`).
    ``u_A = k J_p† (e_z − p) + N Λ`` in S (eq. 25), with ``d`` replaced by ``d_e = max(d, d_min)``
    in ``J_p†`` and ``N`` and the primary task scaled by ``min(1, d/d_min)``. In closed form
    (``J_p† (e_z − p) = diag(L² I, I) J_pᵀ e_z / (1 + L²/d_e²)``, :func:`pinv_jacobian_p`):

        v = −k L² d_e/(d_e² + L²) P_p e_z + λ1 p − λ3 p × e_y + λ4 p × e_x
        ω =  k d_e²/(d_e² + L²) e_z × p   + λ2 p − λ3 P_p e_y/d_e + λ4 P_p e_x/d_e

    Python-float kernel (it runs every 1 ms tick); equal to the matrices of
    :func:`jacobian_p`, :func:`pinv_jacobian_p` and :func:`null_space_basis` (tested).
    """
    sx, sy, sz = _floats("p_s", p_s, (3,))
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _floats("R_s", R_s, (3, 3))
    ox, oy, oz = _floats("p_o", p_o, (3,))
    l1, l2, l3, l4 = _floats("lam", lam, (4,))
    wx, wy, wz = ox - sx, oy - sy, oz - sz
    # ˢp_o = R_sᵀ (p_o − p_s)
    qx = r00 * wx + r10 * wy + r20 * wz
    qy = r01 * wx + r11 * wy + r21 * wz
    qz = r02 * wx + r12 * wy + r22 * wz
    d = math.sqrt(qx * qx + qy * qy + qz * qz)
    if d < _D_ZERO_M:
        px, py, pz = 0.0, 0.0, 1.0
    else:
        px, py, pz = qx / d, qy / d, qz / d
    d_min = params.d_min_m
    clamped = d < d_min
    de = d_min if clamped else d
    k = params.k_per_s * (d / d_min if clamped else 1.0)
    L2 = params.length_scale_m * params.length_scale_m
    den = de * de + L2
    a_lin = -k * L2 * de / den  # times P_p e_z = e_z − p_z p
    a_ang = k * de * de / den  # times e_z × p = (−p_y, p_x, 0)
    prim = (-a_lin * pz * px, -a_lin * pz * py, a_lin * (1.0 - pz * pz), -a_ang * py, a_ang * px, 0.0)
    inv_de = 1.0 / de
    b3, b4 = l3 * inv_de, l4 * inv_de
    # N Λ: −p × e_y = (p_z, 0, −p_x), p × e_x = (0, p_z, −p_y), P_p e_y = e_y − p_y p, P_p e_x = e_x − p_x p.
    vx = prim[0] + l1 * px + l3 * pz
    vy = prim[1] + l1 * py + l4 * pz
    vz = prim[2] + l1 * pz - l3 * px - l4 * py
    u = b3 * py - b4 * px  # −b3 (−p_y) … the p-components of −b3 P_p e_y + b4 P_p e_x
    gx = prim[3] + l2 * px + b4 + u * px
    gy = prim[4] + l2 * py - b3 + u * py
    gz = prim[5] + l2 * pz + u * pz
    twist_s = np.array([vx, vy, vz, gx, gy, gz])
    twist = np.array(
        [
            r00 * vx + r01 * vy + r02 * vz,
            r10 * vx + r11 * vy + r12 * vz,
            r20 * vx + r21 * vy + r22 * vz,
            r00 * gx + r01 * gy + r02 * gz,
            r10 * gx + r11 * gy + r12 * gz,
            r20 * gx + r21 * gy + r22 * gz,
        ]
    )
    alignment = math.atan2(math.hypot(px, py), pz)
    return SFResult(twist, twist_s, np.array(prim), np.array([px, py, pz]), d, alignment, de, clamped)


def _axes_map(params: SFParams, R_s: FloatArray) -> FloatArray:
    st, sr = params.scale_translation, params.scale_rotation
    A = np.zeros((4, 6))
    A[0, :3] = st * R_s[:, 2]
    A[1, 3:] = sr * R_s[:, 2]
    A[2, :3] = st * R_s[:, 0]
    A[3, :3] = st * R_s[:, 1]
    return A


def master_to_lambda(params: SFParams, R_s: npt.ArrayLike, v_m: npt.ArrayLike) -> MasterMapping:
    """``Λ`` (4,) from the master twist ``v_m`` (6,) ``[ṗ_m; ω_m]`` in W (module docstring table).

    ``λ1 = s_t z_sᵀ ṗ_m``, ``λ2 = s_r z_sᵀ ω_m``, ``λ3 = s_t x_sᵀ ṗ_m``, ``λ4 = s_t y_sᵀ ṗ_m`` with
    ``x_s, y_s, z_s`` the columns of ``R_s`` (3, 3). Also returns ``A`` (4, 6) and the blocked
    master directions ``blocked`` (6, 2) = ``[0; x_s]``, ``[0; y_s]``.
    """
    Rs = _arr("R_s", R_s, (3, 3))
    vm = _arr("v_m", v_m, (6,))
    A = _axes_map(params, Rs)
    blocked = np.zeros((6, 2))
    blocked[3:, 0] = Rs[:, 0]
    blocked[3:, 1] = Rs[:, 1]
    return MasterMapping(A @ vm, A, blocked)


def lambda_to_master(params: SFParams, R_s: npt.ArrayLike, lam: npt.ArrayLike) -> FloatArray:
    """The master twist (6,) in W, with no blocked component, that :func:`master_to_lambda` maps to ``lam``.

    ``A† Λ = [(λ3 x_s + λ4 y_s + λ1 z_s)/s_t; λ2 z_s/s_r]`` (the rows of ``A`` are orthogonal);
    e.g. to show the operator where a commanded ``Λ`` would put the hand.
    """
    Rs = _arr("R_s", R_s, (3, 3))
    la = _arr("lam", lam, (4,))
    l1, l2, l3, l4 = la.tolist()
    st, sr = params.scale_translation, params.scale_rotation
    return np.concatenate(((Rs[:, 0] * l3 + Rs[:, 1] * l4 + Rs[:, 2] * l1) / st, Rs[:, 2] * (l2 / sr)))
