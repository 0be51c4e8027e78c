"""Compiled (numba) kernels of the 1 kHz tick: the 6×6 linear algebra of the slave and the cue.

Each kernel is the numeric core of a function whose reference implementation (SciPy BLAS and
LAPACK, the one the docstrings derive) stays beside it and is what the tests compare against
(``tests/control/test_kernels.py``, to rounding):

- :func:`dls_qdot` — :func:`control.dls.dls_joint_velocity` (``_dls_reference``);
- :func:`cue_wrench` — :func:`control.constraints.constraint_cue` (``_cue_reference``);
- :func:`det_grad` — :func:`control.arm_kinematics.det_and_gradient` (``_det_and_gradient_reference``);
- :func:`slave_qdot` — :func:`control.dls.slave_joint_velocity` (``_slave_reference``: the
  reference DLS, :func:`control.dls.block_deeper` and :func:`control.dls.limit_joint_velocity`);
- :func:`master_step` and :func:`master_hand_wrench` — :func:`control.master.step` and
  :func:`control.master.hand_wrench` (``_step_reference``, ``_hand_wrench_reference``: the scalar
  Python of the same operations). The 3×3 rotation helpers they use are those of
  :mod:`control.rotations` (row-major 9-tuples), compiled from the same source;
- :func:`coupling_twist` — :func:`control.coupling.slave_twist` (``_slave_twist_reference``);
- :func:`geom_quats` — the world orientations of the page's geoms (``server.sim``), against
  :func:`control.rotations.quat_multiply_batch`;
- :func:`object_states` — grasped / lifted / in-bin of every object, every tick of a trial
  (``server.metrics.ObjectMonitor``, against its numpy ``_observe_reference``); :func:`arm_collides`
  — whether the gripper arm touches the environment or a non-target object, every tick of a trial;
- :func:`record_rows` — a flush of a trial record's rows (``server.recording``, against
  ``TrialRecording.reference_row``);
- :func:`pose_rows` — a snapshot's slave, master and hand poses as rows (``server.cell``),
  against :func:`control.rotations.matrix_to_quat`;
- :func:`pose_distance` — the distance and rotation angle between two poses (the trial's path
  and motion metrics, ``server.metrics.Trial``), against numpy and ``log_so3``;
- :func:`tank_cue` — :func:`control.tank.tank_cue` (the impedance cue of modes ``learned`` and
  ``coaching`` through the energy tank, :func:`control.tank.stiffness_tank`);
- mode ``integral``'s trajectory kernels are in :mod:`control.integral_kernel`.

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

Arguments: float64 arrays of any layout (Pinocchio returns Fortran-ordered Jacobians), read-only or
not (the signatures take read-only views), and floats.
"""

from __future__ import annotations

import math
import types

import numpy as np
from numba import njit
from numba import types as nb

from control import rotations
from control.master import PACKED_FIELDS

__all__ = [
    "arm_collides",
    "chol_solve6",
    "coupling_twist",
    "cue_wrench",
    "det_grad",
    "dls_qdot",
    "geom_quats",
    "tank_cue",
    "master_hand_wrench",
    "master_step",
    "object_states",
    "pose_distance",
    "pose_rows",
    "record_rows",
    "slave_qdot",
]


# Signature types: inputs are read-only views of any layout (writable arrays convert to them, so
# callers pass Pinocchio's Fortran-ordered and frozen arrays as they are), outputs fresh C arrays.
_RO1 = nb.Array(nb.float64, 1, "A", readonly=True)
_RO2 = nb.Array(nb.float64, 2, "A", readonly=True)
_C1 = nb.Array(nb.float64, 1, "C")
_C2 = nb.Array(nb.float64, 2, "C")
_F8, _B1 = nb.float64, nb.boolean


@njit(nb.Tuple((_C1, _B1))(_C2, _RO1), cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
def _finite(J, v):  # type: ignore[no-untyped-def]
    s = 0.0
    for i in range(6):
        s += v[i]
        for j in range(6):
            s += J[i, j]
    return math.isfinite(s)


@njit(_C1(_RO2, _RO1, _F8, _F8), cache=True, nogil=True)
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
    vc = v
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


@njit(_C1(_RO2, _RO1, _F8, _F8, _F8, _F8), cache=True, nogil=True)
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


@njit(nb.Tuple((_F8, _C1, _B1))(_RO2), cache=True, nogil=True)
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


@njit(_C1(_RO2, _RO1, _RO1, _F8, _F8, _RO1, _RO1, _RO1, _RO1, _F8, _F8, _F8), cache=True, nogil=True)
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


# ---------------------------------------------------------------- the master (seed 001, eq. 1)
def _compile_flat(fn, **deps):  # type: ignore[no-untyped-def]
    """A row-major 9-tuple helper of :mod:`control.rotations` compiled as it is written there (one
    source for the Python reference and the kernels), its calls to other helpers bound to their
    compiled versions ``deps``."""
    g = dict(fn.__globals__)
    g.update(deps)
    f = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
    f.__qualname__, f.__module__ = fn.__qualname__, fn.__module__
    return njit(cache=True, nogil=True)(f)


_quat9 = _compile_flat(rotations.quat_flat)
_log9 = _compile_flat(rotations.log_flat, quat_flat=_quat9)
_exp9 = _compile_flat(rotations.exp_flat)
_mul9 = _compile_flat(rotations.mul_flat)
_mul_abt9 = _compile_flat(rotations.mul_abt_flat)
_trace_abt9 = _compile_flat(rotations.trace_abt_flat)

_P = {name: k for k, name in enumerate(PACKED_FIELDS)}
_MASS, _IX, _IY, _IZ = _P["mass_kg"], _P["inertia_x"], _P["inertia_y"], _P["inertia_z"]
_DT, _DR, _FMAX, _MMAX = _P["damping_Ns_per_m"], _P["rot_damping_Nms_per_rad"], _P["max_force_N"], _P["max_torque_Nm"]
_C0, _H0, _RR0 = _P["center_x"], _P["half_x"], _P["R_rest_00"]
_TILT, _COS_TILT, _COS_STOP = _P["max_tilt_rad"], _P["cos_tilt_x2_plus_1"], _P["cos_stop_x2_plus_1"]
_WK, _WC, _WKR, _WCR = (
    _P["wall_stiffness_N_per_m"],
    _P["wall_damping_Ns_per_m"],
    _P["wall_rot_stiffness_Nm_per_rad"],
    _P["wall_rot_damping_Nms_per_rad"],
)
_HK, _HC, _HKR, _HCR = (
    _P["hand_stiffness_N_per_m"],
    _P["hand_damping_Ns_per_m"],
    _P["hand_rot_stiffness_Nm_per_rad"],
    _P["hand_rot_damping_Nms_per_rad"],
)
_HFMAX, _HMMAX, _STOP_M, _STOP_RAD = (
    _P["hand_max_force_N"],
    _P["hand_max_torque_Nm"],
    _P["wall_hard_stop_m"],
    _P["wall_hard_stop_rad"],
)


@njit(cache=True, nogil=True)
def _r9(R):  # type: ignore[no-untyped-def]
    return (R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2])


@njit(cache=True, nogil=True)
def _rest9(P):  # type: ignore[no-untyped-def]
    k = _RR0
    return (P[k], P[k + 1], P[k + 2], P[k + 3], P[k + 4], P[k + 5], P[k + 6], P[k + 7], P[k + 8])


@njit(cache=True, nogil=True)
def _saturate6(t, max_force, max_torque):  # type: ignore[no-untyped-def]
    """:func:`control.master._saturate` on a (6,) array, in place."""
    nf = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    nm = math.sqrt(t[3] * t[3] + t[4] * t[4] + t[5] * t[5])
    if not (math.isfinite(nf) and math.isfinite(nm)):
        for i in range(6):
            t[i] = 0.0
        return
    sf = max_force / nf if nf > max_force else 1.0
    sm = max_torque / nm if nm > max_torque else 1.0
    for i in range(3):
        t[i] *= sf
        t[i + 3] *= sm


@njit(_C1(_RO1, _RO1, _RO2, _RO1, _RO1, _RO2), cache=True, nogil=True)
def master_hand_wrench(P, p, R, v, p_hand, R_hand):  # type: ignore[no-untyped-def]
    """``τ_h`` (6,) of :func:`control.master.hand_wrench` (a still hand) for packed params ``P``,
    the handle state ``p`` (3,), ``R`` (3, 3), ``v`` (6,) and the hand pose ``p_hand``, ``R_hand``."""
    out = np.zeros(6)
    Rh = _r9(R_hand)
    s = p_hand[0] + p_hand[1] + p_hand[2]
    for k in range(9):
        s += Rh[k]
    if not math.isfinite(s):
        return out
    rx, ry, rz = _log9(_mul_abt9(Rh, _r9(R)))
    k, c_t, kr, c_r = P[_HK], P[_HC], P[_HKR], P[_HCR]
    for i in range(3):
        out[i] = k * (p_hand[i] - p[i]) - c_t * v[i]
    out[3] = kr * rx - c_r * v[3]
    out[4] = kr * ry - c_r * v[4]
    out[5] = kr * rz - c_r * v[5]
    _saturate6(out, P[_HFMAX], P[_HMMAX])
    return out


@njit(cache=True, nogil=True)
def _wall(P, p, R9, v, out):  # type: ignore[no-untyped-def]
    """:func:`control.master._wall`: the workspace walls' wrench added to ``out`` (6,)."""
    inside = True
    for i in range(3):
        if not abs(p[i] - P[_C0 + i]) <= P[_H0 + i]:
            inside = False
    if not inside:
        for i in range(3):  # (not inside the box, or NaN)
            e = p[i] - P[_C0 + i]
            pen = abs(e) - P[_H0 + i]
            if pen > 0.0:
                s = 1.0 if e > 0.0 else -1.0
                out[i] += -s * max(0.0, P[_WK] * pen + P[_WC] * s * v[i])
    rest = _rest9(P)
    if _trace_abt9(R9, rest) >= P[_COS_TILT]:
        return
    x, y, z = _log9(_mul_abt9(R9, rest))
    theta = math.sqrt(x * x + y * y + z * z)
    if theta > P[_TILT]:
        ux, uy, uz = x / theta, y / theta, z / theta
        rate = ux * v[3] + uy * v[4] + uz * v[5]
        mag = max(0.0, P[_WKR] * (theta - P[_TILT]) + P[_WCR] * rate)
        out[3] += -mag * ux
        out[4] += -mag * uy
        out[5] += -mag * uz


@njit(nb.Tuple((_C1, _C2, _C1, _B1))(_RO1, _RO1, _RO2, _RO1, _RO1, _RO1, _F8), cache=True, nogil=True)
def master_step(P, p, R, v, tau, tau_h, dt):  # type: ignore[no-untyped-def]
    """One step of :func:`control.master.step` (seed 001, eq. 1) for packed params ``P``: the new
    ``p`` (3,), ``R`` (3, 3), ``v`` (6,) and ``ok`` (False when the state went non-finite: the
    caller recovers as the reference does). ``dt`` is checked by the caller."""
    f = np.empty(6)
    for i in range(6):
        f[i] = tau[i]
    _saturate6(f, P[_FMAX], P[_MMAX])
    th = tau_h[0] + tau_h[1] + tau_h[2] + tau_h[3] + tau_h[4] + tau_h[5]
    if math.isfinite(th):
        for i in range(6):
            f[i] += tau_h[i]
    R9 = _r9(R)
    tw = np.zeros(6)
    _wall(P, p, R9, v, tw)
    fx, fy, fz, mx, my, mz = f[0] + tw[0], f[1] + tw[1], f[2] + tw[2], f[3] + tw[3], f[4] + tw[4], f[5] + tw[5]
    vx, vy, vz, wx, wy, wz = v[0], v[1], v[2], v[3], v[4], v[5]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R9
    ix, iy, iz = P[_IX], P[_IY], P[_IZ]
    d_t, d_r = P[_DT], P[_DR]
    h = dt / P[_MASS]
    vx += h * (fx - d_t * vx)
    vy += h * (fy - d_t * vy)
    vz += h * (fz - d_t * vz)
    mx -= d_r * wx
    my -= d_r * wy
    mz -= d_r * wz
    bx = r00 * wx + r10 * wy + r20 * wz
    by = r01 * wx + r11 * wy + r21 * wz
    bz = r02 * wx + r12 * wy + r22 * wz
    nx = r00 * mx + r10 * my + r20 * mz
    ny = r01 * mx + r11 * my + r21 * mz
    nz = r02 * mx + r12 * my + r22 * mz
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
    p_new = np.empty(3)
    p_new[0], p_new[1], p_new[2] = p[0] + dt * vx, p[1] + dt * vy, p[2] + dt * vz
    v_new = np.empty(6)
    R_out = np.empty((3, 3))
    if not math.isfinite(vx + vy + vz + wx + wy + wz + p_new[0] + p_new[1] + p_new[2]):
        return p_new, R_out, v_new, False
    v_new[0], v_new[1], v_new[2] = vx, vy, vz
    for i in range(3):  # hard stops beyond the spring walls: clamp, kill the outward velocity
        lim = P[_H0 + i] + P[_STOP_M]
        e = p_new[i] - P[_C0 + i]
        if e > lim:
            p_new[i] = P[_C0 + i] + lim
            v_new[i] = min(v_new[i], 0.0)
        elif e < -lim:
            p_new[i] = P[_C0 + i] - lim
            v_new[i] = max(v_new[i], 0.0)
    R_new = _mul9(_exp9(dt * wx, dt * wy, dt * wz), R9)
    rest = _rest9(P)
    if _trace_abt9(R_new, rest) < P[_COS_STOP]:
        x, y, z = _log9(_mul_abt9(R_new, rest))
        theta = math.sqrt(x * x + y * y + z * z)
        ux, uy, uz = x / theta, y / theta, z / theta
        lim = P[_TILT] + P[_STOP_RAD]
        R_new = _mul9(_exp9(lim * ux, lim * uy, lim * uz), rest)
        out = ux * wx + uy * wy + uz * wz
        if out > 0.0:
            wx, wy, wz = wx - out * ux, wy - out * uy, wz - out * uz
    v_new[3], v_new[4], v_new[5] = wx, wy, wz
    for k in range(9):
        R_out[k // 3, k % 3] = R_new[k]
    return p_new, R_out, v_new, True


# ---------------------------------------------------------------- the coupling (seed 001, eq. 3)
@njit(_C1(_RO1, _RO2, _RO1, _RO1, _RO2, _RO1, _RO2, _RO1, _RO2, _F8, _F8, _F8), cache=True, nogil=True)
def coupling_twist(p_m, R_m, v_m, p_s, R_s, p_m0, R_m0, p_s0, R_s0, lam, st, sr):  # type: ignore[no-untyped-def]
    """``v_s`` (6,) of :func:`control.coupling.slave_twist` (clutch released) from the current
    poses, the master twist ``v_m`` (6,) and the anchor ``p_m0, R_m0, p_s0, R_s0``."""
    delta = _mul_abt9(_r9(R_m), _r9(R_m0))
    if sr != 1.0:
        dx, dy, dz = _log9(delta)
        delta = _exp9(sr * dx, sr * dy, sr * dz)
    R_sd = _mul9(delta, _r9(R_s0))
    ex, ey, ez = _log9(_mul_abt9(R_sd, _r9(R_s)))
    out = np.empty(6)
    for i in range(3):
        out[i] = lam * (st * (p_m[i] - p_m0[i]) - (p_s[i] - p_s0[i])) + st * v_m[i]
    out[3] = lam * ex + sr * v_m[3]
    out[4] = lam * ey + sr * v_m[4]
    out[5] = lam * ez + sr * v_m[5]
    return out


# ---------------------------------------------------------------- the page's geoms
@njit(_C2(_RO2, nb.Array(nb.int64, 1, "A", readonly=True), _RO2), cache=True, nogil=True)
def geom_quats(xquat, geom_body, geom_quat):  # type: ignore[no-untyped-def]
    """World orientations (G, 4) wxyz, ``w ≥ 0``, of G geoms: ``xquat[geom_body[g]] ⊗ geom_quat[g]``
    (:func:`control.rotations.quat_multiply_batch` of the rows, then the sign with ``w ≥ 0``)."""
    n = geom_body.shape[0]
    out = np.empty((n, 4))
    for g in range(n):
        i = geom_body[g]
        aw, ax, ay, az = xquat[i, 0], xquat[i, 1], xquat[i, 2], xquat[i, 3]
        bw, bx, by, bz = geom_quat[g, 0], geom_quat[g, 1], geom_quat[g, 2], geom_quat[g, 3]
        w = aw * bw - ax * bx - ay * by - az * bz
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        s = -1.0 if w < 0.0 else 1.0
        out[g, 0], out[g, 1], out[g, 2], out[g, 3] = s * w, s * x, s * y, s * z
    return out


# ---------------------------------------------------------------- the cell's trial bookkeeping
_I32_2 = nb.Array(nb.int32, 2, "A", readonly=True)
_I64_1 = nb.Array(nb.int64, 1, "A", readonly=True)
HELD, LIFTED, IN_BIN = 1, 2, 4


STATE_BITS = 3  # bits per object in :func:`object_states`' packed answer (at most 21 objects)


@njit(nb.int64(_I32_2, _I64_1, _I64_1, _RO2, _RO2, _I64_1, _RO1, _RO2, _RO1), cache=True, nogil=True)
def object_states(contact_geom, owner, finger, xipos, xpos, body_ids, centre, R, half):  # type: ignore[no-untyped-def]
    """Per object ``k``, bits :data:`HELD` | :data:`LIFTED` | :data:`IN_BIN` shifted left by
    ``STATE_BITS·k``, packed in one integer (``server.metrics.ObjectMonitor``; reference
    ``ObjectMonitor._observe_reference``): held = both fingers touch it (``finger`` bit 1 left, 2
    right, per geom; ``owner`` the object index per geom, −1 none); lifted = held and its body
    origin above 1 cm; in bin = not held and its centre of mass inside the box ``half`` of the bin
    frame (``centre``, ``R``). One integer: the caller compares it with the last tick's for free."""
    n = body_ids.shape[0]
    touch = np.zeros(n, np.int64)
    for c in range(contact_geom.shape[0]):
        g1, g2 = contact_geom[c, 0], contact_geom[c, 1]
        o, f = owner[g2], finger[g1]
        if o >= 0 and f > 0:
            touch[o] |= f
        o, f = owner[g1], finger[g2]
        if o >= 0 and f > 0:
            touch[o] |= f
    out = 0
    for k in range(n):
        b = body_ids[k]
        held = touch[k] == 3
        at = STATE_BITS * k
        if held:
            out |= HELD << at
            if xpos[b, 2] > 0.01:
                out |= LIFTED << at
        else:
            inside = True
            for j in range(3):
                d = (xipos[b, 0] - centre[0]) * R[0, j] + (xipos[b, 1] - centre[1]) * R[1, j]
                d += (xipos[b, 2] - centre[2]) * R[2, j]
                if abs(d) > half[j]:
                    inside = False
            if inside:
                out |= IN_BIN << at
    return out


@njit(nb.boolean(_I32_2, _I64_1, _I64_1, _I64_1, _I64_1, nb.int64), cache=True, nogil=True)
def arm_collides(contact_geom, arm, env, owner, finger, targets):  # type: ignore[no-untyped-def]
    """Whether the gripper arm collides (``server.metrics.ObjectMonitor``): a contact of one of its
    geoms (``arm`` 1) with the environment (``env`` 1: the table, floor, pedestals, bin, the camera
    arm), of a geom that is not a finger (``finger`` 0) with an object (``owner`` ≥ 0), or of a
    finger with an object that is not a target (bit ``owner`` of ``targets`` clear)."""
    for c in range(contact_geom.shape[0]):
        for a, b in ((contact_geom[c, 0], contact_geom[c, 1]), (contact_geom[c, 1], contact_geom[c, 0])):
            if arm[a] == 0:
                continue
            if env[b] != 0:
                return True
            o = owner[b]
            if o >= 0 and (finger[a] == 0 or (targets >> o) & 1 == 0):
                return True
    return False


_F32_C2 = nb.Array(nb.float32, 2, "C")


#: the numbers of one tick in :func:`record_rows`'s ``X`` after its ``qpos``: p_hand, R_hand,
#: p_m, R_m, p_s, R_s (3 + 9 each), τ, τ_c, τ_g, τ_h (6 each), the vibration (4)
RECORD_TICK_NUMBERS = 64


@njit(cache=True, nogil=True)
def _put_pose_x(row, at, x, o):  # type: ignore[no-untyped-def]
    """Position ``x[o:o+3]`` and the quaternion of the row-major rotation ``x[o+3:o+12]`` into ``row[at:at+7]``."""
    row[at], row[at + 1], row[at + 2] = x[o], x[o + 1], x[o + 2]
    w, x_, y, z = _quat9((x[o + 3], x[o + 4], x[o + 5], x[o + 6], x[o + 7], x[o + 8], x[o + 9], x[o + 10], x[o + 11]))
    row[at + 3], row[at + 4], row[at + 5], row[at + 6] = w, x_, y, z


@njit(nb.void(_F32_C2, _RO2, nb.int64, _I64_1, _I64_1, _RO2), cache=True, nogil=True)
def record_rows(rows, X, nq, qadr, obj_adr, scal):  # type: ignore[no-untyped-def]
    """Fill the base columns, the H terms and the object poses of a flush of record rows, one row per
    tick ``i`` (``server.recording``; reference ``TrialRecording.reference_row``, the column order
    of ``records.columns``). ``X[i]`` is the tick's ``qpos`` (``nq`` numbers), then
    :data:`RECORD_TICK_NUMBERS`: the hand, master and slave poses (position, row-major rotation),
    τ, τ_c, τ_g, τ_h and the vibration. A row: the joints of both arms (``qpos`` at ``qadr[:12]``),
    the three poses (quaternions by :func:`control.rotations.quat_flat`), the four wrenches, the
    vibration, H, the gripper's width (the fingers at ``qadr[12:14]``), the flags, the H terms
    (``scal[i]``: H, clutch, estop, hold, decoupled, collision, then the terms), then 7 numbers of
    each object's free joint at ``obj_adr``."""
    n_terms = scal.shape[1] - 6
    for i in range(rows.shape[0]):
        row = rows[i]
        x = X[i]
        for j in range(12):
            row[j] = x[qadr[j]]
        _put_pose_x(row, 12, x, nq)
        _put_pose_x(row, 19, x, nq + 12)
        _put_pose_x(row, 26, x, nq + 24)
        for j in range(28):  # τ, τ_c, τ_g, τ_h, vibration: consecutive in X and in the row
            row[33 + j] = x[nq + 36 + j]
        row[61] = scal[i, 0]
        row[62] = x[qadr[12]] + x[qadr[13]]
        for j in range(5):
            row[63 + j] = scal[i, 1 + j]
        k = 68
        for j in range(n_terms):
            row[k] = scal[i, 6 + j]
            k += 1
        for o in range(obj_adr.shape[0]):
            a = obj_adr[o]
            for j in range(7):
                row[k + j] = x[a + j]
            k += 7


@njit(nb.UniTuple(nb.float64, 2)(_RO1, _RO2, _RO1, _RO2), cache=True, nogil=True)
def pose_distance(p, R, p_ref, R_ref):  # type: ignore[no-untyped-def]
    """(‖p − p_ref‖, ‖log(R R_refᵀ)‖) (``server.metrics.Trial``; reference: numpy norm and
    :func:`control.rotations.log_so3`, the same 9-tuple helpers compiled)."""
    dx, dy, dz = p[0] - p_ref[0], p[1] - p_ref[1], p[2] - p_ref[2]
    x, y, z = _log9(_mul_abt9(_r9(R), _r9(R_ref)))
    return math.sqrt(dx * dx + dy * dy + dz * dz), math.sqrt(x * x + y * y + z * z)


# ---------------------------------------------------------------- an impedance cue through the energy tank
@njit(
    nb.Tuple((_C1, _C2, _C1, _F8))(_RO1, _RO2, _RO1, _RO2, _RO2, _F8, _RO2, _RO1, _F8, _F8, _RO1, _RO2, _RO1, _F8),
    cache=True,
    nogil=True,
)
def tank_cue(p_d, R_d, v_d, K_i, B_i, fade, K_prev, e_prev, E, E_max, p_m, R_m, v_m, dt):  # type: ignore[no-untyped-def]
    """``(τ, K, e, E)`` of :func:`control.tank.tank_cue` (modes ``learned`` and ``coaching``):
    the pose error ``e = (p_d − p_m, log(R_d R_mᵀ))`` (6,) to the reference ``(p_d, R_d)``, the
    stiffness ``fade · K_i`` (6, 6) through the energy tank (:func:`control.tank.stiffness_tank`)
    from ``K_prev``, and ``τ = K e + fade · B_i (v_d − v_m)``."""
    e = np.empty(6)
    for i in range(3):
        e[i] = p_d[i] - p_m[i]
    e[3], e[4], e[5] = _log9(_mul_abt9(_r9(R_d), _r9(R_m)))
    diss = 0.0  # (e − e_prev)ᵀ B (e − e_prev)
    dP = 0.0  # ½ eᵀ (K_des − K_prev) e
    for i in range(6):
        di = e[i] - e_prev[i]
        for j in range(6):
            diss += di * fade * B_i[i, j] * (e[j] - e_prev[j])
            dP += e[i] * (fade * K_i[i, j] - K_prev[i, j]) * e[j]
    avail = E + diss / dt
    dP *= 0.5
    s = 1.0 if dP <= avail else avail / dP
    K = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            K[i, j] = K_prev[i, j] + s * (fade * K_i[i, j] - K_prev[i, j])
    tau = np.empty(6)
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += K[i, j] * e[j] + fade * B_i[i, j] * (v_d[j] - v_m[j])
        tau[i] = acc
    return tau, K, e, min(E_max, max(0.0, avail - s * dP))


# ---------------------------------------------------------------- a snapshot's poses (server.cell.Cell.pack)
@njit(nb.void(_C2, _RO1, _RO2, _RO1, _RO2, _RO1, _RO2), cache=True, nogil=True)
def pose_rows(out, p_a, R_a, p_b, R_b, p_c, R_c):  # type: ignore[no-untyped-def]
    """``out`` (3, 7) ← the rows ``[p (3), wxyz (4)]`` of three poses (the quaternion of each
    ``R`` by :func:`control.rotations.quat_flat`, compiled: ``w ≥ 0``); reference:
    ``control.rotations.matrix_to_quat`` row by row."""
    for k in range(3):
        if k == 0:
            p, R = p_a, R_a
        elif k == 1:
            p, R = p_b, R_b
        else:
            p, R = p_c, R_c
        out[k, 0], out[k, 1], out[k, 2] = p[0], p[1], p[2]
        out[k, 3], out[k, 4], out[k, 5], out[k, 6] = _quat9(_r9(R))
