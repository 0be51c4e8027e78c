"""The loop's self-measured health: whole-run histograms, late ticks, per-minute figures."""

from __future__ import annotations

import numpy as np
import pytest

import server.loop as loop
from server.loop import HealthMeter


def test_whole_run_percentiles_count_every_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [100.0]
    monkeypatch.setattr(loop.time, "perf_counter", lambda: clock[0])
    m = HealthMeter()
    m.window(0.0)
    for k in range(130_000):  # 130 s: 1 tick in 50 is 3 ms late, every tick computes 0.25 ms
        m.record(0.00025, 0.003 if k % 50 == 0 else 0.0)
        clock[0] += 0.001
        if k % 4 == 3:
            m.window((k + 1) * 0.001)
    run = m.run_stats()
    assert run["ticks"] == 130_000
    assert run["compute_p50_ms"] == pytest.approx(0.26) and run["compute_p99_ms"] == pytest.approx(0.26)
    assert run["late_p50_ms"] == pytest.approx(0.01)  # on time: the first 10 µs bin
    assert run["late_over_2ms"] == 2_600 and run["late_max_ms"] == pytest.approx(3.0)
    assert run["late_p99_ms"] == pytest.approx(3.01)  # 2 % of the ticks are late: p99 among them
    assert run["rtf_run"] == pytest.approx(1.0, abs=1e-6)
    assert len(run["minutes"]) == 2 and all(mn["ticks"] == pytest.approx(60_000, abs=5) for mn in run["minutes"])
    assert all(mn["late_p99_ms"] == pytest.approx(3.01) for mn in run["minutes"])


def test_a_pause_is_not_counted_against_the_rtf(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [0.0]
    monkeypatch.setattr(loop.time, "perf_counter", lambda: clock[0])
    m = HealthMeter()
    m.window(0.0)
    clock[0] = 10.0
    m.window(10.0)
    clock[0] = 70.0  # 60 s paused
    m.reset_window(10.0)
    clock[0] = 80.0
    m.window(20.0)
    assert m.run_stats()["rtf_run"] == pytest.approx(1.0)


def test_the_recent_percentiles_equal_numpys() -> None:
    from server.loop import _recent_percentiles

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 100, 4096):
        d = rng.uniform(1e-4, 2e-3, n)
        d[rng.integers(0, n)] = 0.05  # one long tick
        np.testing.assert_allclose(_recent_percentiles(d, (50.0, 99.0)), np.percentile(d, [50, 99]), rtol=0, atol=1e-15)
