"""The compiled (numba) twin of :func:`control.ssdmp.rollout`: seed 004's SS-DMP tabulated as slow work.

:func:`dmp_rollout` does the reference's operations in plain floats (``tests/control/test_ssdmp.py``
compares the two): T = 2,000 samples in a few milliseconds instead of seconds. Imported by
:func:`control.ssdmp.rollout_compiled` when first called (the slow work of mode coaching), so a
process that never tabulates a DMP does not compile it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nb

__all__ = ["dmp_rollout"]

_RO1 = nb.Array(nb.float64, 1, "A", readonly=True)
_RO2 = nb.Array(nb.float64, 2, "A", readonly=True)
_C2 = nb.Array(nb.float64, 2, "C")
_F8 = nb.float64


@njit(
    nb.UniTuple(_C2, 5)(_RO1, _RO1, _RO1, _RO1, _RO2, _RO2, _RO1, _RO1, _F8, _F8, _F8, _F8, nb.int64, nb.int64),
    cache=True,
    nogil=True,
)
def dmp_rollout(p0, g_p, q0, g_o, w_p, w_o, c, h, tau, alpha_z, beta_z, alpha_s, T, n_sub):  # type: ignore[no-untyped-def]
    """``(p, dp, ddp, q, omega)`` (T, 3/4) of :func:`control.ssdmp.rollout`: eq. 2-6 at ``ν ≡ 1``
    from rest, ``n_sub`` semi-implicit Euler steps per sample, the same operations in plain floats."""
    n = c.shape[0]
    out_p = np.empty((T, 3))
    out_dp = np.empty((T, 3))
    out_ddp = np.empty((T, 3))
    out_q = np.empty((T, 4))
    out_w = np.empty((T, 3))
    p = np.empty(3)
    z = np.zeros(3)
    eta = np.zeros(3)
    q = np.empty(4)
    for i in range(3):
        p[i] = p0[i]
    for i in range(4):
        q[i] = q0[i]
    dz = np.empty(3)
    deta = np.empty(3)
    dt = tau / (T - 1) / n_sub
    tk = 0.0
    for k in range(T):
        for sub in range(n_sub + 1):
            # derivatives at (tk, p, z, q, eta)
            s = math.exp(-alpha_s * tk / tau)
            tot = 0.0
            fp0 = fp1 = fp2 = fo0 = fo1 = fo2 = 0.0
            for i in range(n):
                psi = math.exp(-h[i] * (s - c[i]) ** 2)
                tot += psi
                fp0 += psi * w_p[i, 0]
                fp1 += psi * w_p[i, 1]
                fp2 += psi * w_p[i, 2]
                fo0 += psi * w_o[i, 0]
                fo1 += psi * w_o[i, 1]
                fo2 += psi * w_o[i, 2]
            scale = s / max(tot, 1e-300)
            # e_o = 2 log(g_o * conj(q)), the sign with w >= 0
            gw, gx, gy, gz = g_o[0], g_o[1], g_o[2], g_o[3]
            qw, qx, qy, qz = q[0], -q[1], -q[2], -q[3]
            rw = gw * qw - gx * qx - gy * qy - gz * qz
            rx = gw * qx + gx * qw + gy * qz - gz * qy
            ry = gw * qy - gx * qz + gy * qw + gz * qx
            rz = gw * qz + gx * qy - gy * qx + gz * qw
            nr = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
            rw, rx, ry, rz = rw / nr, rx / nr, ry / nr, rz / nr
            if rw < 0.0:
                rw, rx, ry, rz = -rw, -rx, -ry, -rz
            nv = math.sqrt(rx * rx + ry * ry + rz * rz)
            f = 2.0 * math.atan2(nv, rw) / nv if nv > 0.0 else 0.0
            e_o0, e_o1, e_o2 = f * rx, f * ry, f * rz
            dz[0] = (alpha_z * (beta_z * (g_p[0] - p[0]) - z[0]) + fp0 * scale) / tau
            dz[1] = (alpha_z * (beta_z * (g_p[1] - p[1]) - z[1]) + fp1 * scale) / tau
            dz[2] = (alpha_z * (beta_z * (g_p[2] - p[2]) - z[2]) + fp2 * scale) / tau
            deta[0] = (alpha_z * (beta_z * e_o0 - eta[0]) + fo0 * scale) / tau
            deta[1] = (alpha_z * (beta_z * e_o1 - eta[1]) + fo1 * scale) / tau
            deta[2] = (alpha_z * (beta_z * e_o2 - eta[2]) + fo2 * scale) / tau
            if sub == 0:
                for i in range(3):
                    out_p[k, i] = p[i]
                    out_dp[k, i] = z[i] / tau
                    out_ddp[k, i] = dz[i] / tau
                    out_w[k, i] = eta[i] / tau
                for i in range(4):
                    out_q[k, i] = q[i]
                if k == T - 1:
                    break
                continue
            for i in range(3):
                z[i] += dz[i] * dt
                p[i] += z[i] / tau * dt
                eta[i] += deta[i] * dt
            # q <- exp(omega dt / 2) * q
            vx, vy, vz = eta[0] / tau * dt / 2.0, eta[1] / tau * dt / 2.0, eta[2] / tau * dt / 2.0
            th = math.sqrt(vx * vx + vy * vy + vz * vz)
            ew = math.cos(th)
            sk = math.sin(th) / th if th > 0.0 else 1.0
            ex, ey, ez = sk * vx, sk * vy, sk * vz
            aw, ax, ay, az = q[0], q[1], q[2], q[3]
            nw = ew * aw - ex * ax - ey * ay - ez * az
            nx = ew * ax + ex * aw + ey * az - ez * ay
            ny = ew * ay - ex * az + ey * aw + ez * ax
            nz = ew * az + ex * ay - ey * ax + ez * aw
            nn = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            q[0], q[1], q[2], q[3] = nw / nn, nx / nn, ny / nn, nz / nn
            tk += dt
        tk = tau * (k + 1) / (T - 1)
    return out_p, out_dp, out_ddp, out_q, out_w
