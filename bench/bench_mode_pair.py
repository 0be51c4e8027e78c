"""Two modes' tick cost measured side by side in one process, block by block (a paired ratio).

    python bench/bench_mode_pair.py                          # teleop against coaching, 40 pairs
    python bench/bench_mode_pair.py --b learned --pairs 80

``bench/bench_loop.py --only fast`` runs each mode in its own cell process one after the other, so
a machine whose speed drifts moves the ratio by several per cent from run to run. Here two cells
(``server.cell.Cell``, lockstep, no session and no publishing) tick in this process in turn, 200
ticks of one, then 200 of the other, and the ratio is taken pair by pair: what the machine does
to one block it does to the next. Each cell's hand moves along a 20 s path from its home pose
(mode coaching on that path as its taught one, so a cycle runs along it; mode learned on it as a
demonstration). Prints each mode's median µs per tick and the median and interquartile range of
the per-pair ratio A/B of ticks per second (the issue's target for learned and coaching against
teleop: ≥ 1/1.2 = 0.83). Asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scenes  # noqa: E402
from server import protocol as P  # noqa: E402
from server.cell import Cell, CellSpec, SetControlled, SetDemonstrations  # noqa: E402
from server.demonstrations import Demonstration, DemonstrationSet  # noqa: E402
from server.modes import MODES  # noqa: E402

PATH_S = 20.0  # the hand's path from home takes this long
BLOCK = 200  # ticks of one cell before the other's


def _cell(scene: scenes.Scene, mode: str, tmp: Path) -> tuple[Cell, np.ndarray, list[float]]:
    cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", data_dir=tmp))
    cell.submit(SetControlled(True))
    snap = cell.run(5)
    p0 = np.array(snap.master.position)
    u = np.linspace(0.0, 1.0, 400)
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    path = p0 + np.stack([0.2 * mj, 0.08 * np.sin(np.pi * mj), -0.05 * mj], 1)
    if MODES[mode].needs_demonstrations:
        s = np.asarray(snap.objects["wooden_cube"].position, dtype=float)
        demo = Demonstration("bench", "wooden_cube", s, np.hstack([path, np.zeros((400, 3))]), PATH_S, 0.3)
        cell.submit(SetDemonstrations(DemonstrationSet.of([demo])))
    cell.submit(P.Mode(type="mode", mode=mode))
    cell.run(100)  # the first table (slow work, synchronous in lockstep)
    return cell, path, list(snap.hand.wxyz)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", default="teleop", help="the yardstick mode")
    ap.add_argument("--b", default="coaching", help="the mode measured against it")
    ap.add_argument("--pairs", type=int, default=40)
    args = ap.parse_args()
    scene = scenes.load("romans_cell")
    with tempfile.TemporaryDirectory() as tmp:
        cells = {m: _cell(scene, m, Path(tmp) / m) for m in (args.a, args.b)}
        ticks = dict.fromkeys(cells, 0)

        def block(mode: str, n: int = BLOCK) -> float:
            cell, path, wxyz = cells[mode]
            t0 = time.perf_counter()
            for _ in range(n):
                k = ticks[mode]
                if k % 10 == 0:  # the hand each 10 ms, along the path and round again
                    i = min(len(path) - 1, int((k % int(PATH_S * 1000)) / (PATH_S * 1000) * (len(path) - 1)))
                    pos = (path[i] + [0.0, 0.0, 0.003]).tolist()
                    cell.submit(P.HandPose(type="hand_pose", position=pos, wxyz=wxyz))
                cell.tick()
                ticks[mode] = k + 1
            return (time.perf_counter() - t0) / n

        for m in cells:  # warm
            block(m, 1000)
        per: dict[str, list[float]] = {m: [] for m in cells}
        ratios = []
        for _ in range(args.pairs):
            a, b = block(args.a), block(args.b)
            per[args.a].append(a)
            per[args.b].append(b)
            ratios.append(a / b)  # ticks/s of b over ticks/s of a
        states: dict[str, Any] = {m: c.mode_output.extras.get("cycle_state") for m, (c, _, _) in cells.items()}
        for c, _, _ in cells.values():
            c.close("session_closed")
    for m, ts in per.items():
        print(f"{m}: {statistics.median(ts) * 1e6:.1f} µs per tick (median of {len(ts)} blocks of {BLOCK})")
    q1, q3 = np.percentile(ratios, [25, 75])
    print(
        f"{args.b} / {args.a} (ticks per second, pair by pair): median {statistics.median(ratios):.3f} "
        f"(IQR {q1:.3f}-{q3:.3f}; target for learned and coaching ≥ 0.83)"
    )
    if states.get("coaching") is not None:
        print(f"mode coaching's cycle at the end: {states['coaching']}")


if __name__ == "__main__":
    main()
