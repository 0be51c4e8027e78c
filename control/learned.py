"""Seed 003 (``shared/seeds/003_5d1ee983a63b0ac1.txt``): the demonstrated trajectory distribution,
its cue's stiffness and damping, and the information gain of a new execution (eq. 8-16).

Pure numpy: arrays in, arrays out. Shapes: ``N`` demonstrations, ``T`` time steps, context
dimension ``k`` (the target object's position, 3), state dimension ``d`` (6: position and the
rotation vector of :func:`pose_features`).

- **Locality weights** (eq. 8): ``w_i = exp(−‖s_i − s_test‖² / h)``.
- **LWR** (eq. 9): the printed solution ``[a_tᵀ; A_t] = (SᵀWS + λI)⁻¹ SᵀWX_t`` stacks the bias row on
  top; read it so that eq. 9, ``E[x(t) | s] = A_t s + a_t``, holds (``A_t`` is d × k). It penalises
  the bias too, and with identical contexts ``SᵀWS`` is singular: :func:`lwr_fit` centres the contexts
  on their weighted mean and leaves the bias unpenalised, which is the same ridge regression
  without a penalty on ``a_t``. With one context (all the same) ``A_t = 0`` and the prediction is the
  weighted mean of the demonstrations.
- **Covariance** (eq. 10) as written: the weighted residuals around each sample's prediction
  ``μ^i = A_t s^i + a_t``, plus :data:`SIGMA_FLOOR` ``· I`` so that Σ is never singular.
- **Stiffness** (eq. 12-13): ``K = V k₀ e^(−α S) Vᵀ`` from the eigen-decomposition ``Σ = V S Vᵀ``, a
  scalar ``k₀`` per block (per-axis gains would jump when eigenvalues reorder over t).
- **Damping** (eq. 14): printed as ``2 (M^-½ K M^-½)^½``, which has units of 1/s; the critically
  damped damping is ``B = 2 M^½ (M^-½ K M^-½)^½ M^½`` (= ``2 √(m K)`` for ``M = m I``).
- **Passivity of the varying stiffness**: K(t) changes along the path, and a stiffer spring at the
  same stretch stores more energy: ``½ eᵀ ΔK e`` from nowhere. ``control.tank.stiffness_tank`` lets a change
  spend only what an energy tank holds, the tank filled by the damper's dissipation with the lower
  bound of ``control/pspm.py`` (``∫ ėᵀBė dt ≥ ‖Δe‖²_B / Δt``); a softening refills it.
- **Information gain** (eq. 15-16): the joint Gaussian of ``[s; x(t)]`` over a dataset per t
  (maximum likelihood, plus the floor), and ``Σ_t D_KL(N_D' ‖ N_D)`` with ``D' = D ∪ D_new``.

Orientation: the paper's Euler angles φ and T(φ) are replaced by the rotation vector of R
relative to a rest orientation, in the world frame (:func:`pose_features`), whose errors are
world-frame rotation vectors (``docs/conventions.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError
from control.params import PageWidget, tunable
from control.rotations import exp_so3, log_so3
from control.tank import tank_cue

FloatArray = npt.NDArray[np.float64]

#: δ of Σ + δI (eq. 10, 15): 1e-8 (a 0.1 mm or 0.1 mrad standard deviation), so that Σ is never singular
SIGMA_FLOOR = 1e-8

__all__ = [
    "SIGMA_FLOOR",
    "LwrFit",
    "damping",
    "information_gain",
    "joint_gaussian",
    "kl_gaussian",
    "locality_weights",
    "lwr_fit",
    "tracking_error",
    "pose_features",
    "resample",
    "stiffness",
    "cue_step",
    "AggregatePolicy",
    "AggregationParams",
    "LearnedParams",
    "LearnedTable",
    "impedance_cue",
    "phase_index",
    "project_phase",
    "tabulate",
]


def locality_weights(S: npt.ArrayLike, s_test: npt.ArrayLike, h: float) -> FloatArray:
    """Eq. 8: ``w_i = exp(−(s_i − s_test)ᵀ(s_i − s_test) / h)`` for the N contexts ``S`` (N, k)."""
    if not (h > 0.0 and np.isfinite(h)):
        raise ParameterError(f"the bandwidth h must be > 0, got {h!r}")
    diff = np.asarray(S, dtype=float) - np.asarray(s_test, dtype=float)[None, :]
    out: FloatArray = np.exp(-np.einsum("nk,nk->n", diff, diff) / h)
    return out


@dataclass(frozen=True)
class LwrFit:
    """The local linear model of every time step (eq. 9-10) at one query's weights.

    ``A`` (T, d, k), ``a`` (T, d): ``E[x(t) | s] = A_t s + a_t``; ``cov`` (T, d, d): eq. 10 plus the floor.
    """

    A: FloatArray
    a: FloatArray
    cov: FloatArray

    def mean(self, s: npt.ArrayLike) -> FloatArray:
        """Eq. 9 at context ``s`` (k,): (T, d)."""
        out: FloatArray = np.einsum("tdk,k->td", self.A, np.asarray(s, dtype=float)) + self.a
        return out


def lwr_fit(S: npt.ArrayLike, X: npt.ArrayLike, w: npt.ArrayLike, ridge: float) -> LwrFit:
    """Weighted ridge regression of the states ``X`` (N, T, d) on the contexts ``S`` (N, k) with the
    weights ``w`` (N,), every time step at once (module docstring: centred, bias unpenalised)."""
    S = np.asarray(S, dtype=float)
    X = np.asarray(X, dtype=float)
    w = np.asarray(w, dtype=float)
    if S.ndim != 2 or X.ndim != 3 or w.shape != (S.shape[0],) or X.shape[0] != S.shape[0]:
        raise ParameterError(f"shapes S {S.shape}, X {X.shape}, w {w.shape}: want (N, k), (N, T, d), (N,)")
    if not ridge >= 0.0:
        raise ParameterError(f"the ridge must be ≥ 0, got {ridge!r}")
    W = float(w.sum())
    if not W > 0.0:
        raise ParameterError("the weights sum to 0: no demonstration near this context")
    k = S.shape[1]
    s_bar = w @ S / W  # (k,)
    x_bar = np.einsum("n,ntd->td", w, X) / W  # (T, d)
    Sc = S - s_bar
    G = Sc.T @ (w[:, None] * Sc) + ridge * np.eye(k)  # (k, k)
    C = np.einsum("n,nk,ntd->tdk", w, Sc, X - x_bar[None])  # Xcᵀ W Sc, per t: (T, d, k)
    A = np.linalg.solve(G.T, C.reshape(-1, k).T).T.reshape(C.shape) if k else C
    a = x_bar - np.einsum("tdk,k->td", A, s_bar)
    mu_i = np.einsum("tdk,nk->ntd", A, S) + a[None]  # each sample's prediction μ^i(t)
    r = X - mu_i
    cov = np.einsum("n,nti,ntj->tij", w, r, r) / W + SIGMA_FLOOR * np.eye(X.shape[2])
    return LwrFit(A=A, a=a, cov=cov)


def _sym_fn(M: FloatArray, fn: np.ufunc | object) -> FloatArray:
    """``V f(S) Vᵀ`` of symmetric matrices ``M`` (..., n, n) with eigenvalues ``S``."""
    s, V = np.linalg.eigh(M)
    fs = fn(s)  # type: ignore[operator]
    out: FloatArray = np.einsum("...ij,...j,...kj->...ik", V, fs, V)
    return out


def stiffness(cov: npt.ArrayLike, k0: float, alpha: float) -> FloatArray:
    """Eq. 12-13: ``K = V k₀ e^(−α S) Vᵀ`` for covariance blocks ``cov`` (..., 3, 3)."""
    if not (k0 > 0.0 and alpha > 0.0):
        raise ParameterError(f"k0 and alpha must be > 0, got {k0!r}, {alpha!r}")
    c = np.asarray(cov, dtype=float)
    c = 0.5 * (c + np.swapaxes(c, -1, -2))
    return _sym_fn(c, lambda s: k0 * np.exp(-alpha * np.maximum(s, 0.0)))


def damping(K: npt.ArrayLike, mass: float | npt.ArrayLike) -> FloatArray:
    """Eq. 14, corrected (module docstring): ``B = 2 M^½ (M^-½ K M^-½)^½ M^½``; ``mass`` a scalar
    (``M = m I``) or an SPD matrix."""
    Kf = np.asarray(K, dtype=float)
    n = Kf.shape[-1]
    M = np.asarray(mass, dtype=float)
    M = M * np.eye(n) if M.ndim == 0 else M
    if np.any(np.linalg.eigvalsh(M) <= 0.0):
        raise ParameterError("the inertia must be positive definite")
    Mh = _sym_fn(M, np.sqrt)
    Mih = _sym_fn(M, lambda s: 1.0 / np.sqrt(s))
    inner = Mih @ Kf @ Mih
    inner = 0.5 * (inner + np.swapaxes(inner, -1, -2))
    root = _sym_fn(inner, lambda s: np.sqrt(np.maximum(s, 0.0)))
    out: FloatArray = 2.0 * Mh @ root @ Mh
    return out


def kl_gaussian(mu1: npt.ArrayLike, S1: npt.ArrayLike, mu0: npt.ArrayLike, S0: npt.ArrayLike) -> float:
    """``D_KL(N(μ₁, Σ₁) ‖ N(μ₀, Σ₀))`` = ½ (log det Σ₀/det Σ₁ − n + tr(Σ₀⁻¹Σ₁) + (μ₀−μ₁)ᵀΣ₀⁻¹(μ₀−μ₁))
    (eq. 16's summand, with ``N₁ = N_D'`` and ``N₀ = N_D``)."""
    S0 = np.asarray(S0, dtype=float)
    S1 = np.asarray(S1, dtype=float)
    d = np.asarray(mu0, dtype=float) - np.asarray(mu1, dtype=float)
    n = S0.shape[0]
    _, ld0 = np.linalg.slogdet(S0)
    _, ld1 = np.linalg.slogdet(S1)
    S0_inv_S1 = np.linalg.solve(S0, S1)
    maha = float(d @ np.linalg.solve(S0, d))
    return float(0.5 * (ld0 - ld1 - n + np.trace(S0_inv_S1) + maha))


def joint_gaussian(S: npt.ArrayLike, X: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Eq. 15: the Gaussian of ``[s; x(t)]`` over a dataset, per t: means (T, k+d), covariances
    (T, k+d, k+d) (maximum likelihood, plus the floor)."""
    S = np.asarray(S, dtype=float)
    X = np.asarray(X, dtype=float)
    N, T, _ = X.shape
    Z = np.concatenate([np.broadcast_to(S[:, None, :], (N, T, S.shape[1])), X], axis=2)
    mu = Z.mean(axis=0)
    r = Z - mu[None]
    cov = np.einsum("nti,ntj->tij", r, r) / N + SIGMA_FLOOR * np.eye(Z.shape[2])
    return mu, cov


def information_gain(S: npt.ArrayLike, X: npt.ArrayLike, S_new: npt.ArrayLike, X_new: npt.ArrayLike) -> float:
    """Eq. 16: ``I(D, D_new) = Σ_t D_KL(N_D'(t) ‖ N_D(t))``, ``D' = D ∪ D_new`` (0 when D_new is empty)."""
    S_new = np.asarray(S_new, dtype=float)
    if len(S_new) == 0:
        return 0.0
    mu_d, cov_d = joint_gaussian(S, X)
    mu_n, cov_n = joint_gaussian(np.vstack([np.asarray(S, float), S_new]), np.concatenate([X, X_new]))
    return float(sum(kl_gaussian(mu_n[t], cov_n[t], mu_d[t], cov_d[t]) for t in range(len(mu_d))))


def resample(t: npt.ArrayLike, x: npt.ArrayLike, T: int) -> FloatArray:
    """A demonstration's samples ``x`` (n, d) at increasing times ``t`` (n,) at ``T`` uniform times
    from its first to its last (linear interpolation): the time index of eq. 6-7."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if len(t) < 2 or T < 2 or not np.all(np.diff(t) > 0):
        raise ParameterError("resampling needs at least 2 samples at increasing times, and T ≥ 2")
    grid = np.linspace(t[0], t[-1], T)
    return np.stack([np.interp(grid, t, x[:, j]) for j in range(x.shape[1])], axis=1)


def pose_features(p: npt.ArrayLike, R: npt.ArrayLike, R_rest: npt.ArrayLike) -> FloatArray:
    """``x_M = (p, log(R R_restᵀ))``: the position and the world-frame rotation vector from the rest
    orientation (instead of the paper's Euler angles)."""
    R = np.asarray(R, dtype=float)
    phi = log_so3(R @ np.asarray(R_rest, dtype=float).T)
    return np.concatenate([np.asarray(p, dtype=float), phi])


@dataclass(frozen=True)
class LearnedParams:
    """The learned cue's gains (the issue's starting values): ``K_p0`` N/m (above the 300 N/m hand
    spring, so the handle's offset shows), ``alpha_p`` m⁻², ``K_phi0`` N·m/rad, ``alpha_phi`` rad⁻²,
    the kernel bandwidth ``h`` m², the ``ridge`` of eq. 9 and ``T`` time steps (the session
    resamples the demonstrations to it when the mode is entered and when it is tuned)."""

    K_p0: float = tunable(
        500.0,
        name="learned_K_p0_N_per_m",
        lo=0.0,
        hi=2000.0,
        unit="N/m",
        doc="k_0 of the position stiffness (eq. 13)",
        page=PageWidget("Learned K_p0 (N/m)", step=10.0),
    )
    alpha_p: float = tunable(
        5e3,
        name="learned_alpha_p_per_m2",
        lo=1.0,
        hi=1e6,
        unit="1/m²",
        doc="α of the position stiffness (eq. 13)",
        page=PageWidget("Learned α_p (1/m²)", lo=100.0, hi=5e4, step=100.0),
    )
    K_phi0: float = tunable(
        5.0,
        name="learned_K_phi0_Nm_per_rad",
        lo=0.0,
        hi=20.0,
        unit="N·m/rad",
        doc="k_0 of the orientation stiffness (eq. 13)",
        page=PageWidget("Learned K_φ0 (N·m/rad)", step=0.1),
    )
    alpha_phi: float = tunable(
        100.0,
        name="learned_alpha_phi_per_rad2",
        lo=0.1,
        hi=1e5,
        unit="1/rad²",
        doc="α of the orientation stiffness (eq. 13)",
        page=PageWidget("Learned α_φ (1/rad²)", lo=1.0, hi=2000.0, step=1.0),
    )
    h: float = tunable(
        0.01,
        name="learned_h_m2",
        lo=1e-5,
        hi=10.0,
        unit="m²",
        doc="bandwidth of the locality weights (eq. 8)",
        page=PageWidget("Learned h (cm²)", lo=1.0, hi=1000.0, step=1.0, scale=1e4),
    )
    ridge: float = tunable(1e-6, name="learned_ridge", lo=0.0, hi=10.0, unit="", doc="ridge λ of the LWR (eq. 9)")
    T: int = tunable(
        200,
        name="learned_T",
        lo=20,
        hi=2000,
        unit="steps",
        doc="time steps the demonstrations are resampled to (§IV); a change reloads them",
        page=PageWidget("Learned T (steps)", step=10.0),
    )

    def __post_init__(self) -> None:
        for name in ("K_p0", "K_phi0"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("alpha_p", "alpha_phi", "h"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be a finite number > 0, got {v!r}")
        if not (np.isfinite(self.ridge) and self.ridge >= 0):
            raise ParameterError(f"ridge must be ≥ 0, got {self.ridge!r}")
        if not (isinstance(self.T, int) and self.T >= 2):
            raise ParameterError(f"T must be an integer ≥ 2, got {self.T!r}")


AggregatePolicy = Literal["threshold", "always"]


@dataclass(frozen=True)
class AggregationParams:
    """Algorithm 1's aggregation: an execution joins the dataset when its information gain (eq. 16,
    nats) exceeds ``I0`` (``policy`` ``threshold``), or always (``always``: the paper's run, §VI)."""

    I0: float = tunable(
        5.0,
        name="learned_I0",
        lo=0.0,
        hi=1e6,
        unit="nat",
        doc="information-gain threshold I_0 (Algorithm 1)",
        page=PageWidget("Learned I_0 (nats)", lo=0.0, hi=1000.0, step=1.0),
    )
    policy: AggregatePolicy = tunable(
        "threshold",
        name="learned_aggregate",
        doc="aggregate an execution when I > I_0 (threshold) or always (the paper's experiment)",
        page=PageWidget("Learned aggregation"),
    )

    def aggregates(self, gain: float) -> bool:
        return self.policy == "always" or gain > self.I0


@dataclass(frozen=True)
class LearnedTable:
    """The distribution at one context, tabulated over the T steps (slow work; the tick looks it up):
    ``mean`` (T, 6) ``(p, φ)``; ``v_d`` (T, 6) its rate per second of phase; ``cov`` (T, 6, 6); the
    gains ``K_p``, ``B_p``, ``K_phi``, ``B_phi`` (T, 3, 3)."""

    mean: FloatArray
    v_d: FloatArray
    cov: FloatArray
    K_p: FloatArray
    B_p: FloatArray
    K_phi: FloatArray
    B_phi: FloatArray
    duration_s: float = field(default=1.0)


def tabulate(
    S: npt.ArrayLike,
    X: npt.ArrayLike,
    durations_s: npt.ArrayLike,
    s_test: npt.ArrayLike,
    params: LearnedParams,
    mass_kg: float,
    inertia: npt.ArrayLike,
) -> LearnedTable:
    """Fit eq. 8-10 at ``s_test`` and the gains of eq. 12-14 at every step. The phase's duration is
    the weighted mean of the demonstrations' (``durations_s``); ``inertia`` (3,) or (3, 3) is the
    handle's rotational inertia (``M_φ`` of eq. 14), ``mass_kg`` its mass (``M_p = m I``)."""
    w = locality_weights(S, s_test, params.h)
    fit = lwr_fit(S, X, w, params.ridge)
    mean = fit.mean(s_test)
    duration = float(np.asarray(durations_s, dtype=float) @ w / w.sum())
    v_d = np.gradient(mean, axis=0) * (mean.shape[0] - 1) / max(duration, 1e-6)
    K_p = stiffness(fit.cov[:, :3, :3], params.K_p0, params.alpha_p)
    K_phi = stiffness(fit.cov[:, 3:, 3:], params.K_phi0, params.alpha_phi)
    I = np.asarray(inertia, dtype=float)
    I = np.diag(I) if I.ndim == 1 else I
    return LearnedTable(
        mean=mean,
        v_d=v_d,
        cov=fit.cov,
        K_p=K_p,
        B_p=damping(K_p, mass_kg),
        K_phi=K_phi,
        B_phi=damping(K_phi, I),
        duration_s=duration,
    )


def phase_index(elapsed_s: float, duration_s: float, T: int) -> int:
    """The step of the table at ``elapsed_s`` into an execution: time scaled by the demonstrations'
    mean duration, held at the last step."""
    if not duration_s > 0:
        return T - 1
    return int(min(T - 1, max(0, round(elapsed_s / duration_s * (T - 1)))))


def tracking_error(x_d: npt.ArrayLike, p_m: npt.ArrayLike, R_m: npt.ArrayLike, R_rest: npt.ArrayLike) -> FloatArray:
    """``e = x_d − x_M`` (6,) for the mean ``x_d = (p_d, φ_d)`` of a step: the position error and the
    world-frame rotation error ``log(R_d R_mᵀ)`` with ``R_d = exp(φ_d) R_rest``."""
    x_d = np.asarray(x_d, dtype=float)
    R_d = exp_so3(x_d[3:]) @ np.asarray(R_rest, dtype=float)
    return np.concatenate([x_d[:3] - np.asarray(p_m, dtype=float), log_so3(R_d @ np.asarray(R_m, dtype=float).T)])


def cue_step(
    x_d: npt.ArrayLike,
    v_d: npt.ArrayLike,
    K_i: npt.ArrayLike,
    B_i: npt.ArrayLike,
    fade: float,
    K_prev: npt.ArrayLike,
    e_prev: npt.ArrayLike,
    E: float,
    E_max: float,
    p_m: npt.ArrayLike,
    R_m: npt.ArrayLike,
    v_m: npt.ArrayLike,
    R_rest: npt.ArrayLike,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """One tick of the learned cue (eq. 11) with the step's mean ``x_d``, its rate ``v_d`` and gains
    ``K_i``, ``B_i`` (6 × 6, ``blockdiag(K_p, K_φ)``, ``blockdiag(B_p, B_φ)``) scaled by ``fade``:
    the stiffness moves toward ``fade · K_i`` through the energy tank (:func:`stiffness_tank`), the
    damping is ``fade · B_i``; returns ``(τ, K, e, E)``. The tick calls the compiled
    ``control.kernels.tank_cue`` (with ``R_d = exp(x_d[3:]) R_rest``); this is its reference."""
    x_d = np.asarray(x_d, dtype=float)
    R_d = exp_so3(x_d[3:]) @ np.asarray(R_rest, dtype=float)
    return tank_cue(x_d[:3], R_d, v_d, K_i, B_i, fade, K_prev, e_prev, E, E_max, p_m, R_m, v_m, dt)


def project_phase(mean_p: npt.ArrayLike, p: npt.ArrayLike, i_prev: int, window: int) -> int:
    """The phase by projection onto the mean path: the step in ``[i_prev, i_prev + window]`` whose
    mean position (``mean_p`` (T, 3)) is nearest ``p``; never back (an operator who stops holds the
    phase; one who hurries moves it on at most ``window`` steps a call)."""
    mean_p = np.asarray(mean_p, dtype=float)
    hi = min(len(mean_p), i_prev + window + 1)
    d = mean_p[i_prev:hi] - np.asarray(p, dtype=float)
    return int(i_prev + np.argmin(np.einsum("ij,ij->i", d, d)))


def impedance_cue(
    table: LearnedTable,
    i: int,
    p_m: npt.ArrayLike,
    R_m: npt.ArrayLike,
    v_m: npt.ArrayLike,
    R_rest: npt.ArrayLike,
    K_p: npt.ArrayLike | None = None,
    K_phi: npt.ArrayLike | None = None,
) -> FloatArray:
    """Eq. 11 at step ``i``: ``τ = B ė + K e`` (6,) on the handle, ``e`` of :func:`tracking_error` and
    ``ė = ẋ_d − v_m``. The ``M ẍ_d`` term is dropped: the handle weighs 0.5 kg and the mean's second
    differences are noise (``docs/conventions.md``). ``K_p``, ``K_phi``: the gains as a tank let
    them change (:func:`stiffness_tank`; default: the table's)."""
    e = tracking_error(table.mean[i], p_m, R_m, R_rest)
    de = table.v_d[i] - np.asarray(v_m, dtype=float)
    Kp = table.K_p[i] if K_p is None else np.asarray(K_p, dtype=float)
    Kr = table.K_phi[i] if K_phi is None else np.asarray(K_phi, dtype=float)
    return np.concatenate([Kp @ e[:3] + table.B_p[i] @ de[:3], Kr @ e[3:] + table.B_phi[i] @ de[3:]])
