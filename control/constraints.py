"""Haptic cues that keep the operator away from joint limits and singularities (seed 001, eq. 4-10).

Seed 001, §3.2.2. The kinematic constraints of the slave are a cost ``H(q)``:

- eq. 4, joint limits, per joint i, active within ``q_th`` of a limit:
  ``h_i = k_JL tan²(π/2 (1 − (q_max,i − q_i)/q_th))`` near the upper limit,
  ``h_i = k_JL tan²(π/2 (1 − (q_i − q_min,i)/q_th))`` near the lower limit, 0 otherwise;
- eq. 5, singularity, with ``x = det(J)²``:
  ``h_s = k_s tan²(π/2 (1 − x/δ))`` for ``0 < x < δ``, 0 otherwise;
- eq. 6, ``H = Σ_i h_i + h_s``; eq. 7-8, ``Ḣ = ∂H/∂q J† v_s`` so ``−(∂H/∂q J†)ᵀ`` is the
  slave twist of steepest descent;
- eq. 9, force cue ``τ_c = −ν_c R_s (∂H/∂q J†)ᵀ``; eq. 10, vibration ``τ_v = ν_v ‖τ_c‖``.

Finite everywhere (the tick must never see Inf or NaN). Writing both terms as
``h = k cot²(π u / 2)`` of a normalised distance ``u ∈ (0, 1)`` to the constraint
(``u = d/q_th`` for a joint at distance ``d`` from its limit; ``u = det(J)²/δ``), the paper's
cost grows to infinity as ``u → 0``. Here, below a distance ``u_c`` chosen so that the cost at
the constraint itself equals ``h_max``, the cost continues along its tangent (linear in the
joint distance, and linear in ``|det J|``), so that

- ``h ≤ h_max`` always, ``h`` is C¹ everywhere inside, and equal to eq. 4/5 for ``u ≥ u_c``;
- the gradient keeps a finite magnitude pointing *away* from the constraint right up to it;
  a joint at or beyond its limit gets ``h = h_max`` and the same outward gradient;
- at ``det J = 0`` exactly (excluded by eq. 5's ``0 < x``) ``h_s = h_max`` and the one-sided
  derivative toward ``det J > 0`` is returned (either side is away from the singularity).

A tangent in ``|det J|`` rather than in ``x = det²`` matters: ``∂x/∂q = 2 det ∂det/∂q``
vanishes at the singularity, so a cost smooth in ``x`` would give no cue exactly where the
operator needs one.

Jacobian conventions: ``J`` is Pinocchio's ``LOCAL_WORLD_ALIGNED`` Jacobian of the gripper
frame, ``v_s = [ṗ_s; ω_s] = J q̇`` in W. The paper's eq. 9 rotates a result computed with the
body Jacobian ``J_b = blockdiag(R_s, R_s)ᵀ J``: since ``J_b† = J† blockdiag(R_s, R_s)``,
``blockdiag(R_s, R_s) (∂H/∂q J_b†)ᵀ = (∂H/∂q J†)ᵀ``, i.e. eq. 9's ``R_s`` (read as the
block-diagonal world rotation) is already built into the world-aligned ``J``.
``J†`` is the damped pseudo-inverse ``Jᵀ (J Jᵀ + μ² I)⁻¹`` (``μ = jpinv_damping``), finite
at a singularity (its gain is at most ``1/(2μ)``).

Default gains for the Adept Viper s850 (joint limits from ``shared/notes/references.md`` §1):

- ``q_th_rad = 20°``, ``k_JL = 1``, ``h_max = 100``: the tangent continuation starts 2.2°
  from a limit (and at ``|det J| = 0.0060`` m³, i.e. |q5| ≈ 4.8° around the rest pose).
- ``det J`` (m³: three rows in m/rad, three dimensionless) is −0.0710 m³ at the rest pose
  (0, −90, 180, 0, 90, 0)° and scales with ``sin q5`` (wrist singularity at q5 = 0);
  ``delta_m6 = 2.5e-4`` m⁶ puts the band at ``|q5| < 12.9°`` around the rest pose (wider where
  the elbow is less folded: ``det = −0.0425 sin q5`` m³ at q3 = 150°).
- ``nu_c = 0.05``, ``jpinv_damping = 0.05``: see :class:`ConstraintParams`.
- ``nu_v = 0.05`` /N: full vibration for a cue of 20 N (the saturated cue is 30 N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, get_args

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg import blas, lapack
from scipy.optimize import brentq

from control.arm_kinematics import det_and_gradient
from control.dls import VIPER_Q_MAX_RAD, VIPER_Q_MIN_RAD
from control.errors import ParameterError, ShapeError
from control.lazy import kernels
from control.params import PageWidget, tunable

__all__ = [
    "ArmChain",
    "ConstraintEval",
    "ConstraintParams",
    "arm_chain",
    "constraint_cost",
    "constraint_cue",
    "det_jacobian_and_gradient",
    "joint_limit_cost",
    "singularity_cost",
    "vibration_levels",
]

FloatArray = npt.NDArray[np.float64]
VibrationMode = Literal["uniform", "directional"]
_VIBRATION_MODES: tuple[VibrationMode, ...] = get_args(VibrationMode)

_HALF_PI = 0.5 * math.pi
_EYE6 = np.eye(6)
_EYE6.setflags(write=False)


def _solve_tangent_start(k: float, h_max: float, weight: float) -> float:
    """``t_c ∈ (0, π/2)`` with ``k (cot² t + weight · t cot t csc² t) = h_max``.

    The left side decreases from +∞ to 0 on (0, π/2), so the root is unique. ``weight = 2`` for
    a cost linear in ``u`` (joint limits), 4 for a cost linear in ``√u`` (``|det J|``).
    """

    def f(t: float) -> float:
        s, c = math.sin(t), math.cos(t)
        return k * (c * c / (s * s) + weight * t * c / (s * s * s)) - h_max

    return float(brentq(f, 1e-9, _HALF_PI, xtol=1e-15, rtol=1e-15, maxiter=200))


@dataclass(frozen=True)
class ConstraintParams:
    """Parameters of the constraint cost and cues (seed 001, eq. 4-10).

    - ``k_JL`` (> 0) and ``q_th_rad`` (rad, > 0, less than half of every joint range): eq. 4.
    - ``k_s`` (> 0) and ``delta_m6`` (m⁶, > 0, the threshold δ on ``det(J)²``): eq. 5.
    - ``h_max`` (> 0): the cost of each term at its constraint (module docstring: never Inf).
    - ``nu_c`` (N per unit of ``(∂H/∂q J†)ᵀ``, > 0): eq. 9 gain. With the defaults, around the
      rest pose the force cue is 0.6 N at |q5| = 12°, 2.6 N at 10°, 8.5 N at 8° and saturated
      (30 N, 3 N·m) below about 6.5°; approaching J1's limit it is 1.8 N at 10° from the limit,
      8.7 N at 6°, 30 N at 4°.
    - ``jpinv_damping`` (μ, > 0): damping of ``J† = Jᵀ (J Jᵀ + μ² I)⁻¹``.
    - ``max_force_N``, ``max_torque_Nm`` (> 0): saturation of ``τ_c`` (Virtuose 6D: 30 N, 3 N·m).
    - ``nu_v`` (1/N, > 0): eq. 10 gain, ``τ_v = clip(ν_v ‖τ_c‖, 0, 1)``.
    - ``q_min_rad``, ``q_max_rad`` (6,) rad: joint limits (Viper s850 software limits).
    - ``vibration_mode``: ``"uniform"`` (the paper: four motors alike) or ``"directional"``.

    ``nu_c``, ``nu_v`` and ``vibration_mode`` are live-tunable (every mode but ``integral``):
    their :func:`control.params.tunable` defaults declare the wire names and ranges.
    """

    k_JL: float = 1.0
    q_th_rad: float = math.radians(20.0)
    k_s: float = 1.0
    delta_m6: float = 2.5e-4
    h_max: float = 100.0
    nu_c: float = tunable(
        0.05,
        name="nu_c",
        lo=1e-6,
        hi=1.0,
        unit="N per unit of (∂H/∂q J†)ᵀ",
        doc="constraint cue gain ν_c (eq. 9)",
        page=PageWidget("ν_c constraint gain", lo=0.001, hi=0.5, step=0.001),
    )
    jpinv_damping: float = 0.05
    max_force_N: float = 30.0
    max_torque_Nm: float = 3.0
    nu_v: float = tunable(
        0.05,
        name="nu_v",
        lo=1e-6,
        hi=10.0,
        unit="1/N",
        doc="vibration gain ν_v (eq. 10)",
        page=PageWidget("ν_v vibration gain (1/N)", lo=0.001, hi=1.0, step=0.001),
    )
    q_min_rad: tuple[float, float, float, float, float, float] = VIPER_Q_MIN_RAD
    q_max_rad: tuple[float, float, float, float, float, float] = VIPER_Q_MAX_RAD
    vibration_mode: VibrationMode = tunable(
        "uniform", name="vibration_mode", doc="bracelet motor pattern", page=PageWidget("Vibration")
    )

    # Derived tangent-continuation constants (see the module docstring); not init, not compared.
    _jl_u_c: float = field(init=False, repr=False, compare=False)
    _jl_h_c: float = field(init=False, repr=False, compare=False)
    _jl_slope_c: float = field(init=False, repr=False, compare=False)
    _s_d_c: float = field(init=False, repr=False, compare=False)
    _s_h_c: float = field(init=False, repr=False, compare=False)
    _s_slope_c: float = field(init=False, repr=False, compare=False)
    # The joint limits as Python floats (they may be given as numpy scalars): the tick's float math.
    _q_min_f: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _q_max_f: tuple[float, ...] = field(init=False, repr=False, compare=False)
    # A q_i strictly inside (_jl_free_lo_i, _jl_free_hi_i) is out of both bands (with a 1e-9
    # relative margin: near the band edge the exact test u ≥ 1 decides).
    _jl_free_lo: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _jl_free_hi: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in (
            "k_JL",
            "q_th_rad",
            "k_s",
            "delta_m6",
            "h_max",
            "nu_c",
            "jpinv_damping",
            "max_force_N",
            "max_torque_Nm",
            "nu_v",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {value!r}")
        if self.vibration_mode not in _VIBRATION_MODES:
            raise ParameterError(
                f"vibration_mode must be one of {', '.join(map(repr, _VIBRATION_MODES))}, got {self.vibration_mode!r}"
            )
        for name in ("q_min_rad", "q_max_rad"):
            value = getattr(self, name)
            if len(value) != 6 or not all(math.isfinite(float(x)) for x in value):
                raise ParameterError(f"{name} must be 6 finite floats (rad), got {value!r}")
        for i, (lo, hi) in enumerate(zip(self.q_min_rad, self.q_max_rad, strict=True)):
            if not hi - lo > 2.0 * self.q_th_rad:
                raise ParameterError(
                    f"q_max_rad[{i}] - q_min_rad[{i}] must exceed 2 * q_th_rad = "
                    f"{2.0 * self.q_th_rad:.6g} rad, got {hi - lo:.6g} rad"
                )
        object.__setattr__(self, "_q_min_f", tuple(float(x) for x in self.q_min_rad))
        object.__setattr__(self, "_q_max_f", tuple(float(x) for x in self.q_max_rad))
        band = self.q_th_rad * (1.0 + 1e-9)
        object.__setattr__(self, "_jl_free_lo", tuple(lo + band for lo in self._q_min_f))
        object.__setattr__(self, "_jl_free_hi", tuple(hi - band for hi in self._q_max_f))
        # Joint limits: h(u) = k cot²(πu/2), tangent below u_c, h(0) = h_max.
        t = _solve_tangent_start(self.k_JL, self.h_max, 2.0)
        cot, csc2 = math.cos(t) / math.sin(t), 1.0 / math.sin(t) ** 2
        object.__setattr__(self, "_jl_u_c", t / _HALF_PI)
        object.__setattr__(self, "_jl_h_c", self.k_JL * cot * cot)
        object.__setattr__(self, "_jl_slope_c", -self.k_JL * math.pi * cot * csc2)  # dh/du
        # Singularity: h(|d|) = k cot²(π d² / (2δ)), tangent in |d| below d_c, h(0) = h_max.
        t = _solve_tangent_start(self.k_s, self.h_max, 4.0)
        cot, csc2 = math.cos(t) / math.sin(t), 1.0 / math.sin(t) ** 2
        d_c = math.sqrt(t * self.delta_m6 / _HALF_PI)
        object.__setattr__(self, "_s_d_c", d_c)
        object.__setattr__(self, "_s_h_c", self.k_s * cot * cot)
        object.__setattr__(self, "_s_slope_c", -2.0 * self.k_s * math.pi * d_c * cot * csc2 / self.delta_m6)  # dh/d|d|


class ConstraintEval(NamedTuple):
    """Result of :func:`constraint_cost` at one configuration (seed 001, eq. 6).

    ``H``: total cost; ``H_terms``: ``{"joint_limits": Σ_i h_i, "singularity": h_s}``;
    ``dH_dq`` (6,) 1/rad: ``∂H/∂q`` over the arm joints; ``J`` (6, 6): world-aligned Jacobian
    of the gripper frame over the arm joints (``v_s = J q̇``); ``det_J`` (m³): ``det J``.
    """

    H: float
    H_terms: dict[str, float]
    dH_dq: FloatArray
    J: FloatArray
    det_J: float


@dataclass(frozen=True)
class ArmChain:
    """Configuration and velocity indices (6 each) of the revolute joints supporting a frame."""

    frame_id: int
    idx_q: tuple[int, ...]
    idx_v: tuple[int, ...]


def arm_chain(model: pin.Model, frame_id: int) -> ArmChain:
    """The 6 one-DoF joints that move ``frame_id``, root first (e.g. skipping gripper fingers).

    Compute once and pass as ``chain=`` to :func:`constraint_cost` when ``model.nv != 6``.
    """
    joint_id = model.frames[frame_id].parentJoint
    idx_q: list[int] = []
    idx_v: list[int] = []
    for j in list(model.supports[joint_id])[1:]:
        jm = model.joints[j]
        if jm.nq != 1 or jm.nv != 1:
            raise ParameterError(f"joint {model.names[j]!r} supporting the frame is not 1-DoF")
        idx_q.append(jm.idx_q)
        idx_v.append(jm.idx_v)
    if len(idx_v) != 6:
        raise ParameterError(f"the frame must be moved by exactly 6 joints, got {len(idx_v)}")
    return ArmChain(frame_id=frame_id, idx_q=tuple(idx_q), idx_v=tuple(idx_v))


def joint_limit_cost(params: ConstraintParams, q: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Joint-limit costs ``h`` (6,) and their derivatives ``dh_i/dq_i`` (6,) 1/rad (seed 001, eq. 4).

    ``q`` (6,) rad. Zero (and zero slope) farther than ``q_th_rad`` from both limits; eq. 4
    inside the band down to the tangent start ``u_c``; then linear up to ``h_max`` at the limit;
    ``h_max`` at and beyond the limit with the outward slope kept (module docstring).
    """
    qa = np.asarray(q, dtype=np.float64)
    if qa.shape != (6,):
        raise ShapeError(f"q must have shape (6,), got {qa.shape}")
    h, g = _joint_limits(params, qa.tolist())
    return np.array(h), np.array(g)


def _joint_limits(params: ConstraintParams, q: list[float]) -> tuple[list[float], list[float]]:
    """Float kernel of :func:`joint_limit_cost`: ``h`` and ``dh_i/dq_i`` of 6 joint angles."""
    q_th, k = params.q_th_rad, params.k_JL
    u_c, h_c, slope_c = params._jl_u_c, params._jl_h_c, params._jl_slope_c
    inv_q_th = 1.0 / q_th
    h = [0.0] * 6
    g = [0.0] * 6
    free_lo, free_hi = params._jl_free_lo, params._jl_free_hi
    q_lo, q_hi = params._q_min_f, params._q_max_f
    for i in range(6):
        qi = q[i]
        if free_lo[i] < qi < free_hi[i]:
            continue  # far from both limits
        d_hi, d_lo = q_hi[i] - qi, qi - q_lo[i]
        if d_hi < d_lo:
            u, du_dq = d_hi / q_th, -inv_q_th
        else:
            u, du_dq = d_lo / q_th, inv_q_th
        if u >= 1.0 or u != u:  # outside the band (or NaN q: no cue rather than NaN)
            continue
        if u > u_c:
            t = _HALF_PI * u
            s, c = math.sin(t), math.cos(t)
            cot = c / s
            h[i] = k * cot * cot
            g[i] = -k * math.pi * cot / (s * s) * du_dq
        elif u > 0.0:
            h[i] = h_c + slope_c * (u - u_c)
            g[i] = slope_c * du_dq
        else:
            h[i] = params.h_max
            g[i] = slope_c * du_dq
    return h, g


def singularity_cost(params: ConstraintParams, det_J: float) -> tuple[float, float]:
    """Singularity cost ``h_s`` and ``dh_s/d det J`` (1/m³) of ``det_J`` (m³) (seed 001, eq. 5).

    ``x = det_J²``: zero for ``x ≥ δ``; eq. 5 for ``d_c < |det_J|``; tangent in ``|det_J|`` below
    ``d_c`` reaching ``h_max`` at ``det_J = 0``, where the one-sided derivative toward
    ``det_J > 0`` is returned. A non-finite ``det_J`` gives ``(h_max, 0)``.
    """
    d = float(det_J)
    if not math.isfinite(d):
        return params.h_max, 0.0
    a = abs(d)
    sign = -1.0 if d < 0.0 else 1.0
    x = a * a
    if x >= params.delta_m6:
        return 0.0, 0.0
    if a > params._s_d_c:
        t = _HALF_PI * x / params.delta_m6
        s, c = math.sin(t), math.cos(t)
        cot = c / s
        h = params.k_s * cot * cot
        dh_da = -2.0 * params.k_s * math.pi * a * cot / (s * s * params.delta_m6)
        return h, sign * dh_da
    return params._s_h_c + params._s_slope_c * (a - params._s_d_c), sign * params._s_slope_c


def _jacobians(
    model: pin.Model,
    data: pin.Data,
    q: FloatArray,
    frame_id: int,
    chain: ArmChain | None,
    *,
    kinematics_ready: bool = False,
    J: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """World-aligned ``J`` and world ``J_w`` (6, 6) over the arm joints; ``J`` is reused if given."""
    if not kinematics_ready:
        pin.computeJointJacobians(model, data, q)
    J_w = pin.getFrameJacobian(model, data, frame_id, pin.ReferenceFrame.WORLD)
    if chain is not None:
        idx = list(chain.idx_v)
        J_w = J_w[:, idx]
    elif J_w.shape != (6, 6):
        raise ShapeError(f"model.nv is {J_w.shape[1]}, not 6: pass chain=arm_chain(model, frame_id)")
    if J is None:
        J = pin.getFrameJacobian(model, data, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        if chain is not None:
            J = J[:, idx]
    return J, J_w


def _check_q(model: pin.Model, q: npt.ArrayLike) -> FloatArray:
    qa = np.asarray(q, dtype=np.float64)
    if qa.shape != (model.nq,):
        raise ShapeError(f"q must have shape ({model.nq},) (model.nq), got {qa.shape}")
    return qa


def det_jacobian_and_gradient(
    model: pin.Model,
    data: pin.Data,
    q: npt.ArrayLike,
    frame_id: int,
    *,
    chain: ArmChain | None = None,
) -> tuple[float, FloatArray]:
    """``det J`` (m³) of the gripper Jacobian and ``∂det J/∂q`` (6,) m³/rad (seed 001, eq. 5).

    ``q`` (model.nq,) rad; ``data`` is scratch (its kinematics are updated to ``q``).

    ``det J`` equals the determinant of the world Jacobian ``J_w`` of the frame, and
    :func:`control.arm_kinematics.det_and_gradient` gives it with its exact gradient (joint-screw
    brackets and Jacobi's formula, exact at ``det J = 0`` too; derivation there).
    """
    qa = _check_q(model, q)
    _, J_w = _jacobians(model, data, qa, frame_id, chain)
    det, grad = det_and_gradient(J_w)
    return det, np.array(grad)


def constraint_cost(
    params: ConstraintParams,
    model: pin.Model,
    data: pin.Data,
    q: npt.ArrayLike,
    frame_id: int,
    *,
    chain: ArmChain | None = None,
    kinematics_ready: bool = False,
    J: npt.ArrayLike | None = None,
) -> ConstraintEval:
    """Total constraint cost ``H = Σ_i h_i + h_s`` and ``∂H/∂q`` at ``q`` (seed 001, eq. 4-6).

    ``q`` (model.nq,) rad; ``frame_id`` the gripper frame; ``chain`` the arm joints
    (required when ``model.nv != 6``, see :func:`arm_chain`). ``data`` is scratch.

    A caller whose ``data`` is already up to date may skip the kinematics:
    ``kinematics_ready=True`` when ``pin.computeJointJacobians(model, data, q)`` has been run at
    this ``q``; ``J`` (6, 6) the world-aligned gripper Jacobian over the arm joints at ``q`` (as
    :attr:`ConstraintEval.J` would be; returned there as given).
    """
    qa = _check_q(model, q)
    J_given = None
    if J is not None:
        J_given = np.asarray(J, dtype=np.float64)
        if J_given.shape != (6, 6):
            raise ShapeError(f"J must have shape (6, 6) (the arm joints), got {J_given.shape}")
    J_lwa, J_w = _jacobians(model, data, qa, frame_id, chain, kinematics_ready=kinematics_ready, J=J_given)
    q_arm = qa if chain is None else qa[list(chain.idx_q)]
    h_jl, g_jl = _joint_limits(params, q_arm.tolist())
    det_J, ddet = det_and_gradient(J_w)
    h_s, dh_ddet = singularity_cost(params, det_J)
    H_jl = float(sum(h_jl))
    # ∂H/∂q = Σ_i ∂h_i/∂q + (dh_s/d det J) ∂det J/∂q (eq. 6), unrolled over the 6 joints
    g0, g1, g2, g3, g4, g5 = g_jl
    d0, d1, d2, d3, d4, d5 = ddet
    s = dh_ddet
    return ConstraintEval(
        H=H_jl + h_s,
        H_terms={"joint_limits": H_jl, "singularity": h_s},
        dH_dq=np.array([g0 + s * d0, g1 + s * d1, g2 + s * d2, g3 + s * d3, g4 + s * d4, g5 + s * d5]),
        J=J_lwa,
        det_J=det_J,
    )


def constraint_cue(params: ConstraintParams, dH_dq: npt.ArrayLike, J: npt.ArrayLike) -> FloatArray:
    """Force cue ``τ_c`` (6,) ``[f; m]`` (N, N·m) in W (seed 001, eq. 9).

    ``τ_c = −ν_c (∂H/∂q J†)ᵀ = −ν_c (J Jᵀ + μ² I)⁻¹ J ∂H/∂qᵀ`` with ``dH_dq`` (6,) and the
    world-aligned ``J`` (6, 6) (eq. 9's ``R_s`` is built in, see the module docstring), then the
    force and torque parts are saturated at ``max_force_N`` / ``max_torque_Nm`` keeping their
    directions. Moving the slave along ``τ_c`` lowers ``H`` (also after saturation: the two
    parts are only shrunk). Any non-finite input gives the zero wrench. Computed by the compiled
    kernel :func:`control.kernels.cue_wrench`; :func:`_cue_reference` (BLAS ``dsyrk``, LAPACK
    ``dposv``) is the reference it is tested against.
    """
    g = np.asarray(dH_dq, dtype=np.float64)
    Ja = np.asarray(J, dtype=np.float64)
    if g.shape != (6,) or Ja.shape != (6, 6):
        raise ShapeError(f"dH_dq must be (6,) and J (6, 6), got {g.shape} and {Ja.shape}")
    k = kernels()  # numba: loaded on first use (control.lazy)
    out: FloatArray = k.cue_wrench(Ja, g, params.jpinv_damping, params.nu_c, params.max_force_N, params.max_torque_Nm)
    return out


def _cue_reference(params: ConstraintParams, g: FloatArray, Ja: FloatArray) -> FloatArray:
    """:func:`constraint_cue` by SciPy BLAS/LAPACK: the reference of ``kernels.cue_wrench``."""
    # J Jᵀ + μ² I by BLAS dsyrk (of Jᵀ, transposed: no copy of a C-ordered J): its upper
    # triangle, the only part dposv reads
    A = blas.dsyrk(1.0, Ja.T, beta=params.jpinv_damping * params.jpinv_damping, c=_EYE6, trans=1)
    _, x, info = lapack.dposv(A, np.dot(Ja, g))
    xs = x.tolist()
    if info != 0 or not math.isfinite(sum(xs)):
        return np.zeros(6)
    nu = -params.nu_c
    x0, x1, x2, x3, x4, x5 = xs
    fx, fy, fz, mx, my, mz = nu * x0, nu * x1, nu * x2, nu * x3, nu * x4, nu * x5
    nf = math.sqrt(fx * fx + fy * fy + fz * fz)
    nm = math.sqrt(mx * mx + my * my + mz * mz)
    sf = params.max_force_N / nf if nf > params.max_force_N else 1.0
    sm = params.max_torque_Nm / nm if nm > params.max_torque_Nm else 1.0
    return np.array([sf * fx, sf * fy, sf * fz, sm * mx, sm * my, sm * mz])


def vibration_levels(params: ConstraintParams, tau_c: npt.ArrayLike, R_hand: npt.ArrayLike | None = None) -> FloatArray:
    """Commands (4,) in [0, 1] of the four armband motors (seed 001, eq. 10).

    ``τ_v = clip(ν_v ‖τ_c‖, 0, 1)`` with ``tau_c`` (6,) ``[f; m]`` (the paper's norm mixes N and
    N·m). ``"uniform"`` (the paper): all four motors at ``τ_v``.
    ``"directional"``: the motors sit at 0°, 90°, 180°, 270° around the forearm, which is the
    hand frame's z axis; motor i points along ``e_i = +x_H, +y_H, −x_H, −y_H``. With ``ĉ`` the
    unit direction of the cue force in the hand frame (``R_handᵀ f``, (3, 3) world-from-hand,
    identity if None) projected on the x_H-y_H plane, ``level_i = τ_v max(0, ĉ·e_i) / max_j
    max(0, ĉ·e_j)`` (the strongest motor carries ``τ_v``). A cue with no force component across
    the forearm falls back to uniform.
    """
    t = np.asarray(tau_c, dtype=np.float64)
    if t.shape != (6,):
        raise ShapeError(f"tau_c must have shape (6,), got {t.shape}")
    fx, fy, fz, mx, my, mz = t.tolist()
    norm = math.sqrt(fx * fx + fy * fy + fz * fz + mx * mx + my * my + mz * mz)
    level = min(max(params.nu_v * norm, 0.0), 1.0) if math.isfinite(norm) else 0.0
    if params.vibration_mode == "uniform" or level == 0.0:
        return np.array((level, level, level, level))
    if R_hand is not None:
        Rh = np.asarray(R_hand, dtype=np.float64)
        if Rh.shape != (3, 3):
            raise ShapeError(f"R_hand must have shape (3, 3), got {Rh.shape}")
        fx, fy, fz = (Rh.T @ np.array([fx, fy, fz])).tolist()
    n_xy = math.hypot(fx, fy)
    if not n_xy > 1e-9 * max(norm, 1e-300):
        return np.full(4, level)
    cx, cy = fx / n_xy, fy / n_xy
    raw = (max(0.0, cx), max(0.0, cy), max(0.0, -cx), max(0.0, -cy))
    top = max(raw)
    return np.array([level * r / top for r in raw])
