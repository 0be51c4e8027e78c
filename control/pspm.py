"""Integral cues, the master's soft spring and passive set-position modulation (seed 000, eq. 14-17).

Seed 000 is ``shared/seeds/000_80c938c3b46de820.txt`` (planning-based shared control for
grasping, §III-B/D, §IV); PSPM is D. J. Lee and K. Huang, "Passive-set-position-modulation
framework for interactive robotic systems", IEEE T-RO 26(2):354-369, 2010 (seed 000's [19]).
The extracted text is garbled in places; what follows is derived from its stated meaning.

Notation and sign conventions
-----------------------------
- ``y`` (n,) m: the handle displacement from its rest point along the ``n`` master axes that
  carry the human input (seed 000: ``m = 3`` motion directions ``m_1, m_2, m_3`` of eq. 7).
  ``ẏ`` (n,) m/s. Positive ``y_i`` commands positive ``λ_i``.
- ``τ`` (n,) N: the force the device applies to the handle, positive along ``+y``
  (seed 000, eq. 13: ``M(y) ÿ + C(y, ẏ) ẏ = τ + τ_h``, ``τ_h`` the operator's force).
- Human input (eq. 14): ``λ = K_λ y`` with ``K_λ`` diagonal positive (:func:`human_command`,
  optionally with a dead zone).
- Rendering (eq. 15): ``τ = −B_M ẏ − K_M y + f``: ``−K_M y`` is a soft spring centred on the rest
  point (footnote 2: the operator feels how far they are from a zero-commanded velocity, since
  ``λ ∝ y``), ``−B_M ẏ`` damps the device, and the cue ``f`` (n,) N pushes the handle along
  ``+y`` when positive.
- Set position (eq. 17): with ``ψ = K_M⁻¹ f`` (n,) m (:func:`set_position`), eq. 15 is the same
  spring with its anchor moved to ψ: ``τ = K_M (ψ − y) − B_M ẏ`` (:func:`render_force`). A cue is
  rendered *through* the soft spring: with no hand the handle settles at ``y = ψ``; held by a
  hand of stiffness ``K_h`` toward ``h`` it settles at ``(K_M ψ + K_h h) / (K_M + K_h)``.
- Integral cue (eq. 16): ``f = −K_τ Q† Π`` (:func:`integral_cue`), the autonomous correction Π
  (stacked control-point velocities) expressed in the human-command space by the pseudo-inverse of
  the map Q from λ to those velocities (eq. 6-7). See the function for the sign.

Which axes
----------
Eq. 13-17 are written for ``y_M ∈ R^m`` "with the same dimension as the human commands λ", and
§IV has ``m = 3``: the soft spring, the damping, the cue and PSPM apply to the three λ axes.
The text gives no cue for the fourth free DOF of the device (``λ_u``, moving along the
trajectory). Everything here is vectorised over ``n = len(K_M_N_per_m)`` axes (default 3); a
caller may add the ``λ_u`` axis with ``ψ_d,u = 0`` (a PSPM-guarded centring spring, no cue).

PSPM (Lee & Huang 2010; seed 000, eq. 17)
-----------------------------------------
The desired set position ``ψ_d,k`` (the cue, delayed, dropped or arriving at any rate) is
replaced at each update ``k`` by a modulated ``ψ̄_k`` held until the next update; the device
renders ``τ(t) = K (ψ̄_k − y(t)) − B ẏ(t)`` on ``[t_k, t_{k+1})`` (``K = K_M``, ``B = B_M``,
diagonal). With the spring energy ``P(y, ψ) = ½ ‖y − ψ‖²_K`` (``‖x‖²_K = xᵀ K x``):

- while ψ̄ is held the spring is conservative: ``∫ K(ψ̄_k − y)·ẏ dt = P(y_k, ψ̄_k) − P(y_{k+1}, ψ̄_k)``;
- an update changes the stored energy by the jump ``ΔP_k = P(y_k, ψ̄_k) − P(y_k, ψ̄_{k−1})``;
- summing, the work the spring does on the handle is
  ``W(t_N) = Σ_k ∫ K(ψ̄_k − y)·ẏ dt = P_0 − P_N + Σ_k ΔP_k`` (``P_0 = P(y_0, ψ̄_{−1})``).

So the spring generates energy only through the jumps. PSPM lets a jump spend only what an
energy tank ``E`` holds. The tank is filled by what the damping ``B`` dissipated since the last
update, bounded from below by Cauchy–Schwarz from two position samples (computable, no
velocity needed):

    D_k = ∫_{t_{k−1}}^{t_k} ẏᵀ B ẏ dt  ≥  ‖y_k − y_{k−1}‖²_B / (t_k − t_{k−1}).

Update (:func:`pspm_update`), with the budget ``β_k = min(E_{k−1} + D_k, ΔP_max)``:

    ψ̄_k = argmin_ψ ‖ψ − ψ_d,k‖_K   s.t.   ΔP_k = P(y_k, ψ) − P(y_k, ψ̄_{k−1}) ≤ β_k,
    E_k = min(E_max, E_{k−1} + D_k − ΔP_k)  (≥ 0).

The feasible set is the K-ball ``‖ψ − y_k‖²_K ≤ r²``, ``r² = ‖y_k − ψ̄_{k−1}‖²_K + 2 β_k``, which
always contains ``ψ̄_{k−1}``; measuring "closest" in the K-metric too (Lee & Huang's closed form
for ``K = k I``, and the Euclidean closest point in that case) gives

    ψ̄_k = ψ_d,k                                  if ‖ψ_d,k − y_k‖_K ≤ r,
    ψ̄_k = y_k + s (ψ_d,k − y_k),  s = r / ‖ψ_d,k − y_k‖_K   otherwise,

i.e. the rendered spring force ``K(ψ̄_k − y_k)`` is the desired one ``K(ψ_d,k − y_k)`` scaled by
``s ∈ [0, 1]``: its direction (the cue's information) is kept, only its magnitude is cut.

*Passivity.* Telescoping the tank, ``Σ ΔP_k = E_0 − E_N + Σ D_k − X_N`` with ``X_N ≥ 0`` the
energy the cap ``E_max`` threw away, so for every ``t``

    W(t) = ∫_0^t K(ψ̄ − y)·ẏ dt  ≤  E_0 + P_0 + Σ_{t_k ≤ t} D_k,

(also between samples: inside a step ``W`` only falls by the rise of ``P``): the spring never
gives the handle more than the initial tank, the initial spring energy and what the damping
took out. The whole local controller (spring and damper) therefore satisfies
``∫ τ·ẏ dt ≤ E_0 + P_0``: the master port is passive whatever the delay, loss, rate or content of
``ψ_d`` (Lee & Huang's theorem, for a continuous-time local loop).

*Static cues are kept.* If ``ψ_d,k = ψ̄_{k−1}`` the jump is 0 (always feasible), so once ψ̄ has
reached a constant ψ_d it stays there forever, whatever the handle does: a held spring does
no net work. Moreover ``‖ψ̄_k − ψ_d‖_K ≤ ‖ψ̄_{k−1} − ψ_d‖_K`` for a constant ψ_d (ψ̄_{k−1} is
feasible): the modulated set position never moves away from a constant target, and reaches it
as soon as the tank holds the jump. One tank is shared by all axes: passivity is about the total
power ``Σ_i τ_i ẏ_i`` of the one mechanical port, so energy harvested on one axis may pay for
another; a single scale ``s`` keeps the force direction, which per-axis tanks would not (they
are also passive, just more conservative).

*Boundedness.* With ``V = ½ ẏᵀMẏ + P(y, ψ̄)`` (+ ``½‖y − h‖²_{K_h}`` for a hand holding toward a
fixed ``h``), ``V + E`` can only lose what the device, the hand and the Cauchy–Schwarz gap
dissipate, so ``V(t) ≤ V_0 + E_0``: ``‖y − ψ̄‖_K``, ``‖ẏ‖`` (and ``‖y − h‖``) stay bounded. In
1-D ψ̄_k lies between ψ̄_{k−1} and ψ_d,k (the projection onto an interval containing ψ̄_{k−1}),
so ``|ψ̄| ≤ max(|ψ̄_{−1}|, max|ψ_d|)`` and ``|y| ≤ max|ψ_d| + √(2(V_0 + E_0)/K)``.

*Premises and limits.* The theorem assumes the local spring-damper acts in continuous time (a
fast servo); sampled-data passivity of that servo is a separate, classical condition (Colgate &
Schenkel: the device's own damping must exceed ``K T / 2`` plus any rendered damping estimated
by backward differences). :func:`simulate_pspm` integrates the local loop exactly to check
the theorem, not that condition (with :func:`control.master.step`, a semi-implicit Euler step
with the force held over the tick, the tests see the net work peak about 3 % above ``E_0``
under an adversarial cue, against 4-5 × ``E_0`` without PSPM). ``harvest="velocity"``
(``D_k = dt ẏ_kᵀ B ẏ_k``) is an estimate, not a bound: it may over-fill the tank by the
quadrature error. A cue needs energy to *start*: with an empty tank and a still handle nothing
is harvested and ψ̄ stays where it is. A cue is rendered at once if the tank holds its jump
(``½ fᵀ K_M⁻¹ f`` from rest); with less, a free handle that follows ψ̄ makes each later jump
cheaper and ψ̄ gets there, while a handle held by a stiff hand may stop short (the energy goes
into the hand's spring and damper, not the tank).

Default values (:class:`PspmParams`): ``K_M = 100 N/m`` (a saturated 30 N cue is a set position
0.3 m off the rest point; the 0.5 kg default handle of :mod:`control.master` alone oscillates at
√(100/0.5) ≈ 14 rad/s), ``B_M = 5 N·s/m`` (ζ ≈ 0.35 on the spring alone, 0.5 with the device's
2 N·s/m, 0.78 with the default 300 N/m, 15 N·s/m hand as well), ``E_max = E_init = 5 J`` (a full
30 N cue from rest costs ½ 30² / 100 = 4.5 J: it can be rendered at once; no more than 5 J can
ever be "generated"). Seed 000 §IV gives no numerical gains (only the Virtuose's 30 N / 3 N·m
and its 1 kHz rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from control.errors import ParameterError, ShapeError
from control.master import MasterParams

__all__ = [
    "ChannelParams",
    "Corrector",
    "HandTarget",
    "MasterSimParams",
    "PspmParams",
    "PspmSimResult",
    "PspmState",
    "human_command",
    "integral_cue",
    "pspm_update",
    "render_force",
    "set_position",
    "simulate_pspm",
    "spring_energy",
]

FloatArray = npt.NDArray[np.float64]

_HARVESTS = ("position", "velocity")


def _finite(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def _axes(name: str, value: tuple[float, ...], *, positive: bool) -> tuple[float, ...]:
    if not isinstance(value, tuple) or len(value) == 0:
        raise ParameterError(f"{name} must be a non-empty tuple of floats (one per axis), got {value!r}")
    out = tuple(float(x) for x in value)
    low_ok = (lambda x: x > 0.0) if positive else (lambda x: x >= 0.0)
    if not all(math.isfinite(x) and low_ok(x) for x in out):
        bound = "> 0" if positive else ">= 0"
        raise ParameterError(f"{name} must hold finite values {bound}, got {value!r}")
    return out


@dataclass(frozen=True)
class PspmParams:
    """Soft spring, damping and tank of the master (seed 000, eq. 15, 17; Lee & Huang 2010).

    ``K_M_N_per_m`` (n,) > 0 and ``B_M_Ns_per_m`` (n,) ≥ 0: the diagonals of ``K_M`` and ``B_M``,
    one value per master axis (n = 3 for the λ axes; for a rotational axis read N·m/rad and
    N·m·s/rad). ``E_max_J`` ≥ 0: tank cap; ``E_init_J`` ∈ [0, E_max]: initial tank, which bounds
    the energy the spring may ever give beyond what the damping dissipated. ``max_jump_J`` > 0:
    optional cap on the energy one update may inject (``ΔP_k``; ∞ = none), to spread a large cue
    over several updates. ``harvest``: ``"position"`` (Cauchy–Schwarz lower bound of the
    damping's dissipation, rigorous) or ``"velocity"`` (``dt ẏᵀ B ẏ``, an estimate).
    """

    K_M_N_per_m: tuple[float, ...] = (100.0, 100.0, 100.0)
    B_M_Ns_per_m: tuple[float, ...] = (5.0, 5.0, 5.0)
    E_max_J: float = 5.0
    E_init_J: float = 5.0
    max_jump_J: float = math.inf
    harvest: Literal["position", "velocity"] = "position"

    n_axes: int = field(init=False, compare=False)
    _K: FloatArray = field(init=False, repr=False, compare=False)
    _B: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = _axes("K_M_N_per_m", self.K_M_N_per_m, positive=True)
        b = _axes("B_M_Ns_per_m", self.B_M_Ns_per_m, positive=False)
        if len(k) != len(b):
            raise ParameterError(
                f"K_M_N_per_m and B_M_Ns_per_m must have one value per axis, got {len(k)} and {len(b)}"
            )
        object.__setattr__(self, "K_M_N_per_m", k)
        object.__setattr__(self, "B_M_Ns_per_m", b)
        if not (_finite(self.E_max_J) and self.E_max_J >= 0.0):
            raise ParameterError(f"E_max_J must be finite and >= 0, got {self.E_max_J!r}")
        if not (_finite(self.E_init_J) and 0.0 <= self.E_init_J <= self.E_max_J):
            raise ParameterError(f"E_init_J must be in [0, E_max_J = {self.E_max_J!r}], got {self.E_init_J!r}")
        if not (_finite(self.max_jump_J) or self.max_jump_J == math.inf) or not self.max_jump_J > 0.0:
            raise ParameterError(f"max_jump_J must be > 0 (math.inf for no cap), got {self.max_jump_J!r}")
        if self.harvest not in _HARVESTS:
            raise ParameterError(f"harvest must be one of {_HARVESTS}, got {self.harvest!r}")
        object.__setattr__(self, "n_axes", len(k))
        for name, vals in (("_K", k), ("_B", b)):
            arr = np.array(vals, dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


@dataclass(frozen=True, eq=False)
class PspmState:
    """PSPM state after update ``k−1`` (frozen; :func:`pspm_update` returns a new one).

    ``psi`` (n,) m: the modulated set position ``ψ̄_{k−1}`` being rendered; ``E`` (J): the tank
    ``E_{k−1}``; ``y_prev`` (n,) m: the handle position ``y_{k−1}`` at that update (for the
    harvest ``D_k``).
    """

    psi: FloatArray
    E: float
    y_prev: FloatArray

    def __post_init__(self) -> None:
        psi = np.asarray(self.psi, dtype=np.float64)
        y_prev = np.asarray(self.y_prev, dtype=np.float64)
        if psi.ndim != 1 or psi.shape != y_prev.shape:
            raise ShapeError(f"psi and y_prev must both have shape (n,), got {psi.shape} and {y_prev.shape}")
        if not (np.isfinite(psi).all() and np.isfinite(y_prev).all()):
            raise ParameterError("psi and y_prev must be finite")
        if not (_finite(self.E) and self.E >= 0.0):
            raise ParameterError(f"E must be finite and >= 0, got {self.E!r}")
        object.__setattr__(self, "psi", psi)
        object.__setattr__(self, "y_prev", y_prev)
        object.__setattr__(self, "E", float(self.E))

    @classmethod
    def initial(cls, params: PspmParams, y0: npt.ArrayLike | None = None) -> PspmState:
        """Set position at the rest point (ψ̄ = 0: eq. 15 with ``f = 0``), tank ``E_init_J``, ``y_prev = y0``.

        ``y0`` (n,) m: the handle position at the first update (default: the rest point).
        """
        n = params.n_axes
        y = np.zeros(n) if y0 is None else _vec(y0, n, "y0")
        return cls(psi=np.zeros(n), E=params.E_init_J, y_prev=y.copy())


def _vec(value: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},) (one value per axis), got {arr.shape}")
    return arr


def _pspm_kernel(
    k: tuple[float, ...],
    b: tuple[float, ...],
    e_max: float,
    jump_max: float,
    velocity_harvest: bool,
    psi_prev: list[float],
    E_prev: float,
    y_prev: list[float],
    psi_d: list[float],
    y: list[float],
    ydot: list[float],
    dt: float,
) -> tuple[list[float], float, float, float, float]:
    """Float kernel of :func:`pspm_update`: ``(ψ̄_k, E_k, D_k, ΔP_k, X_k)`` with ``X_k`` the energy discarded."""
    n = len(k)
    if velocity_harvest:
        D = dt * sum(b[i] * ydot[i] * ydot[i] for i in range(n))
    else:
        D = sum(b[i] * (y[i] - y_prev[i]) ** 2 for i in range(n)) / dt
    avail = E_prev + D
    budget = min(avail, jump_max)
    p_old = 0.5 * sum(k[i] * (y[i] - psi_prev[i]) ** 2 for i in range(n))
    p_des = 0.5 * sum(k[i] * (y[i] - psi_d[i]) ** 2 for i in range(n))
    cap = p_old + budget
    if p_des <= cap:
        psi = list(psi_d)
    else:  # p_des > cap ≥ 0: scale the desired spring stretch down to the K-ball of radius √(2 cap)
        s = math.sqrt(cap / p_des)
        psi = [y[i] + s * (psi_d[i] - y[i]) for i in range(n)]
    p_new = 0.5 * sum(k[i] * (y[i] - psi[i]) ** 2 for i in range(n))
    dP = p_new - p_old
    E_raw = avail - dP
    E_new = min(e_max, max(0.0, E_raw))  # max(0, ·) only absorbs rounding (E_raw ≥ avail − budget ≥ 0)
    return psi, E_new, D, dP, E_raw - E_new


def pspm_update(
    params: PspmParams,
    state: PspmState,
    psi_desired: npt.ArrayLike,
    y: npt.ArrayLike,
    ydot: npt.ArrayLike,
    dt: float,
) -> tuple[PspmState, FloatArray]:
    """One PSPM update (Lee & Huang 2010; seed 000, eq. 17): ``(state_k, K_M (ψ̄_k − y_k))``.

    ``psi_desired`` (n,) m: the desired set position ``ψ_d,k = K_M⁻¹ f`` (latest cue received; a
    non-finite one is ignored, i.e. ψ̄ is held). ``y``, ``ydot`` (n,): handle position (m) and
    velocity (m/s) now; ``dt`` (s, > 0): time since the previous update. Returns the new state
    (``ψ̄_k``, ``E_k``, ``y_k``) and the spring force (n,) N to render until the next update
    (the device adds ``−B_M ẏ``, :func:`render_force`).

    Harvest ``D_k = ‖y_k − y_{k−1}‖²_B / dt`` (or ``dt ẏ_kᵀ B ẏ_k`` with ``harvest="velocity"``);
    budget ``β = min(E_{k−1} + D_k, max_jump_J)``; ``ψ̄_k`` is the point of the K-ball
    ``½‖ψ − y_k‖²_K ≤ ½‖ψ̄_{k−1} − y_k‖²_K + β`` closest to ``ψ_d,k`` in the K-metric:
    ``ψ_d,k`` itself if inside, else ``y_k + s (ψ_d,k − y_k)`` with ``s`` putting it on the
    sphere; ``E_k = min(E_max, E_{k−1} + D_k − ΔP_k)``. See the module docstring for the
    derivation and the passivity bound ``∫ K(ψ̄ − y)·ẏ dt ≤ E_0 + P_0 + Σ D_k``.
    """
    n = params.n_axes
    if state.psi.shape != (n,):
        raise ShapeError(f"state has {state.psi.shape[0]} axes, params {n}")
    if not (_finite(dt) and dt > 0.0):
        raise ParameterError(f"dt must be finite and > 0, got {dt!r}")
    pd = _vec(psi_desired, n, "psi_desired")
    ya = _vec(y, n, "y")
    va = _vec(ydot, n, "ydot")
    if not (np.isfinite(ya).all() and np.isfinite(va).all()):
        raise ParameterError("y and ydot must be finite")
    psi_prev = state.psi.tolist()
    pd_l = pd.tolist() if np.isfinite(pd).all() else psi_prev
    y_l = ya.tolist()
    psi, E, _, _, _ = _pspm_kernel(
        params.K_M_N_per_m,
        params.B_M_Ns_per_m,
        params.E_max_J,
        params.max_jump_J,
        params.harvest == "velocity",
        psi_prev,
        state.E,
        state.y_prev.tolist(),
        pd_l,
        y_l,
        va.tolist(),
        dt,
    )
    psi_a = np.array(psi)
    return PspmState(psi=psi_a, E=E, y_prev=ya.copy()), params._K * (psi_a - ya)


def set_position(params: PspmParams, f: npt.ArrayLike) -> FloatArray:
    """Set position ``ψ = K_M⁻¹ f`` (n,) m of a cue ``f`` (n,) N (seed 000, eq. 17)."""
    fa = _vec(f, params.n_axes, "f")
    return fa / params._K


def render_force(params: PspmParams, psi: npt.ArrayLike, y: npt.ArrayLike, ydot: npt.ArrayLike) -> FloatArray:
    """Device force ``τ = K_M (ψ − y) − B_M ẏ`` (n,) N (seed 000, eq. 17 = eq. 15 with ``f = K_M ψ``).

    ``psi`` (n,) m: the (modulated) set position; ``y`` (n,) m, ``ydot`` (n,) m/s: the handle.
    """
    n = params.n_axes
    return params._K * (_vec(psi, n, "psi") - _vec(y, n, "y")) - params._B * _vec(ydot, n, "ydot")


def spring_energy(params: PspmParams, psi: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Spring energy ``P = ½ (y − ψ)ᵀ K_M (y − ψ)`` (J) of set position ``psi`` (n,) m at ``y`` (n,) m."""
    n = params.n_axes
    e = _vec(y, n, "y") - _vec(psi, n, "psi")
    return 0.5 * float(e @ (params._K * e))


# --- eq. 14 and eq. 16 ------------------------------------------------------------------------


def _diag_gain(name: str, K: npt.ArrayLike, k: int, *, positive: bool) -> FloatArray:
    """``K`` as a (k, k) matrix from a scalar, a diagonal (k,) or a (k, k) matrix."""
    Ka = np.asarray(K, dtype=np.float64)
    if Ka.ndim == 0:
        Ka = np.full(k, float(Ka))
    if Ka.shape == (k,):
        M = np.diag(Ka)
    elif Ka.shape == (k, k) and not positive:
        M = Ka
    else:
        allowed = f"a scalar or ({k},)" + ("" if positive else f" or ({k}, {k})")
        raise ShapeError(f"{name} must be {allowed}, got shape {Ka.shape}")
    if not np.isfinite(M).all() or (positive and not (np.diag(M) > 0.0).all()):
        raise ParameterError(f"{name} must be finite" + (" and > 0" if positive else "") + f", got {K!r}")
    return M


def integral_cue(
    K_tau: npt.ArrayLike,
    Q: npt.ArrayLike,
    Pi: npt.ArrayLike,
    *,
    damping: float = 1e-3,
    rcond: float = 1e-10,
) -> FloatArray:
    """Integral haptic cue ``f = −K_τ Q† Π`` (k,) (seed 000, eq. 16).

    ``Q`` (M, k): the map from the human command λ (k,) to the stacked control-point velocities
    (eq. 6-7: ``Q = [m_1 m_2 m_3]``, k = 3, stacking ``k_H,i Q_i`` over the control points; pass
    the gains ``k_H,i`` in if Q†Π should be "the λ that would produce Π"). ``Pi`` (M,): the
    corrector's stacked control-point velocities ``Π = [..., ẋ_A,i, ω_A,i, ...]`` (the autonomous
    correction, eq. 9-12). ``K_tau``: a scalar, a diagonal (k,) or a (k, k) gain (N per unit of λ).

    ``Q† Π`` is the damped least-squares solution ``argmin ‖Q λ − Π‖² + μ² ‖λ‖²`` by SVD:
    ``Σ_i σ_i/(σ_i² + μ²) (u_iᵀ Π) v_i`` over ``σ_i > rcond σ_max`` (``μ = damping``; ``μ = 0``
    is the Moore–Penrose pseudo-inverse). The damping keeps the cue bounded (gain ≤ 1/(2μ)) as Q
    loses rank; the pinv would jump to 1/(rcond σ_max) and then to 0. Π in the span of Q,
    ``Π = Q c``, gives ``f ≈ −K_τ c`` (exactly for μ = 0 and full column rank); Π orthogonal to
    that span gives ``f = 0``.

    *Sign.* As printed, ``f = −K_τ Q†Π`` with a positive ``K_τ`` points *against* the
    correction: if the operator pushes ``λ_1 > 0`` toward a joint limit and the corrector pulls
    back (``Q†Π ∝ −e_1``), ``f ∝ +e_1`` pushes the hand further on. The text's meaning ("push
    the operator away from any dangerous configuration … along the directions of the trajectory
    modifications"; §IV-B "the operator is forced to move backwards") needs ``f`` along
    ``+Q†Π``, i.e. a negative-definite ``K_τ`` here (the text says only "a constant gain
    matrix"). This function implements the printed formula and does not fix ``K_τ``'s sign.

    A non-finite ``Q`` or ``Pi`` gives the zero cue (a broken correction must not push the hand).
    """
    Qa = np.asarray(Q, dtype=np.float64)
    Pa = np.asarray(Pi, dtype=np.float64)
    if Qa.ndim != 2 or Qa.shape[1] == 0 or Pa.shape != (Qa.shape[0],):
        raise ShapeError(f"Q must be (M, k) and Pi (M,), got {Qa.shape} and {Pa.shape}")
    k = Qa.shape[1]
    K = _diag_gain("K_tau", K_tau, k, positive=False)
    if not (_finite(damping) and damping >= 0.0):
        raise ParameterError(f"damping must be finite and >= 0, got {damping!r}")
    if not (_finite(rcond) and 0.0 <= rcond < 1.0):
        raise ParameterError(f"rcond must be in [0, 1), got {rcond!r}")
    if not (np.isfinite(Qa).all() and np.isfinite(Pa).all()):
        return np.zeros(k)
    U, s, Vt = np.linalg.svd(Qa, full_matrices=False)
    if s.size == 0 or not s[0] > 0.0:
        return np.zeros(k)
    keep = s > rcond * s[0]
    gain = np.zeros_like(s)
    gain[keep] = s[keep] / (s[keep] * s[keep] + damping * damping)
    lam = Vt.T @ (gain * (U.T @ Pa))
    return -(K @ lam)


def human_command(K_lambda: npt.ArrayLike, y_M: npt.ArrayLike, *, dead_zone_m: npt.ArrayLike = 0.0) -> FloatArray:
    """Human command ``λ = K_λ dz(y_M)`` (m,) (seed 000, eq. 14).

    ``y_M`` (m,) m: handle displacement from the rest point; ``K_lambda``: a scalar or the
    diagonal (m,) of ``K_λ`` (> 0, λ units per m). ``dead_zone_m`` (scalar or (m,), ≥ 0, m):
    per-axis continuous dead zone ``dz(y)_i = sign(y_i) max(|y_i| − δ_i, 0)`` (no jump at its
    edge; 0 = eq. 14 as printed), so a hand resting near the centre commands nothing. A
    non-finite ``y_M`` gives ``λ = 0``.
    """
    y = np.asarray(y_M, dtype=np.float64)
    if y.ndim != 1:
        raise ShapeError(f"y_M must have shape (m,), got {y.shape}")
    m = y.shape[0]
    K = np.diag(_diag_gain("K_lambda", K_lambda, m, positive=True))
    dz = np.asarray(dead_zone_m, dtype=np.float64)
    if dz.ndim == 0:
        dz = np.full(m, float(dz))
    if dz.shape != (m,):
        raise ShapeError(f"dead_zone_m must be a scalar or ({m},), got shape {dz.shape}")
    if not (np.isfinite(dz).all() and (dz >= 0.0).all()):
        raise ParameterError(f"dead_zone_m must be finite and >= 0, got {dead_zone_m!r}")
    if not np.isfinite(y).all():
        return np.zeros(m)
    return K * np.sign(y) * np.maximum(np.abs(y) - dz, 0.0)


# --- simulation helper: a master behind a delayed, lossy channel ------------------------------


class Corrector(Protocol):
    """The remote cue source: ``ψ_d (n,) m = corrector(t, y, ydot)``.

    Called at each corrector tick ``t`` (s) with the latest handle position ``y`` (n,) m and
    velocity ``ydot`` (n,) m/s it has *received* (zeros before the first packet).
    """

    def __call__(self, t: float, y: FloatArray, ydot: FloatArray, /) -> npt.ArrayLike: ...


class HandTarget(Protocol):
    """The operator's hand position ``h(t)`` (n,) m, held over each step."""

    def __call__(self, t: float, /) -> npt.ArrayLike: ...


@dataclass(frozen=True)
class ChannelParams:
    """Master ↔ corrector channel: each packet is delayed ``delay_s`` and lost with ``loss_rate``.

    Both directions (handle state up, ψ_d down) have the same one-way delay (rounded to whole
    ticks) and independent Bernoulli losses drawn from ``numpy.random.default_rng(seed)``; the
    receiver holds the last packet it got. ``period_s``: corrector period (0 = every tick).
    """

    delay_s: float = 0.0
    loss_rate: float = 0.0
    seed: int = 0
    period_s: float = 0.0

    def __post_init__(self) -> None:
        if not (_finite(self.delay_s) and self.delay_s >= 0.0):
            raise ParameterError(f"delay_s must be finite and >= 0, got {self.delay_s!r}")
        if not (_finite(self.loss_rate) and 0.0 <= self.loss_rate < 1.0):
            raise ParameterError(f"loss_rate must be in [0, 1), got {self.loss_rate!r}")
        if not (_finite(self.period_s) and self.period_s >= 0.0):
            raise ParameterError(f"period_s must be finite and >= 0, got {self.period_s!r}")


@dataclass(frozen=True)
class MasterSimParams:
    """A point-mass master per axis, ``m ÿ = τ − b ẏ + K_h (h − y) − D_h ẏ`` (seed 000, eq. 13).

    ``mass_kg`` > 0, device damping ``damping_Ns_per_m`` ≥ 0 (not harvested by the tank),
    hand spring-damper ``hand_stiffness_N_per_m``, ``hand_damping_Ns_per_m`` ≥ 0 (used only when
    a hand target is given), tick ``dt_s`` > 0. :meth:`from_master` takes them from
    :class:`control.master.MasterParams`.
    """

    mass_kg: float = 0.5
    damping_Ns_per_m: float = 2.0
    hand_stiffness_N_per_m: float = 300.0
    hand_damping_Ns_per_m: float = 15.0
    dt_s: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("mass_kg", "dt_s"):
            v = getattr(self, name)
            if not (_finite(v) and v > 0.0):
                raise ParameterError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("damping_Ns_per_m", "hand_stiffness_N_per_m", "hand_damping_Ns_per_m"):
            v = getattr(self, name)
            if not (_finite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be finite and >= 0, got {v!r}")

    @classmethod
    def from_master(cls, master: MasterParams, dt_s: float = 1e-3) -> MasterSimParams:
        """The translational mass, device damping and hand spring-damper of ``master``."""
        return cls(
            mass_kg=master.mass_kg,
            damping_Ns_per_m=master.damping_Ns_per_m,
            hand_stiffness_N_per_m=master.hand_stiffness_N_per_m,
            hand_damping_Ns_per_m=master.hand_damping_Ns_per_m,
            dt_s=dt_s,
        )


@dataclass(frozen=True, eq=False)
class PspmSimResult:
    """Trajectory of :func:`simulate_pspm`; ``N`` ticks, index ``k`` is time ``t_k = k dt``.

    Per tick (N + 1,) or (N + 1, n), at ``t_k`` before update ``k``: ``t`` s, ``y`` m, ``ydot``
    m/s, ``tank_J`` (``E_{k−1}``; without PSPM the virtual level ``E_0 + Σ D − Σ ΔP``, which may
    go negative), ``spring_energy_J`` (``P(y_k, ψ̄_{k−1})``), ``kinetic_J``, and the cumulative
    energies from 0 to ``t_k``: ``spring_work_J`` (``∫ K(ψ̄ − y)·ẏ``), ``harvested_J`` (``Σ D``,
    the tank inflow), ``damper_dissipation_J`` (exact ``∫ ẏᵀ B_M ẏ``),
    ``device_dissipation_J`` (``∫ b ẏ²``), ``hand_work_J`` (work of the hand on the handle),
    ``discarded_J`` (thrown away by the cap). Per step (N, n): ``psi_desired`` (ψ_d,k received)
    and ``psi`` (ψ̄_k rendered on ``[t_k, t_{k+1})``). ``E_init_J``, ``P0_J``: ``E_0``, ``P_0``.
    """

    t: FloatArray
    y: FloatArray
    ydot: FloatArray
    psi_desired: FloatArray
    psi: FloatArray
    tank_J: FloatArray
    spring_energy_J: FloatArray
    kinetic_J: FloatArray
    spring_work_J: FloatArray
    harvested_J: FloatArray
    damper_dissipation_J: FloatArray
    device_dissipation_J: FloatArray
    hand_work_J: FloatArray
    discarded_J: FloatArray
    E_init_J: float
    P0_J: float

    @property
    def generated_J(self) -> float:
        """``max_k (W_k − Σ D) − E_0 − P_0`` (J): energy the spring gave beyond its passive budget.

        ≤ 0 (up to rounding) with PSPM; > 0 means the spring generated energy.
        """
        return float(np.max(self.spring_work_J - self.harvested_J)) - self.E_init_J - self.P0_J

    @property
    def controller_output_J(self) -> float:
        """``max_k ∫ τ·ẏ`` (J) with ``τ = K_M(ψ̄ − y) − B_M ẏ``: net energy eq. 17 gave the handle."""
        return float(np.max(self.spring_work_J - self.damper_dissipation_J))


def _van_loan(A: FloatArray, Qm: FloatArray, h: float) -> FloatArray:
    """``∫_0^h e^{Aᵀs} Q e^{As} ds`` (Van Loan 1978): ``zᵀ (·) z`` is ``∫ z(s)ᵀ Q z(s) ds`` for ``ż = A z``."""
    n = A.shape[0]
    C = np.zeros((2 * n, 2 * n))
    C[:n, :n] = -A.T
    C[:n, n:] = Qm
    C[n:, n:] = A
    F = expm(C * h)
    return F[n:, n:].T @ F[:n, n:]


def _axis_model(
    m: float, k: float, B: float, b: float, kh: float, dh: float, h: float
) -> tuple[FloatArray, FloatArray]:
    """Exact step ``Φ`` (4, 4) and energy Gramians (4, 4, 4) of one axis, state ``z = [y, ẏ, ψ̄, h]``.

    ``m ÿ = k(ψ̄ − y) − (B + b + D_h) ẏ + K_h (h − y)`` with ψ̄ and h held (ż = A z, LTI). The
    Gramians give ``∫ zᵀ Q z`` over a step for the integrands ``k(ψ̄ − y)ẏ`` (spring work),
    ``B ẏ²`` (damper), ``b ẏ²`` (device) and ``(K_h(h − y) − D_h ẏ)ẏ`` (hand work).
    """
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    A[1] = [-(k + kh) / m, -(B + b + dh) / m, k / m, kh / m]
    Qs = np.zeros((4, 4, 4))
    Qs[0, 1, 2] = Qs[0, 2, 1] = 0.5 * k
    Qs[0, 1, 0] = Qs[0, 0, 1] = -0.5 * k
    Qs[1, 1, 1] = B
    Qs[2, 1, 1] = b
    Qs[3, 1, 3] = Qs[3, 3, 1] = 0.5 * kh
    Qs[3, 1, 0] = Qs[3, 0, 1] = -0.5 * kh
    Qs[3, 1, 1] = -dh
    return expm(A * h), np.stack([_van_loan(A, Qs[i], h) for i in range(4)])


def simulate_pspm(
    params: PspmParams,
    sim: MasterSimParams,
    channel: ChannelParams,
    corrector: Corrector,
    duration_s: float,
    *,
    modulate: bool = True,
    hand_target: npt.ArrayLike | HandTarget | None = None,
    y0: npt.ArrayLike | None = None,
    ydot0: npt.ArrayLike | None = None,
) -> PspmSimResult:
    """Energy audit of PSPM: an n-axis master fed by a remote corrector over a delayed, lossy channel.

    Each tick ``k`` (``t_k = k dt``): the master sends ``(y_k, ẏ_k)`` up; at its ticks the
    corrector computes ``ψ_d`` from the latest state it received and sends it down; the master
    takes the latest ``ψ_d,k`` received (packets per :class:`ChannelParams`; none yet: ψ_d = 0;
    with ``delay_s = 0`` the corrector sees ``y_k`` and its ψ_d acts in the same tick), runs
    :func:`pspm_update` (``modulate=False``: ψ̄_k = ψ_d,k, no modulation, the same accounting)
    and holds ψ̄_k over ``[t_k, t_{k+1})``, where the master
    ``m ÿ = K_M(ψ̄_k − y) − B_M ẏ − b ẏ + K_h(h_k − y) − D_h ẏ`` (per axis; no hand term if
    ``hand_target`` is None, a free hand) is integrated *exactly* (matrix exponential), and the
    work and dissipation integrals are exact quadratic forms (Van Loan), so the audit measures
    the algorithm, not an integrator. ``hand_target``: (n,) m fixed, or ``h(t)`` held per step.
    ``y0``, ``ydot0`` (n,): initial handle state (default rest). Pure: the same arguments give the
    same result.
    """
    n = params.n_axes
    dt = sim.dt_s
    if not (_finite(duration_s) and duration_s >= dt):
        raise ParameterError(f"duration_s must be finite and >= dt_s = {dt!r}, got {duration_s!r}")
    N = int(round(duration_s / dt))
    y_init = np.zeros(n) if y0 is None else _vec(y0, n, "y0")
    v_init = np.zeros(n) if ydot0 is None else _vec(ydot0, n, "ydot0")
    has_hand = hand_target is not None
    hand_fn: HandTarget | None = None
    h_const = np.zeros(n)
    if callable(hand_target):
        hand_fn = hand_target
    elif hand_target is not None:
        h_const = _vec(hand_target, n, "hand_target")
    kh = sim.hand_stiffness_N_per_m if has_hand else 0.0
    dh = sim.hand_damping_Ns_per_m if has_hand else 0.0
    models = [
        _axis_model(sim.mass_kg, params.K_M_N_per_m[i], params.B_M_Ns_per_m[i], sim.damping_Ns_per_m, kh, dh, dt)
        for i in range(n)
    ]
    Phi = np.stack([mdl[0] for mdl in models])  # (n, 4, 4)
    W = np.stack([mdl[1] for mdl in models])  # (n, 4 integrands, 4, 4)

    delay = int(round(channel.delay_s / dt))
    period = max(1, int(round(channel.period_s / dt)))
    rng = np.random.default_rng(channel.seed)
    lost_up = (rng.random(N) < channel.loss_rate).tolist()
    lost_down = (rng.random(N) < channel.loss_rate).tolist()
    up: dict[int, tuple[FloatArray, FloatArray]] = {}
    down: dict[int, list[float]] = {}
    seen_y, seen_v = np.zeros(n), np.zeros(n)

    k_f, b_f = params.K_M_N_per_m, params.B_M_Ns_per_m
    velocity_harvest = params.harvest == "velocity"
    rows = [(tuple(Phi[i, 0].tolist()), tuple(Phi[i, 1].tolist())) for i in range(n)]  # y, ẏ rows of Φ
    psi_prev = [0.0] * n  # PspmState.initial: the rest point
    psi_d_recv = list(psi_prev)
    E = params.E_init_J
    y_l, v_l = y_init.tolist(), v_init.tolist()
    y_prev = list(y_l)
    h_l = h_const.tolist()
    Ys, Vs, PSI_D, PSI, H_ = [y_l], [v_l], [], [], []
    tank, inflow, discard = [E], [0.0], [0.0]
    for k in range(N):
        # uplink, corrector, downlink
        if not lost_up[k]:
            up[k + delay] = (np.array(y_l), np.array(v_l))
        got = up.pop(k, None)
        if got is not None:
            seen_y, seen_v = got
        if k % period == 0:
            out = np.asarray(corrector(k * dt, seen_y, seen_v), dtype=np.float64)
            if out.shape != (n,):
                raise ShapeError(f"corrector must return shape ({n},), got {out.shape}")
            if not lost_down[k]:
                down[k + delay] = out.tolist()
        got_d = down.pop(k, None)
        if got_d is not None and all(math.isfinite(x) for x in got_d):
            psi_d_recv = got_d
        # PSPM (or the raw set position, with the same accounting) at the master
        if modulate:
            args = (psi_prev, E, y_prev, psi_d_recv, y_l, v_l, dt)
            psi, E, D, _, X = _pspm_kernel(k_f, b_f, params.E_max_J, params.max_jump_J, velocity_harvest, *args)
        else:
            psi = psi_d_recv
            if velocity_harvest:
                D = dt * sum(b_f[i] * v_l[i] * v_l[i] for i in range(n))
            else:
                D = sum(b_f[i] * (y_l[i] - y_prev[i]) ** 2 for i in range(n)) / dt
            dP = 0.5 * sum(k_f[i] * ((y_l[i] - psi[i]) ** 2 - (y_l[i] - psi_prev[i]) ** 2) for i in range(n))
            E, X = E + D - dP, 0.0
        if hand_fn is not None:
            h_l = _vec(hand_fn(k * dt), n, "hand_target(t)").tolist()
        PSI_D.append(psi_d_recv)
        PSI.append(psi)
        H_.append(h_l)
        tank.append(E)
        inflow.append(D)
        discard.append(X)
        # exact step of the master with ψ̄_k and h_k held: z ← Φ z, z = [y, ẏ, ψ̄, h] per axis
        y_prev = y_l
        y_l, v_l = [], []
        for i in range(n):
            (a0, a1, a2, a3), (b0, b1, b2, b3) = rows[i]
            yi, vi, pi, hi = y_prev[i], Vs[-1][i], psi[i], h_l[i]
            y_l.append(a0 * yi + a1 * vi + a2 * pi + a3 * hi)
            v_l.append(b0 * yi + b1 * vi + b2 * pi + b3 * hi)
        Ys.append(y_l)
        Vs.append(v_l)
        psi_prev = psi

    t = np.arange(N + 1, dtype=np.float64) * dt
    Y, V = np.array(Ys), np.array(Vs)
    PSI_A, H_A = np.array(PSI), np.array(H_)
    Z = np.stack([Y[:-1], V[:-1], PSI_A, H_A], axis=-1)  # (N, n, 4): the state at each step start
    q = np.einsum("kai,aqij,kaj->kq", Z, W, Z)  # (N, 4): exact step integrals, summed over axes
    cum = np.zeros((N + 1, 4))
    np.cumsum(q, axis=0, out=cum[1:])
    K_arr = params._K
    psi_before = np.vstack([np.zeros((1, n)), PSI_A])  # ψ̄_{k−1} at t_k (ψ̄_{−1} = 0)
    spring_e = 0.5 * np.sum(K_arr * (Y - psi_before) ** 2, axis=1)
    P0 = float(spring_e[0])
    return PspmSimResult(
        t=t,
        y=Y,
        ydot=V,
        psi_desired=np.array(PSI_D),
        psi=PSI_A,
        tank_J=np.array(tank),
        spring_energy_J=spring_e,
        kinetic_J=0.5 * sim.mass_kg * np.sum(V * V, axis=1),
        spring_work_J=cum[:, 0],
        harvested_J=np.cumsum(inflow),
        damper_dissipation_J=cum[:, 1],
        device_dissipation_J=cum[:, 2],
        hand_work_J=cum[:, 3],
        discarded_J=np.cumsum(discard),
        E_init_J=params.E_init_J,
        P0_J=P0,
    )
