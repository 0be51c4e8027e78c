"""Kinematics of the 6R arm: batched forward kinematics with Jacobians, and ``det J`` with its gradient.

This module owns the arm's kinematics as the control code evaluates it outside Pinocchio's
one-configuration calls: :class:`ArmKinematics` (the joint placements and axes of a Pinocchio
model, read once), :func:`forward_kinematics` (TCP poses, world-aligned Jacobians ``J`` and world
Jacobians ``J_w`` at ``S`` configurations in one numpy pass) and :func:`det_and_gradient` /
:func:`det_and_gradient_batch` (``det J`` and its exact gradient ``∂det J/∂q``, the quantity the
singularity terms of seed 001 eq. 5 (:mod:`control.constraints`) and seed 000 §IV
(:mod:`control.plan_cost`) are functions of). Notation as in :mod:`control`: ``q`` (S, 6) rad;
``[ṗ; ω] = J q̇`` in W at the TCP.

Determinant and its gradient
----------------------------
*Invariance.* ``det J`` does not depend on the reference point nor on the frame's rotation:
Pinocchio's ``WORLD``, ``LOCAL_WORLD_ALIGNED`` and ``LOCAL`` Jacobians differ by a left factor
``[[I, −[r]×], [0, I]]`` (change of reference point, det 1) and/or ``blockdiag(Rᵀ, Rᵀ)`` (det 1).
So ``det J`` equals the determinant of the *world* (spatial) Jacobian ``J_w``, whose columns are
the joint screws ``ξ_i = [p_i × ω_i; ω_i]`` in W.

*Derivative.* For a serial chain of revolute joints, moving joint k carries every screw after
it: ``∂ξ_i/∂q_k = [ξ_k, ξ_i] = ad(ξ_k) ξ_i`` for ``k < i`` and 0 for ``k ≥ i`` (``[·,·]`` the Lie
bracket of twists, ``[v; ω]`` order: ``[ξ_k, ξ_i] = [ω_k × v_i + v_k × ω_i; ω_k × ω_i]``).
Jacobi's formula ``d det = tr(adj(J_w) dJ_w)``, expanded column by column, is
``∂det/∂q_k = Σ_{i>k} det(J_w with column i replaced by [ξ_k, ξ_i])``. By Cramer's rule each of
them is ``adj(J_w)_i [ξ_k, ξ_i] = ξ_kᵀ s_i`` with ``s_i = [ω_i × a_i; v_i × a_i + ω_i × b_i]``,
``[a_i; b_i]`` row ``i`` of ``adj(J_w) = det J_w · J_w⁻¹`` (one LU), so
``∂det/∂q_k = ξ_kᵀ Σ_{i>k} s_i``: one backward running sum over the joints. At an exactly
singular (zero pivot) or non-finite ``J_w`` the 15 determinants are evaluated directly (batched
LU), so the gradient stays exact and well defined at ``det J = 0``. (Pinocchio's
``getJointKinematicHessian`` holds the same brackets, but pinocchio 4.1's Python binding hands
the tensor's column-major buffer back as a C-ordered array, scrambling the indices —
``H.ravel().reshape(H.shape, order="F")`` recovers them — so it is not used.)

Speed: :func:`forward_kinematics` batches the ``S`` samples of the corrector
(:mod:`control.corrector`); :func:`det_and_gradient` is a float kernel of one ``J_w`` (the tick)
and :func:`det_and_gradient_batch` applies it to each of ``S`` (the corrector computes it only
where ``|det J| < ε``). Both agree with Pinocchio and with finite differences (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg import lapack

from control.errors import ParameterError, ShapeError
from control.lazy import kernels
from control.rotations import cross_batch

__all__ = [
    "ArmKinematics",
    "Kinematics",
    "det_and_gradient",
    "det_and_gradient_batch",
    "forward_kinematics",
]

FloatArray = npt.NDArray[np.float64]

_EYE3 = np.eye(3)


# --------------------------------------------------------------------------- forward kinematics


@dataclass(frozen=True, eq=False)
class ArmKinematics:
    """The constants of a 6R chain for batched forward kinematics (from a Pinocchio model).

    ``placements_R`` (6, 3, 3), ``placements_p`` (6, 3) m: joint ``i``'s placement in its parent
    joint's frame (Pinocchio's ``jointPlacements``; joint 0's parent is W); ``axes`` (6, 3): the
    revolute axis in joint ``i``'s frame; ``tcp_R`` (3, 3), ``tcp_p`` (3,) m: the TCP frame in the
    last joint's frame. Build with :meth:`from_model`; immutable (Pinocchio's "model" role).
    """

    placements_R: FloatArray
    placements_p: FloatArray
    axes: FloatArray
    tcp_R: FloatArray
    tcp_p: FloatArray
    # precomputed per joint: A_i = R_i [a_i]×, C_i = R_i [a_i]×², R_i a_i (Rodrigues in the parent frame)
    _A: FloatArray = field(init=False, repr=False)
    _C: FloatArray = field(init=False, repr=False)
    _Ra: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        shapes = {"placements_R": (6, 3, 3), "placements_p": (6, 3), "axes": (6, 3), "tcp_R": (3, 3), "tcp_p": (3,)}
        for name, shape in shapes.items():
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != shape or not np.isfinite(arr).all():
                raise ShapeError(f"{name} must be a finite array of shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        norms = np.linalg.norm(self.axes, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-9):
            raise ParameterError(f"axes must be unit vectors, got norms {norms.tolist()}")
        K = np.zeros((6, 3, 3))
        a = self.axes
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        for name, arr in (
            ("_A", self.placements_R @ K),
            ("_C", self.placements_R @ K @ K),
            ("_Ra", np.einsum("ijk,ik->ij", self.placements_R, a)),
        ):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_model(cls, model: pin.Model, frame_id: int) -> ArmKinematics:
        """Read the chain of ``model`` (nq = nv = 6, six 1-DoF revolute joints in series) up to ``frame_id``.

        Raises :class:`ParameterError` for any other structure (prismatic, branched, a frame not
        on the last joint).
        """
        if model.nq != 6 or model.nv != 6 or model.njoints != 7:
            raise ParameterError(f"model must have six 1-DoF joints (nq = nv = 6), got nq={model.nq}, nv={model.nv}")
        Rs, ps, axes = [], [], []
        for j in range(1, 7):
            if model.parents[j] != j - 1 or model.joints[j].idx_q != j - 1:
                raise ParameterError(f"joint {model.names[j]!r} is not in series (parent {model.parents[j]})")
            jm = model.joints[j]
            jd = jm.createData()
            jm.calc(jd, np.zeros(6))
            S = np.asarray(jd.S, dtype=np.float64).reshape(6)
            if np.linalg.norm(S[:3]) > 1e-12 or abs(np.linalg.norm(S[3:]) - 1.0) > 1e-9:
                raise ParameterError(f"joint {model.names[j]!r} is not revolute (motion subspace {S.tolist()})")
            M = model.jointPlacements[j]
            Rs.append(np.array(M.rotation))
            ps.append(np.array(M.translation))
            axes.append(S[3:])
        fr = model.frames[frame_id]
        if fr.parentJoint != 6:
            raise ParameterError(f"frame {fr.name!r} must be attached to the last joint, got joint {fr.parentJoint}")
        return cls(
            placements_R=np.array(Rs),
            placements_p=np.array(ps),
            axes=np.array(axes),
            tcp_R=np.array(fr.placement.rotation),
            tcp_p=np.array(fr.placement.translation),
        )


class Kinematics(NamedTuple):
    """Batched forward kinematics (:func:`forward_kinematics`) at ``S`` configurations.

    ``q`` (S, 6) rad; ``p`` (S, 3) m and ``R`` (S, 3, 3) the TCP pose (world-from-TCP); ``J``
    (S, 6, 6) the world-aligned TCP Jacobian (Pinocchio's ``LOCAL_WORLD_ALIGNED``,
    ``[ṗ; ω] = J q̇``); ``J_w`` (S, 6, 6) the world (spatial) Jacobian, columns the joint screws
    ``ξ_i = [p_i × ω_i; ω_i]`` (Pinocchio's ``WORLD``; ``det J_w = det J``).
    """

    q: FloatArray
    p: FloatArray
    R: FloatArray
    J: FloatArray
    J_w: FloatArray


def forward_kinematics(kin: ArmKinematics, q: npt.ArrayLike) -> Kinematics:
    """TCP poses and Jacobians at ``q`` (S, 6) rad, batched (agrees with Pinocchio, tested).

    Per joint ``i``: ``T ← T · M_i · Rot(a_i, q_i)`` with Rodrigues
    ``M_R Rot = M_R + sin q A_i + (1 − cos q) C_i`` (precomputed ``A_i = M_R [a]×``,
    ``C_i = M_R [a]×²``); joint origin ``p_i`` and world axis ``ω_i = R_parent M_R a_i``.
    """
    qa = np.asarray(q, dtype=np.float64)
    if qa.ndim != 2 or qa.shape[1] != 6:
        raise ShapeError(f"q must have shape (S, 6), got {qa.shape}")
    S = qa.shape[0]
    vers = 1.0 - np.cos(qa)
    sn = np.sin(qa)
    R = np.broadcast_to(_EYE3, (S, 3, 3))
    p = np.zeros((S, 3))
    origins = np.empty((S, 6, 3))
    axes = np.empty((S, 6, 3))
    for i in range(6):
        p = p + np.einsum("sij,j->si", R, kin.placements_p[i])
        origins[:, i] = p
        axes[:, i] = np.einsum("sij,j->si", R, kin._Ra[i])
        local = kin.placements_R[i] + sn[:, i, None, None] * kin._A[i] + vers[:, i, None, None] * kin._C[i]
        R = R @ local
    p_tcp = p + np.einsum("sij,j->si", R, kin.tcp_p)
    R_tcp = R @ kin.tcp_R
    J = np.empty((S, 6, 6))
    J_w = np.empty((S, 6, 6))
    lin = cross_batch(axes, p_tcp[:, None, :] - origins)  # ω_i × (p_tcp − p_i)
    J[:, :3, :] = lin.transpose(0, 2, 1)
    J[:, 3:, :] = axes.transpose(0, 2, 1)
    J_w[:, :3, :] = cross_batch(origins, axes).transpose(0, 2, 1)  # p_i × ω_i
    J_w[:, 3:, :] = J[:, 3:, :]
    return Kinematics(q=qa, p=p_tcp, R=R_tcp, J=J, J_w=J_w)


# --------------------------------------------------------------------------- det J and its gradient


def _ad_tables() -> tuple[npt.NDArray[np.intp], FloatArray]:
    """Gather tables of ``ad(ξ) = [[ω×, v×], [0, ω×]]`` for a twist ``ξ = [v; ω]`` (Pinocchio's order).

    Entry (r, c) of ``ad(ξ)`` is ``sign[r, c] * ξ_ext[src[r, c]]``, ``ξ_ext = [ξ; 0]`` (index 6 is 0).
    """
    src = np.full((6, 6), 6, dtype=np.intp)
    sign = np.zeros((6, 6))
    skew = ((0, 1, 2, -1.0), (0, 2, 1, 1.0), (1, 0, 2, 1.0), (1, 2, 0, -1.0), (2, 0, 1, -1.0), (2, 1, 0, 1.0))
    for off_r, off_c, first in ((0, 0, 3), (0, 3, 0), (3, 3, 3)):  # ω× (top left), v×, ω× (bottom right)
        for r, c, k, sg in skew:
            src[off_r + r, off_c + c] = first + k
            sign[off_r + r, off_c + c] = sg
    return src, sign


_AD_SRC, _AD_SIGN = _ad_tables()
# Pairs (k, i), k < i: joint k moves joint i's screw. Slot n holds det(J with column i_n
# replaced by ∂J_i/∂q_k); slot 15 holds det(J) itself.
_PAIR_K = np.array([k for i in range(6) for k in range(i)], dtype=np.intp)
_PAIR_I = np.array([i for i in range(6) for _ in range(i)], dtype=np.intp)
_PAIR_N = np.arange(15)


_EYE6 = np.eye(6)
_EYE6.setflags(write=False)


def det_and_gradient(J_w: FloatArray) -> tuple[float, list[float]]:
    """``det J_w`` and ``∂det/∂q`` (6 floats) from the world (spatial) Jacobian ``J_w`` (6, 6) of a 6R chain.

    Computed by the compiled kernel :func:`control.kernels.det_grad` (the tick calls it
    through :func:`control.constraints.constraint_cost`); :func:`_det_and_gradient_reference`
    (below: the derivation, LAPACK ``dgesv``) is the reference it is tested against. At an
    exactly singular (zero pivot) or non-finite ``J_w`` the 15 determinants are evaluated
    directly (:func:`_det_and_gradient_cofactors`).
    """
    k = kernels()  # numba: loaded on first use (control.lazy)
    det, grad, ok = k.det_grad(np.asarray(J_w, dtype=np.float64))
    if not ok:
        return _det_and_gradient_cofactors(J_w)
    return det, grad.tolist()


def _det_and_gradient_reference(J_w: FloatArray) -> tuple[float, list[float]]:
    """``det J_w`` and ``∂det/∂q`` (6 floats) from the world (spatial) Jacobian ``J_w`` (6, 6) of a 6R chain.

    The reference of the compiled kernel (float arithmetic on lists, about 10 µs). Derivation in
    the module docstring: Cramer's rule turns each determinant of
    Jacobi's formula into a row of the adjugate: ``det(J_w with column i replaced by b) = adj(J_w)_i b``. With that row
    ``[a_i; b_i]`` and the bracket ``[ξ_k, ξ_i] = [ω_k × v_i + v_k × ω_i; ω_k × ω_i]``, the
    scalar triple product moves ``ξ_k`` out:

        adj(J_w)_i [ξ_k, ξ_i] = ξ_kᵀ s_i,    s_i = [ω_i × a_i; v_i × a_i + ω_i × b_i],
        ∂det/∂q_k = ξ_kᵀ Σ_{i>k} s_i,

    one backward running sum over the joints. ``adj(J_w) = det(J_w) J_w⁻¹`` comes from one LU
    (``dgesv`` against I; ``det`` is the product of its pivots, so ``det · J_w⁻¹`` stays accurate
    near a singularity). At an exactly singular (zero pivot) or non-finite ``J_w`` the 15
    determinants are evaluated directly (:func:`_det_and_gradient_cofactors`).
    """
    # The LU of J_w itself (not of the copy-free J_wᵀ), as np.linalg.det would factor it: a det J
    # that is only rounding noise at a singularity keeps its sign, and so does the cue.
    lu, piv, inv, info = lapack.dgesv(J_w, _EYE6)
    if info != 0:
        return _det_and_gradient_cofactors(J_w)
    det = math.prod(lu.diagonal().tolist())
    for i, p in enumerate(piv.tolist()):
        if p != i:  # each row interchange of the LU flips the sign
            det = -det
    if not math.isfinite(det):
        return _det_and_gradient_cofactors(J_w)
    xi = J_w.T.tolist()  # ξ_i = [v_i; ω_i]
    z = inv.tolist()  # rows of J_w⁻¹: [a_i; b_i] = adj(J_w)_i / det
    grad = [0.0] * 6  # ∂det/∂q_5 = 0: no screw comes after the last joint
    s0 = s1 = s2 = s3 = s4 = s5 = 0.0  # Σ_{i>k} s_i / det
    for k in range(5, 0, -1):
        v0, v1, v2, w0, w1, w2 = xi[k]
        a0, a1, a2, b0, b1, b2 = z[k]
        s0 += w1 * a2 - w2 * a1
        s1 += w2 * a0 - w0 * a2
        s2 += w0 * a1 - w1 * a0
        s3 += v1 * a2 - v2 * a1 + w1 * b2 - w2 * b1
        s4 += v2 * a0 - v0 * a2 + w2 * b0 - w0 * b2
        s5 += v0 * a1 - v1 * a0 + w0 * b1 - w1 * b0
        v0, v1, v2, w0, w1, w2 = xi[k - 1]
        grad[k - 1] = det * (v0 * s0 + v1 * s1 + v2 * s2 + w0 * s3 + w1 * s4 + w2 * s5)
    return det, grad


def _det_and_gradient_cofactors(J_w: FloatArray) -> tuple[float, list[float]]:
    """The same as :func:`det_and_gradient` by 15 batched LU determinants (exact at ``det = 0``)."""
    ext = np.empty((7, 6))
    ext[:6] = J_w
    ext[6] = 0.0
    ad = ext[_AD_SRC].transpose(2, 0, 1) * _AD_SIGN  # (6, 6, 6): ad[k] = ad(J_k)
    brackets = ad @ J_w  # brackets[k][:, i] = [J_k, J_i] = ∂J_i/∂q_k for k < i
    mats = np.empty((16, 6, 6))
    mats[:] = J_w
    mats[_PAIR_N, :, _PAIR_I] = brackets[_PAIR_K, :, _PAIR_I]
    dets = np.linalg.det(mats)
    grad = np.bincount(_PAIR_K, weights=dets[:15], minlength=6).astype(np.float64, copy=False)
    return float(dets[15]), grad.tolist()


def det_and_gradient_batch(J_w: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``det J`` (S,) m³ and ``∂det J/∂q`` (S, 6) m³/rad from world Jacobians ``J_w`` (S, 6, 6).

    :func:`det_and_gradient` of each (a 6R serial chain, columns ordered root first).
    """
    Jw = np.asarray(J_w, dtype=np.float64)
    if Jw.ndim != 3 or Jw.shape[1:] != (6, 6):
        raise ShapeError(f"J_w must have shape (S, 6, 6), got {Jw.shape}")
    S = Jw.shape[0]
    det = np.empty(S)
    grad = np.empty((S, 6))
    for s in range(S):
        det[s], grad[s] = det_and_gradient(Jw[s])
    return det, grad
