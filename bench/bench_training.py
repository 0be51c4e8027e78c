"""Scoring and progress: an operator with many trials of one exercise. Prints; asserts nothing.

    python bench/bench_training.py                 # 500 trials, 20 reference trials, 30 runs
    python bench/bench_training.py --trials 2000 --runs 10

A store in a temporary directory holds one exercise (the default scoring profile), ``--refs``
trials tagged ``reference`` by an expert and ``--trials`` trials of one trainee, each with a
summary and its training metrics already kept (as after its first scoring). Figures: the median
and p95 of ``server.training.progress`` (every trial's score card, the pass streak, proficiency)
and of ``server.training.score_trial`` (one card: the references are recomputed each call), and,
once, the first scoring of a trial whose metrics come from its 60 s record (``--seconds``; the
synthetic record of ``bench/bench_records.py``), as the ratio to the trial's length; and the
replay of that record (``server.replay``): the time from the record to the first snapshot (the
replay page's start, target < 1 s; ``--runs`` runs, median and p95) and the cost of a snapshot,
as the share of a 30 Hz frame it takes (the page draws one per frame while it plays).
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

from records.store import Store, new_trial_id  # noqa: E402
from server import training  # noqa: E402
from server.exercises import DEFAULT_PROFILE  # noqa: E402

T0 = 1_800_000_000.0


def _fill(store: Store, n_trials: int, n_refs: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    store.put_exercise(
        "bench",
        {"name": "bench", "task": "cube", "mode": "teleop", "metrics": [m.name for m in DEFAULT_PROFILE]},
        create=True,
    )
    ids = []
    for k in range(n_refs + n_trials):
        ref = k < n_refs
        tid = new_trial_id(T0 + k)
        store.trial_started(
            {
                "id": tid,
                "session": "bench",
                "scene": "romans_cell",
                "seed": 0,
                "mode": "teleop",
                "task": "cube",
                "started": T0 + k,
                "record": str(store.record_path(tid)),
                "exercise": "bench",
                "operator_id": store.operator("expert" if ref else "trainee", create=True)["id"],
                "tags": ["reference"] if ref else [],
            }
        )
        skill = 1.0 if ref else 1.0 + 2.0 * np.exp(-k / 100)  # the trainee learns
        summary = {
            "reason": "completed",
            "success": True,
            "completion_time_s": float(20 * skill * rng.lognormal(0, 0.1)),
            "linear_path_m": float(1.2 * skill * rng.lognormal(0, 0.1)),
            "angular_motion_rad": float(3 * skill * rng.lognormal(0, 0.1)),
            "peak_operator_force_N": float(8 * skill * rng.lognormal(0, 0.1)),
            "collisions": float(rng.poisson(0.2 * skill)),
        }
        store.trial_ended(tid, summary, "complete")
        store.set_trial_metrics(
            tid,
            {
                "force_over_s": float(rng.exponential(0.1 * skill)),
                "h_warning_s": float(rng.exponential(0.2 * skill)),
                "drops": float(rng.poisson(0.1 * skill)),
                "clutch_count": float(rng.poisson(3 * skill)),
                "workspace_range": float(rng.uniform(0.2, 0.5)),
                "out_of_view_s": float(rng.exponential(0.5 * skill)),
                "sparc": float(-1.5 * skill * rng.lognormal(0, 0.05)),
            },
        )
        ids.append(tid)
    return ids


def _times(fn: object, runs: int) -> list[float]:
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        out.append(time.perf_counter() - t0)
    return out


def _line(name: str, ts: list[float]) -> str:
    ts = sorted(ts)
    p95 = ts[min(len(ts) - 1, round(0.95 * (len(ts) - 1)))]
    return f"  {name:40s} median {1e3 * statistics.median(ts):7.1f} ms  p95 {1e3 * p95:7.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--refs", type=int, default=20)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = Store(Path(tmp))
        ids = _fill(store, args.trials, args.refs)
        prog = training.progress(store, "trainee", "bench")
        print(
            f"store: {args.trials} trials of one trainee, {args.refs} reference trials; "
            f"pass streak {prog['pass_streak']}, proficient {prog['proficient']}"
        )
        prog_times = _times(lambda: training.progress(store, "trainee", "bench"), args.runs)
        print(_line("progress (every card, streak)", prog_times))
        print(_line("score_trial (one card)", _times(lambda: training.score_trial(store, ids[-1]), args.runs)))
        # the first scoring of a trial with a record: its training metrics read from the record
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import bench_records

        store.put_exercise("rec", {"name": "rec", "task": "cube", "mode": "teleop"}, create=True)
        tid = bench_records.record_trial(store, args.seconds, exercise="rec")
        t0 = time.perf_counter()
        training.score_trial(store, tid)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        training.score_trial(store, tid)
        again = time.perf_counter() - t0
        print(
            f"  first scoring of a {args.seconds:.0f} s recorded trial      {1e3 * first:7.1f} ms "
            f"({args.seconds / first:.0f}x its length); again (kept) {1e3 * again:.1f} ms"
        )
        import scenes
        from server.replay import Replay

        scene = scenes.load("romans_cell")
        path = Path(store.get_trial(tid)["record_path"])
        start = _times(lambda: Replay(path, scene).snapshot_at(0.0), max(3, args.runs // 3))
        print(_line(f"replay start of the {args.seconds:.0f} s record", start))
        replay = Replay(path, scene)
        ts = np.linspace(0.0, replay.duration_s, 300)
        snaps = _times(lambda: [replay.snapshot_at(float(t)) for t in ts], 5)
        per = statistics.median(snaps) / len(ts)
        print(f"  replay snapshot                          {1e3 * per:7.3f} ms  ({per * 30:.1%} of a 30 Hz frame)")
        store.close()


if __name__ == "__main__":
    main()
