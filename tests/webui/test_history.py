"""webui.history: the 10 s ring buffer of H and force norms."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from webui.history import History


def snap(t: float, H: float = 0.0, f: float = 0.0, f_c: float = 0.0) -> SimpleNamespace:
    return SimpleNamespace(t=t, H=H, tau=np.array([f, 0, 0, 0, 0, 9.0]), tau_c=np.array([0, f_c, 0, 1.0, 0, 0]))


def test_window_keeps_last_seconds_in_order() -> None:
    h = History(window_s=1.0, capacity=64)
    for k in range(200):  # wraps the ring several times
        h.push(snap(0.01 * k, H=k, f=-2.0, f_c=3.0))
    t, H, f, f_c, f_g, f_learn, k_learn, *_coaching = h.window()
    assert np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(1.99) and t[0] >= 0.99 - 1e-12
    assert H[-1] == 199
    np.testing.assert_allclose(f, 2.0)  # norm of the force part only
    np.testing.assert_allclose(f_c, 3.0)
    np.testing.assert_allclose(f_g, 0.0)  # no tau_g in these snapshots
    assert not f_learn.any() and not k_learn.any()  # not mode learned


def test_guidance_force_norm_recorded() -> None:
    h = History(window_s=1.0, capacity=16)
    s = snap(0.1)
    s.tau_g = np.array([3.0, 4.0, 0.0, 0.0, 0.0, 7.0])
    h.push(s)
    assert h.window()[4].tolist() == [5.0]


def test_repeated_time_ignored_and_reset_clears() -> None:
    h = History(window_s=10.0)
    assert h.push(snap(1.0)) and not h.push(snap(1.0))
    h.push(snap(2.0))
    assert len(h) == 2
    h.push(snap(0.5))  # time went back: the scene was reset
    assert len(h) == 1 and h.window()[0].tolist() == [0.5]


def test_non_finite_sample_dropped() -> None:
    h = History()
    assert not h.push(snap(1.0, H=float("nan")))
    assert len(h) == 0


def test_resampled_on_a_fixed_grid_of_ages() -> None:
    h = History(window_s=2.0)
    age, H, f, f_c, *_ = h.resampled(n=5)
    np.testing.assert_allclose(age, [-2.0, -1.5, -1.0, -0.5, 0.0])
    assert not H.any() and not f.any() and not f_c.any()
    for k in range(11):  # t = 10.0 .. 11.0, H = t
        h.push(snap(10.0 + 0.1 * k, H=10.0 + 0.1 * k))
    age, H, *_ = h.resampled(n=5)
    np.testing.assert_allclose(age, [-2.0, -1.5, -1.0, -0.5, 0.0])
    np.testing.assert_allclose(H, [10.0, 10.0, 10.0, 10.5, 11.0])  # first value held before t = 10


def test_mode_learned_cue_and_stiffness_recorded() -> None:
    h = History(window_s=1.0, capacity=16)
    s = snap(0.1)
    s.extras = {"mode": {"tau_learn": [3.0, 0.0, 4.0, 1.0, 0.0, 0.0], "stiffness_N_per_m": 420.0}}
    h.push(s)
    assert h.window()[5].tolist() == [5.0] and h.window()[6].tolist() == [420.0]


def test_mode_coaching_stiffnesses_speed_and_learning_factor_recorded() -> None:
    from webui.history import COLUMNS

    h = History(window_s=1.0, capacity=16)
    s = snap(0.1)
    s.extras = {"mode": {"k_perp": [120.0, 80.0], "k_x": 50.0, "nu": 1.5, "zeta": 0.6}}
    h.push(s)
    w = dict(zip(COLUMNS, h.window(), strict=True))
    assert [float(w[k][0]) for k in ("k_perp_y", "k_perp_z", "k_par", "nu", "zeta")] == [120.0, 80.0, 50.0, 1.5, 0.6]
    s2 = snap(0.2)  # another mode: zeros
    h.push(s2)
    assert float(dict(zip(COLUMNS, h.window(), strict=True))["nu"][1]) == 0.0


def _cycle_state(s: float, k: float, state: str = "running", cycle: int = 0) -> dict[str, object]:
    return {"s": s, "k_perp": [k, k / 2], "k_x": 50.0, "nu": 1.0, "zeta": 0.4, "cycle_state": state,
            "cycle": cycle, "path_version": cycle}  # fmt: skip


def test_coaching_curves_are_over_the_cycle_this_one_then_the_last() -> None:
    from webui.history import CycleHistory, cycle_grid

    c = CycleHistory(n=11)
    x, k_py, *_ = c.curves()
    np.testing.assert_array_equal(x, cycle_grid(11))
    assert not k_py.any()  # before any cycle: zeros
    s_of = lambda x: 0.01**x  # noqa: E731 (the phase at nominal time x = t'/τ: s_min = 0.01)
    for xi in np.linspace(0.0, 1.0, 41):  # a whole cycle at k = 100
        c.push(_cycle_state(s_of(xi), 100.0))
    c.push(_cycle_state(0.01, 100.0, state="waiting", cycle=1))  # it ended: the cycle count went up
    _, k_py, k_pz, k_par, nu, zeta = c.curves()
    assert (k_py == 100.0).all() and (k_pz == 50.0).all() and (k_par == 50.0).all()
    c.push(_cycle_state(1.0, 0.0, state="armed", cycle=1))
    for xi in np.linspace(0.0, 0.5, 21):  # half of the next at k = 300, skipping no bin
        c.push(_cycle_state(s_of(xi), 300.0, cycle=1))
    _, k_py, *_ = c.curves()
    assert (k_py[:6] == 300.0).all() and (k_py[6:] == 100.0).all()
    c.push(_cycle_state(s_of(0.9), 500.0, cycle=1))  # a jump: the skipped bins take its value
    _, k_py, *_ = c.curves()
    assert (k_py[6:10] == 500.0).all() and k_py[10] == 100.0
    c.push({"s": 0.5, "tau_learn": [0.0] * 6})  # not mode coaching's state: ignored
    assert (c.curves()[1][6:10] == 500.0).all()


def test_history_feeds_the_cycle_curves_in_mode_coaching_only() -> None:
    h = History(window_s=1.0, capacity=16)
    s = snap(0.1)
    s.mode, s.extras = "coaching", {"mode": _cycle_state(1.0, 200.0)}
    h.push(s)
    assert h.cycle.curves()[1][0] == 200.0
    h.clear()
    assert not h.cycle.curves()[1].any()
