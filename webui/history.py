"""A ring buffer of the plotted signals, indexed by simulated time.

Pure: fed with ``Snapshot``-like objects (``t`` in s, ``H``, ``tau`` and ``tau_c`` (6,) wrenches,
N and N·m), it keeps the last ``window_s`` seconds of

- ``H``: the constraint cost of the active mode (dimensionless);
- ``f``: |tau[:3]|, the norm of the total feedback force on the master (N);
- ``f_c``: |tau_c[:3]|, the norm of the constraint-cue force (N);
- ``f_g``: |tau_g[:3]|, the norm of the grasp-guidance force (N; 0 without ``tau_g``);
- ``f_learn``: |tau_learn[:3]|, mode learned's cue force (N; 0 in other modes), from
  ``extras["mode"]``;
- ``k_learn``: the position stiffness acting in mode learned (N/m; 0 in other modes);
- ``k_perp_y``, ``k_perp_z``, ``k_par``: mode coaching's stiffnesses across and along the path,
  in the path frame (eq. 24; N/m; 0 in other modes), ``nu`` its speed scale and ``zeta`` its
  learning factor (eq. 27, 30; 0 in other modes).

A snapshot whose time is not newer than the last one is ignored; one older than the last by more
than ``reset_tol_s`` (the scene was reset, time restarted) clears the buffer first.

:class:`CycleHistory` (``History.cycle``) keeps mode coaching's stiffnesses, ν and ζ over a
cycle's phase instead of time (seed 004's plots are over the cycle): the running cycle's as far as
it has come, the last complete cycle's beyond.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control.ssdmp import DMPParams
from server.errors import ConfigError

__all__ = ["COLUMNS", "CYCLE_BINS", "CYCLE_COLUMNS", "CycleHistory", "History", "cycle_grid"]

COLUMNS = ("t", "H", "f", "f_c", "f_g", "f_learn", "k_learn", "k_perp_y", "k_perp_z", "k_par", "nu", "zeta")
CYCLE_COLUMNS = ("k_perp_y", "k_perp_z", "k_par", "nu", "zeta")
_LN_INV_S_MIN = float(np.log(1.0 / DMPParams().s_min))  # the phase s runs from 1 to s_min over a cycle


CYCLE_BINS = 200


def cycle_grid(n: int = CYCLE_BINS) -> NDArray[np.float64]:
    """The x of :class:`CycleHistory`'s curves: ``n`` points of the cycle's nominal time t'/τ ∈ [0, 1]."""
    return np.linspace(0.0, 1.0, n)


class CycleHistory:
    """Mode coaching's :data:`CYCLE_COLUMNS` over the cycle's nominal time ``x = t'/τ = ln(1/s)/ln(1/s_min)``
    ∈ [0, 1] on ``n`` bins: the running cycle's up to where it has come, the last complete
    cycle's beyond (zeros before the first). A new cycle begins when ``mode_state["cycle"]`` or the
    path's version changes, or the handle is armed again; thread-safe."""

    def __init__(self, n: int = CYCLE_BINS) -> None:
        self.x = cycle_grid(n)
        self._last = np.zeros((len(CYCLE_COLUMNS), n))
        self._cur = np.zeros((len(CYCLE_COLUMNS), n))
        self._reached = -1  # the last bin the running cycle filled
        self._key: tuple[Any, ...] | None = None
        self._lock = threading.Lock()

    def clear(self) -> None:
        with self._lock:
            self._last[:] = 0.0
            self._reached, self._key = -1, None

    def push(self, mode_state: dict[str, Any]) -> None:
        """One sample of mode coaching's ``state.mode_state`` (other modes' are ignored)."""
        s = mode_state.get("s")
        if s is None or "k_x" not in mode_state:
            return
        key = (mode_state.get("cycle"), mode_state.get("path_version"))
        state = mode_state.get("cycle_state")
        with self._lock:
            if key != self._key or state == "armed":
                self._end_cycle()
                self._key = key
            if state != "running":
                return
            k_perp = mode_state.get("k_perp") or (0.0, 0.0)
            row = (k_perp[0], k_perp[1], mode_state.get("k_x"), mode_state.get("nu"), mode_state.get("zeta"))
            vals = np.array([float(v or 0.0) for v in row])
            if not (np.all(np.isfinite(vals)) and float(s) > 0.0):
                return
            x = min(1.0, max(0.0, float(np.log(1.0 / float(s))) / _LN_INV_S_MIN))
            i = int(round(x * (len(self.x) - 1)))
            if i > self._reached:  # the bins it skipped hold this value (fast motion, a coarse update)
                self._cur[:, self._reached + 1 : i + 1] = vals[:, None]
                self._reached = i
            else:
                self._cur[:, i] = vals

    def _end_cycle(self) -> None:
        if self._reached >= 0:
            self._cur[:, self._reached + 1 :] = self._cur[:, self._reached : self._reached + 1]
            self._last[:] = self._cur
        self._reached = -1

    def curves(self) -> tuple[NDArray[np.float64], ...]:
        """``x`` and :data:`CYCLE_COLUMNS`, each (n,): the running cycle's, then the last cycle's."""
        with self._lock:
            out = self._last.copy()
            if self._reached >= 0:
                out[:, : self._reached + 1] = self._cur[:, : self._reached + 1]
        return (self.x.copy(), *out)


class History:
    """Fixed-capacity ring buffer of :data:`COLUMNS`; thread-safe."""

    def __init__(self, *, window_s: float = 10.0, capacity: int = 2048, reset_tol_s: float = 1e-9):
        if not (window_s > 0.0 and capacity >= 2):
            raise ConfigError(f"window_s must be > 0 and capacity >= 2, got {window_s}, {capacity}")
        self.window_s = float(window_s)
        self._reset_tol_s = reset_tol_s
        self._buf = np.full((capacity, len(COLUMNS)), np.nan)
        self._n = 0  # samples ever written since the last clear
        self._lock = threading.Lock()
        self.cycle = CycleHistory()

    def clear(self) -> None:
        with self._lock:
            self._n = 0
        self.cycle.clear()

    def __len__(self) -> int:
        with self._lock:
            return min(self._n, len(self._buf))

    def push(self, snap: Any) -> bool:
        """Add one sample from ``snap``; returns whether it was stored."""
        t = float(snap.t)
        tau = np.asarray(snap.tau, dtype=np.float64)
        tau_c = np.asarray(snap.tau_c, dtype=np.float64)
        tau_g = np.asarray(getattr(snap, "tau_g", None) if getattr(snap, "tau_g", None) is not None else np.zeros(6))
        mode_state = (getattr(snap, "extras", None) or {}).get("mode") or {}
        if getattr(snap, "mode", None) == "coaching":
            self.cycle.push(mode_state)
        tau_learn = mode_state.get("tau_learn")
        k_perp = mode_state.get("k_perp") or (0.0, 0.0)
        row = (
            t,
            float(snap.H),
            float(np.linalg.norm(tau[:3])),
            float(np.linalg.norm(tau_c[:3])),
            float(np.linalg.norm(tau_g[:3])),
            float(np.linalg.norm(tau_learn[:3])) if tau_learn is not None else 0.0,
            float(mode_state.get("stiffness_N_per_m") or 0.0),
            float(k_perp[0]),
            float(k_perp[1]),
            float(mode_state.get("k_x") or 0.0),
            float(mode_state.get("nu") or 0.0),
            float(mode_state.get("zeta") or 0.0),
        )
        if not all(np.isfinite(row)):
            return False
        with self._lock:
            if self._n:
                last_t = self._buf[(self._n - 1) % len(self._buf), 0]
                if t < last_t - self._reset_tol_s:
                    self._n = 0
                elif t <= last_t:
                    return False
            self._buf[self._n % len(self._buf)] = row
            self._n += 1
            return True

    def window(self) -> tuple[NDArray[np.float64], ...]:
        """:data:`COLUMNS`, each (N,), oldest first, covering the last ``window_s`` seconds."""
        with self._lock:
            cap = len(self._buf)
            if self._n <= cap:
                rows = self._buf[: self._n].copy()
            else:
                i = self._n % cap
                rows = np.concatenate([self._buf[i:], self._buf[:i]])
        if len(rows):
            rows = rows[rows[:, 0] >= rows[-1, 0] - self.window_s]
        return tuple(np.ascontiguousarray(rows[:, k]) for k in range(rows.shape[1]))

    def resampled(self, n: int = 300) -> tuple[NDArray[np.float64], ...]:
        """:data:`COLUMNS` with ``age`` for ``t``, on the fixed grid ``age = linspace(-window_s, 0, n)``
        (s relative to the newest sample), linearly interpolated; before the first sample the first value is
        held, with no sample at all everything is 0. A fixed x grid keeps a scrolling plot's
        x range constant."""
        age = np.linspace(-self.window_s, 0.0, n)
        t, *ys = self.window()
        if not len(t):
            return (age, *(np.zeros(n) for _ in ys))
        rel = t - t[-1]
        return (age, *(np.interp(age, rel, y) for y in ys))
