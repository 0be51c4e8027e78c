"""Several realtime sessions on one machine (a training room): each session's RTF, lateness, compute.

    python bench/bench_sessions.py                 # 4 sessions, 60 s
    python bench/bench_sessions.py --sessions 4 --seconds 60 --burn

Starts the real API server (uvicorn) in this process, creates ``--sessions`` realtime sessions,
and gives each a websocket client (no page) that takes control, subscribes to states at 60 Hz
and moves the hand at 50 Hz, each on its own thread. After ``--seconds`` it prints, per session,
the RTF over the run (simulated over wall time), the tick lateness (tick start minus its due
time) and compute (tick start to end) p50/p99/max over every tick of the cell's run, the ticks
late by more than 2 ms, the states received per second, and the PSS summed over the console's
processes. Prints figures; asserts nothing. Target (speed issue): each RTF ≥ 0.99, lateness
p99 < 1 ms.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_loop import pss_mb  # noqa: E402
from server.client import ConsoleClient  # noqa: E402
from server.harness import serve_in_thread  # noqa: E402
from server.sessions import SessionManager  # noqa: E402

DOWN = [0.0, 0.0, 1.0, 0.0]


def drive(url: str, sid: str, seconds: float, k: int, out: dict[str, float], start: threading.Barrier) -> None:
    client = ConsoleClient(url)
    with client.connect(sid) as conn:
        conn.take_control()
        conn.subscribe(60.0)
        start.wait()
        t0 = time.perf_counter()
        first = last = None
        states = 0
        next_hand = t0
        while (now := time.perf_counter()) - t0 < seconds:
            if now >= next_hand:
                t = now - t0 + k
                conn.hand_pose([0.5 + 0.08 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.45], DOWN)
                next_hand += 0.02
            try:
                msg = conn.recv(timeout=0.02)
            except Exception:  # noqa: BLE001 - a timeout: nothing arrived in 20 ms
                continue
            if msg.get("type") == "state":
                states += 1
                first = msg if first is None else first
                last = msg
        wall = time.perf_counter() - t0
    out["states_per_s"] = states / wall
    out["rtf_client"] = (last["t"] - first["t"]) / wall if first and last else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--burn", action="store_true", help="a CPU-burning process beside the console")
    args = ap.parse_args()
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.burn else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            manager = SessionManager(data_dir=Path(tmp), max_sessions=max(args.sessions, 1))
            with serve_in_thread(manager) as url:
                client = ConsoleClient(url, timeout=120.0)
                sids = [client.create_session(clock="realtime") for _ in range(args.sessions)]
                results: list[dict[str, float]] = [{} for _ in sids]
                barrier = threading.Barrier(len(sids) + 1)
                threads = [
                    threading.Thread(target=drive, args=(url, sid, args.seconds, k, results[k], barrier))
                    for k, sid in enumerate(sids)
                ]
                for t in threads:
                    t.start()
                barrier.wait()
                time.sleep(args.seconds / 2)
                import psutil

                pss, nproc = pss_mb(psutil.Process())
                for t in threads:
                    t.join()
                note = " beside a CPU burner" if burner else ""
                print(f"{len(sids)} realtime sessions{note}, {args.seconds:.0f} s, websocket clients at 60 Hz:")
                for sid, res in zip(sids, results, strict=True):
                    run = client.get_session(sid)["health"]["run"]
                    print(
                        f"  session {sid}: RTF {res.get('rtf_client', 0.0):.4f} (whole run {run['rtf_run']:.4f}); "
                        f"lateness p50 {run['late_p50_ms']:.3f} p99 {run['late_p99_ms']:.3f} "
                        f"max {run['late_max_ms']:.2f} ms, {run['late_over_2ms']:.0f} ticks late > 2 ms; "
                        f"compute p50 {run['compute_p50_ms']:.3f} p99 {run['compute_p99_ms']:.3f} ms; "
                        f"{res.get('states_per_s', 0.0):.1f} states/s"
                    )
                print(f"  PSS of the console's processes: {pss:.0f} MB over {nproc} processes")
                for sid in sids:
                    client.delete_session(sid)
    finally:
        if burner is not None:
            burner.kill()


if __name__ == "__main__":
    main()
