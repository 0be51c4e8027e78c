"""The 30-minute soak: a page and two websocket clients on one realtime session.

    python bench/bench_soak.py                  # 30 minutes
    python bench/bench_soak.py --minutes 5

The real API server (uvicorn) and the viser page run in this process; a headless Chromium page
shows the session; client A holds control, moves the hand at 50 Hz, switches the mode every
minute (teleop → guided → fixed → integral → ...) and runs a trial every two minutes (start,
stop a minute later); client B only watches (subscribed at 60 Hz). Prints, per minute, the
cell's RTF, overruns, tick lateness and compute p99 (from the cell's own per-minute figures) and
the PSS summed over the console's processes; at the end the RTF over the whole run and the PSS
growth from the end of the first minute. Prints figures; asserts nothing. Targets (speed issue):
PSS growth < 20 MB over 30 minutes, RTF ≥ 0.999 over the run.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_loop import pss_mb  # noqa: E402
from server.client import ConsoleClient  # noqa: E402
from server.harness import free_port, serve_in_thread  # noqa: E402
from server.sessions import SessionManager  # noqa: E402

DOWN = [0.0, 0.0, 1.0, 0.0]
MODES = ("teleop", "guided", "fixed", "integral")


def watcher(url: str, sid: str, stop: threading.Event, counts: dict[str, int]) -> None:
    with ConsoleClient(url).connect(sid) as conn:
        conn.subscribe(60.0)
        while not stop.is_set():
            try:
                if conn.recv(timeout=0.5).get("type") == "state":
                    counts["states"] = counts.get("states", 0) + 1
            except Exception:  # noqa: BLE001 - a quiet half-second
                continue


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--no-page", action="store_true")
    args = ap.parse_args()
    proc = psutil.Process()
    with tempfile.TemporaryDirectory() as tmp:
        manager = SessionManager(data_dir=Path(tmp))
        with serve_in_thread(manager) as url:
            client = ConsoleClient(url, timeout=120.0)
            sid = client.create_session(clock="realtime")
            session = manager.get(sid)
            ui = pw = browser = None
            if not args.no_page:
                from playwright.sync_api import sync_playwright

                from webui.console import ConsoleUI
                from webui.headless import CHROMIUM, CHROMIUM_ARGS

                ui = ConsoleUI(session, port=free_port())
                ui.start()
                pw = sync_playwright().start()
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(ui.url)
                page.wait_for_selector("canvas", timeout=60_000)
            stop = threading.Event()
            counts: dict[str, int] = {}
            watch = threading.Thread(target=watcher, args=(url, sid, stop, counts), daemon=True)
            watch.start()
            pss_first = None
            with client.connect(sid) as conn:
                conn.take_control()
                t0 = time.perf_counter()
                snap0_t = session.snapshot().t
                minute = 0
                trial_on = False
                while (elapsed := time.perf_counter() - t0) < args.minutes * 60.0:
                    t = elapsed
                    conn.hand_pose([0.5 + 0.08 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.45], DOWN)
                    time.sleep(0.02)
                    if int(elapsed // 60) > minute:
                        minute = int(elapsed // 60)
                        conn.mode(MODES[minute % len(MODES)])
                        if minute % 2 == 0:
                            conn.trial_start("all")
                            trial_on = True
                        elif trial_on:
                            conn.trial_stop()
                            trial_on = False
                        pss, nproc = pss_mb(proc)
                        if pss_first is None:
                            pss_first = pss
                        run = client.get_session(sid)["health"]["run"]
                        last = run["minutes"][-1] if run["minutes"] else {}
                        print(
                            f"minute {minute:3d} [{MODES[(minute - 1) % len(MODES)]}]: "
                            f"RTF {last.get('rtf', 0.0):.4f}, overruns {last.get('overruns', 0.0):.0f}, "
                            f"lateness p99 {last.get('late_p99_ms', 0.0):.3f} ms, "
                            f"compute p99 {last.get('compute_p99_ms', 0.0):.3f} ms; "
                            f"PSS {pss:.0f} MB ({nproc} processes); watcher states {counts.get('states', 0)}",
                            flush=True,
                        )
                wall = time.perf_counter() - t0
                rtf = (session.snapshot().t - snap0_t) / wall
            stop.set()
            run = client.get_session(sid)["health"]["run"]
            pss_end, _ = pss_mb(proc)
            print(
                f"soak {args.minutes:.0f} min: RTF {rtf:.5f} over the run (cell's whole run {run['rtf_run']:.5f}); "
                f"overruns {run['overruns']:.0f}; lateness p99 {run['late_p99_ms']:.3f} ms, "
                f"{run['late_over_2ms']:.0f} ticks late > 2 ms; PSS {pss_end:.0f} MB, growth since minute 1 "
                f"{pss_end - (pss_first or pss_end):+.1f} MB; trials {len(session.trial_summaries)}"
            )
            if browser is not None:
                browser.close()
            if pw is not None:
                pw.stop()
            if ui is not None:
                ui.stop()


if __name__ == "__main__":
    main()
