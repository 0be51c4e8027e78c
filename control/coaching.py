"""Seed 004 (``shared/seeds/004_6646ede20974ff89.txt``) §3: impedance along the path, adaptation of
the path, its covariance and its speed, and coaching (eq. 19-30).

Notation: the cycle's path ``p_l(s)``, ``q_l(s)`` (a ``control.ssdmp`` rollout over the nominal
time ``t'``), its covariances ``Σ_p`` (T, 3, 3) m² and ``Σ_q`` (T, 3, 3) rad², the speed scale
``ν_l(s)``; the measured pose ``p_m``, ``q_m`` is the master handle's (``docs/conventions.md``);
the path frame ``R_p = [t n b]`` (columns); ``ζ`` the learning factor.

- **Frenet-Serret frame** (eq. 23) of the reference, held where ``‖ṗ_l‖ < ε_v`` or
  ``‖ṗ_l × p̈_l‖ < ε_c`` (the last valid frame; before the first valid one, the first one ahead:
  the seed's "integrate a few steps ahead"). A path with no valid frame at all (a straight line)
  takes ``t`` from ``ṗ_l`` and completes it with a fixed up vector. ``projector`` frames keep
  ``t`` and take the eigenvectors of ``Σ_p`` across the path instead of ``n``, ``b``
  (:func:`projector_frames`): the same gains as eq. 24 wherever ``n`` and ``b`` are eigenvectors,
  and defined on straight segments, where eq. 24 would ignore ``Σ_yz``.
- **Gains** (eq. 24-25, 29). With ``R_p`` holding ``t, n, b`` as columns, a vector's path
  coordinates are ``R_pᵀ x``; the printed ``R_pᵀ diag(...) R_p`` and ``Σ = R_p Σ_p R_pᵀ`` would be
  right for ``R_p`` holding them as rows. With columns: ``K_p = R_p diag(k_x, k_⊥y, k_⊥z) R_pᵀ``,
  ``Σ_path = R_pᵀ Σ_p R_p`` and ``k_⊥ = k_o ρ / (Σ_path,ii + ε)``; eq. 29 is the same with
  constant ``k_y``, ``k_z``.
- **ρ(v)** (eq. 26): ``ρ = γ₁(tanh((v − v₀)/γ₃) − 1) + γ₂`` runs from ``γ₂ − 2γ₁`` (slow) to
  ``γ₂`` (fast): the printed text calls γ₂ the lower bound, but it is the upper one. Here
  ``γ₂ = 1`` and ``γ₁ = (1 − ρ_min)/2``, so ``ρ ∈ [ρ_min, 1]``; ``v = ‖ṗ_l‖/ν`` is the reference's
  speed in real time.
- **Damping** (eq. 18) for a handle of mass ``m`` (``Λ = m I``, ``D_ξ = I``): ``D = 2 √m K^½``,
  i.e. ``R_p diag(2√(m k_i)) R_pᵀ``; it acts on the velocity relative to the reference (eq. 13
  damps the absolute velocity, which makes the handle lag the reference by about ``D v / k`` and
  eq. 27 would read that lag as the operator holding back).
- **Adaptation** (eq. 19-22): ``p_{l+1} = p_l + ζ Δp``, ``Σ_{l+1} = (1 − ζ)(Σ_l + ζ Δp Δpᵀ)``,
  ``q_{l+1} = exp(ζ ω/2) ∗ q_l`` with ``ω = 2 log(q_m ∗ q̄_l)``, and Σ_q alike; the errors are
  taken against the stored cycle path, not the live reference (which follows the handle while
  coaching).
- **Speed** (eq. 27-28): ``ν̇ = λ ν e_xp``, ``e_xp = tᵀ(p_l − p_m)`` (the printed ``[1 0 0] R_p e_p``
  takes ``R_p``'s first row; with columns it is ``tᵀ``), integrated each tick as ``ln ν`` within
  ``[ln ν_min, ln ν_max]`` instead of "iterated until it converges", with a derivative term that
  damps it (:func:`speed_step`: the integrator alone oscillates); the cycle's ν samples are
  learned into ``ν_{l+1} = ν_l + ζ (ν − ν_l)`` (eq. 28).
- **ζ from the error** (eq. 30): ``ζ_min`` below ``d``, ``ζ_max`` above ``d ζ_max/ζ_min``,
  ``ζ_min ‖e‖/d`` between (continuous at both ends).

Pure numpy: arrays in, arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError
from control.params import PageWidget, tunable
from control.quatspline import quat_exp, quat_log
from control.rotations import (
    quat_conjugate_batch,
    quat_multiply_batch,
    quat_normalize_batch,
    quat_to_matrix_batch,
)
from control.ssdmp import SSDMP, DMPParams, DMPRollout, fit, fit_nu, nu_of, rbf_design, ridge_lstsq, rollout_compiled
from control.tank import tank_cue

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "EPS_Q_RAD2",
    "SAMPLE_V_M_S",
    "TANGENT_EPS",
    "CoachingParams",
    "CoachingTable",
    "FrameKind",
    "Cycle",
    "PACKED",
    "REPORTED",
    "cycle_tick",
    "pack",
    "first_table",
    "across_stiffness",
    "frenet_frames",
    "initial_covariance",
    "learn_cycle",
    "path_damping",
    "path_stiffness",
    "path_variances",
    "projector_frames",
    "reframe",
    "rho",
    "speed_step",
    "tabulate",
    "tangential_error",
    "update_nu",
    "update_orientation",
    "update_path",
    "zeta_of_error",
]

FrameKind = Literal["frenet", "projector"]
EPS_Q_RAD2 = 0.002  # ε of the orientation gains, rad²: k_q,max · ε_q is their k_o
SAMPLE_V_M_S = 0.05  # nominal path speed above which a sample drops all its error along the path
TANGENT_EPS = 1e-3  # m/s (nominal): below it eq. 27 takes the path frame's t as the direction of motion
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class CoachingParams:
    """The gains and thresholds of seed 004 §3-4, with the console's defaults (``docs/coaching.md``)."""

    k_x: float = tunable(
        50.0, name="coaching_k_x_N_per_m", lo=0.0, hi=2000.0, unit="N/m",
        doc="k_x: the stiffness along the path (eq. 24), low so that the operator sets the speed",
        page=PageWidget("Coaching k_x (N/m)", step=10.0),
    )  # fmt: skip
    k_o: float = tunable(
        1e-3, name="coaching_k_o_Nm", lo=1e-6, hi=1.0, unit="N·m",
        doc="k_o: the gain across the path (eq. 24), k_⊥ = k_o ρ/(Σ + ε)",
        page=PageWidget("Coaching k_o (mN·m)", lo=0.1, hi=10.0, step=0.1, scale=1e3),
    )  # fmt: skip
    eps: float = tunable(
        5e-7, name="coaching_eps_m2", lo=1e-9, hi=1e-2, unit="m²",
        doc="ε of eq. 24: k_o/ε is the largest stiffness across the path",
        page=PageWidget("Coaching ε (mm²)", lo=0.01, hi=10.0, step=0.01, scale=1e6),
    )  # fmt: skip
    k_init: float = tunable(
        100.0, name="coaching_k_init_N_per_m", lo=1.0, hi=2000.0, unit="N/m",
        doc="the stiffness across a path taught once (Σ_1 = s₀ I, s₀ = k_o/k_init − ε)",
    )  # fmt: skip
    k_q_max: float = tunable(
        5.0, name="coaching_k_q_max_Nm_per_rad", lo=0.0, hi=20.0, unit="N·m/rad",
        doc="the largest orientation stiffness (Σ_q → 0)",
    )  # fmt: skip
    k_q_init: float = tunable(
        0.8, name="coaching_k_q_init_Nm_per_rad", lo=0.01, hi=20.0, unit="N·m/rad",
        doc="the orientation stiffness of a path taught once",
    )  # fmt: skip
    rho_min: float = tunable(
        0.05, name="coaching_rho_min", lo=0.0, hi=1.0, unit="",
        doc="ρ at low speed (eq. 26): the across-path gains are scaled down to it",
        page=PageWidget("Coaching ρ_min", step=0.01),
    )  # fmt: skip
    v0: float = tunable(
        0.07, name="coaching_v0_m_per_s", lo=0.0, hi=1.0, unit="m/s",
        doc="v₀ of eq. 26: below it the path turns compliant (coaching)",
        page=PageWidget("Coaching v₀ (cm/s)", lo=0.0, hi=50.0, step=0.5, scale=100.0),
    )  # fmt: skip
    gamma3: float = tunable(
        0.01, name="coaching_gamma3_m_per_s", lo=1e-4, hi=1.0, unit="m/s",
        doc="γ₃ of eq. 26: the width of the transition at v₀",
    )  # fmt: skip
    zeta: float = tunable(
        0.4, name="coaching_zeta", lo=0.0, hi=1.0, unit="",
        doc="ζ of eq. 19-22, 28 in cooperation (fixed)",
        page=PageWidget("Coaching ζ", step=0.05),
    )  # fmt: skip
    zeta_min: float = tunable(
        0.4, name="coaching_zeta_min", lo=0.01, hi=1.0, unit="",
        doc="ζ_min of eq. 30 (coaching)", page=PageWidget("Coaching ζ_min", step=0.05),
    )  # fmt: skip
    zeta_max: float = tunable(
        0.8, name="coaching_zeta_max", lo=0.01, hi=1.0, unit="",
        doc="ζ_max of eq. 30 (coaching): the reference follows the handle at it",
        page=PageWidget("Coaching ζ_max", step=0.05),
    )  # fmt: skip
    d: float = tunable(
        0.02, name="coaching_d_m", lo=1e-4, hi=0.5, unit="m",
        doc="d of eq. 30: the error at which ζ starts to rise",
        page=PageWidget("Coaching d (cm)", lo=0.1, hi=10.0, step=0.1, scale=100.0),
    )  # fmt: skip
    lam: float = tunable(
        2000.0, name="coaching_lambda_per_m_s", lo=0.0, hi=1e5, unit="1/(m·s)",
        doc="λ of eq. 27: how fast ν follows the tangential error",
    )  # fmt: skip
    T_d: float = tunable(
        0.1, name="coaching_T_d_s", lo=0.0, hi=2.0, unit="s",
        doc="the derivative time that damps eq. 27 (d ln ν/dt = λ (e_xp + T_d ė_xp)); 0: as printed",
    )  # fmt: skip
    nu_min: float = tunable(
        0.2, name="coaching_nu_min", lo=0.01, hi=1.0, unit="",
        doc="the smallest speed scale ν (fastest)", page=PageWidget("Coaching ν_min", step=0.05),
    )  # fmt: skip
    nu_max: float = tunable(
        5.0, name="coaching_nu_max", lo=1.0, hi=100.0, unit="",
        doc="the largest speed scale ν (slowest)", page=PageWidget("Coaching ν_max", step=0.5),
    )  # fmt: skip
    k_speed_x: float = tunable(
        500.0, name="coaching_speed_k_x_N_per_m", lo=0.0, hi=5000.0, unit="N/m",
        doc="k_x while the speed is taught (eq. 29)",
    )  # fmt: skip
    k_speed_perp: float = tunable(
        2000.0, name="coaching_speed_k_perp_N_per_m", lo=0.0, hi=5000.0, unit="N/m",
        doc="k_y = k_z while the speed is taught (eq. 29)",
    )  # fmt: skip
    k_speed_q: float = tunable(
        5.0, name="coaching_speed_k_q_Nm_per_rad", lo=0.0, hi=20.0, unit="N·m/rad",
        doc="the orientation stiffness while the speed is taught (the paper's 200 scaled to the master's 3 N·m)",
    )  # fmt: skip
    frame: FrameKind = tunable(
        "frenet", name="coaching_frame",
        doc="the path frame: Frenet-Serret (eq. 23) or the eigenvectors of Σ across the path (projector)",
        page=PageWidget("Coaching frame"),
    )  # fmt: skip

    def __post_init__(self) -> None:
        vals = {
            f: getattr(self, f) for f in ("k_x", "k_o", "eps", "k_init", "k_q_max", "k_q_init", "gamma3", "d", "lam")
        }
        for name, v in vals.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be a finite number ≥ 0, got {v!r}")
        if not (self.eps > 0.0 and self.k_o > 0.0 and self.gamma3 > 0.0 and self.d > 0.0):
            raise ParameterError("k_o, eps, gamma3 and d must be > 0")
        if not (0.0 <= self.rho_min <= 1.0):
            raise ParameterError(f"rho_min must be in [0, 1], got {self.rho_min!r}")
        if not (0.0 < self.zeta_min <= self.zeta_max <= 1.0):
            raise ParameterError(f"0 < zeta_min ≤ zeta_max ≤ 1 needed, got {self.zeta_min!r}, {self.zeta_max!r}")
        if not (0.0 <= self.zeta <= 1.0):
            raise ParameterError(f"zeta must be in [0, 1], got {self.zeta!r}")
        if not (0.0 < self.nu_min <= 1.0 <= self.nu_max):
            raise ParameterError(f"nu_min ≤ 1 ≤ nu_max needed, got {self.nu_min!r}, {self.nu_max!r}")

    @property
    def s0(self) -> float:
        """The initial variance across the path, m² (``k_o/(s₀ + ε) = k_init``; 0 when ``k_init``
        is at or above the largest stiffness ``k_o/ε``, which a path taught once then starts at)."""
        return max(0.0, self.k_o / self.k_init - self.eps)

    @property
    def k_q_o(self) -> float:
        return self.k_q_max * EPS_Q_RAD2

    @property
    def s0_q(self) -> float:
        """The initial orientation variance, rad² (0 when ``k_q_init ≥ k_q_max``)."""
        return max(0.0, self.k_q_o / self.k_q_init - EPS_Q_RAD2)


def initial_covariance(T: int, s0: float) -> FloatArray:
    """Algorithm 1, line 2: ``Σ_1 = s₀ I`` at each of T samples (T, 3, 3)."""
    return np.broadcast_to(s0 * np.eye(3), (T, 3, 3)).copy()


# ---------------------------------------------------------------- the path frame (eq. 23)
def _complete(t: FloatArray) -> FloatArray:
    """Frames (n, 3, 3) ``[t n b]`` for unit tangents ``t`` (n, 3), ``b`` from a fixed up vector."""
    up = np.where(np.abs(t @ _UP)[:, None] > 0.9, np.array([1.0, 0.0, 0.0]), _UP)
    b = np.cross(t, up)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    n = np.cross(b, t)
    return np.stack([t, n, b], axis=2)


def _hold(valid: npt.NDArray[np.bool_]) -> npt.NDArray[np.intp]:
    """Each sample's index of the last valid one (the first valid one before it)."""
    idx = np.where(valid, np.arange(len(valid)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(valid))
    return np.where(idx < 0, first, idx)


def frenet_frames(dp: npt.ArrayLike, ddp: npt.ArrayLike, eps_v: float = 1e-3, eps_c: float = 1e-4) -> FloatArray:
    """Eq. 23: ``R_p = [t n b]`` (T, 3, 3) with ``t = ṗ/‖ṗ‖``, ``b = ṗ × p̈/‖ṗ × p̈‖``, ``n = b × t``;
    held where ``‖ṗ‖ < eps_v`` (m/s) or ``‖ṗ × p̈‖ < eps_c`` (m²/s³) (module docstring)."""
    v = np.asarray(dp, dtype=float)
    a = np.asarray(ddp, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or a.shape != v.shape:
        raise ParameterError(f"dp and ddp must be (T, 3), got {v.shape} and {a.shape}")
    speed = np.linalg.norm(v, axis=1)
    c = np.cross(v, a)
    cn = np.linalg.norm(c, axis=1)
    moving = speed >= eps_v
    valid = moving & (cn >= eps_c)
    if not moving.any():
        return np.broadcast_to(np.eye(3), (len(v), 3, 3)).copy()
    if not valid.any():  # a straight line: t only
        t = v[_hold(moving)] / speed[_hold(moving), None]
        return _complete(t)
    i = _hold(valid)
    t = v[i] / speed[i, None]
    b = c[i] / cn[i, None]
    n = np.cross(b, t)
    return np.stack([t, n, b], axis=2)


def path_variances(R: npt.ArrayLike, Sigma: npt.ArrayLike) -> FloatArray:
    """Eq. 25 (columns corrected): the variances across the path ``(Σ_path,yy, Σ_path,zz)`` (T, 2)
    of ``Σ_path = R_pᵀ Σ R_p``."""
    Ra, S = np.asarray(R, dtype=float), np.asarray(Sigma, dtype=float)
    Sp = np.swapaxes(Ra, 1, 2) @ S @ Ra
    return np.stack([Sp[:, 1, 1], Sp[:, 2, 2]], axis=1)


def projector_frames(R: npt.ArrayLike, Sigma: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The ``projector`` frames: ``[t u₁ u₂]`` (T, 3, 3) with ``u₁``, ``u₂`` the eigenvectors of
    ``Σ`` restricted to the plane across ``t`` (``R``'s first column), and their variances (T, 2)."""
    Ra, S = np.asarray(R, dtype=float), np.asarray(Sigma, dtype=float)
    NB = Ra[:, :, 1:]  # (T, 3, 2) a basis across t
    A = np.einsum("tji,tjk,tkl->til", NB, S, NB)  # (T, 2, 2)
    lam, V = np.linalg.eigh(A)
    U = np.einsum("tij,tjk->tik", NB, V)  # (T, 3, 2)
    t = Ra[:, :, 0]
    # keep the frame right-handed: u₂ = t × u₁
    u1 = U[:, :, 0]
    u2 = np.cross(t, u1)
    return np.stack([t, u1, u2], axis=2), lam


# ---------------------------------------------------------------- gains (eq. 18, 24, 26, 29)
def rho(v: npt.ArrayLike, v0: float, rho_min: float, gamma3: float) -> FloatArray:
    """Eq. 26 with ``γ₂ = 1``, ``γ₁ = (1 − ρ_min)/2``: ``ρ(v) ∈ [ρ_min, 1]``."""
    g1 = 0.5 * (1.0 - rho_min)
    out: FloatArray = g1 * (np.tanh((np.asarray(v, dtype=float) - v0) / gamma3) - 1.0) + 1.0
    return out


def across_stiffness(var: npt.ArrayLike, k_o: float, eps: float, rho_: npt.ArrayLike) -> FloatArray:
    """Eq. 24: ``k_⊥ = k_o ρ / (Σ_ii + ε)`` (..., 2) N/m for path variances ``var`` (..., 2) m²."""
    out: FloatArray = k_o * np.asarray(rho_, dtype=float)[..., None] / (np.asarray(var, dtype=float) + eps)
    return out


def path_stiffness(R: npt.ArrayLike, k: npt.ArrayLike) -> FloatArray:
    """Eq. 24 / 29 (columns corrected): ``K_p = R_p diag(k) R_pᵀ`` (..., 3, 3) for ``k`` (..., 3)."""
    Ra, ka = np.asarray(R, dtype=float), np.asarray(k, dtype=float)
    out: FloatArray = np.einsum("...ij,...j,...kj->...ik", Ra, ka, Ra)
    return out


def path_damping(R: npt.ArrayLike, k: npt.ArrayLike, mass: float) -> FloatArray:
    """Eq. 18 for ``Λ = m I``, ``D_ξ = I``: ``D = 2 √m K^½ = R_p diag(2 √(m k)) R_pᵀ`` (..., 3, 3)."""
    return path_stiffness(R, 2.0 * np.sqrt(mass * np.maximum(np.asarray(k, dtype=float), 0.0)))


# ---------------------------------------------------------------- speed (eq. 27-28)
def tangential_error(t: npt.ArrayLike, p_l: npt.ArrayLike, p_m: npt.ArrayLike) -> float:
    """Eq. 27's ``e_xp = tᵀ (p_l − p_m)`` (columns corrected): > 0 when the handle lags the path."""
    ta, pl, pm = np.asarray(t, dtype=float), np.asarray(p_l, dtype=float), np.asarray(p_m, dtype=float)
    return float(ta @ (pl - pm))


def speed_step(
    ln_nu: float, e_xp: float, lam: float, dt: float, nu_min: float, nu_max: float, T_d: float = 0.0, de_xp: float = 0.0
) -> float:
    """Eq. 27 integrated as ``ln ν``: ``d ln ν/dt = λ (e_xp + T_d ė_xp)`` (``ν̇ = λ ν e_xp`` for
    ``T_d = 0``), one explicit step of ``dt`` clipped to ``[ln ν_min, ln ν_max]``.

    Eq. 27 alone integrates the tangential error, and the phase it drives integrates ν back into
    that error: near a steady speed ``v`` the two make an undamped oscillator (``ω² = λ v``; the
    seed iterates eq. 27 "until it converges", which hides it). ``T_d`` adds the error's rate
    ``ė_xp = tᵀ(ṗ_l − ṗ_m)``, damping it critically at ``T_d = 2/√(λ v)`` (0.14 s for λ = 2,000
    at 0.1 m/s)."""
    return min(math.log(nu_max), max(math.log(nu_min), ln_nu + lam * (e_xp + T_d * de_xp) * dt))


def update_nu(nu_l: npt.ArrayLike, nu: npt.ArrayLike, zeta: npt.ArrayLike) -> FloatArray:
    """Eq. 28: ``ν_{l+1} = ν_l + ζ (ν − ν_l)`` (T,)."""
    nl = np.asarray(nu_l, dtype=float)
    out: FloatArray = nl + np.asarray(zeta, dtype=float) * (np.asarray(nu, dtype=float) - nl)
    return out


# ---------------------------------------------------------------- adaptation (eq. 19-22, 30)
def zeta_of_error(e_norm: npt.ArrayLike, zeta_min: float, zeta_max: float, d: float) -> FloatArray:
    """Eq. 30: ``ζ_min`` for ``‖e‖ < d``, ``ζ_max`` for ``‖e‖ > d ζ_max/ζ_min``, else ``ζ_min ‖e‖/d``."""
    e = np.asarray(e_norm, dtype=float)
    out: FloatArray = np.clip(zeta_min * e / d, zeta_min, zeta_max)
    return out


def update_path(
    p_l: npt.ArrayLike, Sigma: npt.ArrayLike, p_m: npt.ArrayLike, zeta: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Eq. 19-20: ``p_{l+1} = p_l + ζ Δp``, ``Σ_{l+1} = (1 − ζ)(Σ_l + ζ Δp Δpᵀ)``, ``Δp = p_m − p_l``;
    ``p_l``, ``p_m`` (T, 3), ``Σ`` (T, 3, 3), ``ζ`` (T,) or a scalar."""
    pl, pm, S = np.asarray(p_l, dtype=float), np.asarray(p_m, dtype=float), np.asarray(Sigma, dtype=float)
    z = np.broadcast_to(np.asarray(zeta, dtype=float), (len(pl),))
    dp = pm - pl
    p_new = pl + z[:, None] * dp
    S_new = (1.0 - z)[:, None, None] * (S + z[:, None, None] * np.einsum("ti,tj->tij", dp, dp))
    return p_new, S_new


def update_orientation(
    q_l: npt.ArrayLike, Sigma_q: npt.ArrayLike, q_m: npt.ArrayLike, zeta: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Eq. 21-22: ``q_{l+1} = exp(ζ ω/2) ∗ q_l``, ``Σ_{q,l+1} = (1 − ζ)(Σ_q + ζ ω ωᵀ)``,
    ``ω = 2 log(q_m ∗ q̄_l)`` (the shorter arc); ``q`` (T, 4) wxyz."""
    ql, qm = np.asarray(q_l, dtype=float), np.asarray(q_m, dtype=float)
    S = np.asarray(Sigma_q, dtype=float)
    z = np.broadcast_to(np.asarray(zeta, dtype=float), (len(ql),))
    rel = quat_normalize_batch(quat_multiply_batch(qm, quat_conjugate_batch(ql)), w_nonnegative=True)
    w = 2.0 * quat_log(rel)
    q_new = quat_normalize_batch(quat_multiply_batch(quat_exp(z[:, None] * w / 2.0), ql))
    S_new = (1.0 - z)[:, None, None] * (S + z[:, None, None] * np.einsum("ti,tj->tij", w, w))
    return q_new, S_new


# ---------------------------------------------------------------- a cycle's table (slow work)
@dataclass(frozen=True, eq=False)
class CoachingTable:
    """One cycle's reference over the nominal time ``t`` (T,) (``control.ssdmp`` rollout at ν ≡ 1),
    with the path frames of ``frame_kind``:
    ``p``, ``dp``, ``ddp`` (T, 3) (per nominal second), ``q`` (T, 4), ``R_ref`` (T, 3, 3) its rotations,
    ``omega`` (T, 3); the path frames ``frame`` (T, 3, 3); the variances across the path ``var``
    (T, 2) m²; ``var_q`` (T,) rad² (the mean eigenvalue of Σ_q); ``nu_l`` (T,) the learned speed
    scale; the covariances ``Sigma_p``, ``Sigma_q`` (T, 3, 3) and the DMP it rolls out."""

    dmp: SSDMP
    t: FloatArray
    s: FloatArray
    p: FloatArray
    dp: FloatArray
    ddp: FloatArray
    q: FloatArray
    R_ref: FloatArray
    omega: FloatArray
    frame: FloatArray
    var: FloatArray
    var_q: FloatArray
    nu_l: FloatArray
    Sigma_p: FloatArray
    Sigma_q: FloatArray
    frame_kind: FrameKind = "frenet"

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _smooth_cov(params: DMPParams, s: FloatArray, *Sigmas: FloatArray) -> list[FloatArray]:
    """Algorithm 1, line 13: the coefficients of each Σ (T, 3, 3) approximated by RBFs over ``s``
    (the forcing terms' basis; one design and one solve for all), then made positive
    semi-definite: eigenvalues clipped at 0 (:func:`_clip_psd`)."""
    A = rbf_design(params.n_basis, params.alpha_s, s)
    flat = np.concatenate([S.reshape(len(s), 9) for S in Sigmas], axis=1)
    sm_all = A @ ridge_lstsq(A, flat)
    out = []
    for k in range(len(Sigmas)):
        sm = sm_all[:, 9 * k : 9 * (k + 1)].reshape(-1, 3, 3)
        out.append(_clip_psd(0.5 * (sm + np.swapaxes(sm, 1, 2))))
    return out


def _clip_psd(sm: FloatArray) -> FloatArray:
    """Symmetric (T, 3, 3) with negative eigenvalues set to 0 (``V max(Λ, 0) Vᵀ``); a matrix that
    is positive definite (Sylvester: its leading minors > 0) is its own clip and is kept as it is,
    so only the others are decomposed (most of a learned Σ is definite: the batched eigh was most
    of a cycle's learning)."""
    a, b, c = sm[:, 0, 0], sm[:, 0, 1], sm[:, 0, 2]
    e, f, i = sm[:, 1, 1], sm[:, 1, 2], sm[:, 2, 2]
    m2 = a * e - b * b
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    bad = ~((a > 0.0) & (m2 > 0.0) & (det > 0.0))
    out: FloatArray = sm.copy()
    if bad.any():
        lam, V = np.linalg.eigh(sm[bad])
        out[bad] = np.einsum("tij,tj,tkj->tik", V, np.maximum(lam, 0.0), V)
    return out


def tabulate(
    dmp: SSDMP,
    roll: DMPRollout,
    Sigma_p: npt.ArrayLike,
    Sigma_q: npt.ArrayLike,
    frame: FrameKind = "frenet",
    nu_bounds: tuple[float, float] = (0.2, 5.0),
) -> CoachingTable:
    """A cycle's table from a rollout (T samples) and the covariances at its samples (T, 3, 3);
    the learned ν(s) held within ``nu_bounds`` (its RBF fit may ring past them where ν changed fast)."""
    Sp, Sq = np.asarray(Sigma_p, dtype=float), np.asarray(Sigma_q, dtype=float)
    T = len(roll.t)
    if Sp.shape != (T, 3, 3) or Sq.shape != (T, 3, 3):
        raise ParameterError(f"Sigma_p and Sigma_q must be ({T}, 3, 3), got {Sp.shape} and {Sq.shape}")
    R = frenet_frames(roll.dp, roll.ddp)
    if frame == "projector":
        R, var = projector_frames(R, Sp)
    else:
        var = path_variances(R, Sp)
    return CoachingTable(
        dmp=dmp,
        t=roll.t,
        s=roll.s,
        p=roll.p,
        dp=roll.dp,
        ddp=roll.ddp,
        q=roll.q,
        R_ref=quat_to_matrix_batch(roll.q),
        omega=roll.omega,
        frame=R,
        var=np.maximum(var, 0.0),
        var_q=np.trace(Sq, axis1=1, axis2=2) / 3.0,
        nu_l=np.clip(nu_of(dmp, roll.s), *nu_bounds),
        Sigma_p=Sp,
        Sigma_q=Sq,
        frame_kind=frame,
    )


def reframe(tab: CoachingTable, frame: FrameKind) -> CoachingTable:
    """The same table with the path frames and variances of another :data:`FrameKind`."""
    roll = DMPRollout(t=tab.t, s=tab.s, p=tab.p, dp=tab.dp, ddp=tab.ddp, q=tab.q, omega=tab.omega)
    return replace(tabulate(tab.dmp, roll, tab.Sigma_p, tab.Sigma_q, frame), nu_l=tab.nu_l)


@dataclass(frozen=True, eq=False)
class Cycle:
    """What one cycle measured, sampled at ticks: the nominal time ``t`` (n,) reached, the handle's
    ``p_m`` (n, 3) and ``q_m`` (n, 4), the speed scale ``nu`` (n,) and the learning factor ``zeta`` (n,)."""

    t: FloatArray
    p_m: FloatArray
    q_m: FloatArray
    nu: FloatArray
    zeta: FloatArray
    complete: bool = True  # the cycle ran from t' = 0 to τ (else it is learned up to its last sample)


def _on_grid(
    tab: CoachingTable, cyc: Cycle
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """The cycle's samples interpolated at the table's nominal times. A cycle starts at t' = 0 and a
    complete one runs to τ, so the first and last samples' values are held to the table's ends; past
    the last sample of an incomplete cycle ``ζ = 0`` (that part of the path is not changed)."""
    t = np.asarray(cyc.t, dtype=float)
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0.0])
    t = t[keep]
    sel = order[keep]

    def on(x: FloatArray) -> FloatArray:
        x = np.asarray(x, dtype=float)[sel]
        if x.ndim == 1:
            return np.interp(tab.t, t, x)
        return np.stack([np.interp(tab.t, t, x[:, j]) for j in range(x.shape[1])], axis=1)

    # a cycle starts at t' = 0 and a complete one ends at τ: its samples cover the table from its
    # start to its end (the first and last samples' values held to them; a ζ = 0 beyond them would
    # be a step in the learned path, which the refitted DMP overshoots)
    covered = np.ones(len(tab.t), bool) if cyc.complete else tab.t <= t[-1]
    zeta = np.where(covered, on(cyc.zeta), 0.0)
    q = on(_signed_like(cyc.q_m, tab.q, tab.t, t, sel))
    return on(cyc.p_m), quat_normalize_batch(q), on(cyc.nu), zeta, covered


def _signed_like(
    q: FloatArray, q_ref: FloatArray, t_ref: FloatArray, t: FloatArray, sel: npt.NDArray[np.intp]
) -> FloatArray:
    """The handle's quaternions with the sign of the path's nearest sample (so interpolation is on one arc)."""
    qa = np.asarray(q, dtype=float).copy()
    idx = np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)
    flip = np.einsum("ti,ti->t", qa[sel], q_ref[idx]) < 0.0
    qa[sel[flip]] *= -1.0
    return qa


def learn_cycle(
    tab: CoachingTable,
    cyc: Cycle,
    *,
    learn_path: bool = True,
    frame: FrameKind = "frenet",
    nu_bounds: tuple[float, float] = (0.2, 5.0),
) -> CoachingTable:
    """Algorithm 1, lines 11-13: the next cycle's table from this one and what the cycle measured.

    With ``learn_path`` the path and covariances are updated by eq. 19-22 with the cycle's ζ;
    the speed scale by eq. 28 in either case (the speed-teaching cycle learns ν only, ζ = 1 for
    it, ``learn_path=False``). Then the path is encoded into a new SS-DMP (``control.ssdmp.fit``),
    ``ν`` into its weights (``fit_nu``), Σ smoothed by RBFs, and the DMP rolled out again.
    """
    p_m, q_m, nu, zeta, covered = _on_grid(tab, cyc)
    if learn_path:
        p_new, Sp = update_path(tab.p, tab.Sigma_p, p_m, zeta)
        q_new, Sq = update_orientation(tab.q, tab.Sigma_q, q_m, zeta)
        nu_new = update_nu(tab.nu_l, np.where(covered, nu, tab.nu_l), zeta)
    else:
        p_new, Sp, q_new, Sq = tab.p, tab.Sigma_p, tab.q, tab.Sigma_q
        nu_new = np.where(covered, nu, tab.nu_l)
    nu_new = np.clip(nu_new, *nu_bounds)
    prm = tab.dmp.params
    dmp = fit([(tab.t, p_new, q_new)], prm)
    dmp = dmp.with_nu(fit_nu(prm, tab.s, nu_new))
    roll = rollout_compiled(dmp, len(tab.t))
    Sp_s, Sq_s = _smooth_cov(prm, tab.s, Sp, Sq)
    return tabulate(dmp, roll, Sp_s, Sq_s, frame, nu_bounds)


def first_table(
    demos: list[tuple[FloatArray, FloatArray, FloatArray]],
    params: CoachingParams,
    T: int = 2000,
    dmp_params: DMPParams = DMPParams(),
) -> CoachingTable:
    """Algorithm 1, lines 1-2: the SS-DMP of the taught path(s) ``(t, P, Q)`` and ``Σ_1 = s₀ I``."""
    dmp = fit(demos, dmp_params)
    roll = rollout_compiled(dmp, T)
    return tabulate(
        dmp,
        roll,
        initial_covariance(T, params.s0),
        initial_covariance(T, params.s0_q),
        params.frame,
    )


# ---------------------------------------------------------------- one tick of a cycle
#: the packed parameters of :func:`cycle_tick` (``pack``), in this order
PACKED = (
    "nu_min", "nu_max", "v0", "rho_min", "gamma3", "k_x", "k_o", "eps", "k_q_o", "eps_q", "k_speed_x",
    "k_speed_perp", "k_speed_q", "zeta", "zeta_min", "zeta_max", "d", "lam", "T_d", "mass", "inertia",
)  # fmt: skip
#: what :func:`cycle_tick` reports besides the cue, in this order
REPORTED = (
    "nu", "v", "rho", "k_x", "k_perp_y", "k_perp_z", "k_q", "zeta", "e_xp", "nu_l", "i", "speed_nominal",
    "p_l_x", "p_l_y", "p_l_z", "p_sample_x", "p_sample_y", "p_sample_z",
)  # fmt: skip


def pack(prm: CoachingParams, mass: float, inertia: float) -> FloatArray:
    """:data:`PACKED` of ``prm`` and the handle's ``mass`` (kg) and rotational ``inertia`` (kg·m²)."""
    vals = {
        **{f: float(getattr(prm, f)) for f in PACKED if hasattr(prm, f)},
        "k_q_o": prm.k_q_o,
        "eps_q": EPS_Q_RAD2,
        "mass": float(mass),
        "inertia": float(inertia),
    }
    return np.array([vals[f] for f in PACKED])


def cycle_tick(
    tab: CoachingTable,
    tp: float,
    u: float,
    P: npt.ArrayLike,
    speed_gains: bool,
    coaching: bool,
    advance: bool,
    fade: float,
    K_prev: npt.ArrayLike,
    e_prev: npt.ArrayLike,
    E: float,
    E_max: float,
    p_m: npt.ArrayLike,
    R_m: npt.ArrayLike,
    v_m: npt.ArrayLike,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray, float, float, float, FloatArray]:
    """One tick of a cycle at the nominal time ``tp`` with the speed correction ``u = ln ν − ln ν_l``:
    the reference (linear between the table's samples, the frame and gains at the nearer one), ν
    and ρ (eq. 26), the gains (eq. 24 or, with ``speed_gains``, eq. 29; zero while ``coaching`` at
    ``ζ = ζ_max``: the reference follows the handle), the cue through the tank (``τ = K e + fade ·
    D (ẋ_l − ẋ_m)``), and, with ``advance``, eq. 27's step and the phase's. Returns ``(τ, K, e, E,
    u, tp, reported)`` (:data:`REPORTED`; ``p_sample`` is the handle's position without its error
    along the path, ``p_m + w e_xp t``, what the cycle learns from, with ``w`` from 0 where the path
    stands to 1 at :data:`SAMPLE_V_M_S`). The tick calls
    ``control.coaching_kernel.cycle_tick``; this is its reference (``P`` is :func:`pack`'s)."""
    Pa = dict(zip(PACKED, np.asarray(P, dtype=float).tolist(), strict=True))
    T = len(tab.t)
    x = min(tp / tab.duration, 1.0) * (T - 1)
    i0 = min(int(x), T - 2)
    a = x - i0
    i = i0 + (1 if a >= 0.5 else 0)
    p_l = tab.p[i0] + a * (tab.p[i0 + 1] - tab.p[i0])
    dp = tab.dp[i0] + a * (tab.dp[i0 + 1] - tab.dp[i0])
    nu_l = float(tab.nu_l[i0] + a * (tab.nu_l[i0 + 1] - tab.nu_l[i0]))
    nu_l = min(Pa["nu_max"], max(Pa["nu_min"], nu_l))
    ln_nu = min(math.log(Pa["nu_max"]), max(math.log(Pa["nu_min"]), math.log(nu_l) + u))
    nu = math.exp(ln_nu)
    R_p = tab.frame[i]
    sn = float(np.linalg.norm(dp))
    v = sn / nu
    r = float(rho(v, Pa["v0"], Pa["rho_min"], Pa["gamma3"]))
    e_p = p_l - np.asarray(p_m, dtype=float)
    if speed_gains:
        k = np.array([Pa["k_speed_x"], Pa["k_speed_perp"], Pa["k_speed_perp"]])
        k_q = Pa["k_speed_q"]
        zeta = 1.0
    else:
        kp = Pa["k_o"] * r / (tab.var[i] + Pa["eps"])
        k = np.array([Pa["k_x"], kp[0], kp[1]])
        k_q = Pa["k_q_o"] * r / (float(tab.var_q[i]) + Pa["eps_q"])
        zeta = Pa["zeta"]
        if coaching:
            zeta = float(zeta_of_error(float(np.linalg.norm(e_p)), Pa["zeta_min"], Pa["zeta_max"], Pa["d"]))
            if zeta >= Pa["zeta_max"] - 1e-12:
                k = np.zeros(3)
                k_q = 0.0
    K6 = np.zeros((6, 6))
    B6 = np.zeros((6, 6))
    K6[:3, :3] = path_stiffness(R_p, k)
    B6[:3, :3] = path_damping(R_p, k, Pa["mass"])
    K6[3:, 3:] = k_q * np.eye(3)
    B6[3:, 3:] = 2.0 * math.sqrt(Pa["inertia"] * k_q) * np.eye(3)
    v_d = np.concatenate([dp, tab.omega[i]]) / nu
    tau, K, e, E_new = tank_cue(p_l, tab.R_ref[i], v_d, K6, B6, fade, K_prev, e_prev, E, E_max, p_m, R_m, v_m, dt)
    # eq. 27 along the direction of motion (the frame's t where the path barely moves: the frame is
    # held where ‖ṗ × p̈‖ is small, e.g. while the path accelerates out of its start)
    t_ = dp / sn if sn > TANGENT_EPS else R_p[:, 0]
    e_xp = float(t_ @ e_p)
    u_new, tp_new = u, tp
    if advance:
        de_xp = float(t_ @ (dp / nu - np.asarray(v_m, dtype=float)[:3]))
        ln_new = speed_step(ln_nu, e_xp, Pa["lam"], dt, Pa["nu_min"], Pa["nu_max"], Pa["T_d"], de_xp)
        u_new = ln_new - math.log(nu_l)
        tp_new = tp + dt / nu
    # the handle without its error along the path, where the path moves; at its ends, where the
    # reference stands (nominal speed below SAMPLE_V_M_S), that error is the path ending elsewhere
    w = min(1.0, sn / SAMPLE_V_M_S)
    p_sample = np.asarray(p_m, dtype=float) + w * e_xp * t_
    rep = np.array([nu, v, r, k[0], k[1], k[2], k_q, zeta, e_xp, nu_l, float(i), sn, *p_l, *p_sample])
    return tau, K, e, E_new, u_new, tp_new, rep
