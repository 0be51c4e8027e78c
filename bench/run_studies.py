"""The full virtual user study of seed 001 §4: Experiment #1 (T, SF, SH) and #2 (T, SH). Not for CI.

    python bench/run_studies.py                       # 15 subjects × 2 reps, both experiments
    python bench/run_studies.py --out runs/studies --workers 2 --seed 0
    python bench/run_studies.py --subjects 3 --reps 1 # a small check

Each experiment goes to ``OUT/exp1`` and ``OUT/exp2`` (results.csv/json/jsonl, table.md, the
bar plot); a rerun resumes from ``results.jsonl``. At the end both tables are printed, together
with the paper's Experiment #2 result for comparison (SH − 20.8 % completion time, − 20.1 %
linear path vs T) and the wall time per trial.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from study.report import write_report  # noqa: E402
from study.runner import StudyConfig, run_study  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/studies"))
    ap.add_argument("--subjects", type=int, default=15)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--url", default=None)
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--experiments", default="exp1,exp2")
    args = ap.parse_args()
    tables = []
    for exp in args.experiments.split(","):
        t0 = time.perf_counter()
        cfg = StudyConfig(exp, subjects=args.subjects, reps=args.reps, seed=args.seed)
        out = args.out / exp
        records = run_study(cfg, out, workers=args.workers, url=args.url, ray_address=args.ray_address)
        wall = time.perf_counter() - t0
        walls = [float(r["wall_s"]) for r in records if r.get("wall_s") is not None]
        md = write_report(out, records, exp)
        md += (
            f"\nWall time: {wall:.0f} s for {len(records)} trials; per trial {sum(walls) / max(len(walls), 1):.1f} s "
            f"(one worker's view, including scans).\n"
        )
        (out / "table.md").write_text(md)
        tables.append(md)
    print("\n".join(tables))
    print("Seed 001 Experiment #2 (15 human subjects): SH vs T −20.8 % completion time, −20.1 % linear path.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
