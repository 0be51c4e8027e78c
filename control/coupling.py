"""Master/slave velocity coupling with a roto-translational scale and a clutch (seed 001, eq. 3).

Seed 001, §3.2.1, eq. 3: the slave end-effector is velocity-controlled,

    v_s = λ [Δp_m − Δp_s ; R_sᵀ ˢθu_s,d] + v_m,

with ``Δp_m = p_m − p_m0``, ``Δp_s = p_s − p_s0`` and ``ˢθu_s,d`` the angle-axis of
``ˢR_s,d = ˢ⁰R_sᵀ ᵐ⁰R_m``. The feed-forward ``v_m`` gives responsiveness, the λ term removes
drift. This module implements it with translation and rotation scale factors ``s_t``, ``s_r``
and with the orientation error written consistently in the world frame W:

    v_s = λ [s_t Δp_m − Δp_s ; e_R] + [s_t ṗ_m ; s_r ω_m]          (all (3,) blocks in W)
    R_sd = exp_so3(s_r log_so3(R_m R_m0ᵀ)) R_s0,    e_R = log_so3(R_sd R_sᵀ).

Why this form and not the paper's literally:

1. *Frame of θu.* ``ˢθu_s,d`` is expressed in S (it is the log of a rotation *relative to the
   current slave frame*). A world-frame twist needs it in W, and a vector in S maps to W by
   ``R_s`` (world-from-slave), not ``R_sᵀ``; on the 6-vector this is the block-diagonal world
   rotation ``blockdiag(R_s, R_s)`` applied to ``[·; ˢθu]``. Indeed
   ``R_s log(R_sᵀ R_sd) = log(R_s (R_sᵀ R_sd) R_sᵀ) = log(R_sd R_sᵀ) = e_R``. (``R_sᵀ`` is right
   only if ``R_s`` is read as slave-from-world, or if the twist is wanted in S.)
2. *Composition of the desired orientation.* The paper's ``ˢR_s,d = ˢ⁰R_sᵀ ᵐ⁰R_m`` with
   ``ˢ⁰R_s = R_s0ᵀ R_s`` and ``ᵐ⁰R_m = R_m0ᵀ R_m`` gives ``R_sd = R_s0 R_m0ᵀ R_m``: the
   master's rotation since the anchor *in the master's anchor frame* applied to the slave in its
   anchor frame. Writing ``Δ = R_m R_m0ᵀ`` (the master's rotation since the anchor in W) and
   ``A = R_s0 R_m0ᵀ``, that is ``R_sd = (A Δ Aᵀ) R_s0``: the slave turns about the master's
   axis *rotated by A*. But the world-frame feed-forward ``ω_m`` integrates to ``Δ R_s0``
   (the slave turns about the master's axis in W). The two agree only when ``A Δ Aᵀ = Δ`` for
   all Δ, i.e. when ``R_s0 = R_m0``; otherwise the λ term would fight the feed-forward. The
   form above, ``R_sd = Δ^{s_r} R_s0``, is what the feed-forward integrates to (exactly for
   ``s_r = 1``, and for any ``s_r`` while the rotation keeps a fixed axis; for ``s_r ≠ 1`` and
   varying axes the λ term absorbs the small difference).

Clutch (:func:`clutch_update`): while the clutch is *engaged* (pressed) master and slave are
decoupled and the slave twist is zero; on *release* the anchor is re-taken from the current
master and slave poses, so that ``Δp_m = Δp_s = 0``, ``e_R = 0`` and the slave does not jump.
The anchor of the paper ("at the beginning of the experiment") is the first anchor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError
from control.lazy import kernels
from control.rotations import exp_flat, exp_so3, log_flat, log_so3, mul_abt_flat, mul_flat, to_flat

__all__ = ["CouplingAnchor", "CouplingParams", "anchor", "clutch_update", "slave_twist"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CouplingParams:
    """Gains of the eq. 3 coupling.

    ``gain_lambda_per_s`` (1/s, ≥ 0): drift-correction gain λ (time constant 1/λ).
    ``scale_translation`` (> 0): slave metres per master metre ``s_t``.
    ``scale_rotation`` (> 0): slave radians per master radian ``s_r``.
    Defaults: λ = 10 /s (0.1 s drift time constant, 1 % per 1 ms tick), ``s_t = 2`` (the
    master's ±0.2 m box covers ±0.4 m at the slave), ``s_r = 1`` (rotations are not scaled).
    """

    gain_lambda_per_s: float = 10.0
    scale_translation: float = 2.0
    scale_rotation: float = 1.0

    def __post_init__(self) -> None:
        lam = self.gain_lambda_per_s
        if not (math.isfinite(lam) and lam >= 0.0):
            raise ParameterError(f"gain_lambda_per_s must be finite and in [0, inf), got {lam!r}")
        for name in ("scale_translation", "scale_rotation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {value!r}")


@dataclass(frozen=True, eq=False)
class CouplingAnchor:
    """Master and slave poses at the last (re-)anchoring: ``p_*0`` (3,) m, ``R_*0`` (3, 3), in W."""

    p_m0: FloatArray
    R_m0: FloatArray
    p_s0: FloatArray
    R_s0: FloatArray


def _check(name: str, a: npt.ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def anchor(p_m: npt.ArrayLike, R_m: npt.ArrayLike, p_s: npt.ArrayLike, R_s: npt.ArrayLike) -> CouplingAnchor:
    """Anchor (copies) of the current master pose (``p_m`` (3,), ``R_m`` (3, 3)) and slave pose."""
    return CouplingAnchor(
        p_m0=_check("p_m", p_m, (3,)).copy(),
        R_m0=_check("R_m", R_m, (3, 3)).copy(),
        p_s0=_check("p_s", p_s, (3,)).copy(),
        R_s0=_check("R_s", R_s, (3, 3)).copy(),
    )


def clutch_update(
    engaged_now: bool,
    engaged_before: bool,
    current: CouplingAnchor,
    p_m: npt.ArrayLike,
    R_m: npt.ArrayLike,
    p_s: npt.ArrayLike,
    R_s: npt.ArrayLike,
) -> CouplingAnchor:
    """Anchor to use this tick: re-taken from the given poses on clutch release, else ``current``.

    Release is the falling edge ``engaged_before and not engaged_now``. Pass the same flag
    ``engaged_now`` to :func:`slave_twist` (zero twist while engaged).
    """
    if engaged_before and not engaged_now:
        return anchor(p_m, R_m, p_s, R_s)
    return current


def desired_slave_pose(
    params: CouplingParams, anchor: CouplingAnchor, p_m: npt.ArrayLike, R_m: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The slave pose the coupling commands (seed 001, eq. 3): ``(p_sd (3,), R_sd (3, 3))`` in W.

    ``p_sd = p_s0 + s_t (p_m − p_m0)``, ``R_sd = exp_so3(s_r log_so3(R_m R_m0ᵀ)) R_s0``: the pose
    that :func:`slave_twist` drives the slave to (its tracking error is ``p_sd − p_s``, ``e_R``).
    """
    pm = _check("p_m", p_m, (3,))
    Rm = _check("R_m", R_m, (3, 3))
    delta = Rm @ anchor.R_m0.T
    if params.scale_rotation != 1.0:
        delta = exp_so3(params.scale_rotation * log_so3(delta))
    return anchor.p_s0 + params.scale_translation * (pm - anchor.p_m0), delta @ anchor.R_s0


def slave_twist(
    params: CouplingParams,
    anchor: CouplingAnchor,
    p_m: npt.ArrayLike,
    R_m: npt.ArrayLike,
    v_m: npt.ArrayLike,
    p_s: npt.ArrayLike,
    R_s: npt.ArrayLike,
    *,
    clutch_engaged: bool = False,
) -> FloatArray:
    """Commanded slave twist ``v_s`` (6,) ``[ṗ_s; ω_s]`` (m/s, rad/s) in W (seed 001, eq. 3).

    ``v_s = λ [s_t Δp_m − Δp_s ; e_R] + [s_t ṗ_m ; s_r ω_m]`` with
    ``e_R = log_so3(exp_so3(s_r log_so3(R_m R_m0ᵀ)) R_s0 R_sᵀ)`` (see the module docstring).
    ``p_m``, ``p_s`` (3,) m and ``R_m``, ``R_s`` (3, 3) world-from-local are the current poses,
    ``v_m`` (6,) the master twist in W. Zero while ``clutch_engaged``. Computed by the compiled
    kernel :func:`control.kernels.coupling_twist`; :func:`_slave_twist_reference` is its reference.
    """
    pm = _check("p_m", p_m, (3,))
    Rm = _check("R_m", R_m, (3, 3))
    vm = _check("v_m", v_m, (6,))
    ps = _check("p_s", p_s, (3,))
    Rs = _check("R_s", R_s, (3, 3))
    if clutch_engaged:
        return np.zeros(6)
    k = kernels()  # numba: loaded on first use (control.lazy)
    out: FloatArray = k.coupling_twist(
        pm,
        Rm,
        vm,
        ps,
        Rs,
        anchor.p_m0,
        anchor.R_m0,
        anchor.p_s0,
        anchor.R_s0,
        float(params.gain_lambda_per_s),
        float(params.scale_translation),
        float(params.scale_rotation),
    )
    return out


def _slave_twist_reference(
    params: CouplingParams,
    anchor: CouplingAnchor,
    pm: FloatArray,
    Rm: FloatArray,
    vm: FloatArray,
    ps: FloatArray,
    Rs: FloatArray,
) -> FloatArray:
    """:func:`slave_twist` (clutch released) in scalar Python: the reference of ``kernels.coupling_twist``."""
    lam, st, sr = params.gain_lambda_per_s, params.scale_translation, params.scale_rotation
    # Python-float kernels (row-major 9-tuples) instead of 3×3 numpy temporaries.
    delta = mul_abt_flat(to_flat(Rm), to_flat(anchor.R_m0))  # Δ = R_m R_m0ᵀ
    if sr != 1.0:  # Δ^{s_r} = exp_so3(s_r log_so3(Δ)); for s_r = 1 it is Δ itself
        dx, dy, dz = log_flat(delta)
        delta = exp_flat(sr * dx, sr * dy, sr * dz)
    R_sd = mul_flat(delta, to_flat(anchor.R_s0))
    ex, ey, ez = log_flat(mul_abt_flat(R_sd, to_flat(Rs)))
    (mx, my, mz), (m0x, m0y, m0z) = pm.tolist(), anchor.p_m0.tolist()
    mx, my, mz = mx - m0x, my - m0y, mz - m0z
    (sx, sy, sz), (s0x, s0y, s0z) = ps.tolist(), anchor.p_s0.tolist()
    sx, sy, sz = sx - s0x, sy - s0y, sz - s0z
    vx, vy, vz, wx, wy, wz = vm.tolist()
    return np.array(
        [
            lam * (st * mx - sx) + st * vx,
            lam * (st * my - sy) + st * vy,
            lam * (st * mz - sz) + st * vz,
            lam * ex + sr * wx,
            lam * ey + sr * wy,
            lam * ez + sr * wz,
        ]
    )
