"""Virtual 6-DoF haptic master: a gravity-compensated rigid handle pulled by the operator's hand.

Seed 001, eq. 1 (§3.2.1): the master is a gravity pre-compensated mechanical system

    M(x_m) v̇_m + C(x_m, v_m) v_m = τ + τ_h,

with ``v_m = [ṗ_m; ω_m]`` (6,) in W, ``τ`` (6,) the feedback wrench (eq. 2 / eq. 19:
``τ = τ_c + τ_g + B v_m``, computed by the active mode) and ``τ_h`` (6,) the operator's wrench.
Here the handle is a free rigid body:

- ``M = blockdiag(m I₃, R_m I_b R_mᵀ)`` with a diagonal body inertia ``I_b`` (kg·m²);
- ``C v = [0; ω × (I_w ω)]`` (gyroscopic term, world-frame inertia ``I_w = R_m I_b R_mᵀ``);
- the device adds its own viscous friction ``−D v`` (``D = blockdiag(d_t I₃, d_r I₃)``) and a
  workspace wall: a stiff one-sided spring-damper on each axis of a box of half-extents
  ``workspace_half_extents_m`` around ``workspace_center_m`` and on the rotation angle from the
  rest orientation beyond ``max_tilt_rad``; the wall only pushes inward, never pulls. A fast
  impact can compress the spring wall by a few cm, so a hard end stop ``wall_hard_stop_m``
  (``wall_hard_stop_rad``) beyond the wall clamps the pose and removes the outward velocity
  (an inelastic mechanical stop): the handle never leaves the box grown by the stop margin;
- the feedback ``τ`` is saturated at the device limits (Virtuose 6D: 30 N, 3 N·m) before it
  acts, and a non-finite ``τ`` or ``τ_h`` is replaced by zero (NaN never enters the state).

The operator is not a force source but a *hand pose* (the browser gizmo): the handle is pulled
toward the hand by a spring-damper (:func:`hand_wrench`), so at equilibrium under a feedback
force ``f`` the handle sits ``f / K_hand`` off the hand — that offset is how a cue is *seen*.

Integration (:func:`step`): semi-implicit (symplectic) Euler, velocities first, then
``p ← p + dt ṗ`` and ``R ← exp_so3(dt ω) R`` (left increment: ω is world-frame). It is stable
while ``dt ≤ params.max_stable_dt_s`` (checked), which is 2.45 ms for the defaults.

Default values (chosen for dt = 1 ms and a handle that feels light but settles):

- ``mass_kg = 0.5``, ``inertia_kgm2 = (0.005, 0.005, 0.005)``: a light desktop-device
  handle (isotropic, so no gyroscopic term by default); hand spring natural frequencies √(300/0.5) ≈ 24 rad/s (3.9 Hz)
  and √(10/0.005) ≈ 45 rad/s (7.1 Hz), far below the 1 kHz tick.
- ``hand_stiffness_N_per_m = 300``: a saturated 30 N cue pulls the handle 10 cm off the hand;
  ``hand_rot_stiffness_Nm_per_rad = 10``: a saturated 3 N·m cue turns it 0.3 rad (17°).
- damping: hand 15 N·s/m + device 2 N·s/m gives ζ ≈ 0.69 (translation); hand 0.3 + device
  0.02 N·m·s/rad gives ζ ≈ 0.72 (rotation).
- wall: 10 kN/m, 50 N·s/m (ζ ≈ 0.35) and 100 N·m/rad, 0.7 N·m·s/rad (ζ ≈ 0.5); the worst
  outward push (hand cap 60 N + feedback 30 N, 6 + 3 N·m) penetrates 9 mm and 0.09 rad.
- hand wrench cap 60 N / 6 N·m: the operator can always overpower the 30 N / 3 N·m device.
- hard end stops 1 cm / 0.1 rad beyond the spring walls (a head-on impact at full hand force
  would otherwise compress the 10 kN/m wall by ~3 cm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError
from control.lazy import kernels
from control.rotations import (
    Mat3Flat,
    exp_flat,
    log_flat,
    mul_abt_flat,
    mul_flat,
    quat_to_matrix,
    to_flat,
    trace_abt_flat,
)

__all__ = [
    "PACKED_FIELDS",
    "MasterParams",
    "MasterState",
    "hand_wrench",
    "saturate_wrench",
    "step",
    "wall_wrench",
]

FloatArray = npt.NDArray[np.float64]

#: The layout of ``MasterParams._packed`` (float64, one entry per name), which the compiled
#: kernels of the master (:func:`control.kernels.master_step`, :func:`control.kernels.master_hand_wrench`)
#: read by index: the fields, the tuples by component, ``R_rest`` row-major and the two cosines.
PACKED_FIELDS: tuple[str, ...] = (
    "mass_kg",
    *(f"inertia_{a}" for a in "xyz"),
    "damping_Ns_per_m",
    "rot_damping_Nms_per_rad",
    "max_force_N",
    "max_torque_Nm",
    *(f"center_{a}" for a in "xyz"),
    *(f"half_{a}" for a in "xyz"),
    *(f"R_rest_{i}{j}" for i in range(3) for j in range(3)),
    "max_tilt_rad",
    "cos_tilt_x2_plus_1",
    "cos_stop_x2_plus_1",
    "wall_stiffness_N_per_m",
    "wall_damping_Ns_per_m",
    "wall_rot_stiffness_Nm_per_rad",
    "wall_rot_damping_Nms_per_rad",
    "hand_stiffness_N_per_m",
    "hand_damping_Ns_per_m",
    "hand_rot_stiffness_Nm_per_rad",
    "hand_rot_damping_Nms_per_rad",
    "hand_max_force_N",
    "hand_max_torque_Nm",
    "wall_hard_stop_m",
    "wall_hard_stop_rad",
)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ParameterError(f"{name} must be finite and > 0, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ParameterError(f"{name} must be finite and >= 0, got {value!r}")


def _triple(name: str, value: tuple[float, ...]) -> None:
    if len(value) != 3 or not all(math.isfinite(float(x)) for x in value):
        raise ParameterError(f"{name} must be 3 finite floats, got {value!r}")


@dataclass(frozen=True)
class MasterParams:
    """Parameters of the virtual haptic master (seed 001, eq. 1). Units are in the field names.

    Tuples are (x, y, z) in W (``workspace_*``) or in the handle frame M (``inertia_kgm2``,
    principal moments). ``rest_orientation_wxyz`` is ``R_m`` at rest (world-from-handle).
    ``max_tilt_rad`` bounds the geodesic angle ``‖log_so3(R_m R_restᵀ)‖`` (any axis).
    ``wall_hard_stop_m`` / ``wall_hard_stop_rad``: end stops that far beyond the spring walls.

    ``max_stable_dt_s`` (derived) is ``0.5 / max(√(K_t/m), C_t/m, √(K_r/I_min), C_r/I_min)`` with
    ``K``, ``C`` the sums of hand, wall and device stiffnesses and dampings: the explicit
    spring and damping terms of the semi-implicit Euler step then stay well inside their
    stability limits (``ω dt < 2``, ``c dt/m < 2``).
    """

    mass_kg: float = 0.5
    inertia_kgm2: tuple[float, float, float] = (0.005, 0.005, 0.005)
    damping_Ns_per_m: float = 2.0
    rot_damping_Nms_per_rad: float = 0.02
    max_force_N: float = 30.0
    max_torque_Nm: float = 3.0
    workspace_center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    workspace_half_extents_m: tuple[float, float, float] = (0.2, 0.2, 0.2)
    rest_orientation_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    max_tilt_rad: float = math.radians(60.0)
    wall_stiffness_N_per_m: float = 10_000.0
    wall_damping_Ns_per_m: float = 50.0
    wall_rot_stiffness_Nm_per_rad: float = 100.0
    wall_rot_damping_Nms_per_rad: float = 0.7
    hand_stiffness_N_per_m: float = 300.0
    hand_damping_Ns_per_m: float = 15.0
    hand_rot_stiffness_Nm_per_rad: float = 10.0
    hand_rot_damping_Nms_per_rad: float = 0.3
    hand_max_force_N: float = 60.0
    hand_max_torque_Nm: float = 6.0
    wall_hard_stop_m: float = 0.01
    wall_hard_stop_rad: float = 0.1

    # Derived (not init, not compared): cached arrays and the stability bound on dt.
    max_stable_dt_s: float = field(init=False, compare=False)
    _center: FloatArray = field(init=False, repr=False, compare=False)
    _half: FloatArray = field(init=False, repr=False, compare=False)
    _inertia: FloatArray = field(init=False, repr=False, compare=False)
    _R_rest: FloatArray = field(init=False, repr=False, compare=False)
    # The same as Python floats, for the float kernels of the tick.
    _center_f: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _half_f: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _inertia_f: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _R_rest_f: Mat3Flat = field(init=False, repr=False, compare=False)
    _cos_stop_x2_plus_1: float = field(init=False, repr=False, compare=False)
    _cos_tilt_x2_plus_1: float = field(init=False, repr=False, compare=False)
    # Everything the compiled kernels read, in the order of PACKED_FIELDS.
    _packed: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in (
            "mass_kg",
            "max_force_N",
            "max_torque_Nm",
            "hand_max_force_N",
            "hand_max_torque_Nm",
        ):
            _positive(name, getattr(self, name))
        for name in (
            "damping_Ns_per_m",
            "rot_damping_Nms_per_rad",
            "wall_stiffness_N_per_m",
            "wall_damping_Ns_per_m",
            "wall_rot_stiffness_Nm_per_rad",
            "wall_rot_damping_Nms_per_rad",
            "hand_stiffness_N_per_m",
            "hand_damping_Ns_per_m",
            "hand_rot_stiffness_Nm_per_rad",
            "hand_rot_damping_Nms_per_rad",
            "wall_hard_stop_m",
            "wall_hard_stop_rad",
        ):
            _non_negative(name, getattr(self, name))
        _triple("inertia_kgm2", self.inertia_kgm2)
        if min(self.inertia_kgm2) <= 0.0:
            raise ParameterError(f"inertia_kgm2 must be 3 values > 0, got {self.inertia_kgm2!r}")
        _triple("workspace_center_m", self.workspace_center_m)
        _triple("workspace_half_extents_m", self.workspace_half_extents_m)
        if min(self.workspace_half_extents_m) <= 0.0:
            raise ParameterError(
                f"workspace_half_extents_m must be 3 values > 0, got {self.workspace_half_extents_m!r}"
            )
        if not (0.0 < self.max_tilt_rad and self.max_tilt_rad + self.wall_hard_stop_rad < math.pi):
            raise ParameterError(
                f"max_tilt_rad must be > 0 and max_tilt_rad + wall_hard_stop_rad < π, got "
                f"{self.max_tilt_rad!r} + {self.wall_hard_stop_rad!r}"
            )
        q = self.rest_orientation_wxyz
        if len(q) != 4 or not all(math.isfinite(float(x)) for x in q) or sum(x * x for x in q) == 0:
            raise ParameterError(f"rest_orientation_wxyz must be 4 finite floats, not all 0, got {q!r}")

        m, i_min = self.mass_kg, min(self.inertia_kgm2)
        k_t = self.hand_stiffness_N_per_m + self.wall_stiffness_N_per_m
        c_t = self.hand_damping_Ns_per_m + self.damping_Ns_per_m + self.wall_damping_Ns_per_m
        k_r = self.hand_rot_stiffness_Nm_per_rad + self.wall_rot_stiffness_Nm_per_rad
        c_r = self.hand_rot_damping_Nms_per_rad + self.rot_damping_Nms_per_rad + self.wall_rot_damping_Nms_per_rad
        rate = max(math.sqrt(k_t / m), c_t / m, math.sqrt(k_r / i_min), c_r / i_min, 1e-9)
        object.__setattr__(self, "max_stable_dt_s", 0.5 / rate)
        object.__setattr__(self, "_cos_tilt_x2_plus_1", 1.0 + 2.0 * math.cos(self.max_tilt_rad))
        # tr(R R_restᵀ) = 1 + 2 cos θ: the hard tilt stop is crossed when it drops below this.
        object.__setattr__(
            self, "_cos_stop_x2_plus_1", 1.0 + 2.0 * math.cos(self.max_tilt_rad + self.wall_hard_stop_rad)
        )
        for name, value in (
            ("_center", np.array(self.workspace_center_m, dtype=np.float64)),
            ("_half", np.array(self.workspace_half_extents_m, dtype=np.float64)),
            ("_inertia", np.array(self.inertia_kgm2, dtype=np.float64)),
            ("_R_rest", quat_to_matrix(np.array(q, dtype=np.float64))),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
            object.__setattr__(self, name + "_f", tuple(value.ravel().tolist()))
        derived = {
            "cos_tilt_x2_plus_1": self._cos_tilt_x2_plus_1,
            "cos_stop_x2_plus_1": self._cos_stop_x2_plus_1,
            **{f"inertia_{a}": v for a, v in zip("xyz", self._inertia_f, strict=True)},
            **{f"center_{a}": v for a, v in zip("xyz", self._center_f, strict=True)},
            **{f"half_{a}": v for a, v in zip("xyz", self._half_f, strict=True)},
            **{f"R_rest_{k // 3}{k % 3}": v for k, v in enumerate(self._R_rest_f)},
        }
        packed = np.array([derived[n] if n in derived else float(getattr(self, n)) for n in PACKED_FIELDS])
        object.__setattr__(self, "_packed", packed)


@dataclass(frozen=True, eq=False)
class MasterState:
    """State of the master handle M (frozen; :func:`step` returns a new one, never mutates arrays).

    ``p`` (3,) m: handle position in W; ``R`` (3, 3): world-from-handle rotation;
    ``v`` (6,) ``[ṗ; ω]`` m/s and rad/s, both in W.
    """

    p: FloatArray
    R: FloatArray
    v: FloatArray

    def __post_init__(self) -> None:
        for name, shape in (("p", (3,)), ("R", (3, 3)), ("v", (6,))):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ShapeError(f"MasterState.{name} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)

    @classmethod
    def _of_arrays(cls, p: FloatArray, R: FloatArray, v: FloatArray) -> MasterState:
        """A state of fresh float64 arrays of the right shapes (built by :func:`step`): no re-check."""
        state = object.__new__(cls)
        vars(state).update(p=p, R=R, v=v)  # what the frozen __init__ does, minus __post_init__
        return state

    @classmethod
    def at_rest(cls, params: MasterParams) -> MasterState:
        """The handle at the workspace centre, in its rest orientation, still."""
        return cls(p=params._center.copy(), R=params._R_rest.copy(), v=np.zeros(6))


def _saturate(
    t: list[float] | tuple[float, ...], max_force: float, max_torque: float
) -> tuple[float, float, float, float, float, float]:
    """Float kernel of :func:`saturate_wrench` on 6 floats ``[f; m]``: capped, or zeros if non-finite."""
    fx, fy, fz, mx, my, mz = t
    nf = math.sqrt(fx * fx + fy * fy + fz * fz)
    nm = math.sqrt(mx * mx + my * my + mz * mz)
    if not (math.isfinite(nf) and math.isfinite(nm)):
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    sf = max_force / nf if nf > max_force else 1.0
    sm = max_torque / nm if nm > max_torque else 1.0
    return (sf * fx, sf * fy, sf * fz, sm * mx, sm * my, sm * mz)


def _wrench6(tau: npt.ArrayLike, name: str) -> list[float]:
    t = np.asarray(tau, dtype=np.float64)
    if t.shape != (6,):
        raise ShapeError(f"{name} must have shape (6,), got {t.shape}")
    out: list[float] = t.tolist()
    return out


def saturate_wrench(tau: npt.ArrayLike, max_force: float, max_torque: float) -> FloatArray:
    """Wrench (6,) with ``‖f‖ ≤ max_force`` (N) and ``‖m‖ ≤ max_torque`` (N·m).

    ``tau`` (6,) ``[f; m]``; each part is scaled down independently, keeping its direction.
    A ``tau`` containing NaN or ±Inf gives the zero wrench (a broken cue must not push the hand).
    """
    return np.array(_saturate(_wrench6(tau, "tau"), max_force, max_torque))


def hand_wrench(
    params: MasterParams,
    state: MasterState,
    p_hand: npt.ArrayLike,
    R_hand: npt.ArrayLike,
    v_hand: npt.ArrayLike | None = None,
) -> FloatArray:
    """Operator wrench ``τ_h`` (6,) ``[f; m]`` in W: a spring-damper from the handle to the hand.

    ``f = K_h (p_hand − p_m) + D_h (ṗ_hand − ṗ_m)``,
    ``m = K_r log_so3(R_hand R_mᵀ) + D_r (ω_hand − ω_m)``, then capped at
    ``hand_max_force_N`` / ``hand_max_torque_Nm``. ``p_hand`` (3,) m and ``R_hand`` (3, 3)
    world-from-hand give the gizmo pose; ``v_hand`` (6,) its twist in W (default: still).
    A non-finite hand pose gives the zero wrench. Computed by the compiled kernel
    :func:`control.kernels.master_hand_wrench` (a still hand; with ``v_hand`` by the reference,
    :func:`_hand_wrench_reference`, which the kernel is tested against).
    """
    hp = np.asarray(p_hand, dtype=np.float64)
    hR = np.asarray(R_hand, dtype=np.float64)
    if hp.shape != (3,) or hR.shape != (3, 3):
        raise ShapeError(f"p_hand must be (3,) and R_hand (3, 3), got {hp.shape} and {hR.shape}")
    if v_hand is not None:
        return _hand_wrench_reference(params, state, hp, hR, v_hand)
    k = kernels()  # numba: loaded on first use (control.lazy)
    out: FloatArray = k.master_hand_wrench(params._packed, state.p, state.R, state.v, hp, hR)
    return out


def _hand_wrench_reference(
    params: MasterParams, state: MasterState, hp: FloatArray, hR: FloatArray, v_hand: npt.ArrayLike | None = None
) -> FloatArray:
    """:func:`hand_wrench` in scalar Python: the reference of ``kernels.master_hand_wrench``."""
    hx, hy, hz = hp.tolist()
    Rh = to_flat(hR)
    if not math.isfinite(hx + hy + hz + sum(Rh)):
        return np.zeros(6)
    vx, vy, vz, wx, wy, wz = state.v.tolist()
    if v_hand is not None:
        a, b, c, d, e, f = _wrench6(v_hand, "v_hand")
        vx, vy, vz, wx, wy, wz = vx - a, vy - b, vz - c, wx - d, wy - e, wz - f
    px, py, pz = state.p.tolist()
    ex, ey, ez = hx - px, hy - py, hz - pz
    rx, ry, rz = log_flat(mul_abt_flat(Rh, to_flat(state.R)))
    k, c_t = params.hand_stiffness_N_per_m, params.hand_damping_Ns_per_m
    kr, c_r = params.hand_rot_stiffness_Nm_per_rad, params.hand_rot_damping_Nms_per_rad
    out = _saturate(
        (
            k * ex - c_t * vx,
            k * ey - c_t * vy,
            k * ez - c_t * vz,
            kr * rx - c_r * wx,
            kr * ry - c_r * wy,
            kr * rz - c_r * wz,
        ),
        params.hand_max_force_N,
        params.hand_max_torque_Nm,
    )
    return np.array(out)


def wall_wrench(params: MasterParams, state: MasterState) -> FloatArray:
    """Workspace-wall wrench (6,) ``[f; m]`` in W on the handle; zero inside the workspace.

    Translation, per world axis i with ``e = p_m − c``: beyond ``|e_i| > h_i`` the wall pushes
    inward with ``k_w (|e_i| − h_i) + c_w ṗ_i sign(e_i)``, clipped at 0 (a wall never pulls).
    Rotation, with ``θu = log_so3(R_m R_restᵀ)``: beyond ``θ > max_tilt_rad`` the torque is
    ``−u max(0, k_wr (θ − θ_max) + c_wr uᵀω)`` (``uᵀω = θ̇``).
    """
    return np.array(_wall(params, state.p.tolist(), to_flat(state.R), state.v.tolist()))


def _wall(params: MasterParams, p: list[float], R: Mat3Flat, v: list[float]) -> list[float]:
    """Float kernel of :func:`wall_wrench` on ``p`` (3), ``R`` (row-major 9) and ``v`` (6) floats."""
    out = [0.0] * 6
    c, h = params._center_f, params._half_f
    if not (abs(p[0] - c[0]) <= h[0] and abs(p[1] - c[1]) <= h[1] and abs(p[2] - c[2]) <= h[2]):
        k, cw = params.wall_stiffness_N_per_m, params.wall_damping_Ns_per_m
        for i in range(3):  # (not inside the box, or NaN)
            e = p[i] - c[i]
            pen = abs(e) - h[i]
            if pen > 0.0:
                s = 1.0 if e > 0.0 else -1.0
                out[i] = -s * max(0.0, k * pen + cw * s * v[i])
    if trace_abt_flat(R, params._R_rest_f) >= params._cos_tilt_x2_plus_1:
        return out  # tr(R_m R_restᵀ) = 1 + 2 cos θ: inside the tilt cone, skip the log
    x, y, z = log_flat(mul_abt_flat(R, params._R_rest_f))
    theta = math.sqrt(x * x + y * y + z * z)
    if theta > params.max_tilt_rad:
        ux, uy, uz = x / theta, y / theta, z / theta
        rate = ux * v[3] + uy * v[4] + uz * v[5]
        mag = max(
            0.0,
            params.wall_rot_stiffness_Nm_per_rad * (theta - params.max_tilt_rad)
            + params.wall_rot_damping_Nms_per_rad * rate,
        )
        out[3], out[4], out[5] = -mag * ux, -mag * uy, -mag * uz
    return out


def step(
    params: MasterParams,
    state: MasterState,
    tau: npt.ArrayLike,
    tau_h: npt.ArrayLike,
    dt: float,
) -> MasterState:
    """Advance the master by ``dt`` (s) under feedback ``tau`` and hand wrench ``tau_h`` (seed 001, eq. 1).

    ``tau``, ``tau_h`` (6,) ``[f; m]`` in W (N, N·m). Semi-implicit Euler of
    ``M v̇ + C v = sat(τ) + τ_h − D v + τ_wall``: the angular part is solved in the handle frame,
    ``I_b ω̇_b = m_b − ω_b × (I_b ω_b)`` with ``ω_b = R_mᵀ ω``, ``m_b = R_mᵀ m`` (the gyroscopic
    part of the step is rescaled to keep the kinetic energy, as it does in continuous time);
    then ``p ← p + dt ṗ`` and ``R ← exp_so3(dt ω) R``, clamped at the hard end stops. ``sat`` caps ``τ`` at
    ``max_force_N`` / ``max_torque_Nm``; a non-finite ``tau`` or ``tau_h`` counts as zero.
    Raises :class:`ParameterError` unless ``0 < dt ≤ params.max_stable_dt_s``. Computed by the
    compiled kernel :func:`control.kernels.master_step`; :func:`_step_reference` (the same
    operations in scalar Python) is the reference it is tested against.
    """
    if not (0.0 < dt <= params.max_stable_dt_s):
        raise ParameterError(f"dt must be in (0, {params.max_stable_dt_s:.6g}] s for these params, got {dt!r}")
    t = np.asarray(tau, dtype=np.float64)
    th = np.asarray(tau_h, dtype=np.float64)
    if t.shape != (6,) or th.shape != (6,):
        raise ShapeError(f"tau and tau_h must have shape (6,), got {t.shape} and {th.shape}")
    k = kernels()  # numba: loaded on first use (control.lazy)
    p, R, v, ok = k.master_step(params._packed, state.p, state.R, state.v, t, th, float(dt))
    if not ok:
        return _recover(params, state)
    return MasterState._of_arrays(p, R, v)


def _step_reference(
    params: MasterParams,
    state: MasterState,
    tau: npt.ArrayLike,
    tau_h: npt.ArrayLike,
    dt: float,
) -> MasterState:
    """:func:`step` in scalar Python (``dt`` unchecked): the reference of ``kernels.master_step``."""
    th = _wrench6(tau_h, "tau_h")
    fx, fy, fz, mx, my, mz = _saturate(_wrench6(tau, "tau"), params.max_force_N, params.max_torque_Nm)
    if math.isfinite(sum(th)):
        fx, fy, fz, mx, my, mz = fx + th[0], fy + th[1], fz + th[2], mx + th[3], my + th[4], mz + th[5]
    p_l = state.p.tolist()
    v_l = state.v.tolist()
    R = to_flat(state.R)
    tw = _wall(params, p_l, R, v_l)
    fx, fy, fz, mx, my, mz = fx + tw[0], fy + tw[1], fz + tw[2], mx + tw[3], my + tw[4], mz + tw[5]
    vx, vy, vz, wx, wy, wz = v_l
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    ix, iy, iz = params._inertia_f
    d_t, d_r = params.damping_Ns_per_m, params.rot_damping_Nms_per_rad
    h = dt / params.mass_kg
    vx += h * (fx - d_t * vx)
    vy += h * (fy - d_t * vy)
    vz += h * (fz - d_t * vz)
    mx -= d_r * wx
    my -= d_r * wy
    mz -= d_r * wz
    # Body frame: ω_b = Rᵀω, m_b = Rᵀm, I_b ω̇_b = m_b − ω_b × (I_b ω_b).
    bx = r00 * wx + r10 * wy + r20 * wz
    by = r01 * wx + r11 * wy + r21 * wz
    bz = r02 * wx + r12 * wy + r22 * wz
    nx = r00 * mx + r10 * my + r20 * mz
    ny = r01 * mx + r11 * my + r21 * mz
    nz = r02 * mx + r12 * my + r22 * mz
    # Gyroscopic step, then restore the kinetic energy it must not change (ω × Iω does no work;
    # an explicit Euler step of it alone would add O(dt²) energy every tick).
    lx, ly, lz = ix * bx, iy * by, iz * bz
    ke = lx * bx + ly * by + lz * bz
    gx = bx - dt * (by * lz - bz * ly) / ix
    gy = by - dt * (bz * lx - bx * lz) / iy
    gz = bz - dt * (bx * ly - by * lx) / iz
    ke_g = ix * gx * gx + iy * gy * gy + iz * gz * gz
    if ke_g > 0.0:
        r = math.sqrt(ke / ke_g)
        gx, gy, gz = r * gx, r * gy, r * gz
    bx = gx + dt * nx / ix
    by = gy + dt * ny / iy
    bz = gz + dt * nz / iz
    wx = r00 * bx + r01 * by + r02 * bz
    wy = r10 * bx + r11 * by + r12 * bz
    wz = r20 * bx + r21 * by + r22 * bz
    px, py, pz = p_l
    px, py, pz = px + dt * vx, py + dt * vy, pz + dt * vz
    if not math.isfinite(vx + vy + vz + wx + wy + wz + px + py + pz):
        return _recover(params, state)
    # Hard stops (mechanical end stops) beyond the spring walls: clamp, kill outward velocity.
    c, hs = params._center_f, params._half_f
    p_l = [px, py, pz]
    v_l = [vx, vy, vz]
    for i in range(3):
        lim = hs[i] + params.wall_hard_stop_m
        e = p_l[i] - c[i]
        if e > lim:
            p_l[i] = c[i] + lim
            v_l[i] = min(v_l[i], 0.0)
        elif e < -lim:
            p_l[i] = c[i] - lim
            v_l[i] = max(v_l[i], 0.0)
    R_new = mul_flat(exp_flat(dt * wx, dt * wy, dt * wz), R)
    if trace_abt_flat(R_new, params._R_rest_f) < params._cos_stop_x2_plus_1:
        x, y, z = log_flat(mul_abt_flat(R_new, params._R_rest_f))
        theta = math.sqrt(x * x + y * y + z * z)
        ux, uy, uz = x / theta, y / theta, z / theta
        lim = params.max_tilt_rad + params.wall_hard_stop_rad
        R_new = mul_flat(exp_flat(lim * ux, lim * uy, lim * uz), params._R_rest_f)
        out = ux * wx + uy * wy + uz * wz
        if out > 0.0:
            wx, wy, wz = wx - out * ux, wy - out * uy, wz - out * uz
    return MasterState._of_arrays(
        np.array(p_l), np.array(R_new).reshape(3, 3), np.array([v_l[0], v_l[1], v_l[2], wx, wy, wz])
    )


def _recover(params: MasterParams, state: MasterState) -> MasterState:
    """Only reachable from a corrupted state: keep what is finite, stop the handle."""
    p = state.p.copy() if np.isfinite(state.p).all() else params._center.copy()
    R = state.R.copy() if np.isfinite(state.R).all() else params._R_rest.copy()
    return MasterState(p=p, R=R, v=np.zeros(6))
