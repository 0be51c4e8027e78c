"""SPARC (control.sparc) against its closed form for a Gaussian speed profile, and its invariances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from control.errors import ParameterError, ShapeError
from control.min_jerk import min_jerk_rate
from control.sparc import sparc

FS = 1000.0


def _gaussian_closed_form() -> float:
    """A Gaussian bump's spectrum is Gaussian: with the band cut where it falls to 0.05 and the
    frequency scaled to [0, 1], V̂(u) = 20^(−u²) whatever the width, so
    SPARC = −∫₀¹ √(1 + (2 ln 20 · u · 20^(−u²))²) du."""
    k = math.log(20.0)
    val, _ = quad(lambda u: math.sqrt(1.0 + (2.0 * k * u * math.exp(-k * u * u)) ** 2), 0.0, 1.0)
    return -val


def _gaussian(width_s: float, span_s: float = 6.0) -> np.ndarray:
    t = np.arange(-span_s / 2, span_s / 2, 1.0 / FS)
    return np.exp(-0.5 * (t / width_s) ** 2)


@pytest.mark.parametrize("width_s", [0.15, 0.3, 0.6])
def test_a_gaussian_bump_matches_the_closed_form(width_s: float) -> None:
    want = _gaussian_closed_form()
    assert want == pytest.approx(-1.4, abs=0.2)  # the paper's range for a single bump
    assert sparc(_gaussian(width_s), FS) == pytest.approx(want, abs=2e-3)


def test_amplitude_and_duration_do_not_matter_and_sub_movements_make_it_more_negative() -> None:
    tau = np.linspace(0.0, 1.0, 1001)
    bump = np.array([min_jerk_rate(x) for x in tau])  # a minimum-jerk speed profile (1 s)
    base = sparc(bump, FS)
    assert base == pytest.approx(sparc(7.5 * bump, FS), abs=1e-12)
    slow = np.array([min_jerk_rate(x) for x in np.linspace(0.0, 1.0, 2001)])  # the same bump over 2 s
    assert sparc(slow, FS) == pytest.approx(base, abs=0.02)
    # three sub-movements with pauses: a jerky reach
    jerky = np.concatenate([bump, 0.2 * bump, bump, 0.3 * bump, bump])
    assert sparc(jerky, FS) < base - 1.0


def test_no_motion_and_bad_input() -> None:
    assert sparc(np.zeros(100), FS) == 0.0
    with pytest.raises(ShapeError):
        sparc([1.0], FS)
    with pytest.raises(ShapeError):
        sparc([0.0, float("nan"), 1.0], FS)
    with pytest.raises(ParameterError):
        sparc(np.ones(10), 0.0)
