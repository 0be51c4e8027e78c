"""Command line of the virtual user study (seed 001 §4).

    python -m study exp1 --subjects 15 --reps 2 --seed 0 --out runs/study_exp1
    python -m study exp2 --subjects 15 --reps 2 --seed 0 --out runs/study_exp2 --workers 2
    python -m study exp1 ... --url http://127.0.0.1:8000     # every worker on one running console
    python -m study exp1 ... --ray-address auto              # Ray tasks (pip install -e .[ray])
    python -m study report runs/study_exp1                   # re-analyse saved results

Without ``--url`` each worker process starts its own headless lockstep console as a child,
``python -m server.cli serve --headless`` with this interpreter (the ``teleop-console`` script
need not be on ``PATH``), and stops it at the end; a console also stops when its worker dies.

Prints one line per finished trial, then the statistics table; writes ``results.jsonl`` (as
trials finish; rerunning the same command resumes), ``results.csv``, ``results.json``,
``table.md`` and ``<exp>_metrics.png`` into ``--out``. Exit status 0 when every trial ran
(failed grasps and timeouts are results, not errors), 2 on a usage error or a missing mode.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from study.report import write_report
from study.runner import EXPERIMENTS, StudyConfig, StudyError, load_results, run_study


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m study", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for name, exp in EXPERIMENTS.items():
        p = sub.add_parser(name, help=exp.description)
        p.add_argument("--subjects", type=int, default=15, help="virtual subjects (default 15, as in the paper)")
        p.add_argument("--reps", type=int, default=2, help="repetitions per condition (default 2)")
        p.add_argument("--seed", type=int, default=0, help="study seed: subjects, orders, layouts, noise")
        p.add_argument("--out", type=Path, required=True, help="output directory")
        p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
        p.add_argument("--url", default=None, help="use this running console's API instead of per-worker consoles")
        p.add_argument("--ray-address", default=None, help="run the trials as Ray tasks on this cluster ('auto', ...)")
        p.add_argument("--clock", choices=("lockstep", "fast"), default="lockstep", help="lockstep is reproducible")
        p.add_argument(
            "--timeout-s", type=float, default=None, help=f"trial timeout, simulated s (default {exp.timeout_s:g})"
        )
        p.add_argument(
            "--conditions", default=None, help=f"comma-separated subset of {','.join(exp.conditions)} (default all)"
        )
        p.add_argument("--keep-series", action="store_true", help="keep the per-tick series under OUT/series")
    r = sub.add_parser("report", help="re-analyse the results in a directory")
    r.add_argument("out", type=Path)
    r.add_argument("--experiment", choices=tuple(EXPERIMENTS), default=None)
    r.add_argument("--include-failed", action="store_true", help="per-subject means over failed trials too")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "report":
            records = load_results(args.out)
            if not records:
                raise StudyError(f"no records in {args.out}")
            exp = args.experiment or str(records[0].get("experiment", "exp1"))
            print(write_report(args.out, records, exp, include_failed=args.include_failed))
            return 0
        config = StudyConfig(
            experiment=args.command,
            subjects=args.subjects,
            reps=args.reps,
            seed=args.seed,
            clock=args.clock,
            timeout_s=args.timeout_s,
            conditions=tuple(c.strip() for c in args.conditions.split(",")) if args.conditions else None,
        )
        records = run_study(
            config,
            args.out,
            workers=args.workers,
            url=args.url,
            ray_address=args.ray_address,
            keep_series=args.keep_series,
        )
    except StudyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print()
    print(write_report(args.out, records, args.command))
    print(f"results: {args.out / 'results.csv'}, {args.out / 'table.md'}, {args.out / (args.command + '_metrics.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
