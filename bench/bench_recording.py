"""What recording a trial costs the tick, and how much disk a minute of trial takes.

Run: ``python bench/bench_recording.py [--blocks 10] [--block-ticks 2000] [--modes teleop,guided] [--split]``.

One in-process :class:`server.cell.Cell` per mode, ``lockstep`` clock (the tick of ``fast`` without
its pacing), the hand moving on a slow circle. Blocks of ``--block-ticks`` ticks rotate between
three conditions, so all see the same machine load: a trial recorded (every tick's row, the
commands, the writer thread), the same trial not recorded (``Cell.records_trials`` off: its
metrics only), and no trial. A trial's first tick (it creates the record's file and the store's
row) is timed apart. The figures are the ratios of the median ticks/s: recording
(recorded / not recorded, the cost of the record) and trial (recorded / no trial). Then one
60 s trial of the same motion gives the record's size per minute (compressed) and the raw float32
size. Prints medians and ratios; asserts nothing.

``--split`` adds a fourth condition, "tick side only": the trial recorded with the recorder
replaced by one that drops what it is given (the tick still captures and builds every row; no
writer thread, no file). Recorded against it is the writer thread's share of the cost; it
against not recorded is the tick's own share.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scenes  # noqa: E402
from server import protocol as P  # noqa: E402
from server.cell import Cell, CellSpec, SetControlled  # noqa: E402

DOWN = [0.0, 1.0, 0.0, 0.0]


def _hand(k: int) -> P.HandPose:
    a = 2 * np.pi * k / 8000
    return P.HandPose(type="hand_pose", position=[0.5 + 0.05 * np.cos(a), 0.05 * np.sin(a), 0.45], wxyz=DOWN)


def _run(cell: Cell, ticks: int, k0: int) -> float:
    t0 = time.perf_counter()
    for k in range(ticks):
        if k % 16 == 0:  # a 60 Hz page's gizmo
            cell.submit(_hand(k0 + k))
        cell.tick()
        if k % 4 == 0:
            cell.publish()
    return ticks / (time.perf_counter() - t0)


class _DroppingRecorder:
    """A recorder that drops what it is given (``--split``: the tick's side of recording alone)."""

    failed = None

    def __init__(self, *args: object, **kw: object) -> None:
        pass

    def wait_opened(self, *args: object) -> bool:
        return True

    def _drop(self, *args: object, **kw: object) -> None:
        pass

    segment = rows = row = event = blob = close = _drop


def bench_mode(scene: scenes.Scene, mode: str, blocks: int, block_ticks: int, data: Path, split: bool) -> None:
    from server import recording

    cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", data_dir=data, mode=mode))
    cell.submit(SetControlled(True))
    _run(cell, 2000, 0)  # warm-up (compilation, caches)
    rates: dict[str, list[float]] = {"recorded": [], "not recorded": [], "no trial": []}
    if split:
        rates["tick side only"] = []
    starts: dict[str, list[float]] = {c: [] for c in rates}
    real = recording.Recorder
    k = 2000
    for b in range(len(rates) * blocks):
        cond = list(rates)[b % len(rates)]
        recording.Recorder = _DroppingRecorder if cond == "tick side only" else real  # type: ignore[misc,assignment]
        if cond != "no trial":
            cell.records_trials = cond != "not recorded"
            cell.submit(P.TrialStart(type="trial_start", task="all"))
            t0 = time.perf_counter()
            cell.tick()  # the trial starts (its record's file and store row: timed apart, below)
            starts[cond].append(time.perf_counter() - t0)
        rate = _run(cell, block_ticks, k)
        k += block_ticks
        if cond != "no trial":
            cell.submit(P.TrialStop(type="trial_stop"))
            cell.tick()
        rates[cond].append(rate)
    recording.Recorder = real  # type: ignore[misc]
    cell.records_trials = True
    med = {c: statistics.median(r) for c, r in rates.items()}
    rec, bare, none = med["recorded"], med["not recorded"], med["no trial"]
    # the ratio within each cycle of the conditions (consecutive blocks: the same machine load)
    cyc = sorted(r / b for r, b in zip(rates["recorded"], rates["not recorded"], strict=True))
    q1, q3 = cyc[len(cyc) // 4], cyc[(3 * len(cyc)) // 4]
    print(
        f"{mode:8s} ticks/s  recorded {rec:7.0f}  not recorded {bare:7.0f}  no trial {none:7.0f}  "
        f"recording ratio {rec / bare:.3f} (cost {100 * (1 - rec / bare):+.1f} %), per cycle median "
        f"{statistics.median(cyc):.3f} (IQR {q1:.3f}-{q3:.3f})  trial ratio {rec / none:.3f}  ({blocks} blocks each)"
    )
    print(
        f"{mode:8s} the trial's starting tick: recorded {1e3 * statistics.median(starts['recorded']):.2f} ms, "
        f"not recorded {1e3 * statistics.median(starts['not recorded']):.2f} ms (median)"
    )
    if split:
        tick = med["tick side only"]
        print(
            f"{mode:8s} split: tick side only {tick:7.0f} ticks/s, its cost {100 * (1 - tick / bare):+.1f} % "
            f"(capture and build); the writer thread's {100 * (1 - rec / tick):+.1f} %"
        )
    # one 60 s trial: the record's size
    cell.submit(P.TrialStart(type="trial_start", task="all"))
    _run(cell, 60_000, k)
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.tick()
    summary = cell.trial_summaries[-1]
    size = Path(summary["record"]).stat().st_size
    from records.reader import read_record

    rec = read_record(Path(summary["record"]))
    raw = sum(seg.values.nbytes for seg in rec.segments)
    print(
        f"{mode:8s} 60 s trial: {rec.rows} rows x {len(rec.segments[0].columns)} columns, record "
        f"{size / 1e6:.2f} MB/min (raw float32 {raw / 1e6:.1f} MB/min, {raw / size:.1f}x), {len(rec.events)} events"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=10, help="blocks per condition")
    ap.add_argument("--block-ticks", type=int, default=2000)
    ap.add_argument("--modes", default="teleop,guided")
    ap.add_argument("--split", action="store_true", help="also the tick's side alone (no writer thread)")
    args = ap.parse_args()
    scene = scenes.load("romans_cell")
    with tempfile.TemporaryDirectory() as tmp:
        for mode in args.modes.split(","):
            bench_mode(scene, mode, args.blocks, args.block_ticks, Path(tmp), args.split)


if __name__ == "__main__":
    main()
