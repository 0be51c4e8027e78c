"""The real-time loop: clocks, pacing and self-measured health.

One tick is 1 ms of simulated time (``DT``). A session has one clock:

- ``realtime``: a thread paces ticks to the wall clock (catching up in bursts after a late
  wake-up; more than ``MAX_LAG_TICKS`` behind, it re-synchronises and counts an overrun);
- ``fast``: a thread runs ticks back to back, as fast as they compute;
- ``lockstep``: no thread; the simulation advances only on ``Session.step(n)``.

Python's GIL is shared with viser and uvicorn: the console sets ``sys.setswitchinterval`` to
``SWITCH_INTERVAL_S`` so that the tick thread gets the interpreter back within 0.5 ms
(``bench/bench_loop.py`` measures the effect on tick percentiles).

Health (:class:`HealthMeter`): real-time factor (simulated over wall time, over a sliding window
of about one second) and the tick compute-time percentiles over the last 4,096 ticks.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from server.snapshot import Health

DT = 0.001  # s, one tick
CLOCKS = ("realtime", "fast", "lockstep")
MAX_LAG_TICKS = 200
SWITCH_INTERVAL_S = 0.0005


def configure_interpreter() -> None:
    """Short GIL switch interval so that the tick thread is not starved by other threads."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)


REALTIME_NICE = -10


def raise_thread_priority() -> bool:
    """Give the calling (realtime tick) thread a higher CPU priority, where allowed (Linux, root).

    First the round-robin real-time class (``SCHED_RR``, priority 5), else nice −10. On a 2-core
    machine a browser page in software WebGL keeps a core busy; without this the tick thread is
    preempted by the browser's renderer and the tick p99 grows to about 2 ms; with SCHED_RR it
    stays under 1 ms (``bench/bench_loop.py``). The thread sleeps between ticks, and Linux's
    real-time throttling caps it at 95 % of a core even if it were to spin. Returns whether the
    priority was raised; failure is not an error (the loop still runs).
    """
    try:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_RR, os.sched_param(5))
        return True
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), REALTIME_NICE)
    except (OSError, AttributeError):
        return False
    return True


class HealthMeter:
    """Tick durations and real-time factor, measured by the loop itself."""

    def __init__(self, size: int = 4096) -> None:
        self.durations = np.zeros(size)
        self.n = 0
        self._win_wall = time.perf_counter()
        self._win_sim = 0.0
        self.rtf = 0.0
        self.ticks_per_s = 0.0
        self._win_ticks = 0
        self.overruns = 0
        self._cached = Health()
        self._cached_at = 0

    def record(self, duration_s: float) -> None:
        self.durations[self.n % len(self.durations)] = duration_s
        self.n += 1
        self._win_ticks += 1

    def window(self, sim_t: float) -> None:
        """Update the real-time factor once at least 1 s of wall time has passed."""
        now = time.perf_counter()
        dw = now - self._win_wall
        if dw >= 1.0:
            self.rtf = (sim_t - self._win_sim) / dw
            self.ticks_per_s = self._win_ticks / dw
            self._win_wall, self._win_sim, self._win_ticks = now, sim_t, 0

    def reset_window(self, sim_t: float) -> None:
        self._win_wall, self._win_sim, self._win_ticks = time.perf_counter(), sim_t, 0

    def health(self) -> Health:
        if self.n == 0:
            return self._cached
        if self.n - self._cached_at >= 250 or self._cached_at == 0:
            k = min(self.n, len(self.durations))
            p50, p99 = np.percentile(self.durations[:k], [50, 99])
            self._cached = Health(
                rtf=self.rtf, tick_p50_s=float(p50), tick_p99_s=float(p99), ticks_per_s=self.ticks_per_s
            )
            self._cached_at = self.n
        return self._cached


class LoopThread:
    """Runs ``tick_batch`` on its own thread, paced by ``clock`` (``realtime`` or ``fast``).

    ``tick_batch(n)`` must run ``n`` ticks and return; the thread calls it with the number of
    ticks due (realtime) or a small fixed batch (fast), and sleeps between due ticks.
    """

    def __init__(self, clock: str, tick_batch: Callable[[int], None], meter: HealthMeter, name: str) -> None:
        if clock not in ("realtime", "fast"):
            raise ValueError(f"LoopThread clock must be 'realtime' or 'fast', got {clock!r}")
        self.clock = clock
        self.tick_batch = tick_batch
        self.meter = meter
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"loop-{name}", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        if self.clock == "realtime":
            raise_thread_priority()
        try:
            if self.clock == "fast":
                while not self._stop.is_set():
                    self.tick_batch(20)
                    time.sleep(0)  # let other threads take the GIL between batches
            else:
                self._run_realtime()
        except BaseException as e:  # pragma: no cover - surfaced through Session.summary()
            self.error = e
            raise

    def _run_realtime(self) -> None:
        t0 = time.perf_counter()
        done = 0
        while not self._stop.is_set():
            due = int((time.perf_counter() - t0) / DT) + 1 - done
            if due > MAX_LAG_TICKS:
                self.meter.overruns += 1
                t0 = time.perf_counter()
                done = 0
                due = 1
            if due > 0:
                self.tick_batch(due)
                done += due
            wake = t0 + done * DT
            delay = wake - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
