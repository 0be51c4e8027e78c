"""Loop benchmarks (issues 2-4 targets). Prints its figures; asserts nothing.

    python bench/bench_loop.py               # everything, realtime soak of 60 s, memory after it
    python bench/bench_loop.py --soak-s 600  # the 10-minute memory-growth run
    python bench/bench_loop.py --only fast,rtt
    python bench/bench_loop.py --only fast --modes teleop,guided,fixed   # mode cost ratios

Figures:
- ``fast``: ticks per second of a fast-clock session (the loop thread alone), median of 5 runs
  of 3 s, with the controller commanding a moving hand (coupled, cues computed);
- ``realtime``: real-time factor over the soak and tick compute-time p50/p99 (sampled every 2 s
  from the loop's own meter) with the API server running and a headless Chromium page connected
  to the viser console and streaming;
- ``rtt``: websocket lockstep ``step {n: 1}`` round trip, p50/p99 over 2,000 steps;
- ``memory``: resident set size of this process (server + page server in one process) at start
  and after the soak.
Targets: fast ≥ 5,000 ticks/s; realtime RTF 1.00 ± 0.01 and p99 < 1 ms; rtt p50 < 2 ms;
RSS < 1.5 GB, growth < 20 MB over 10 minutes.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server import protocol as P  # noqa: E402
from server.client import ConsoleClient  # noqa: E402
from server.harness import free_port, serve_in_thread  # noqa: E402
from server.loop import configure_interpreter  # noqa: E402
from server.sessions import SessionManager  # noqa: E402

DOWN = [0.0, 0.0, 1.0, 0.0]


def hand_at(t: float) -> list[float]:
    return [0.5 + 0.08 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.45 + 0.05 * math.sin(1.3 * t)]


NEAR = False  # --near: the hand at a grasp candidate, the guidance evaluated every tick


def hand_near(s: object, r: int) -> list[float]:
    """A point 3 cm above a grasp candidate (inside d_max: every tick evaluates eq. 11-18)."""
    per = s.perception_state  # type: ignore[attr-defined]
    if not len(per.grasp_p):
        return hand_at(r)
    i = r % len(per.grasp_p)
    return (per.grasp_p[i] - 0.03 * per.grasp_R[i][:, 2]).tolist()


def _fast_run(manager: SessionManager, mode: str, seconds: float, r: int) -> tuple[float, float]:
    """One fast-clock run: (ticks per second, median tick compute time in s)."""
    s = manager.create(clock="fast", mode=mode)
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    s.handle(cid, P.HandPose(type="hand_pose", position=hand_near(s, r) if NEAR else hand_at(r), wxyz=DOWN))
    time.sleep(0.5)  # warm up
    t0, n0 = time.perf_counter(), s.snapshot().tick
    time.sleep(seconds)
    t1, n1 = time.perf_counter(), s.snapshot().tick
    p50 = s.snapshot().health.tick_p50_s
    manager.delete(s.id)
    return (n1 - n0) / (t1 - t0), p50


def bench_fast(manager: SessionManager, modes: list[str], runs: int = 5, seconds: float = 2.0) -> dict[str, float]:
    """Ticks/s per mode, the modes interleaved run by run so that load changes hit them alike."""
    rates: dict[str, list[float]] = {m: [] for m in modes}
    p50s: dict[str, list[float]] = {m: [] for m in modes}
    for m in modes:  # the first scan of a guided/fixed session is not part of the figure
        manager.delete(manager.create(clock="lockstep", mode=m).id)
    for r in range(runs):
        for m in modes:
            rate, p50 = _fast_run(manager, m, seconds, r)
            rates[m].append(rate)
            p50s[m].append(p50)
    out = {}
    for m in modes:
        med = statistics.median(rates[m])
        out[m] = med
        print(
            f"fast [{m}]: ticks/s median {med:,.0f} (runs: {', '.join(f'{x:,.0f}' for x in rates[m])}); "
            f"tick compute p50 median {statistics.median(p50s[m]) * 1e6:.0f} µs"
        )
    return out


def bench_rtt(url: str) -> None:
    client = ConsoleClient(url)
    sid = client.create_session(clock="lockstep")
    with client.connect(sid) as conn:
        conn.take_control()
        for _ in range(200):
            conn.step(1)
        rtt = []
        for k in range(2000):
            if k % 10 == 0:
                conn.hand_pose(hand_at(k * 0.01), DOWN)
            t = time.perf_counter()
            conn.step(1)
            rtt.append(time.perf_counter() - t)
    client.delete_session(sid)
    p50, p99 = np.percentile(rtt, [50, 99]) * 1e3
    print(f"rtt: lockstep step{{n:1}} round trip p50 {p50:.3f} ms p99 {p99:.3f} ms (2,000 steps)")


def bench_realtime(manager: SessionManager, soak_s: float, with_page: bool) -> None:
    proc = psutil.Process()
    s = manager.create(clock="realtime")
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    ui = browser = pw = None
    if with_page:
        from playwright.sync_api import sync_playwright

        from webui.console import ConsoleUI
        from webui.headless import CHROMIUM, CHROMIUM_ARGS

        ui = ConsoleUI(s, port=free_port())
        ui.start()
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(ui.url)
        page.wait_for_selector("canvas", timeout=30_000)
        time.sleep(3.0)
    time.sleep(1.5)
    rss0 = proc.memory_info().rss
    snap0, wall0 = s.snapshot(), time.perf_counter()
    p50s, p99s, rtfs = [], [], []
    next_sample = wall0 + 2.0
    end = wall0 + soak_s
    k = 0
    while time.perf_counter() < end:
        s.handle(cid, P.HandPose(type="hand_pose", position=hand_at(time.perf_counter() - wall0), wxyz=DOWN))
        k += 1
        time.sleep(0.02)  # the operator's hand at 50 Hz (also feeds the watchdog)
        if time.perf_counter() >= next_sample:
            h = s.snapshot().health
            p50s.append(h.tick_p50_s)
            p99s.append(h.tick_p99_s)
            rtfs.append(h.rtf)
            next_sample += 2.0
    snap1, wall1 = s.snapshot(), time.perf_counter()
    rss1 = proc.memory_info().rss
    rtf = (snap1.t - snap0.t) / (wall1 - wall0)
    page_note = "with a headless Chromium page connected" if with_page else "no page"
    print(
        f"realtime ({page_note}, {soak_s:.0f} s): RTF {rtf:.4f} (1 s windows min {min(rtfs):.3f} max {max(rtfs):.3f}); "
        f"tick compute p50 {statistics.median(p50s) * 1e6:.0f} µs, p99 median {statistics.median(p99s) * 1e6:.0f} µs "
        f"max {max(p99s) * 1e6:.0f} µs; overruns {snap1.extras.get('overruns', 0)}"
    )
    print(
        f"memory: RSS at start {rss0 / 2**20:.0f} MB, after {soak_s:.0f} s {rss1 / 2**20:.0f} MB "
        f"(growth {(rss1 - rss0) / 2**20:+.1f} MB)"
    )
    if browser is not None:
        browser.close()
    if pw is not None:
        pw.stop()
    if ui is not None:
        ui.stop()
    manager.delete(s.id)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--soak-s", type=float, default=60.0)
    ap.add_argument("--only", default="fast,rtt,realtime")
    ap.add_argument("--no-page", action="store_true", help="realtime run without the browser page")
    ap.add_argument("--modes", default="teleop", help="modes of the fast run, e.g. teleop,guided,fixed")
    ap.add_argument("--near", action="store_true", help="fast runs with the hand 3 cm from a grasp candidate")
    args = ap.parse_args()
    global NEAR
    NEAR = args.near
    which = set(args.only.split(","))
    configure_interpreter()
    with tempfile.TemporaryDirectory() as tmp:
        manager = SessionManager(data_dir=Path(tmp))
        with serve_in_thread(manager) as url:
            print(f"RSS with the API server up: {psutil.Process().memory_info().rss / 2**20:.0f} MB")
            if "fast" in which:
                rates = bench_fast(manager, args.modes.split(","))
                base = rates.get("teleop")
                if base:
                    for m, r in rates.items():
                        if m != "teleop":
                            print(f"fast [{m}] / [teleop]: {r / base:.2f} (targets: guided ≥ 0.80, integral ≥ 0.25)")
            if "rtt" in which:
                bench_rtt(url)
            if "realtime" in which:
                bench_realtime(manager, args.soak_s, not args.no_page)


if __name__ == "__main__":
    main()
