"""Pick the wooden cube and drop it into the bin over the websocket API (lockstep session).

Uses only hand poses, the clutch and gripper commands, like an operator at the page.

    python examples/pick_cube.py                 # starts its own headless console (a child process)
    python examples/pick_cube.py --url http://127.0.0.1:8000   # on a running console

Exits 0 only when the cube is in the bin; prints the trial summary last.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.client import ConsoleClient  # noqa: E402
from study.console import ConsoleProcess  # noqa: E402
from study.scripted import ScriptedOperator  # noqa: E402


def run(url: str, seed: int = 0, verbose: bool = True) -> dict:
    client = ConsoleClient(url)
    sid = client.create_session(clock="lockstep", seed=seed)
    try:
        with client.connect(sid) as conn:
            conn.take_control()
            op = ScriptedOperator(conn)
            conn.trial_start("cube")
            # a short clutch re-index, as an operator does to re-centre the hand
            conn.clutch(True)
            op.wait(0.1)
            conn.clutch(False)
            op.pick_and_place("wooden_cube", log=print if verbose else None)
            for _ in range(20):
                if conn.trials:
                    break
                op.wait(0.5)
            if not conn.trials:
                conn.trial_stop()
                op.wait(0.01)
            return conn.trials[-1] if conn.trials else {"success": False, "reason": "no trial summary"}
    finally:
        client.delete_session(sid)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default=None, help="a running console's API (default: start one)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.url:
        summary = run(args.url, args.seed)
    else:
        with ConsoleProcess(clock="lockstep") as console:
            summary = run(console.url, args.seed)
    print(json.dumps(summary, indent=2))
    return 0 if summary.get("success") else 1


if __name__ == "__main__":
    raise SystemExit(main())
