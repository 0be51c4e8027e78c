"""The compiled (numba) kernels of mode ``integral``'s trajectory on the 1 ms tick (seed 000).

- :func:`tick_step` — :func:`control.trajectory.tick_step` (eq. 6-7 with the derived ``Q_i``, then
  eq. 3-5 and the neighbour guard, on the free control points);
- :func:`reference` — :func:`control.trajectory.reference` (``γ(u)``, ``η(u)``, ``γ'(u)``,
  ``Ω(u)`` from the four local control points).

Beside each, its reference: the scalar Python of the same operations in the same order
(:func:`tick_step_reference`, :func:`reference_py`), itself tested equal to the numpy functions
of :mod:`control.trajectory` (``tests/control/test_integral.py``). In Python floats these took
about 180 µs of the 300 µs of the mode's tick; compiled, a few. Preloaded by the cells' fork
server (``server.procs.PRELOAD``); :mod:`control.trajectory` loads this module on first use
(``control.lazy``), so a process that never ticks does not load numba.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit
from numba import types as nb

from control.trajectory import (
    IntegralParams,
    Reference,
    ReferenceTable,
    Trajectory,
    accumulate_integrals,
    first_free,
    guard_neighbours,
    readonly,
)

__all__ = ["reference", "reference_py", "tick_step", "tick_step_reference"]

FloatArray = npt.NDArray[np.float64]
_RO1 = nb.Array(nb.float64, 1, "A", readonly=True)
_RO2 = nb.Array(nb.float64, 2, "A", readonly=True)
_RO3 = nb.Array(nb.float64, 3, "A", readonly=True)
_C1 = nb.Array(nb.float64, 1, "C")
_C2 = nb.Array(nb.float64, 2, "C")
_C3 = nb.Array(nb.float64, 3, "C")
_F8 = nb.float64


@njit(
    nb.Tuple((_C2, _C2, _C3))(_RO2, _RO2, _RO3, _RO1, nb.int64, _RO1, _RO1, _RO2, _RO2, _F8, _F8, _F8),
    cache=True,
    nogil=True,
)
def tick_step(X, P, integrals, gains, f, p_o, lam, vA, wA, dt, dmin, cos_half_max):  # type: ignore[no-untyped-def]
    """``(X, P, integrals)`` after one tick of :func:`control.trajectory.tick_step` (seed 000,
    eq. 6-7 with the derived ``Q_i``, then eq. 3-5, then the neighbour guard) on the rows
    ``i ≥ f`` (``f ≥ 1``); reference: :func:`tick_step_reference`, the scalar
    Python of the same operations in the same order. ``vA``, ``wA`` (n, 3): the autonomous
    velocities (zeros for none)."""
    n = X.shape[0]
    Xn = np.empty((n, 3))
    Pn = np.empty((n, 4))
    In = np.empty((4, n, 3))
    for i in range(n):
        for c in range(3):
            Xn[i, c] = X[i, c]
            for a in range(4):
                In[a, i, c] = integrals[a, i, c]
        for c in range(4):
            Pn[i, c] = P[i, c]
    ox, oy, oz = p_o[0], p_o[1], p_o[2]
    l1_, l2_, l3_ = lam[0], lam[1], lam[2]
    h = 0.5 * dt
    for i in range(f, n):
        x, y, z = X[i, 0], X[i, 1], X[i, 2]
        k = gains[i]
        px, py, pz = ox - x, oy - y, oz - z
        d = math.sqrt(px * px + py * py + pz * pz)
        inv = 1.0 / d if d > 1e-12 else 0.0
        sx, sy, sz = px * inv, py * inv, pz * inv
        inv_d = 1.0 / max(d, dmin)
        a1x, a1y, a1z = -sx * sy * inv_d, (sx * sx + sz * sz) * inv_d, -sz * sy * inv_d
        a2x, a2y, a2z = -(sz * sz + sy * sy) * inv_d, sy * sx * inv_d, sz * sx * inv_d
        vx, vy, vz = k * (-l1_ * sz), k * (-l2_ * sz), k * (l1_ * sx + l2_ * sy)
        wx = k * (l1_ * a1x + l2_ * a2x + l3_ * sx)
        wy = k * (l1_ * a1y + l2_ * a2y + l3_ * sy)
        wz = k * (l1_ * a1z + l2_ * a2z + l3_ * sz)
        Xn[i, 0] = x + dt * vx + dt * vA[i, 0]
        Xn[i, 1] = y + dt * vy + dt * vA[i, 1]
        Xn[i, 2] = z + dt * vz + dt * vA[i, 2]
        rates = ((vx, vy, vz), (vA[i, 0], vA[i, 1], vA[i, 2]), (wx, wy, wz), (wA[i, 0], wA[i, 1], wA[i, 2]))
        for a in range(4):
            for c in range(3):
                In[a, i, c] = integrals[a, i, c] + dt * rates[a][c]
        qw, qx, qy, qz = P[i, 0], P[i, 1], P[i, 2], P[i, 3]
        for step in range(2):  # exp(ω_H dt/2), then exp(ω_A dt/2), each on the left
            ex, ey, ez = rates[2 + step]
            ang = math.sqrt(ex * ex + ey * ey + ez * ez)
            if ang == 0.0:
                continue
            c_, sn = math.cos(h * ang), math.sin(h * ang) / ang
            bx, by, bz = sn * ex, sn * ey, sn * ez
            qw, qx, qy, qz = (
                c_ * qw - bx * qx - by * qy - bz * qz,
                c_ * qx + bx * qw + by * qz - bz * qy,
                c_ * qy - bx * qz + by * qw + bz * qx,
                c_ * qz + bx * qy - by * qx + bz * qw,
            )
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        Pn[i, 0], Pn[i, 1], Pn[i, 2], Pn[i, 3] = qw / nq, qx / nq, qy / nq, qz / nq
    for i in range(max(f, 1), n):  # control.trajectory.guard_neighbours
        d = 0.0
        for c in range(4):
            d += Pn[i - 1, c] * Pn[i, c]
        if abs(d) < cos_half_max:
            d = 0.0
            for c in range(4):
                Pn[i, c] = P[i, c]
                d += Pn[i - 1, c] * Pn[i, c]
        if d < 0.0:
            for c in range(4):
                Pn[i, c] = -Pn[i, c]
    return Xn, Pn, In


@njit(
    nb.Tuple((_C1, _C1, _C1, _C1, nb.int64))(_RO3, _RO1, _RO1, nb.int64, _RO2, _RO2, _F8),
    cache=True,
    nogil=True,
)
def reference(coef, starts, knots, m, X, P, u):  # type: ignore[no-untyped-def]
    """``(γ(u), η(u), γ'(u), Ω(u), first free)`` of :func:`control.trajectory.reference` (the
    cubic B-spline position and the cumulative quaternion spline on the span of ``u``, from the
    span's Taylor coefficients ``coef`` (m, 4, 4) starting at ``starts``); reference:
    :func:`reference_py`, the scalar Python of the same operations."""
    uu = min(max(u, 0.0), 1.0)
    j = min(int(uu * m), m - 1)  # control.trajectory.first_free
    while j < m - 1 and knots[4 + j] <= uu:
        j += 1
    while j > 0 and knots[3 + j] > uu:
        j -= 1
    f = 4 + j
    k0 = f - 4
    dl = uu - starts[k0]
    N = np.empty(4)
    dN = np.empty(4)
    for r in range(4):
        c0, c1, c2, c3 = coef[k0, r, 0], coef[k0, r, 1], coef[k0, r, 2], coef[k0, r, 3]
        N[r] = c0 + dl * (c1 + dl * (c2 + dl * c3))
        dN[r] = c1 + dl * (2.0 * c2 + 3.0 * dl * c3)
    p = np.zeros(3)
    dp = np.zeros(3)
    for r in range(4):
        for c in range(3):
            p[c] += N[r] * X[k0 + r, c]
            dp[c] += dN[r] * X[k0 + r, c]
    beta = (N[1] + N[2] + N[3], N[2] + N[3], N[3])
    dbeta = (dN[1] + dN[2] + dN[3], dN[2] + dN[3], dN[3])
    w, a, b, c = P[k0, 0], P[k0, 1], P[k0, 2], P[k0, 3]
    nrm = math.sqrt(w * w + a * a + b * b + c * c)
    pw, pa, pb, pc = w / nrm, a / nrm, b / nrm, c / nrm
    qw, qa, qb, qc = pw, pa, pb, pc
    ox = oy = oz = 0.0
    for jj in range(3):
        w, a, b, c = P[k0 + jj + 1, 0], P[k0 + jj + 1, 1], P[k0 + jj + 1, 2], P[k0 + jj + 1, 3]
        nrm = math.sqrt(w * w + a * a + b * b + c * c)
        w, a, b, c = w / nrm, a / nrm, b / nrm, c / nrm
        if pw * w + pa * a + pb * b + pc * c < 0.0:
            w, a, b, c = -w, -a, -b, -c
        rw = pw * w + pa * a + pb * b + pc * c
        rx = pw * a - pa * w - pb * c + pc * b
        ry = pw * b + pa * c - pb * w - pc * a
        rz = pw * c - pa * b + pb * a - pc * w
        pw, pa, pb, pc = w, a, b, c
        nv = math.sqrt(rx * rx + ry * ry + rz * rz)
        if nv > 0.0:
            ang = math.atan2(nv, rw)
            ux, uy, uz = rx / nv, ry / nv, rz / nv
        else:
            ang, ux, uy, uz = 0.0, 0.0, 0.0, 0.0
        wx, wy, wz = ang * ux, ang * uy, ang * uz
        tx = 2.0 * (qb * wz - qc * wy)
        ty = 2.0 * (qc * wx - qa * wz)
        tz = 2.0 * (qa * wy - qb * wx)
        ajx = wx + qw * tx + (qb * tz - qc * ty)
        ajy = wy + qw * ty + (qc * tx - qa * tz)
        ajz = wz + qw * tz + (qa * ty - qb * tx)
        g = 2.0 * dbeta[jj]
        ox += g * ajx
        oy += g * ajy
        oz += g * ajz
        hh = ang * beta[jj]
        ew, s = math.cos(hh), math.sin(hh)
        ex, ey, ez = s * ux, s * uy, s * uz
        qw, qa, qb, qc = (
            qw * ew - qa * ex - qb * ey - qc * ez,
            qw * ex + qa * ew + qb * ez - qc * ey,
            qw * ey - qa * ez + qb * ew + qc * ex,
            qw * ez + qa * ey - qb * ex + qc * ew,
        )
    nrm = math.sqrt(qw * qw + qa * qa + qb * qb + qc * qc)
    q = np.empty(4)
    q[0], q[1], q[2], q[3] = qw / nrm, qa / nrm, qb / nrm, qc / nrm
    om = np.empty(3)
    om[0], om[1], om[2] = ox, oy, oz
    return p, q, dp, om, f


# ---------------------------------------------------------------- the references (scalar Python)
def tick_step_reference(
    params: IntegralParams,
    traj: Trajectory,
    first: int,
    lam: tuple[float, float, float] | list[float],
    p_o: npt.ArrayLike,
    xdot_A: npt.ArrayLike | None,
    omega_A: npt.ArrayLike | None,
    dt: float,
) -> Trajectory:
    """:func:`tick_step` in scalar Python (the reference of its kernel; equal to
    :func:`human_velocities` then :func:`merge_step`)."""
    n = traj.spline.n_control_points
    f = max(int(first), 1)
    if f >= n:
        return traj
    ox, oy, oz = np.asarray(p_o, dtype=np.float64).tolist()
    l1_, l2_, l3_ = (float(x) for x in lam)
    gains = params.gains.tolist()
    dmin = params.min_distance_m
    Xr = traj.X[f:].tolist()
    Pr = traj.P[f:].tolist()
    zero = [[0.0, 0.0, 0.0]] * (n - f)
    vA = zero if xdot_A is None else np.asarray(xdot_A, dtype=np.float64)[f:].tolist()
    wA = zero if omega_A is None else np.asarray(omega_A, dtype=np.float64)[f:].tolist()
    h = 0.5 * dt
    X_new: list[tuple[float, ...]] = []
    P_new: list[tuple[float, ...]] = []
    vH_rows: list[tuple[float, float, float]] = []
    wH_rows: list[tuple[float, float, float]] = []
    for r in range(n - f):
        x, y, z = Xr[r]
        k = gains[f + r]
        # eq. 7: s, l_1 = s × e_y = (−s_z, 0, s_x), l_2 = e_x × s = (0, −s_z, s_y), a = (l × s)/d
        px, py, pz = ox - x, oy - y, oz - z
        d = math.sqrt(px * px + py * py + pz * pz)
        inv = 1.0 / d if d > 1e-12 else 0.0
        sx, sy, sz = px * inv, py * inv, pz * inv
        inv_d = 1.0 / max(d, dmin)
        # l_1 × s = (−s_x s_y, s_x² + s_z², −s_y s_z), l_2 × s = (−(s_y² + s_z²), s_x s_y, s_x s_z)
        a1x, a1y, a1z = -sx * sy * inv_d, (sx * sx + sz * sz) * inv_d, -sz * sy * inv_d
        a2x, a2y, a2z = -(sz * sz + sy * sy) * inv_d, sy * sx * inv_d, sz * sx * inv_d
        vx, vy, vz = k * (-l1_ * sz), k * (-l2_ * sz), k * (l1_ * sx + l2_ * sy)
        wx = k * (l1_ * a1x + l2_ * a2x + l3_ * sx)
        wy = k * (l1_ * a1y + l2_ * a2y + l3_ * sy)
        wz = k * (l1_ * a1z + l2_ * a2z + l3_ * sz)
        vax, vay, vaz = vA[r]
        X_new.append((x + dt * vx + dt * vax, y + dt * vy + dt * vay, z + dt * vz + dt * vaz))
        vH_rows.append((vx, vy, vz))
        wH_rows.append((wx, wy, wz))
        # eq. 4-5: p ← exp(ω_A dt/2) ⊗ exp(ω_H dt/2) ⊗ p
        qw, qx, qy, qz = Pr[r]
        for ex, ey, ez in ((wx, wy, wz), tuple(wA[r])):
            ang = math.sqrt(ex * ex + ey * ey + ez * ez)
            if ang == 0.0:
                continue
            c, sn = math.cos(h * ang), math.sin(h * ang) / ang
            bx, by, bz = sn * ex, sn * ey, sn * ez
            qw, qx, qy, qz = (
                c * qw - bx * qx - by * qy - bz * qz,
                c * qx + bx * qw + by * qz - bz * qy,
                c * qy - bx * qz + by * qw + bz * qx,
                c * qz + bx * qy - by * qx + bz * qw,
            )
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        P_new.append((qw / nq, qx / nq, qy / nq, qz / nq))

    def put(a: FloatArray, rows: list[tuple[float, ...]]) -> FloatArray:
        out = a.copy()
        out[f:] = rows
        return readonly(out)

    P_all = traj.P.copy()
    P_all[f:] = P_new
    P_all = guard_neighbours(traj.P, P_all, f)
    P_all.setflags(write=False)
    return traj._replace(
        X=put(traj.X, X_new),
        P=P_all,
        integrals=readonly(accumulate_integrals(traj.integrals, f, dt, np.array((vH_rows, vA, wH_rows, wA)))),
    )


def reference_py(table: ReferenceTable, X: npt.ArrayLike, P: npt.ArrayLike, u: float) -> Reference:
    """``γ(u)``, ``η(u)``, ``γ'(u)``, ``Ω(u)`` from the four local control points (scalar Python,
    the reference of :func:`reference`'s kernel).

    The same curve as :func:`control.bspline.position_derivatives` and
    :func:`control.quatspline.orientation_derivatives` (tested): on span ``k``,
    ``γ = Σ_r N_r x_{k−3+r}``, ``η = p_{k−3} ⊗ Π_j exp(ω_j β_j)``, ``Ω = Σ_j 2 β_j' R(q_{j−1}) ω_j``
    with ``β_j = Σ_{r≥j} N_r`` and ``ω_j = log(p'_{j−1}⁻¹ p'_j)`` of the locally sign-aligned
    control quaternions (the same rotations as the library's global alignment).
    """
    spline = table.spline
    f = first_free(spline, u)
    k0 = f - 4  # k − 3: the first local control point
    uu = min(max(float(u), 0.0), 1.0)
    dl = uu - table.starts[k0]
    N = []
    dN = []
    for c0, c1, c2, c3 in table.coef[k0]:
        N.append(c0 + dl * (c1 + dl * (c2 + dl * c3)))
        dN.append(c1 + dl * (2.0 * c2 + 3.0 * dl * c3))
    Xl = np.asarray(X, dtype=np.float64)[k0 : k0 + 4].tolist()
    Pl = np.asarray(P, dtype=np.float64)[k0 : k0 + 4].tolist()
    px = py = pz = dx = dy = dz = 0.0
    for r in range(4):
        x, y, z = Xl[r]
        px += N[r] * x
        py += N[r] * y
        pz += N[r] * z
        dx += dN[r] * x
        dy += dN[r] * y
        dz += dN[r] * z
    beta = (N[1] + N[2] + N[3], N[2] + N[3], N[3])
    dbeta = (dN[1] + dN[2] + dN[3], dN[2] + dN[3], dN[3])
    w, a, b, c = Pl[0]
    nrm = math.sqrt(w * w + a * a + b * b + c * c)
    pw, pa, pb, pc = w / nrm, a / nrm, b / nrm, c / nrm  # previous aligned control quaternion
    qw, qa, qb, qc = pw, pa, pb, pc  # running product q_{j−1}
    ox = oy = oz = 0.0
    for j in range(3):
        w, a, b, c = Pl[j + 1]
        nrm = math.sqrt(w * w + a * a + b * b + c * c)
        w, a, b, c = w / nrm, a / nrm, b / nrm, c / nrm
        if pw * w + pa * a + pb * b + pc * c < 0.0:
            w, a, b, c = -w, -a, -b, -c
        # ρ = conj(p_prev) ⊗ p
        rw = pw * w + pa * a + pb * b + pc * c
        rx = pw * a - pa * w - pb * c + pc * b
        ry = pw * b + pa * c - pb * w - pc * a
        rz = pw * c - pa * b + pb * a - pc * w
        pw, pa, pb, pc = w, a, b, c
        nv = math.sqrt(rx * rx + ry * ry + rz * rz)
        if nv > 0.0:
            ang = math.atan2(nv, rw)
            ux, uy, uz = rx / nv, ry / nv, rz / nv
        else:
            ang, ux, uy, uz = 0.0, 0.0, 0.0, 0.0
        wx, wy, wz = ang * ux, ang * uy, ang * uz  # ω_j (half rotation vector)
        # a_j = R(q_{j−1}) ω_j: v + 2 qw (u × v) + 2 u × (u × v)
        tx = 2.0 * (qb * wz - qc * wy)
        ty = 2.0 * (qc * wx - qa * wz)
        tz = 2.0 * (qa * wy - qb * wx)
        ajx = wx + qw * tx + (qb * tz - qc * ty)
        ajy = wy + qw * ty + (qc * tx - qa * tz)
        ajz = wz + qw * tz + (qa * ty - qb * tx)
        g = 2.0 * dbeta[j]
        ox += g * ajx
        oy += g * ajy
        oz += g * ajz
        # q_j = q_{j−1} ⊗ exp(ω_j β_j)
        h = ang * beta[j]
        ew, s = math.cos(h), math.sin(h)
        ex, ey, ez = s * ux, s * uy, s * uz
        qw, qa, qb, qc = (
            qw * ew - qa * ex - qb * ey - qc * ez,
            qw * ex + qa * ew + qb * ez - qc * ey,
            qw * ey - qa * ez + qb * ew + qc * ex,
            qw * ez + qa * ey - qb * ex + qc * ew,
        )
    nrm = math.sqrt(qw * qw + qa * qa + qb * qb + qc * qc)
    return Reference(
        p=np.array((px, py, pz)),
        wxyz=np.array((qw / nrm, qa / nrm, qb / nrm, qc / nrm)),
        dp_du=np.array((dx, dy, dz)),
        omega_du=np.array((ox, oy, oz)),
        first_free=f,
    )
