"""A trial's training metrics, computed from its record (the training issue, item 2).

Beyond the summary's metrics (``server.metrics``: success, completion time, path, motion,
operator force, clutched time), from the per-tick columns, the events and the camera arm's
recorded steps (``docs/records.md``), with ``dt`` the record's tick period:

- ``force_over_s``: time with the operator's hand force ‖f_h‖ (``hand_wrench_f*``) above
  ``force_threshold_N`` (excessive force, a safety metric);
- ``h_warning_s``: time with the constraint cost ``H`` above ``h_warning`` (0 by default: ``H``
  is 0 except within a joint-limit or singularity margin, seed 001 eq. 4-6; a safety metric);
- ``drops``: objects released outside the bin (``release`` events with ``in_bin`` false; safety);
- ``clutch_count``: clutch engagements (rising edges of ``clutch``, a trial starting clutched
  counts one);
- ``workspace_range``: the fraction of the master's workspace the handle used, the mean over the
  three axes of the handle's range of travel over the workspace's width (``2·half``);
- ``out_of_view_s``: time the camera arm's target was not visible, from its recorded steps
  (each step's visibility holds until the next; 0 if the record has no camera step);
- ``sparc``: the smoothness of the gripper's speed profile ‖Δp_s‖/dt (``control.sparc``; closer
  to 0 is smoother).

Collisions of the gripper arm with the environment or a non-task object are counted by the trial
itself (``server.metrics``: ``collisions``, ``collision_s`` in its summary) and recorded per tick
(the ``collision`` flag); records made before the flag existed have neither.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control.sparc import sparc
from records.reader import Record, read_blobs
from server.errors import ConfigError

SAFETY_METRICS = ("force_over_s", "h_warning_s", "drops")


@dataclass(frozen=True)
class MetricParams:
    force_threshold_N: float = 10.0
    h_warning: float = 0.0
    workspace_half_m: tuple[float, float, float] = (0.45, 0.62, 0.42)  # server.cell.default_master_params

    def __post_init__(self) -> None:
        if not (math.isfinite(self.force_threshold_N) and self.force_threshold_N > 0):
            raise ConfigError(f"force_threshold_N must be > 0, got {self.force_threshold_N}")
        if not math.isfinite(self.h_warning):
            raise ConfigError(f"h_warning must be finite, got {self.h_warning}")
        if len(self.workspace_half_m) != 3 or min(self.workspace_half_m) <= 0:
            raise ConfigError(f"workspace_half_m must be 3 values > 0, got {self.workspace_half_m}")


def _column(rec: Record, *names: str) -> NDArray[np.float64]:
    """(ticks, len(names)) of the named columns over every segment, in tick order."""
    parts = [np.stack([seg.column(n) for n in names], axis=1) for seg in rec.segments if len(seg.ticks)]
    if not parts:
        return np.zeros((0, len(names)))
    return np.concatenate(parts).astype(np.float64)


def out_of_view_s(rec: Record, blobs: list[tuple[dict[str, Any], bytes]] | None = None) -> float:
    """Time the camera arm's target was out of view (module docstring)."""
    if blobs is None:
        blobs = read_blobs(rec.path)
    dt = float(rec.meta.get("dt", 0.001))
    steps: list[tuple[int, bool]] = []
    for head, data in blobs:
        if head.get("info", {}).get("job") != "camera":
            continue
        step = pickle.loads(data)
        target = getattr(step, "target", None)
        est = getattr(step, "estimates", {}).get(target) if target is not None else None
        steps.append((int(head["tick"]), bool(est.visible) if est is not None else True))
    ticks = [int(t) for seg in rec.segments for t in seg.ticks[-1:]]
    if not steps or not ticks:
        return 0.0
    end = max(ticks) + 1
    hidden = 0
    for (tick, visible), nxt in zip(steps, [s[0] for s in steps[1:]] + [end], strict=True):
        if not visible:
            hidden += max(0, nxt - tick)
    return hidden * dt


def record_metrics(rec: Record, params: MetricParams | None = None) -> dict[str, float]:
    """The metrics of the module docstring for one trial's record."""
    p = params or MetricParams()
    dt = float(rec.meta.get("dt", 0.001))
    f = _column(rec, "hand_wrench_fx", "hand_wrench_fy", "hand_wrench_fz")
    H = _column(rec, "H")[:, 0]
    clutch = _column(rec, "clutch")[:, 0] > 0.5
    master = _column(rec, "master_p_x", "master_p_y", "master_p_z")
    slave = _column(rec, "slave_p_x", "slave_p_y", "slave_p_z")
    rises = int(np.count_nonzero(clutch[1:] & ~clutch[:-1])) + int(bool(len(clutch)) and bool(clutch[0]))
    drops = sum(1 for _, kind, data in rec.events if kind == "release" and not (data or {}).get("in_bin", False))
    if len(master):
        span = master.max(axis=0) - master.min(axis=0)
        workspace = float(np.mean(span / (2.0 * np.asarray(p.workspace_half_m))))
    else:
        workspace = 0.0
    speed = np.linalg.norm(np.diff(slave, axis=0), axis=1) / dt if len(slave) > 2 else np.zeros(0)
    return {
        "force_over_s": float(np.count_nonzero(np.linalg.norm(f, axis=1) > p.force_threshold_N)) * dt,
        "h_warning_s": float(np.count_nonzero(H > p.h_warning)) * dt,
        "drops": float(drops),
        "clutch_count": float(rises),
        "workspace_range": workspace,
        "out_of_view_s": out_of_view_s(rec),
        "sparc": sparc(speed, 1.0 / dt) if len(speed) >= 2 else 0.0,
    }
