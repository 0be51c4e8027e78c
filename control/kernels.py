"""Compiled (numba) kernels of the 1 kHz tick: the 6×6 linear algebra of the slave and the cue.

Each kernel is the numeric core of a function whose reference implementation (SciPy BLAS and
LAPACK, the one the docstrings derive) stays beside it and is what the tests compare against
(``tests/control/test_kernels.py``, to rounding):

- :func:`dls_qdot` — :func:`control.dls.dls_joint_velocity` (``_dls_reference``);
- :func:`cue_wrench` — :func:`control.constraints.constraint_cue` (``_cue_reference``);
- :func:`det_grad` — :func:`control.arm_kinematics.det_and_gradient` (``_det_and_gradient_reference``);
- :func:`slave_qdot` — :func:`control.dls.slave_joint_velocity` (``_slave_reference``: the
  reference DLS, :func:`control.dls.block_deeper` and :func:`control.dls.limit_joint_velocity`).

Why compiled: in the tick these are a handful of 6×6 operations each, and the cost of calling
SciPy's LAPACK wrappers (argument checks, array creation, several calls per kernel) was about
8 µs to 25 µs per function, more than the arithmetic. The kernels do the same operations in the
same order: Cholesky where the reference calls ``dposv``, LU with partial pivoting (the largest
pivot, as ``dgesv``) where it calls ``dgesv``, and LAPACK's symmetric eigenvalue solver
(``np.linalg.eigvalsh``, which numba maps onto LAPACK) where it calls ``dsyevd``.

The signatures are declared, so the kernels are compiled when this module is imported (and
``cache=True`` keeps the machine code under ``__pycache__``; a later import loads it), never in
the middle of a tick. Their callers (dls_joint_velocity, constraint_cue, det_and_gradient) import
this module when first called, so a process
that never ticks (the API and page process) does not load numba and LLVM (about 140 MB); the cell
processes get it from the fork server, which preloads it (``server.procs.PRELOAD``).

Arguments: float64 arrays of any layout (Pinocchio returns Fortran-ordered Jacobians) and floats.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["chol_solve6", "cue_wrench", "det_grad", "dls_qdot", "slave_qdot", "writable"]


def writable(a: np.ndarray) -> np.ndarray:
    """``a`` (float64) itself if it is writable, else a copy: the kernels' signatures take writable
    arrays. (``np.require(a, requirements="W")`` does the same at about ten times the cost, which
    in the tick was 3 % of a teleop tick over its three calls.)"""
    return a if a.flags.writeable else a.copy()


@njit("Tuple((f8[::1], b1))(f8[:, ::1], f8[::1])", cache=True, nogil=True)
def chol_solve6(A, b):  # type: ignore[no-untyped-def]
    """``x`` solving ``A x = b`` for a symmetric positive definite ``A`` (n, n) by Cholesky
    (``A = L Lᵀ``, as LAPACK ``dposv``); ``ok`` False (and ``x`` zeros) when a pivot is not
    positive (``A`` not numerically positive definite, or NaN). ``A`` is overwritten by ``L``."""
    n = A.shape[0]
    x = np.zeros(n)
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:  # also NaN
            return x, False
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * y[k]
        y[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]
    return x, True


@njit("f8[:, ::1](f8[:, :], f8)", cache=True, nogil=True)
def _gram_plus(J, mu2):  # type: ignore[no-untyped-def]
    """``J Jᵀ + mu2 I`` (6, 6), C-ordered."""
    A = np.empty((6, 6))
    for i in range(6):
        for j in range(i, 6):
            s = 0.0
            for k in range(6):
                s += J[i, k] * J[j, k]
            A[i, j] = s
            A[j, i] = s
        A[i, i] += mu2
    return A


@njit("b1(f8[:, :], f8[:])", cache=True, nogil=True)
def _finite(J, v):  # type: ignore[no-untyped-def]
    s = 0.0
    for i in range(6):
        s += v[i]
        for j in range(6):
            s += J[i, j]
    return math.isfinite(s)


@njit("f8[::1](f8[:, :], f8[:], f8, f8)", cache=True, nogil=True)
def dls_qdot(J, v, damping_max, sigma_threshold):  # type: ignore[no-untyped-def]
    """``q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v`` (6,) with ``λ²`` of :func:`control.dls.dls_damping`.

    The numeric core of :func:`control.dls.dls_joint_velocity` (same fall-backs: full damping if
    the damped Gram matrix is not positive definite, zeros if even that fails or an input is
    not finite)."""
    out = np.zeros(6)
    if not _finite(J, v):
        return out
    A = _gram_plus(J, 0.0)
    if not _finite(A, v):  # J Jᵀ overflowed
        return out
    w = np.linalg.eigvalsh(A)
    sigma_min = math.sqrt(max(w[0], 0.0))
    lam2 = 0.0
    if sigma_min < sigma_threshold:
        r = sigma_min / sigma_threshold
        lam2 = (1.0 - r * r) * damping_max * damping_max
    vc = np.ascontiguousarray(v)
    M = A.copy()
    for i in range(6):
        M[i, i] += lam2
    y, ok = chol_solve6(M, vc)
    if not ok:
        M = A.copy()
        for i in range(6):
            M[i, i] += lam2 + damping_max * damping_max
        y, ok = chol_solve6(M, vc)
        if not ok:
            return out
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += J[k, i] * y[k]
        out[i] = s
    return out


@njit("f8[::1](f8[:, :], f8[:], f8, f8, f8, f8)", cache=True, nogil=True)
def cue_wrench(J, g, mu, nu_c, max_force, max_torque):  # type: ignore[no-untyped-def]
    """``τ_c = −ν_c (J Jᵀ + μ² I)⁻¹ J g`` (6,) with its force and torque parts saturated.

    The numeric core of :func:`control.constraints.constraint_cue` (zeros for a non-finite
    input or a Gram matrix that is not positive definite)."""
    out = np.zeros(6)
    if not _finite(J, g):
        return out
    A = _gram_plus(J, mu * mu)
    b = np.empty(6)
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += J[i, k] * g[k]
        b[i] = s
    x, ok = chol_solve6(A, b)
    if not ok:
        return out
    s = 0.0
    for i in range(6):
        s += x[i]
    if not math.isfinite(s):
        return out
    for i in range(6):
        out[i] = -nu_c * x[i]
    nf = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    nm = math.sqrt(out[3] * out[3] + out[4] * out[4] + out[5] * out[5])
    sf = max_force / nf if nf > max_force else 1.0
    sm = max_torque / nm if nm > max_torque else 1.0
    for i in range(3):
        out[i] *= sf
        out[i + 3] *= sm
    return out


@njit("Tuple((f8, f8[::1], b1))(f8[:, :])", cache=True, nogil=True)
def det_grad(J_w):  # type: ignore[no-untyped-def]
    """``det J_w`` and ``∂det/∂q`` (6,) of a 6R chain's world Jacobian (derivation in
    :mod:`control.arm_kinematics`); ``ok`` False at an exactly zero pivot or a non-finite
    determinant, where the caller evaluates the determinants directly.

    LU with partial pivoting (the largest pivot, as LAPACK ``dgesv``), ``det`` the signed product
    of the pivots, ``J_w⁻¹`` from the LU, then the backward running sum over the joints."""
    n = 6
    lu = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            lu[i, j] = J_w[i, j]
    perm = np.arange(n)
    det = 1.0
    grad = np.zeros(n)
    for c in range(n):
        p = c
        big = abs(lu[c, c])
        for r in range(c + 1, n):
            if abs(lu[r, c]) > big:
                big = abs(lu[r, c])
                p = r
        if big == 0.0 or not math.isfinite(big):
            return 0.0, grad, False
        if p != c:
            for j in range(n):
                t = lu[c, j]
                lu[c, j] = lu[p, j]
                lu[p, j] = t
            t2 = perm[c]
            perm[c] = perm[p]
            perm[p] = t2
            det = -det
        piv = lu[c, c]
        det *= piv
        for r in range(c + 1, n):
            f = lu[r, c] / piv
            lu[r, c] = f
            for j in range(c + 1, n):
                lu[r, j] -= f * lu[c, j]
    if not math.isfinite(det):
        return 0.0, grad, False
    # J_w⁻¹: solve LU X = P I column by column
    inv = np.empty((n, n))
    col = np.empty(n)
    for e in range(n):
        for i in range(n):
            col[i] = 1.0 if perm[i] == e else 0.0
        for i in range(n):
            s = col[i]
            for k in range(i):
                s -= lu[i, k] * col[k]
            col[i] = s
        for i in range(n - 1, -1, -1):
            s = col[i]
            for k in range(i + 1, n):
                s -= lu[i, k] * col[k]
            col[i] = s / lu[i, i]
        for i in range(n):
            inv[i, e] = col[i]
    s0 = s1 = s2 = s3 = s4 = s5 = 0.0
    for k in range(5, 0, -1):
        v0, v1, v2, w0, w1, w2 = J_w[0, k], J_w[1, k], J_w[2, k], J_w[3, k], J_w[4, k], J_w[5, k]
        a0, a1, a2, b0, b1, b2 = inv[k, 0], inv[k, 1], inv[k, 2], inv[k, 3], inv[k, 4], inv[k, 5]
        s0 += w1 * a2 - w2 * a1
        s1 += w2 * a0 - w0 * a2
        s2 += w0 * a1 - w1 * a0
        s3 += v1 * a2 - v2 * a1 + w1 * b2 - w2 * b1
        s4 += v2 * a0 - v0 * a2 + w2 * b0 - w0 * b2
        s5 += v0 * a1 - v1 * a0 + w0 * b1 - w1 * b0
        v0, v1, v2 = J_w[0, k - 1], J_w[1, k - 1], J_w[2, k - 1]
        w0, w1, w2 = J_w[3, k - 1], J_w[4, k - 1], J_w[5, k - 1]
        grad[k - 1] = det * (v0 * s0 + v1 * s1 + v2 * s2 + w0 * s3 + w1 * s4 + w2 * s5)
    return det, grad, True


@njit("f8[::1](f8[:, :], f8[:], f8[:], f8, f8, f8[:], f8[:], f8[:], f8[:], f8, f8, f8)", cache=True, nogil=True)
def slave_qdot(J, v, g, H, H_block, q, lo, hi, vmax, dt, damping_max, sigma_threshold):  # type: ignore[no-untyped-def]
    """The slave's joint velocities (6,) of one tick: DLS, then the cost block, then the limits.

    The numeric core of :func:`control.dls.slave_joint_velocity`: :func:`dls_qdot` of ``J``
    (6, 6) and ``v`` (6,); above ``H_block`` the component along ``g = ∂H/∂q`` (6,) that would
    raise ``H`` is removed (:func:`control.dls.block_deeper`); then the speed scale and the
    per-joint position clip of :func:`control.dls.limit_joint_velocity` at ``q`` (6,) with the
    margin already inside ``lo``/``hi`` (6,) and speed limits ``vmax`` (6,)."""
    x = dls_qdot(J, v, damping_max, sigma_threshold)
    if not H <= H_block:  # (NaN H also blocks, as block_deeper does)
        g2 = 0.0
        gq = 0.0
        for i in range(6):
            g2 += g[i] * g[i]
            gq += g[i] * x[i]
        if gq > 0.0 and g2 > 0.0 and math.isfinite(g2):
            r = gq / g2
            for i in range(6):
                x[i] -= r * g[i]
    scale = 1.0
    for i in range(6):
        if not math.isfinite(x[i]):
            x[i] = 0.0
        if abs(x[i]) * scale > vmax[i]:
            scale = vmax[i] / abs(x[i])
    inv_dt = 1.0 / dt
    for i in range(6):
        upper = (hi[i] - q[i]) * inv_dt
        lower = (lo[i] - q[i]) * inv_dt
        if not lower < 0.0:
            lower = 0.0
        if not upper > 0.0:
            upper = 0.0
        xi = x[i] * scale
        if xi < lower:
            xi = lower
        if xi > upper:
            xi = upper
        x[i] = xi
    return x
