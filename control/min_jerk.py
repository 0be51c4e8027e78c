"""The minimum-jerk point-to-point profile (Flash & Hogan 1985) of the scripted and virtual operators.

This module owns ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` on ``τ = t/T ∈ [0, 1]`` (:func:`min_jerk`) and its
rate ``ds/dτ`` (:func:`min_jerk_rate`): the hand moves from ``h₀`` to ``h₀ + Δh`` as
``h(t) = h₀ + s(t/T) Δh``, with velocity ``Δh · ds/dτ / T``. It is not from the seed papers: the
scripted pick (``study.scripted``) and the virtual operator of the studies
(``study.operator_model``) use it to move the hand as a person would.
"""

from __future__ import annotations

__all__ = ["min_jerk", "min_jerk_rate"]


def min_jerk(tau: float) -> float:
    """Minimum-jerk position profile ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` on ``τ ∈ [0, 1]`` (clipped).

    The unique quintic with zero velocity and acceleration at both ends; it minimises
    ``∫ (d³x/dt³)² dt`` for a point-to-point move (Flash & Hogan 1985).
    """
    t = min(max(tau, 0.0), 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t)


def min_jerk_rate(tau: float) -> float:
    """``ds/dτ = 30τ² − 60τ³ + 30τ⁴`` (peak 1.875 at τ = ½); velocity is ``Δ · ds/dτ / T``."""
    t = min(max(tau, 0.0), 1.0)
    return 30.0 * t * t * (1.0 - t) ** 2
