"""The assistance switch (control.assistance): each part of the feedback kept or dropped."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from control.assistance import AssistanceParams, assisted_feedback

RNG = np.random.default_rng(3)
TAU_C = RNG.normal(size=6)
TAU_G = RNG.normal(size=6)
OWN = RNG.normal(size=6)
VIB = np.array([0.1, 0.5, 0.0, 0.9])


@pytest.mark.parametrize("c,g,m", list(itertools.product([True, False], repeat=3)))
def test_each_part_is_kept_or_dropped(c: bool, g: bool, m: bool) -> None:
    p = AssistanceParams(constraints=c, guidance=g, mode_cue=m)
    tau, tau_c, tau_g, vib = assisted_feedback(p, TAU_C + TAU_G + OWN, TAU_C, TAU_G, VIB)
    want = (TAU_C if c else 0) + (TAU_G if g else 0) + (OWN if m else 0)
    np.testing.assert_allclose(tau, want, atol=1e-12)
    np.testing.assert_allclose(tau_c, TAU_C if c else np.zeros(6))
    assert tau_g is not None
    np.testing.assert_allclose(tau_g, TAU_G if g else np.zeros(6))
    np.testing.assert_allclose(vib, VIB if c else np.zeros(4))


def test_all_off_is_a_fully_compliant_master() -> None:
    p = AssistanceParams(constraints=False, guidance=False, mode_cue=False)
    tau, _, tau_g, _ = assisted_feedback(p, TAU_C + OWN, TAU_C, None, VIB)
    assert np.array_equal(tau, np.zeros(6)) and tau_g is None
    assert not p.full and AssistanceParams().full
