"""An energy tank for a time-varying stiffness: the passivity of modes ``learned`` and ``coaching``.

A spring ``½ eᵀ K e`` whose stiffness changes at a fixed stretch ``e`` gains ``½ eᵀ ΔK e`` from
nowhere: a stiffness that rises while the spring is stretched injects energy into the operator's
hand (seed 003 eq. 11-13, seed 004 eq. 24, 26). :func:`stiffness_tank` lets a change spend only
what a tank holds; the tank is filled by the damper's dissipation, bounded from below as in
``control/pspm.py`` (``∫ ėᵀBė dt ≥ ‖Δe‖²_B / Δt``), and a softening refills it.

Pure numpy: arrays in, arrays out (``K`` (n, n), ``e`` (n,)).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError
from control.rotations import log_so3

FloatArray = npt.NDArray[np.float64]

__all__ = ["stiffness_tank", "tank_cue"]


def stiffness_tank(
    K_prev: npt.ArrayLike,
    K_des: npt.ArrayLike,
    e: npt.ArrayLike,
    e_prev: npt.ArrayLike,
    B: npt.ArrayLike,
    dt: float,
    E_prev: float,
    E_max: float,
) -> tuple[FloatArray, float]:
    """One update of a time-varying stiffness through an energy tank: ``(K_k, E_k)``.

    The spring ``½ eᵀ K e`` gains ``ΔP = ½ eᵀ (K_des − K_prev) e`` if the stiffness jumps to
    ``K_des`` at the stretch ``e``. The tank first takes in the damper's dissipation since the last
    update, bounded from below by ``‖e − e_prev‖²_B / dt`` (``control/pspm.py``); a jump that stores
    energy spends from it, and when the tank cannot pay the whole jump the stiffness moves only
    part of the way, ``K_prev + s (K_des − K_prev)`` with ``s = E / ΔP``; a jump that releases
    energy refills it (up to ``E_max``). So the spring never holds more than the tank paid for.
    """
    K_prev = np.asarray(K_prev, dtype=float)
    dK = np.asarray(K_des, dtype=float) - K_prev
    e = np.asarray(e, dtype=float)
    de = e - np.asarray(e_prev, dtype=float)
    if not (dt > 0.0 and E_max >= 0.0 and E_prev >= 0.0):
        raise ParameterError(f"dt > 0, E_max ≥ 0 and E ≥ 0 needed, got {dt!r}, {E_max!r}, {E_prev!r}")
    avail = E_prev + float(de @ np.asarray(B, dtype=float) @ de) / dt
    dP = 0.5 * float(e @ dK @ e)
    if dP <= avail:
        s = 1.0
    else:  # dP > avail ≥ 0
        s = avail / dP
    K = K_prev + s * dK
    return K, float(min(E_max, max(0.0, avail - s * dP)))


def tank_cue(
    p_d: npt.ArrayLike,
    R_d: npt.ArrayLike,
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
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """An impedance cue toward the reference pose ``(p_d, R_d)`` (velocity ``v_d`` (6,)) through the
    tank: the error ``e = (p_d − p_m, log(R_d R_mᵀ))`` (6,), the stiffness moving toward ``fade · K_i``
    (6 × 6) by :func:`stiffness_tank`, the damping ``fade · B_i``; ``(τ, K, e, E)`` with
    ``τ = K e + fade · B_i (v_d − v_m)``. The reference of the compiled ``control.kernels.tank_cue``
    (modes learned and coaching)."""
    e = np.concatenate(
        [np.asarray(p_d, dtype=float) - np.asarray(p_m, dtype=float),
         log_so3(np.asarray(R_d, dtype=float) @ np.asarray(R_m, dtype=float).T)]
    )  # fmt: skip
    B = fade * np.asarray(B_i, dtype=float)
    K, E_new = stiffness_tank(K_prev, fade * np.asarray(K_i, dtype=float), e, e_prev, B, dt, E, E_max)
    tau = K @ e + B @ (np.asarray(v_d, dtype=float) - np.asarray(v_m, dtype=float))
    return tau, K, e, E_new
