"""Clocks and the loop's self-measured health.

One tick is 1 ms of simulated time (``DT``). A session has one clock, run by the cell's process
(``server/cell_host.py``):

- ``realtime``: the tick thread paces each tick to its due time on the wall clock (more than
  ``MAX_LAG_TICKS`` behind, it re-synchronises and counts an overrun);
- ``fast``: ticks back to back, as fast as they compute;
- ``lockstep``: the cell advances only on ``step(n)``.

Health (:class:`HealthMeter`), two figures per tick:

- *compute*: tick start to end;
- *lateness*: tick start minus its due time (realtime; 0 otherwise).

Both are kept over the last 4,096 ticks (the page's live figures) and as histograms over every
tick of the run (10 µs bins up to 100 ms), so that benchmarks report exact whole-run percentiles
and the number of ticks late by more than 2 ms. The real-time factor is simulated over wall time
over a sliding window of about one second, and over the whole run.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from server.snapshot import Health

DT = 0.001  # s, one tick
CLOCKS = ("realtime", "fast", "lockstep")
MAX_LAG_TICKS = 200
BIN_S = 1e-5
N_BINS = 10_000  # 100 ms; longer ticks count in the last bin
LATE_S = 0.002


def _percentile(hist: np.ndarray, q: float) -> float:
    return _percentiles(hist, (q,))[0]


def _percentiles(hist: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """The ``qs`` percentiles (s) of a histogram of ``BIN_S`` bins: each bin's upper edge (one cumsum)."""
    c = np.cumsum(hist)
    n = int(c[-1])
    if n == 0:
        return [0.0] * len(qs)
    ks = np.searchsorted(c, [q / 100.0 * n for q in qs], side="left")
    return [(int(k) + 1) * BIN_S for k in ks]


def _recent_percentiles(d: np.ndarray, qs: tuple[float, float]) -> tuple[float, float]:
    """``np.percentile(d, qs)`` (linear interpolation) by one partial sort of a copy: the tick
    publishes this every 250 ticks, and a full sort of 4,096 values cost it 350 µs."""
    n = len(d)
    pos = [q / 100.0 * (n - 1) for q in qs]
    idx = sorted({min(int(x) + j, n - 1) for x in pos for j in (0, 1)})
    part = np.partition(d, idx)
    out = []
    for x in pos:
        lo = int(x)
        a, b = float(part[lo]), float(part[min(lo + 1, n - 1)])
        out.append(a + (b - a) * (x - lo))
    return out[0], out[1]


class HealthMeter:
    """Tick compute time, lateness and real-time factor, measured by the loop itself."""

    def __init__(self, size: int = 4096) -> None:
        self.durations = np.zeros(size)
        self.n = 0
        self._win_wall = time.perf_counter()
        self._win_sim = 0.0
        self.rtf = 0.0
        self.ticks_per_s = 0.0
        self._win_ticks = 0
        self.overruns = 0
        self.compute_hist = np.zeros(N_BINS, dtype=np.int64)
        self.late_hist = np.zeros(N_BINS, dtype=np.int64)
        self.compute_max_s = 0.0
        self.late_max_s = 0.0
        self.late_2ms = 0
        self._run_wall0: float | None = None
        self._run_sim0 = 0.0
        self._run_wall = 0.0
        self._run_sim = 0.0
        self._cached = Health()
        self._cached_at = 0
        self.minutes: list[dict[str, float]] = []  # per wall-clock minute of running (the last 120)
        self._minutes_copy: list[dict[str, float]] | None = None
        self._min_wall: float | None = None
        self._min_sim = 0.0
        self._min_compute = self.compute_hist.copy()
        self._min_late = self.late_hist.copy()
        self._min_overruns = 0

    def record(self, duration_s: float, late_s: float = 0.0) -> None:
        self.durations[self.n % len(self.durations)] = duration_s
        self.n += 1
        self._win_ticks += 1
        self.compute_hist[min(int(duration_s / BIN_S), N_BINS - 1)] += 1
        if duration_s > self.compute_max_s:
            self.compute_max_s = duration_s
        if late_s > 0.0:
            self.late_hist[min(int(late_s / BIN_S), N_BINS - 1)] += 1
            if late_s > self.late_max_s:
                self.late_max_s = late_s
            if late_s > LATE_S:
                self.late_2ms += 1
        else:
            self.late_hist[0] += 1

    def window(self, sim_t: float) -> None:
        """Update the real-time factor once at least 1 s of wall time has passed."""
        now = time.perf_counter()
        if self._run_wall0 is None:
            self._run_wall0, self._run_sim0 = now, sim_t
        self._run_wall, self._run_sim = now - self._run_wall0, sim_t - self._run_sim0
        if self._min_wall is None:
            self._min_wall, self._min_sim = now, sim_t
        elif now - self._min_wall >= 60.0:
            self._close_minute(now, sim_t)
        dw = now - self._win_wall
        if dw >= 1.0:
            self.rtf = (sim_t - self._win_sim) / dw
            self.ticks_per_s = self._win_ticks / dw
            self._win_wall, self._win_sim, self._win_ticks = now, sim_t, 0

    def _close_minute(self, now: float, sim_t: float) -> None:
        assert self._min_wall is not None
        dc, dl = self.compute_hist - self._min_compute, self.late_hist - self._min_late
        self.minutes.append(
            {
                "ticks": float(dc.sum()),
                "rtf": (sim_t - self._min_sim) / (now - self._min_wall),
                "compute_p99_ms": _percentile(dc, 99) * 1e3,
                "late_p99_ms": _percentile(dl, 99) * 1e3,
                "overruns": float(self.overruns - self._min_overruns),
            }
        )
        del self.minutes[:-120]
        self._minutes_copy = None
        self._min_wall, self._min_sim = now, sim_t
        self._min_compute, self._min_late = self.compute_hist.copy(), self.late_hist.copy()
        self._min_overruns = self.overruns

    def reset_window(self, sim_t: float) -> None:
        """Start the windows afresh (after a pause): paused time does not count against the RTF."""
        self._win_wall, self._win_sim, self._win_ticks = time.perf_counter(), sim_t, 0
        if self._run_wall0 is not None:
            self._run_wall0 = time.perf_counter() - self._run_wall
            self._run_sim0 = sim_t - self._run_sim
        self._min_wall = None  # a paused stretch is not part of a minute
        self._min_compute, self._min_late = self.compute_hist.copy(), self.late_hist.copy()
        self._min_overruns = self.overruns

    def run_stats(self) -> dict[str, Any]:
        """Whole-run figures (ms): compute and lateness p50/p99/max, late ticks, RTF, overruns, and
        ``minutes``: per minute of running, its ticks, RTF, compute and lateness p99, overruns."""
        c50, c99 = _percentiles(self.compute_hist, (50.0, 99.0))
        l50, l99 = _percentiles(self.late_hist, (50.0, 99.0))
        if self._minutes_copy is None or len(self._minutes_copy) != len(self.minutes):
            self._minutes_copy = [dict(m) for m in self.minutes]
        return {
            "ticks": float(self.compute_hist.sum()),
            "compute_p50_ms": c50 * 1e3,
            "compute_p99_ms": c99 * 1e3,
            "compute_max_ms": self.compute_max_s * 1e3,
            "late_p50_ms": l50 * 1e3,
            "late_p99_ms": l99 * 1e3,
            "late_max_ms": self.late_max_s * 1e3,
            "late_over_2ms": float(self.late_2ms),
            "rtf_run": self._run_sim / self._run_wall if self._run_wall > 0 else 0.0,
            "wall_s": self._run_wall,
            "overruns": float(self.overruns),
            "minutes": self._minutes_copy,  # (copied once per new minute; a reader must not change it)
        }

    def health(self) -> Health:
        if self.n == 0:
            return self._cached
        if self.n - self._cached_at >= 250 or self._cached_at == 0:
            k = min(self.n, len(self.durations))
            p50, p99 = _recent_percentiles(self.durations[:k], (50.0, 99.0))
            self._cached = Health(
                rtf=self.rtf,
                tick_p50_s=float(p50),
                tick_p99_s=float(p99),
                ticks_per_s=self.ticks_per_s,
                late_p99_s=_percentile(self.late_hist, 99),
                run=self.run_stats(),
            )
            self._cached_at = self.n
        return self._cached
