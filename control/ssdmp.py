"""Seed 004 (``shared/seeds/004_6646ede20974ff89.txt``) §2: speed-scaled dynamic movement primitives.

Notation (eq. 2-10): phase ``s`` (1 → ``s_min``), positions ``p`` (3,) m with the auxiliary ``z``,
unit quaternions ``q`` (4,) wxyz with the auxiliary ``η`` (3,), goals ``g_p``, ``g_o``, the nominal
duration ``τ`` s, ``M`` radial basis functions ``Ψ_i(s) = exp(−h_i (s − c_i)²)`` with weights
``w_{i,p}``, ``w_{i,o}`` (M, 3) and the speed scale ``ν(s) = 1 + Σ v_j Ψ_j / Σ Ψ_j`` (eq. 10,
``M_v`` functions)::

    ν τ ż = α_z (β_z (g_p − p) − z) + f_p(s)              (eq. 2, parenthesis corrected)
    ν τ ṗ = z                                                (eq. 3)
    ν τ η̇ = α_z (β_z 2 log(g_o ∗ q̄) − η) + f_o(s)         (eq. 4)
    ν τ q̇ = ½ η ∗ q                                          (eq. 5)
    ν τ ṡ = −α_s s                                           (eq. 6)
    f(s) = Σ w_i Ψ_i(s) / Σ Ψ_i(s) · s                       (eq. 7-9)

- The printed eq. 2 closes its parenthesis after ``+ f_p(s)``, which would damp the forcing term
  with ``α_z``; the DMP of Ude et al. 2014 that it extends adds ``f`` outside, as above.
- ``log`` and ``exp`` are the quaternion maps of eq. 15-16 (``control.quatspline.quat_log`` and
  ``quat_exp``: ``2 log(q)`` is the rotation vector). With ``τ q̇ = ½ η ∗ q`` the angular velocity
  ``ω = η/τ`` is in the world frame.
- ``α_s = −ln s_min``: at ``ν ≡ 1`` the phase reaches ``s_min`` (Algorithm 1: "while s > s_min")
  after exactly ``τ``.
- **Warped time.** ``ν`` multiplies every equation, so an SS-DMP is the DMP at ``ν ≡ 1`` run in the
  nominal time ``t'`` with ``dt' = dt/ν``. :func:`rollout` tabulates it over ``t' ∈ [0, τ]`` (slow
  work); a cycle advances along the table at the rate ``1/ν`` (``control.coaching``). In real time
  the reference's velocity is ``ṗ(t')/ν`` (the ``ν̇`` term of the acceleration is left out).
- **Learning** (:func:`fit`): the weights by least squares from one or more demonstrations, each
  sampled at its own times with its own duration ``τ_d`` as the DMP's ``τ`` for its targets
  ``f_p = τ_d² p̈ − α_z(β_z(g_p − p) − τ_d ṗ)`` and ``f_o = τ_d² ω̇ − α_z(β_z 2 log(g_o ∗ q̄) − τ_d ω)``;
  ``τ``, ``p_0``, ``g_p`` are the demonstrations' means (the orientations the first one's). ``ν(s)``
  starts at 1 (``v_j = 0``) and is learned from samples (:func:`fit_nu`, eq. 28's regression).

Pure numpy: arrays in, arrays out. ``control.dmp_kernel.dmp_rollout`` is :func:`rollout`'s compiled twin.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError
from control.quatspline import quat_exp, quat_log
from control.rotations import quat_conjugate_batch, quat_multiply_batch, quat_normalize_batch

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DMPParams",
    "SSDMP",
    "DMPRollout",
    "basis",
    "fit",
    "fit_nu",
    "forcing",
    "nu_of",
    "phase",
    "rbf_design",
    "ridge_lstsq",
    "rollout",
    "rollout_compiled",
    "angular_velocity",
]

RIDGE = 1e-8  # the regressions' ridge, relative to the design's scale


@dataclass(frozen=True)
class DMPParams:
    """The DMP's constants: ``alpha_z`` (``β_z = α_z/4``: critically damped), ``s_min`` (the phase
    at the end of a cycle), ``n_basis`` (M) and ``n_basis_nu`` (M_v) radial basis functions."""

    alpha_z: float = 48.0
    s_min: float = 0.01
    n_basis: int = 40
    n_basis_nu: int = 20

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha_z) and self.alpha_z > 0.0):
            raise ParameterError(f"alpha_z must be > 0, got {self.alpha_z!r}")
        if not (0.0 < self.s_min < 1.0):
            raise ParameterError(f"s_min must be in (0, 1), got {self.s_min!r}")
        for name in ("n_basis", "n_basis_nu"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 2):
                raise ParameterError(f"{name} must be an integer ≥ 2, got {v!r}")

    @property
    def beta_z(self) -> float:
        return self.alpha_z / 4.0

    @property
    def alpha_s(self) -> float:
        return -math.log(self.s_min)


def basis(n: int, alpha_s: float) -> tuple[FloatArray, FloatArray]:
    """Centres ``c`` (n,) and widths ``h`` (n,) of eq. 9: centres evenly spread in time
    (``c_i = exp(−α_s i/(n−1))``), ``h_i = 2/(c_{i+1} − c_i)²`` (neighbours overlap at e⁻²)."""
    c = np.exp(-alpha_s * np.linspace(0.0, 1.0, n))
    d = np.abs(np.diff(c))
    d = np.append(d, d[-1])
    return c, 2.0 / d**2


def _rbf(s: FloatArray, c: FloatArray, h: FloatArray) -> FloatArray:
    """Normalised ``Ψ_i(s)/Σ Ψ_j(s)`` (n_s, n)."""
    psi = np.exp(-h[None, :] * (s[:, None] - c[None, :]) ** 2)
    return psi / np.maximum(psi.sum(axis=1, keepdims=True), 1e-300)


def rbf_design(n: int, alpha_s: float, s: npt.ArrayLike) -> FloatArray:
    """The normalised basis ``Ψ_i(s)/Σ Ψ_j(s)`` (n_s, n) of :func:`basis` at the phases ``s``."""
    c, h = basis(n, alpha_s)
    return _rbf(np.atleast_1d(np.asarray(s, dtype=float)), c, h)


def phase(t: npt.ArrayLike, tau: float, alpha_s: float) -> FloatArray:
    """Eq. 6 at ``ν ≡ 1``: ``s(t) = exp(−α_s t/τ)``."""
    return np.exp(-alpha_s * np.asarray(t, dtype=float) / tau)


@dataclass(frozen=True, eq=False)
class SSDMP:
    """A learned SS-DMP: ``tau`` s, start and goal ``p0``, ``g_p`` (3,), ``q0``, ``g_o`` (4,), the
    forcing weights ``w_p``, ``w_o`` (M, 3) and the speed weights ``v`` (M_v,) of eq. 10."""

    params: DMPParams
    tau: float
    p0: FloatArray
    g_p: FloatArray
    q0: FloatArray
    g_o: FloatArray
    w_p: FloatArray
    w_o: FloatArray
    v: FloatArray = field(default_factory=lambda: np.zeros(0))

    def with_nu(self, v: npt.ArrayLike) -> SSDMP:
        return replace(self, v=np.asarray(v, dtype=float))


def forcing(dmp: SSDMP, s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Eq. 7-8: ``f_p(s)``, ``f_o(s)`` (n, 3) at the phases ``s`` (n,)."""
    sa = np.atleast_1d(np.asarray(s, dtype=float))
    c, h = basis(dmp.params.n_basis, dmp.params.alpha_s)
    Phi = _rbf(sa, c, h) * sa[:, None]
    return Phi @ dmp.w_p, Phi @ dmp.w_o


def nu_of(dmp: SSDMP, s: npt.ArrayLike) -> FloatArray:
    """Eq. 10: ``ν(s) = 1 + Σ v_j Ψ_j(s)/Σ Ψ_j(s)`` (n,); 1 while no speed was learned (``v`` empty)."""
    sa = np.atleast_1d(np.asarray(s, dtype=float))
    if dmp.v.size == 0:
        return np.ones_like(sa)
    c, h = basis(dmp.params.n_basis_nu, dmp.params.alpha_s)
    out: FloatArray = 1.0 + _rbf(sa, c, h) @ dmp.v
    return out


def fit_nu(params: DMPParams, s: npt.ArrayLike, nu: npt.ArrayLike) -> FloatArray:
    """The weights ``v`` (M_v,) of eq. 10 that fit ``ν`` samples (n,) at phases ``s`` (n,), by least
    squares (the regression the seed cites for eq. 28)."""
    sa, na = np.asarray(s, dtype=float), np.asarray(nu, dtype=float)
    if sa.shape != na.shape or sa.ndim != 1 or sa.size < 2:
        raise ParameterError(f"s and nu must be (n,) with n ≥ 2, got {sa.shape} and {na.shape}")
    c, h = basis(params.n_basis_nu, params.alpha_s)
    return ridge_lstsq(_rbf(sa, c, h), (na - 1.0)[:, None])[:, 0]


def ridge_lstsq(A: FloatArray, b: FloatArray) -> FloatArray:
    """Least squares ``min ‖A x − b‖²`` (A (n, m), b (n, k)) by the normal equations with a ridge of
    :data:`RIDGE` relative to the design's scale (the basis functions overlap; a tiny ridge keeps
    an unvisited one at 0)."""
    lam = RIDGE * max(1.0, float(np.trace(A.T @ A)) / A.shape[1])
    out = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ b)
    return np.asarray(out, dtype=np.float64)


def _continuous(Q: FloatArray) -> FloatArray:
    """Quaternions (n, 4) with signs flipped so that neighbours have a non-negative dot product."""
    out = quat_normalize_batch(np.asarray(Q, dtype=float))
    flips = np.einsum("ti,ti->t", out[1:], out[:-1]) < 0.0
    sign = np.concatenate([[1.0], np.cumprod(np.where(flips, -1.0, 1.0))])
    result: FloatArray = out * sign[:, None]
    return result


def angular_velocity(t: FloatArray, Q: FloatArray) -> FloatArray:
    """World-frame ``ω`` (n, 3) of unit quaternions ``Q`` (n, 4) sampled at ``t`` (n,): the mean of
    the neighbouring steps' ``2 log(q_{k+1} ∗ q̄_k)/Δt`` (one-sided at the ends)."""
    rel = quat_multiply_batch(Q[1:], quat_conjugate_batch(Q[:-1]))
    w_step = 2.0 * quat_log(quat_normalize_batch(rel, w_nonnegative=True)) / np.diff(t)[:, None]
    out = np.empty((len(t), 3))
    out[0], out[-1] = w_step[0], w_step[-1]
    out[1:-1] = 0.5 * (w_step[:-1] + w_step[1:])
    return out


def fit(demos: Sequence[tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike]], params: DMPParams = DMPParams()) -> SSDMP:
    """Learn an SS-DMP (module docstring) from demonstrations ``(t (n,), P (n, 3), Q (n, 4))``, each
    with ``n ≥ 5`` samples at increasing times; ``ν ≡ 1`` (``v = 0``)."""
    if not demos:
        raise ParameterError("fit needs at least one demonstration")
    az, bz, a_s = params.alpha_z, params.beta_z, params.alpha_s
    c, h = basis(params.n_basis, a_s)
    rows: list[FloatArray] = []
    fp: list[FloatArray] = []
    fo: list[FloatArray] = []
    taus, starts, goals = [], [], []
    q0 = g_o = None
    for t_, P_, Q_ in demos:
        t = np.asarray(t_, dtype=float)
        P = np.asarray(P_, dtype=float)
        Q = _continuous(np.asarray(Q_, dtype=float))
        if t.ndim != 1 or len(t) < 5 or P.shape != (len(t), 3) or Q.shape != (len(t), 4):
            raise ParameterError(
                f"a demonstration is t (n,), P (n, 3), Q (n, 4) with n ≥ 5; got {t.shape}, {P.shape}, {Q.shape}"
            )
        if not np.all(np.diff(t) > 0.0):
            raise ParameterError("a demonstration's times must increase")
        t = t - t[0]
        tau = float(t[-1])
        dP = np.gradient(P, t, axis=0)
        ddP = np.gradient(dP, t, axis=0)
        W = angular_velocity(t, Q)
        dW = np.gradient(W, t, axis=0)
        g = P[-1]
        go = Q[-1]
        if q0 is None:
            q0, g_o = Q[0], go
        e_o = 2.0 * quat_log(
            quat_normalize_batch(quat_multiply_batch(go[None, :], quat_conjugate_batch(Q)), w_nonnegative=True)
        )
        s = phase(t, tau, a_s)
        rows.append(_rbf(s, c, h) * s[:, None])
        fp.append(tau**2 * ddP - az * (bz * (g[None, :] - P) - tau * dP))
        fo.append(tau**2 * dW - az * (bz * e_o - tau * W))
        taus.append(tau)
        starts.append(P[0])
        goals.append(g)
    A = np.concatenate(rows)
    assert q0 is not None and g_o is not None
    return SSDMP(
        params=params,
        tau=float(np.mean(taus)),
        p0=np.mean(starts, axis=0),
        g_p=np.mean(goals, axis=0),
        q0=q0.copy(),
        g_o=g_o.copy(),
        w_p=ridge_lstsq(A, np.concatenate(fp)),
        w_o=ridge_lstsq(A, np.concatenate(fo)),
        v=np.zeros(params.n_basis_nu),
    )


@dataclass(frozen=True, eq=False)
class DMPRollout:
    """The DMP at ``ν ≡ 1`` sampled at ``T`` nominal times ``t`` (T,) over ``[0, τ]``: phase ``s``
    (T,), ``p``, ``dp`` (per nominal second), ``ddp`` (T, 3), ``q`` (T, 4), ``omega`` (T, 3) rad/s."""

    t: FloatArray
    s: FloatArray
    p: FloatArray
    dp: FloatArray
    ddp: FloatArray
    q: FloatArray
    omega: FloatArray


def rollout(dmp: SSDMP, T: int, n_sub: int = 4) -> DMPRollout:
    """Integrate eq. 2-6 at ``ν ≡ 1`` from rest at ``(p0, q0)`` over ``[0, τ]``, ``n_sub``
    semi-implicit Euler steps per sample (``z`` then ``p``; ``η`` then ``q ← exp(ω dt/2) ∗ q``,
    eq. 16), the phase exact. The reference of ``control.dmp_kernel.dmp_rollout`` (plain floats)."""
    if not (isinstance(T, int) and T >= 2 and n_sub >= 1):
        raise ParameterError(f"T must be ≥ 2 and n_sub ≥ 1, got {T!r}, {n_sub!r}")
    prm = dmp.params
    az, bz, a_s, tau = prm.alpha_z, prm.beta_z, prm.alpha_s, dmp.tau
    c, h = basis(prm.n_basis, a_s)
    dt = tau / (T - 1) / n_sub
    t_out = np.linspace(0.0, tau, T)
    p = dmp.p0.astype(float).copy()
    z = np.zeros(3)
    q = dmp.q0.astype(float).copy()
    eta = np.zeros(3)
    out_p, out_dp, out_ddp = np.empty((T, 3)), np.empty((T, 3)), np.empty((T, 3))
    out_q, out_w = np.empty((T, 4)), np.empty((T, 3))

    def derivs(
        tk: float, p: FloatArray, z: FloatArray, q: FloatArray, eta: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        s = math.exp(-a_s * tk / tau)
        psi = np.exp(-h * (s - c) ** 2)
        phi = psi * (s / max(psi.sum(), 1e-300))
        e_o = (
            2.0
            * quat_log(
                quat_normalize_batch(
                    quat_multiply_batch(dmp.g_o[None, :], quat_conjugate_batch(q[None, :])), w_nonnegative=True
                )
            )[0]
        )
        dz = (az * (bz * (dmp.g_p - p) - z) + phi @ dmp.w_p) / tau
        deta = (az * (bz * e_o - eta) + phi @ dmp.w_o) / tau
        return dz, deta

    tk = 0.0
    for k in range(T):
        dz, deta = derivs(tk, p, z, q, eta)
        out_p[k], out_dp[k], out_ddp[k] = p, z / tau, dz / tau
        out_q[k], out_w[k] = q, eta / tau
        if k == T - 1:
            break
        for _ in range(n_sub):
            dz, deta = derivs(tk, p, z, q, eta)
            z = z + dz * dt
            p = p + z / tau * dt
            eta = eta + deta * dt
            q = quat_normalize_batch(quat_multiply_batch(quat_exp(eta / tau * dt / 2.0)[None, :], q[None, :]))[0]
            tk += dt
        tk = t_out[k + 1]
    return DMPRollout(t=t_out, s=phase(t_out, tau, a_s), p=out_p, dp=out_dp, ddp=out_ddp, q=out_q, omega=out_w)


def rollout_compiled(dmp: SSDMP, T: int, n_sub: int = 4) -> DMPRollout:
    """:func:`rollout` by its compiled twin ``control.dmp_kernel.dmp_rollout`` (slow work: T = 2,000
    samples in a few milliseconds instead of seconds)."""
    from control.dmp_kernel import dmp_rollout

    if not (isinstance(T, int) and T >= 2 and n_sub >= 1):
        raise ParameterError(f"T must be ≥ 2 and n_sub ≥ 1, got {T!r}, {n_sub!r}")
    prm = dmp.params
    c, h = basis(prm.n_basis, prm.alpha_s)
    p, dp, ddp, q, w = dmp_rollout(
        dmp.p0, dmp.g_p, dmp.q0, dmp.g_o, dmp.w_p, dmp.w_o, c, h,
        float(dmp.tau), prm.alpha_z, prm.beta_z, prm.alpha_s, T, n_sub,
    )  # fmt: skip
    t = np.linspace(0.0, dmp.tau, T)
    return DMPRollout(t=t, s=phase(t, dmp.tau, prm.alpha_s), p=p, dp=dp, ddp=ddp, q=q, omega=w)
