"""Trial records: their size, the export times, and the store's trial listing. Prints; asserts nothing.

    python bench/bench_records.py                  # a 60 s trial, 3 runs per export, 1,000 trials
    python bench/bench_records.py --seconds 10 --runs 1 --trials 200

A synthetic trial (``server.cell`` does not record yet): ``--seconds`` at 1 kHz with the columns
of ``records.columns.segment_columns`` (both H terms, six objects, four mode cues), written by
``records.recorder.Recorder`` in blocks of 50 rows as a realtime trial is (a flush every 50 ms).
The signals resemble a trial's: the hand, master and slave move smoothly (a few sinusoids, the
slave lagging the master) with sensor-like noise, quaternions turn slowly, the wrenches are
noisy, the flags switch a few times, five objects rest and one is carried for a third of the trial.

Figures: the record's size (MB per minute of trial); the median of ``--runs`` wall times of the
exports (Parquet files, CSV files, MCAP at every tick and at 100 Hz) and their sizes; the first
pass that finds the columns' union; and with ``--trials`` trials in the store, ``Store.list_trials``
for a page of 50: median and p95 of 50 calls, without a filter and with each of three filters.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from records import export  # noqa: E402
from records.columns import segment_columns  # noqa: E402
from records.recorder import Recorder, wait_written  # noqa: E402
from records.store import Store, new_trial_id, parse_query  # noqa: E402

DT = 0.001
BLOCK_ROWS = 50  # a realtime trial's rows per block (the writer flushes every 50 ms)
OBJECTS = ("cardboard_container", "wooden_cube", "l_shape_small", "l_shape_large", "mug", "bottle")
COLUMNS = segment_columns(["joint_limits", "singularity"], OBJECTS, ["alpha", "d_target_m", "phase", "h_g"])


def _quat(angle: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(n,) angles about a fixed unit axis → (n, 4) wxyz."""
    h = angle / 2
    return np.column_stack([np.cos(h), np.sin(h)[:, None] * axis])


def synth(ticks: int, seed: int = 0) -> np.ndarray:
    """(ticks, len(COLUMNS)) float64 of a plausible trial (module docstring)."""
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) * DT
    out = np.zeros((ticks, len(COLUMNS)))
    ix = {c: i for i, c in enumerate(COLUMNS)}

    def put(prefix: str, p: np.ndarray, q: np.ndarray, noise_m: float) -> None:
        p = p + rng.normal(0, noise_m, p.shape)
        for k, s in enumerate(("p_x", "p_y", "p_z")):
            out[:, ix[f"{prefix}_{s}"]] = p[:, k]
        for k, s in enumerate(("q_w", "q_x", "q_y", "q_z")):
            out[:, ix[f"{prefix}_{s}"]] = q[:, k]

    path = np.column_stack(
        [0.5 + 0.08 * np.sin(0.6 * t), 0.08 * np.cos(0.43 * t) + 0.01 * np.sin(3.1 * t), 0.4 + 0.05 * np.sin(0.9 * t)]
    )
    axis = np.array([0.0, 0.6, 0.8])
    q_hand = _quat(np.pi + 0.3 * np.sin(0.5 * t), axis)
    put("hand", path, q_hand, 2e-4)
    put("master", path * 0.98, q_hand, 5e-5)
    lag = np.concatenate([np.repeat(path[:1], 20, 0), path[:-20]])
    put("slave", lag, _quat(np.pi + 0.3 * np.sin(0.5 * (t - 0.02)), axis), 1e-6)
    for k, name in enumerate(OBJECTS):
        rest = np.tile([0.4 + 0.05 * k, -0.2 + 0.08 * k, 0.02], (ticks, 1))
        q = _quat(np.full(ticks, 0.3 * k), np.array([0.0, 0.0, 1.0]))
        if name == "wooden_cube":  # carried from a third to two thirds of the trial
            carry = slice(ticks // 3, 2 * ticks // 3)
            rest[carry] = lag[carry] - [0.0, 0.0, 0.05]
        put(f"obj_{name}", rest, q, 1e-7)
    for i in range(1, 7):
        out[:, ix[f"q{i}"]] = 0.4 * np.sin(0.3 * i * t + i) + rng.normal(0, 1e-5, ticks)
        out[:, ix[f"cam_q{i}"]] = 0.1 * np.sin(0.05 * i * t)
    for w, gain in (("tau", 2.0), ("tau_c", 1.0), ("tau_g", 1.5), ("hand_wrench", 3.0)):
        for k, s in enumerate(("fx", "fy", "fz", "tx", "ty", "tz")):
            scale = gain if s[0] == "f" else 0.05 * gain
            out[:, ix[f"{w}_{s}"]] = scale * np.sin(0.7 * t + k) + rng.normal(0, 0.02 * scale, ticks)
    for i in range(4):
        out[:, ix[f"vib_{i}"]] = np.clip(np.sin(0.2 * t + i), 0, 1)
    out[:, ix["H_joint_limits"]] = 0.2 + 0.1 * np.sin(0.3 * t) ** 2
    out[:, ix["H_singularity"]] = 0.05 + 0.02 * np.cos(0.7 * t) ** 2
    out[:, ix["H"]] = out[:, ix["H_joint_limits"]] + out[:, ix["H_singularity"]]
    out[:, ix["gripper_width_m"]] = np.where((t > t[-1] / 3) & (t < 2 * t[-1] / 3), 0.05, 0.08)
    out[:, ix["clutch"]] = (np.floor(t / 7.0) % 2 == 1).astype(float)
    for i, c in enumerate(("mode_alpha", "mode_d_target_m", "mode_phase", "mode_h_g")):
        out[:, ix[c]] = np.abs(np.sin(0.1 * (i + 1) * t)) + rng.normal(0, 1e-3, ticks)
    return out


def record_trial(store: Store, seconds: float, **extra: Any) -> str:
    """A synthetic trial of ``seconds`` recorded and indexed (``extra``: more of its metadata)."""
    tid = new_trial_id()
    meta = {
        "id": tid,
        "session": "bench",
        "scene": "romans_cell",
        "seed": 0,
        "mode": "guided",
        "task": "cube",
        "started": time.time(),
        "dt": DT,
        "record": str(store.record_path(tid)),
        **extra,
    }
    rows = synth(int(round(seconds / DT)))
    store.trial_started(meta)
    rec = Recorder(store.record_path(tid), meta, dt=DT)
    rec.segment(COLUMNS, "guided", 0)
    for k, row in enumerate(rows):
        rec.row(k, k * DT, row)
        if k % 1000 == 0:
            rec.event(k, "cmd", {"type": "hand_pose", "p": row[:3].tolist()})
        if k % BLOCK_ROWS == BLOCK_ROWS - 1:
            wait_written(rec, k + 1)
    rec.close({"reason": "completed", "success": True, "ticks": len(rows), "completion_time_s": seconds})
    store.trial_ended(tid, {"reason": "completed", "success": True, "ticks": len(rows)}, "complete")
    return tid


def _median_s(fn: Callable[[], Any], runs: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _mb(paths: list[Path]) -> float:
    return sum(p.stat().st_size for p in paths) / 1e6


def bench_exports(store: Store, tid: str, seconds: float, runs: int, out: Path) -> None:
    size = store.record_path(tid).stat().st_size / 1e6
    print(f"record: {seconds:.0f} s, {len(COLUMNS)} columns, {size:.2f} MB = {size * 60 / seconds:.2f} MB per minute")
    srcs = export.sources(store, [tid])
    s, _ = _median_s(lambda: export.tick_columns(srcs), runs)
    print(f"  first pass (the columns' union):  {s * 1e3:7.0f} ms")
    cases: list[tuple[str, str, str, float | None]] = [
        ("parquet (three files)", "parquet", "t.parquet", None),
        ("csv (three files)", "csv", "t.csv", None),
        ("mcap, every tick (1 kHz)", "mcap", "t1000.mcap", None),
        ("mcap, 100 Hz", "mcap", "t100.mcap", 100.0),
    ]
    for label, fmt, name, rate in cases:
        s, paths = _median_s(functools.partial(export.export_trial, store, tid, fmt, out / name, rate_hz=rate), runs)
        print(f"  export {label:26s} {s:7.2f} s  ({seconds / s:6.1f}x trial time)  {_mb(paths):8.2f} MB")


def bench_listing(store: Store, trials: int, calls: int = 50) -> None:
    op = store.operator("bench-ada", create=True)
    t0 = 1_700_000_000.0
    for k in range(trials):
        tid = new_trial_id(t0 + k)
        store.trial_started(
            {
                "id": tid,
                "session": f"s{k % 7}",
                "scene": "romans_cell",
                "seed": k % 5,
                "mode": ("teleop", "guided", "fixed")[k % 3],
                "task": "cube",
                "started": t0 + k,
                "operator_id": op["id"] if k % 2 else None,
                "record": str(store.record_path(tid)),
                "tags": ["reference"] if k % 10 == 1 else [],
            }
        )
        store.trial_ended(tid, {"reason": "completed", "success": k % 4 != 0, "ticks": 60_000}, "complete")
    print(f"store: {trials} trials; list_trials, a page of 50 ({calls} calls)")
    for label, query in (
        ("no filter", {}),
        ("mode=guided", {"mode": "guided"}),
        ("tag=reference, operator", {"tag": ["reference"], "operator": "bench-ada"}),
        ("since..until (a tenth)", {"since": t0 + 0.3 * trials, "until": t0 + 0.4 * trials}),
    ):
        q = parse_query(query)
        store.list_trials(q)  # warm-up
        samples = []
        for _ in range(calls):
            t = time.perf_counter()
            page = store.list_trials(q, limit=50)
            samples.append((time.perf_counter() - t) * 1e3)
        p95 = float(np.percentile(samples, 95))
        print(f"  {label:30s} median {statistics.median(samples):6.2f} ms  p95 {p95:6.2f} ms  ({page['total']} match)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="the trial's simulated duration")
    parser.add_argument("--runs", type=int, default=3, help="runs per export (the median is printed)")
    parser.add_argument("--trials", type=int, default=1000, help="trials in the store for the listing")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-records-") as tmp:
        root = Path(tmp)
        store = Store(root / "data")
        t0 = time.perf_counter()
        tid = record_trial(store, args.seconds)
        print(f"(recorded the synthetic trial in {time.perf_counter() - t0:.1f} s)")
        bench_exports(store, tid, args.seconds, args.runs, root / "out")
        store.close()
        bench_listing(Store(root / "listing"), args.trials)


if __name__ == "__main__":
    main()
