"""Haptic guidance toward grasp candidates, all candidates at once (seed 001, §3.2.3, eq. 11-18).

Seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``. Notation of :mod:`control`: the gripper
(frame S) is at ``p_s`` (3,) m with orientation ``R_s`` (3, 3) world-from-S; candidate ``i`` of
``N`` is at ``p_i`` (3,) m with ``R_i`` (3, 3) world-from-candidate, all in W.

Distances and directions (per candidate)
----------------------------------------
- ``ˢd_i = ‖p_i − p_s‖`` (m), ``Δ_i,p = (p_i − p_s)/ˢd_i`` (unit, W; defined as 0 when
  ``ˢd_i = 0``, where every profile below is 0 anyway).
- ``(ˢθ_i, Δ_i,r)``: angle-axis of ``ˢR_i = R_sᵀ R_i`` with ``ˢθ_i ∈ [0, π]`` (the paper's
  ``[−180°, 180°]`` is the same set of rotations with the axis flipped for negative angles).
  ``Δ_i,r`` is expressed in **S**; the world torque uses ``R_s Δ_i,r``, which is the axis of the
  world-frame rotation ``R_i R_sᵀ = R_s ˢR_i R_sᵀ`` (so that is what is computed). A world torque
  along it, integrated as ``R_s ← exp_so3(ε R_s Δ_i,r) R_s``, gives ``R_sᵀR_i ← exp(−ε Δ_i,r)ˢR_i``:
  ``ˢθ_i`` decreases by ``ε``.

Scaling factors (seed 001, eq. 11-12), with ``a_p = 1/d0 − 1/dmax`` and ``a_r = 1/θ0 − 1/θmax``:

    k_p(d) = 1 − d/dmax,   k_p,0(d) = a_p d,   k_r(θ) = 1 − θ/θmax,   k_r,0(θ) = a_r θ.

``k_p,0(d) ≤ k_p(d)`` exactly when ``d ≤ d0`` (and they are equal at ``d0``), so the Fig. 6a
profile of eq. 11 is ``f_p(d) = max(0, min(k_p,0(d), k_p(d)))``: linear from 0 to the peak
``1 − d0/dmax`` at ``d0``, linear down to 0 at ``dmax``, 0 beyond. Likewise
``f_r(θ) = max(0, min(k_r,0(θ), k_r(θ)))`` (Fig. 6b/6c).

Eq. 13-14 as written (variant ``"paper"``, the default)
-------------------------------------------------------
Each case of eq. 13 is ``f_p(d)`` times a *cross factor* of the angle, and each case of eq. 14 is
``f_r(θ)`` times a cross factor of the distance:

    τ_i,p = ρ_p f_p(ˢd_i) c_r(ˢθ_i) Δ_i,p                      (eq. 13)
    τ_i,θ = ρ_θ f_r(ˢθ_i) c_p(ˢd_i) R_s Δ_i,r                  (eq. 14, world frame)
    c_r(θ) = 1 if θ < θ0;  k_r(θ) if θ0 ≤ θ ≤ θmax;  0 if θ > θmax
    c_p(d) = 1 if d < d0;  k_p(d) if d0 ≤ d ≤ dmax;  0 if d > dmax

(the last case of each, "0 if d > dmax ‖ θ > θmax", is carried by ``f`` and ``c`` together).
The text uses strict inequalities everywhere and leaves the boundaries open; here the inner case
is strict and the middle case closed. Eq. 14's last case reads ``θ_i > ˢθ_max``, a typo for
``ˢθ_i > θ_max``.

*Steps.* ``c_r`` jumps from 1 to ``k_r(θ0) = 1 − θ0/θmax`` at ``θ = θ0``, and ``c_p`` from 1 to
``k_p(d0) = 1 − d0/dmax`` at ``d = d0``. So, as written, eq. 13-14 are discontinuous:

- the force drops by the fraction ``θ0/θmax`` (2.94 % with θ0 = 5°, θmax = 170°) when the angle
  crosses θ0, i.e. by ``ρ_p f_p(d) θ0/θmax ≤ ρ_p (1 − d0/dmax) θ0/θmax`` (0.109 N at most for
  ρ_p = 4 N, d0 = 5 mm, dmax = 70 mm);
- the torque drops by the fraction ``d0/dmax`` (7.14 %) when the distance crosses d0, i.e. by
  ``ρ_θ f_r(θ) d0/dmax ≤ ρ_θ (1 − θ0/θmax) d0/dmax`` (0.0208 N·m at most for ρ_θ = 0.3 N·m).

Variant ``"continuous"``
------------------------
Keep the profiles ``f_p``, ``f_r`` and the paper's cross factor of the main region
(``k_r`` on ``[θ0, θmax]``, ``k_p`` on ``[d0, dmax]``), and continue that cross factor into the
inner region by the same affine function instead of the constant 1:

    c_r(θ) = max(0, k_r(θ)),   c_p(d) = max(0, k_p(d)).

This is the only cross factor that equals the paper's on the main region and is affine on the
whole ``[0, θmax]`` (resp. ``[0, dmax]``), hence continuous and even C¹ at θ0 (d0). (Keeping 1
inside and rescaling the main region by ``1/k_r(θ0)`` would be continuous too, but would change
the paper's main region, where the operator spends most of the time.) It makes each ``τ_i``
the product of continuous functions of ``(d, θ)`` (``Δ_i,p`` and ``Δ_i,r`` are discontinuous
only where ``f_p`` resp. ``f_r`` vanish: ``d = 0``, ``θ = 0``, and ``θ = π ≥ θmax``) and
therefore continuous. It differs from eq. 13 only where
``θ < θ0`` (by at most the fraction θ0/θmax) and from eq. 14 only where ``d < d0`` (by at most
d0/dmax), and it equals both on the Fig. 6 profiles (``θ = 0`` resp. ``d = 0``).
The variant also makes the fade of eq. 18 continuous (next section).

Several candidates (eq. 15-18)
------------------------------
Eq. 15: ``τ_g = Σ_i τ_i`` with ``τ_i = [τ_i,p; τ_i,θ]``. Eq. 16: the roto-translational
distance ``D_i = |x_i − x_s| = ˢd_i + μ ˢθ_i`` (m). Eq. 17: ``d = argmin_i D_i`` (the first on
ties). Eq. 18, with ``D0 = d0 + μ θ0``:

    τ_g = τ_d + Σ_{i≠d} (D_d/D0) τ_i   if D_d < D0,     τ_g = Σ_i τ_i   otherwise.

Eq. 18 is continuous where ``D_d`` crosses ``D0`` (the weight reaches 1) but *not* where the
closest candidate changes while ``D_d < D0``: at a tie ``D_i = D_j = D`` the result jumps by
``(1 − D/D0)(τ_i − τ_j)``. Since ``D(x, y) = ‖p_x − p_y‖ + μ θ(R_x, R_y)`` is a metric on SE(3)
(θ is the geodesic distance of SO(3)), such a tie needs two candidates within ``2 D0`` of each
other; for candidates farther apart eq. 18 is continuous. In the ``"continuous"`` variant the
weights are symmetric,

    w_i = min(1, min_{j≠i} D_j / D0)       (τ_g = Σ_i w_i τ_i),

which is eq. 18 exactly (``w_i = D_d/D0`` for ``i ≠ d``, ``w_d = 1``) whenever the second-closest
candidate has ``D ≥ D0`` – in particular whenever the candidates are more than ``2 D0`` apart –
and is continuous everywhere (a minimum of continuous functions). It still gives ``τ_g = 0`` on
every candidate (there ``w_i = 0`` for the others and ``τ_i = 0`` for the candidate itself). For
two candidates ``s < 2 d0`` apart (1-D, same orientation) each still attracts near itself, and
on the stretch ``[s − d0, d0]`` between them, where both are within d0, the weighted pulls
``−(s − x) a_p x + x a_p (s − x)`` cancel exactly (no pull either way) instead of eq. 18's sign
flip at the midpoint. With ``fade=False`` both variants use eq. 15.

Fig. 7 and the text
-------------------
For the 1-D case of Fig. 7 (identity orientations, so ``c_r = c_p = 1`` in both variants), eq. 15
gives ``F(x) = ρ_p [−sgn(x) f_p(|x|) + sgn(s − x) f_p(|s − x|)]`` for candidates at 0 and
``s``. The other candidate's pull ``ρ_p k_p(s − x)`` is active near x = 0 whenever
``s < dmax`` (not only, as the text says, when "grasping poses are closer than d0"):

- ``2 d0 < s < dmax``: the stable zero near candidate 1 is shifted toward candidate 2 by
  ``x* = d0 (1 − s/dmax) / (1 − 2 d0/dmax)`` (3.33 mm for ``s`` = 30 mm, Fig. 7b; symmetric
  near candidate 2);
- ``s < 2 d0``: the other pull exceeds the peak of the own one, and the two attractors merge into
  a single zero at the midpoint ``s/2``;
- ``s ≥ dmax``: the zeros are exactly on the candidates.

With the fade (eq. 18) ``τ_g = 0`` exactly on each candidate (Fig. 7c) for every ``s > 0``.

Numerics
--------
Vectorised over the N candidates (no Python loop; about 30 µs for 10 candidates and 0.15 ms for
1,000, ``bench/bench_guidance.py``). The skew part ``v_i = 2 sin θ_i R_s Δ_i,r`` of
``R_i R_sᵀ`` and its trace ``1 + 2 cos θ_i`` are linear in ``R_i``, so one ``(N, 9) @ (9, 4)``
product gives both; ``θ_i = atan2(‖v_i‖, tr − 1)`` is accurate near 0 and near π (no
``arccos`` of a rounded trace, and no domain error for a slightly non-orthonormal input), and
``R_s Δ_i,r = v_i/‖v_i‖`` (0 when ``‖v_i‖ = 0``, i.e. at θ = 0 or exactly π; likewise
``Δ_i,p = 0`` at ``ˢd_i = 0``). Near θ = π the axis is ill-defined (``±u`` are both valid and
rounding decides), but ``θmax ≤ π`` is enforced and every contribution is 0 for ``θ ≥ θmax``,
so the axis is never used there; below θmax it carries a relative error of about ``ε/sin θ``
(``ε`` = 2.2e-16), at most ``ε/sin θmax`` (1.3e-15 for θmax = 170°). Distances and angles are
processed as one ``(N, 2)`` array ``[ˢd_i, ˢθ_i]`` with per-column constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, get_args

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError
from control.params import DEG, PageWidget, tunable

__all__ = ["GuidanceParams", "GuidanceResult", "GuidanceVariant", "guidance_wrench"]

FloatArray = npt.NDArray[np.float64]
GuidanceVariant = Literal["paper", "continuous"]
_VARIANTS: tuple[GuidanceVariant, ...] = get_args(GuidanceVariant)
_TINY = 1e-300


def _skew_trace_tensor() -> FloatArray:
    """``T`` (36, 9) with ``R_i.reshape(9) @ (T @ R_s.reshape(9)).reshape(9, 4) = [v; tr]``.

    ``W = R_i R_sᵀ``, ``W_ab = Σ_c R_i[a, c] R_s[b, c]``; ``v = (W21 − W12, W02 − W20, W10 − W01)``
    and ``tr = Σ_a W_aa`` are linear in both: ``T[(3a + c) · 4 + k, 3b + c']`` holds the coefficient.
    """
    T = np.zeros((9, 4, 9))
    for k, (a1, b1, a2, b2) in enumerate(((2, 1, 1, 2), (0, 2, 2, 0), (1, 0, 0, 1))):
        for c in range(3):
            T[3 * a1 + c, k, 3 * b1 + c] += 1.0  # + W[a1, b1]
            T[3 * a2 + c, k, 3 * b2 + c] -= 1.0  # − W[a2, b2]
    for a in range(3):
        for c in range(3):
            T[3 * a + c, 3, 3 * a + c] = 1.0
    return T.reshape(36, 9)


_SKEW_TRACE = _skew_trace_tensor()


@dataclass(frozen=True)
class GuidanceParams:
    """Parameters of the grasp guidance (seed 001, eq. 11-18).

    - ``rho_p_N`` (N, ≥ 0): ρ_p of eq. 11/13; the peak force is ``ρ_p (1 − d0/dmax)`` (the paper
      gives no value; 4 N is well inside the master's 30 N). 0 disables the force.
    - ``rho_theta_Nm`` (N·m, ≥ 0): ρ_θ of eq. 12/14 (master: 3 N·m). 0 disables the torque.
    - ``d0_m``, ``dmax_m`` (m, ``0 < d0 < dmax``): eq. 11 thresholds (paper: 0.005 and 0.07).
    - ``theta0_rad``, ``theta_max_rad`` (rad, ``0 < θ0 < θmax ≤ π``): eq. 12 thresholds
      (paper: 5° and 170°). ``θmax ≤ π`` keeps the torque 0 where the axis is ill-defined.
    - ``mu_m_per_rad`` (m/rad, ≥ 0): μ of eq. 16 (0.05: 1 rad weighs like 5 cm); the text asks
      μ > 0; μ = 0 makes eq. 16-18 purely translational.
    - ``variant``: ``"paper"`` (eq. 13-14 and 18 as written) or ``"continuous"`` (module
      docstring).
    - ``fade``: apply eq. 18 (Fig. 7c) or not (eq. 15 only, Fig. 7b).

    Every field is live-tunable (mode ``guided``): its :func:`control.params.tunable` default
    declares the wire name, the accepted range and the page's widget.
    """

    # Live tunables (control.params; mode guided): wire name, accepted range (SI), page widget.
    rho_p_N: float = tunable(
        4.0,
        name="rho_p_N",
        lo=0.0,
        hi=20.0,
        unit="N",
        doc="peak guidance force ρ_p (eq. 11, 13)",
        page=PageWidget("ρ_p peak force (N)", step=0.1),
    )
    rho_theta_Nm: float = tunable(
        0.3,
        name="rho_theta_Nm",
        lo=0.0,
        hi=2.0,
        unit="N·m",
        doc="peak guidance torque ρ_θ (eq. 12, 14)",
        page=PageWidget("ρ_θ peak torque (N·m)", step=0.01),
    )
    d0_m: float = tunable(
        0.005,
        name="d0_m",
        lo=1e-4,
        hi=0.1,
        unit="m",
        doc="distance of the force peak d0 (eq. 11)",
        page=PageWidget("d0 (mm)", lo=0.1, hi=50.0, step=0.1, scale=1e3),
    )
    dmax_m: float = tunable(
        0.07,
        name="dmax_m",
        lo=1e-3,
        hi=0.5,
        unit="m",
        doc="guidance range d_max (eq. 11)",
        page=PageWidget("d_max (mm)", lo=5.0, hi=300.0, step=1.0, scale=1e3),
    )
    theta0_rad: float = tunable(
        math.radians(5.0),
        name="theta0_rad",
        lo=1e-3,
        hi=1.0,
        unit="rad",
        doc="angle of the torque peak θ0 (eq. 12)",
        page=PageWidget("θ0 (deg)", lo=0.1, hi=45.0, step=0.1, scale=DEG),
    )
    theta_max_rad: float = tunable(
        math.radians(170.0),
        name="theta_max_rad",
        lo=0.01,
        hi=math.pi,
        unit="rad",
        doc="angular guidance range θ_max (eq. 12)",
        page=PageWidget("θ_max (deg)", lo=1.0, hi=180.0, step=1.0, scale=DEG),
    )
    mu_m_per_rad: float = tunable(
        0.05,
        name="mu_m_per_rad",
        lo=0.0,
        hi=1.0,
        unit="m/rad",
        doc="weight of the angle in |x_i − x_s| (eq. 16)",
        page=PageWidget("μ (m/rad)", lo=0.0, hi=0.5, step=0.005),
    )
    variant: GuidanceVariant = tunable(
        "paper",
        name="guidance_variant",
        doc="eq. 13-14 as written (small steps at d0, θ0) or the continuous variant",
        page=PageWidget("Guidance eq. 13-14"),
    )
    fade: bool = tunable(
        True,
        name="guidance_fade",
        doc="fade the non-closest candidates near the closest one (eq. 18)",
        page=PageWidget("Fade near a candidate (eq. 18)"),
    )

    # Per-column constants of the vectorised kernel on x = [d, θ]; not init, not compared.
    _inv_max: FloatArray = field(init=False, repr=False, compare=False)  # [1/dmax, 1/θmax]
    _slope0: FloatArray = field(init=False, repr=False, compare=False)  # [a_p, a_r]
    _x0: FloatArray = field(init=False, repr=False, compare=False)  # [d0, θ0]
    _rho: FloatArray = field(init=False, repr=False, compare=False)  # [ρ_p, ρ_θ]
    _metric: FloatArray = field(init=False, repr=False, compare=False)  # [1, μ] (eq. 16)

    def __post_init__(self) -> None:
        for name in ("rho_p_N", "rho_theta_Nm", "mu_m_per_rad"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value >= 0.0):
                raise ParameterError(f"{name} must be finite and in [0, inf), got {value!r}")
        for name in ("d0_m", "dmax_m", "theta0_rad", "theta_max_rad"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf), got {value!r}")
        if not self.d0_m < self.dmax_m:
            raise ParameterError(f"d0_m must be below dmax_m = {self.dmax_m!r}, got {self.d0_m!r}")
        if not self.theta_max_rad <= math.pi:
            raise ParameterError(f"theta_max_rad must be in (0, pi], got {self.theta_max_rad!r}")
        if not self.theta0_rad < self.theta_max_rad:
            raise ParameterError(
                f"theta0_rad must be below theta_max_rad = {self.theta_max_rad!r}, got {self.theta0_rad!r}"
            )
        if self.variant not in _VARIANTS:
            raise ParameterError(f"variant must be one of {', '.join(map(repr, _VARIANTS))}, got {self.variant!r}")
        if not isinstance(self.fade, (bool, np.bool_)):
            raise ParameterError(f"fade must be a bool, got {self.fade!r}")
        d0, dmax, th0, thmax = self.d0_m, self.dmax_m, self.theta0_rad, self.theta_max_rad
        for name, value in (
            ("_inv_max", [1.0 / dmax, 1.0 / thmax]),
            ("_slope0", [1.0 / d0 - 1.0 / dmax, 1.0 / th0 - 1.0 / thmax]),
            ("_x0", [d0, th0]),
            ("_rho", [self.rho_p_N, self.rho_theta_Nm]),
            ("_metric", [1.0, self.mu_m_per_rad]),
        ):
            arr = np.array(value, dtype=np.float64)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @property
    def fade_distance_m(self) -> float:
        """``D0 = d0 + μ θ0`` (m), the roto-translational radius of the eq. 18 fade."""
        return self.d0_m + self.mu_m_per_rad * self.theta0_rad

    @property
    def peak_force_N(self) -> float:
        """``ρ_p (1 − d0/dmax)`` (N): the Fig. 6a peak, at ``d = d0``, ``θ = 0``."""
        return self.rho_p_N * (1.0 - self.d0_m / self.dmax_m)

    @property
    def peak_torque_Nm(self) -> float:
        """``ρ_θ (1 − θ0/θmax)`` (N·m): the Fig. 6b/6c peak, at ``θ = θ0``, ``d = 0``."""
        return self.rho_theta_Nm * (1.0 - self.theta0_rad / self.theta_max_rad)


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, (bool, np.bool_))


class GuidanceResult(NamedTuple):
    """Result of :func:`guidance_wrench` for N candidates.

    - ``tau_g`` (6,): ``[f; m]`` (N, N·m) in W, applied at the master handle (eq. 15 or 18).
    - ``closest``: index ``d`` of eq. 17 (``argmin D_i``, first on ties); -1 when N = 0.
    - ``distances`` (N,) m: ``D_i = ˢd_i + μ ˢθ_i`` (eq. 16).
    - ``d`` (N,) m: ``ˢd_i``; ``theta`` (N,) rad: ``ˢθ_i ∈ [0, π]``.
    - ``tau_i`` (N, 6): the per-candidate ``[τ_i,p; τ_i,θ]`` in W (eq. 13-14), before the fade.
    - ``weights`` (N,): fade weights, ``tau_g = weights @ tau_i`` (all 1 without fade).
    """

    tau_g: FloatArray
    closest: int
    distances: FloatArray
    d: FloatArray
    theta: FloatArray
    tau_i: FloatArray
    weights: FloatArray


def _finite(name: str, a: FloatArray) -> None:
    # Python floats for the two small inputs (cheaper than a ufunc and a reduction).
    ok = all(map(math.isfinite, a.ravel().tolist())) if a.size <= 9 else bool(np.isfinite(a).all())
    if not ok:
        raise ParameterError(f"{name} must be finite (no NaN or Inf)")


def guidance_wrench(
    params: GuidanceParams,
    p_s: npt.ArrayLike,
    R_s: npt.ArrayLike,
    P: npt.ArrayLike,
    R: npt.ArrayLike,
) -> GuidanceResult:
    """Guidance wrench ``τ_g`` (6,) in W toward N grasp candidates (seed 001, eq. 13-18).

    ``p_s`` (3,) m and ``R_s`` (3, 3) world-from-S: the gripper pose. ``P`` (N, 3) m and ``R``
    (N, 3, 3) world-from-candidate: the candidate poses (N ≥ 0; an empty ``P``/``R`` of any
    size-0 shape is N = 0). The rotations are assumed orthonormal (not checked: the cost would
    be O(N)); finiteness and shapes are checked.

    Per candidate (module docstring): ``τ_i,p = ρ_p f_p(ˢd_i) c_r(ˢθ_i) Δ_i,p`` (eq. 13),
    ``τ_i,θ = ρ_θ f_r(ˢθ_i) c_p(ˢd_i) R_s Δ_i,r`` (eq. 14, ``Δ_i,r`` in S so ``R_s Δ_i,r`` in
    W); summed (eq. 15) or faded around the closest candidate (eq. 16-18) when ``params.fade``.
    N = 0 gives a zero wrench and ``closest = -1``.

    Raises :class:`ShapeError` for wrong shapes and :class:`ParameterError` for non-finite input.
    """
    ps = np.asarray(p_s, dtype=np.float64)
    Rs = np.asarray(R_s, dtype=np.float64)
    Pa = np.asarray(P, dtype=np.float64)
    Ra = np.asarray(R, dtype=np.float64)
    if ps.shape != (3,):
        raise ShapeError(f"p_s must have shape (3,), got {ps.shape}")
    if Rs.shape != (3, 3):
        raise ShapeError(f"R_s must have shape (3, 3), got {Rs.shape}")
    if Pa.size == 0 and Ra.size == 0:
        Pa, Ra = Pa.reshape(0, 3), Ra.reshape(0, 3, 3)
    if Pa.ndim != 2 or Pa.shape[1] != 3:
        raise ShapeError(f"P must have shape (N, 3), got {Pa.shape}")
    n = Pa.shape[0]
    if Ra.shape != (n, 3, 3):
        raise ShapeError(f"R must have shape (N, 3, 3) = {(n, 3, 3)} to match P, got {Ra.shape}")
    _finite("p_s", ps)
    _finite("R_s", Rs)
    _finite("P", Pa)
    _finite("R", Ra)
    return guidance_wrench_trusted(params, ps, Rs, Pa, Ra)


def guidance_wrench_trusted(
    params: GuidanceParams, ps: FloatArray, Rs: FloatArray, Pa: FloatArray, Ra: FloatArray
) -> GuidanceResult:
    """:func:`guidance_wrench` without the input checks, for a 1 kHz loop.

    The caller guarantees float64 arrays of shapes (3,), (3, 3), (N, 3), (N, 3, 3), finite
    (the console validates the candidates once when they are detected and the gripper pose comes
    from the kinematics). Same result as :func:`guidance_wrench`.
    """
    n = Pa.shape[0]
    if n == 0:
        empty = np.zeros(0)
        return GuidanceResult(np.zeros(6), -1, empty, empty, empty.copy(), np.zeros((0, 6)), empty.copy())

    paper = params.variant == "paper"
    # One (N, 7) work array: [p_i − p_s | skew(R_i R_sᵀ) = 2 sin θ R_s Δ_i,r | tr(R_i R_sᵀ)].
    # The skew part and the trace are linear in R_i: one (N, 9) @ (9, 4) product (module docstring).
    work = np.empty((n, 7))
    np.subtract(Pa, ps, out=work[:, :3])
    np.matmul(Ra.reshape(n, 9), (_SKEW_TRACE @ Rs.reshape(9)).reshape(9, 4), out=work[:, 3:])
    X = work[:, :6].reshape(n, 2, 3)  # [diff; 2 sin θ u] per candidate (a view)
    norms = np.sqrt(np.einsum("ijk,ijk->ij", X, X))  # (N, 2): [d, 2 sin θ]
    # A = [d, θ] (N, 2), θ = atan2(2 sin θ, 2 cos θ) ∈ [0, π].
    A = norms.copy()
    np.arctan2(norms[:, 1], work[:, 6] - 1.0, out=A[:, 1])
    U = X / np.maximum(norms, _TINY)[:, :, None]  # [Δ_i,p; R_s Δ_i,r] (0 where the norm is 0)

    # Profiles f = max(0, min(a x, 1 − x/xmax)) and cross factors c = max(0, 1 − x/xmax), on
    # x = [d, θ] at once; τ_i,p uses c of θ and τ_i,θ uses c of d (the swapped column).
    K = 1.0 - A * params._inv_max
    F = np.minimum(A * params._slope0, K)
    np.maximum(F, 0.0, out=F)
    np.maximum(K, 0.0, out=K)
    if paper:
        K = np.where(A < params._x0, 1.0, K)
    mag = F * params._rho
    mag[:, 0] *= K[:, 1]
    mag[:, 1] *= K[:, 0]
    tau_i = (U * mag[:, :, None]).reshape(n, 6)

    # Eq. 16-18.
    D = A @ params._metric
    closest = int(D.argmin())
    D_min = float(D[closest])
    D0 = params.fade_distance_m
    if params.fade and D_min < D0:
        weights = np.full(n, D_min / D0)
        if paper or n == 1:
            weights[closest] = 1.0
        else:
            second = float(np.partition(D, 1)[1])
            weights[closest] = min(1.0, second / D0)
        tau_g = weights @ tau_i
    else:
        weights = np.ones(n)
        tau_g = tau_i.sum(axis=0)
    return GuidanceResult(tau_g, closest, D, A[:, 0], A[:, 1], tau_i, weights)
