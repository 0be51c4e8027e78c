"""The compiled (numba) twin of :func:`control.coaching.cycle_tick`: one tick of mode coaching.

The same operations in plain floats (``tests/control/test_coaching.py`` compares the two on random
and hostile inputs): the reference's lookup, ν, ρ, the path-frame gains, the cue through the
energy tank (``control.kernels.tank_cue``) and eq. 27's step. About 40 small numpy calls of the
reference cost some 80 µs a tick; this costs a few. Preloaded by the cells' fork server
(``server.procs.PRELOAD``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nb

from control.coaching import PACKED, REPORTED, SAMPLE_V_M_S, TANGENT_EPS
from control.kernels import tank_cue

__all__ = ["cycle_tick"]

_RO1 = nb.Array(nb.float64, 1, "A", readonly=True)
_RO2 = nb.Array(nb.float64, 2, "A", readonly=True)
_RO3 = nb.Array(nb.float64, 3, "A", readonly=True)
_C1 = nb.Array(nb.float64, 1, "C")
_C2 = nb.Array(nb.float64, 2, "C")
_F8, _B1 = nb.float64, nb.boolean

_I = {name: k for k, name in enumerate(PACKED)}
_NU_MIN, _NU_MAX, _V0, _RHO_MIN, _G3 = _I["nu_min"], _I["nu_max"], _I["v0"], _I["rho_min"], _I["gamma3"]
_KX, _KO, _EPS, _KQO, _EPSQ = _I["k_x"], _I["k_o"], _I["eps"], _I["k_q_o"], _I["eps_q"]
_KSX, _KSP, _KSQ = _I["k_speed_x"], _I["k_speed_perp"], _I["k_speed_q"]
_ZETA, _ZMIN, _ZMAX, _D = _I["zeta"], _I["zeta_min"], _I["zeta_max"], _I["d"]
_LAM, _TD, _MASS, _INERTIA = _I["lam"], _I["T_d"], _I["mass"], _I["inertia"]
_N_REPORTED = len(REPORTED)


@njit(
    nb.Tuple((_C1, _C2, _C1, _F8, _F8, _F8, _C1))(
        _RO2, _RO2, _RO1, _RO3, _RO2, _RO1, _RO3, _RO2, _F8, _F8, _F8, _RO1, _B1, _B1, _B1, _F8,
        _RO2, _RO1, _F8, _F8, _RO1, _RO2, _RO1, _F8,
    ),
    cache=True,
    nogil=True,
)  # fmt: skip
def cycle_tick(  # type: ignore[no-untyped-def]
    p, dp, nu_l_tab, frame, var, var_q, R_ref, omega, duration, tp, u, P, speed_gains, coaching, advance, fade,
    K_prev, e_prev, E, E_max, p_m, R_m, v_m, dt,
):  # fmt: skip
    """``(τ, K, e, E, u, tp, reported)`` of :func:`control.coaching.cycle_tick`, the table passed as
    its arrays (``p``, ``dp``, ``nu_l``, ``frame``, ``var``, ``var_q``, ``R_ref``, ``omega``, ``duration``)."""
    T = p.shape[0]
    x = min(tp / duration, 1.0) * (T - 1)
    i0 = min(int(x), T - 2)
    a = x - i0
    i = i0 + 1 if a >= 0.5 else i0
    p_l = np.empty(3)
    dpl = np.empty(3)
    for j in range(3):
        p_l[j] = p[i0, j] + a * (p[i0 + 1, j] - p[i0, j])
        dpl[j] = dp[i0, j] + a * (dp[i0 + 1, j] - dp[i0, j])
    nu_l = nu_l_tab[i0] + a * (nu_l_tab[i0 + 1] - nu_l_tab[i0])
    nu_l = min(P[_NU_MAX], max(P[_NU_MIN], nu_l))
    ln_nu = min(math.log(P[_NU_MAX]), max(math.log(P[_NU_MIN]), math.log(nu_l) + u))
    nu = math.exp(ln_nu)
    sn = math.sqrt(dpl[0] * dpl[0] + dpl[1] * dpl[1] + dpl[2] * dpl[2])
    v = sn / nu
    g1 = 0.5 * (1.0 - P[_RHO_MIN])
    r = g1 * (math.tanh((v - P[_V0]) / P[_G3]) - 1.0) + 1.0
    e_p = np.empty(3)
    for j in range(3):
        e_p[j] = p_l[j] - p_m[j]
    k = np.empty(3)
    if speed_gains:
        k[0], k[1], k[2] = P[_KSX], P[_KSP], P[_KSP]
        k_q = P[_KSQ]
        zeta = 1.0
    else:
        k[0] = P[_KX]
        k[1] = P[_KO] * r / (var[i, 0] + P[_EPS])
        k[2] = P[_KO] * r / (var[i, 1] + P[_EPS])
        k_q = P[_KQO] * r / (var_q[i] + P[_EPSQ])
        zeta = P[_ZETA]
        if coaching:
            en = math.sqrt(e_p[0] * e_p[0] + e_p[1] * e_p[1] + e_p[2] * e_p[2])
            zeta = min(P[_ZMAX], max(P[_ZMIN], P[_ZMIN] * en / P[_D]))
            if zeta >= P[_ZMAX] - 1e-12:
                k[0] = k[1] = k[2] = 0.0
                k_q = 0.0
    K6 = np.zeros((6, 6))
    B6 = np.zeros((6, 6))
    for r_ in range(3):
        for c in range(3):
            ks = 0.0
            ds = 0.0
            for m in range(3):
                w = frame[i, r_, m] * frame[i, c, m]
                ks += w * k[m]
                ds += w * 2.0 * math.sqrt(P[_MASS] * max(k[m], 0.0))
            K6[r_, c] = ks
            B6[r_, c] = ds
    bq = 2.0 * math.sqrt(P[_INERTIA] * k_q)
    for j in range(3):
        K6[3 + j, 3 + j] = k_q
        B6[3 + j, 3 + j] = bq
    v_d = np.empty(6)
    for j in range(3):
        v_d[j] = dpl[j] / nu
        v_d[3 + j] = omega[i, j] / nu
    tau, K, e, E_new = tank_cue(p_l, R_ref[i], v_d, K6, B6, fade, K_prev, e_prev, E, E_max, p_m, R_m, v_m, dt)
    tx = np.empty(3)
    for j in range(3):
        tx[j] = dpl[j] / sn if sn > TANGENT_EPS else frame[i, j, 0]
    e_xp = tx[0] * e_p[0] + tx[1] * e_p[1] + tx[2] * e_p[2]
    u_new = u
    tp_new = tp
    if advance:
        de_xp = 0.0
        for j in range(3):
            de_xp += tx[j] * (dpl[j] / nu - v_m[j])
        ln_new = ln_nu + P[_LAM] * (e_xp + P[_TD] * de_xp) * dt
        ln_new = min(math.log(P[_NU_MAX]), max(math.log(P[_NU_MIN]), ln_new))
        u_new = ln_new - math.log(nu_l)
        tp_new = tp + dt / nu
    rep = np.empty(_N_REPORTED)
    rep[0], rep[1], rep[2], rep[3], rep[4], rep[5] = nu, v, r, k[0], k[1], k[2]
    rep[6], rep[7], rep[8], rep[9], rep[10], rep[11] = k_q, zeta, e_xp, nu_l, float(i), sn
    rep[12], rep[13], rep[14] = p_l[0], p_l[1], p_l[2]
    w = min(1.0, sn / SAMPLE_V_M_S)
    for j in range(3):
        rep[15 + j] = p_m[j] + w * e_xp * tx[j]
    return tau, K, e, E_new, u_new, tp_new, rep
