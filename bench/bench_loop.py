"""Loop benchmarks (issues 2-4 targets). Prints its figures; asserts nothing.

    python bench/bench_loop.py               # everything, realtime soak of 60 s, memory after it
    python bench/bench_loop.py --soak-s 600  # the 10-minute memory-growth run
    python bench/bench_loop.py --only fast,rtt
    python bench/bench_loop.py --only fast --modes teleop,guided,fixed   # mode cost ratios

Figures:
- ``fast``: ticks per second of a fast-clock session (its cell process), median of 5 runs
  of 2 s, with the controller commanding a moving hand (coupled, cues computed), and its ratio to
  bare ``mujoco.mj_step`` of the same cell measured in the same run;
- ``realtime``: per mode (``--realtime-modes``), a fresh realtime session with a headless
  Chromium page connected and streaming and the hand moving at 50 Hz for ``--soak-s`` s: RTF over
  the soak, and over every tick of the session's run the compute time (tick start to end) and the
  lateness (tick start minus its due time) p50/p99/max, the ticks late by more than 2 ms; PSS
  summed over the console's processes (this one, the cell, its worker, viser);
- ``rtt``: websocket lockstep ``step {n: 1}`` round trip, p50/p99 over 2,000 steps.
``--burn`` runs a CPU-burning process beside the console; ``--trial`` runs each realtime soak
inside a recorded trial (every tick written to the store, the durable-records issue). Targets
(the real-time-core issue): realtime RTF 1.00 ± 0.01, lateness and compute p99 < 0.5 ms, no tick late > 2 ms; with
``--burn`` RTF ≥ 0.99, p99s < 1 ms; PSS < 1 GB with one session and a page.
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
from server.sessions import SessionManager  # noqa: E402

DOWN = [0.0, 0.0, 1.0, 0.0]


def hand_at(t: float) -> list[float]:
    return [0.5 + 0.08 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.45 + 0.05 * math.sin(1.3 * t)]


NEAR = False  # --near: the hand at a grasp candidate, the guidance evaluated every tick
TRIAL = False  # --trial: the realtime runs inside a recorded trial


def hand_near(s: object, r: int) -> list[float]:
    """A point 3 cm above a grasp candidate (inside d_max: every tick evaluates eq. 11-18)."""
    per = s.perception_state  # type: ignore[attr-defined]
    if not len(per.grasp_p):
        return hand_at(r)
    i = r % len(per.grasp_p)
    return (per.grasp_p[i] - 0.03 * per.grasp_R[i][:, 2]).tolist()


def _fast_run(manager: SessionManager, mode: str, seconds: float, r: int) -> tuple[float, float]:
    """One fast-clock run: (ticks per second, median tick compute time in s); a client keeps it running."""
    s = manager.create(clock="fast", mode=mode)
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    hand = hand_near(s, r) if NEAR else hand_at(r)
    if mode == "coaching":  # 5 mm from home, the looped taught path's start: a cycle runs (slowly)
        hand = [v + d for v, d in zip(s.snapshot().hand.position, (0.005, 0.0, 0.0), strict=True)]
    s.handle(cid, P.HandPose(type="hand_pose", position=hand, wxyz=DOWN))
    time.sleep(0.5)  # warm up
    t0, n0 = time.perf_counter(), s.snapshot().tick
    time.sleep(seconds)
    t1, n1 = time.perf_counter(), s.snapshot().tick
    p50 = s.snapshot().health.tick_p50_s
    manager.delete(s.id)
    return (n1 - n0) / (t1 - t0), p50


def record_demonstrations(manager: SessionManager, n: int = 4) -> None:
    """``n`` demonstrations for mode ``learned`` (lockstep, assistance off, tagged ``demonstration``):
    the hand in a straight line from home to 12 cm above the cube, 1.5 s, then the gripper closed."""
    s = manager.create(clock="lockstep")
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    off = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
    s.handle(cid, P.Tune(type="tune", params=off))
    for k in range(n):
        s.handle(cid, P.Reset(type="reset", seed=0))
        snap = s.step(cid, 20)
        start = list(snap.hand.position)
        goal = [*snap.objects["wooden_cube"].position[:2], snap.objects["wooden_cube"].position[2] + 0.12]
        goal[1] += 0.01 * (k - n / 2)
        s.handle(cid, P.TrialStart(type="trial_start", task="cube", tags=("demonstration",)))
        s.step(cid, 50)
        for i in range(1, 151):
            p = [a + (b - a) * i / 150 for a, b in zip(start, goal, strict=True)]
            s.handle(cid, P.HandPose(type="hand_pose", position=p, wxyz=DOWN))
            s.step(cid, 10)
        s.handle(cid, P.Gripper(type="gripper", command="close"))
        s.step(cid, 100)
        s.handle(cid, P.TrialStop(type="trial_stop"))
        s.step(cid, 20)
    manager.delete(s.id)


def record_taught_path(manager: SessionManager) -> None:
    """A taught path for mode ``coaching`` (lockstep, assistance off, tagged ``taught_path``): a
    loop from home out 15 cm and back in 2 s, so that with the hand held at home a cycle is
    always running (it ends where the next one starts)."""
    s = manager.create(clock="lockstep")
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    off = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
    s.handle(cid, P.Tune(type="tune", params=off))
    start = s.step(cid, 20).hand.position
    s.handle(cid, P.TrialStart(type="trial_start", task="cube", tags=("taught_path",)))
    for i in range(1, 201):
        u = math.pi * i / 200
        p = [start[0] + 0.15 * math.sin(u), start[1] + 0.08 * math.sin(2 * u), start[2] - 0.05 * math.sin(u)]
        s.handle(cid, P.HandPose(type="hand_pose", position=p, wxyz=DOWN))
        s.step(cid, 10)
    s.step(cid, 300)
    s.handle(cid, P.TrialStop(type="trial_stop"))
    s.step(cid, 20)
    manager.delete(s.id)


def bench_fast(manager: SessionManager, modes: list[str], runs: int = 5, seconds: float = 2.0) -> dict[str, float]:
    """Ticks/s per mode, the modes interleaved run by run so that load changes hit them alike."""
    if "learned" in modes:
        record_demonstrations(manager)
    if "coaching" in modes:
        record_taught_path(manager)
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


def pss_mb(root: psutil.Process) -> tuple[float, int]:
    """PSS (MB) summed over the console's processes and their count: ``root`` and its Python
    descendants (cells, workers, the fork server); the benchmark's browser is not the console's."""
    procs = [root]
    for c in root.children(recursive=True):
        try:
            if "python" in c.name() or "python" in (c.cmdline() or [""])[0]:
                procs.append(c)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    total = 0
    for p in procs:
        try:
            total += p.memory_full_info().pss
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return total / 2**20, len(procs)


def bench_realtime(manager: SessionManager, soak_s: float, with_page: bool, modes: list[str]) -> None:
    """Per mode: a fresh realtime session, a page streaming it, the hand moving at 50 Hz, ``soak_s`` s.

    Every tick of the session's run is counted (the cell's whole-run histograms): compute (tick start
    to end) and lateness (tick start minus its due time).
    """
    proc = psutil.Process()
    pw = browser = None
    if with_page:
        from playwright.sync_api import sync_playwright

        from webui.headless import CHROMIUM, CHROMIUM_ARGS

        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
    for mode in modes:
        s = manager.create(clock="realtime", mode=mode)
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        ui = page = None
        if browser is not None:
            from webui.console import ConsoleUI

            ui = ConsoleUI(s, port=free_port())
            ui.start()
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(ui.url)
            page.wait_for_selector("canvas", timeout=30_000)
        if mode in ("guided", "fixed"):
            deadline = time.monotonic() + 120
            while s.perception_state.status not in ("ready", "failed") and time.monotonic() < deadline:
                time.sleep(0.2)
        time.sleep(2.0)
        if TRIAL:  # the whole measured run inside a recorded trial (records.recorder)
            s.handle(cid, P.TrialStart(type="trial_start", task="all"))
        snap0, wall0 = s.snapshot(), time.perf_counter()
        end = wall0 + soak_s
        pss, nproc = pss_mb(proc)
        while time.perf_counter() < end:
            pos = hand_near(s, 0) if (NEAR and mode == "guided") else hand_at(time.perf_counter() - wall0)
            s.handle(cid, P.HandPose(type="hand_pose", position=pos, wxyz=DOWN))
            time.sleep(0.02)  # the operator's hand at 50 Hz (also feeds the watchdog)
        snap1, wall1 = s.snapshot(), time.perf_counter()
        run = s.summary()["health"]["run"]
        if TRIAL:
            s.handle(cid, P.TrialStop(type="trial_stop"))
        rtf = (snap1.t - snap0.t) / (wall1 - wall0)
        page_note = ("page streaming" if with_page else "no page") + (", trial recording" if TRIAL else "")
        print(
            f"realtime [{mode}] ({page_note}, {soak_s:.0f} s, {run['ticks']:,.0f} ticks): RTF {rtf:.4f}; "
            f"lateness p50 {run['late_p50_ms']:.3f} p99 {run['late_p99_ms']:.3f} max {run['late_max_ms']:.2f} ms, "
            f"{run['late_over_2ms']:.0f} ticks late > 2 ms; compute p50 {run['compute_p50_ms']:.3f} "
            f"p99 {run['compute_p99_ms']:.3f} max {run['compute_max_ms']:.2f} ms; overruns {run['overruns']:.0f}; "
            f"PSS {pss:.0f} MB over {nproc} processes"
        )
        if page is not None:
            page.close()
        if ui is not None:
            ui.stop()
        manager.delete(s.id)
    if browser is not None:
        browser.close()
    if pw is not None:
        pw.stop()


def bench_bare_step(seconds: float = 2.0) -> float:
    """Bare ``mujoco.mj_step`` of the same cell, steps/s (the reference of the fast clock)."""
    import mujoco

    import scenes

    sc = scenes.load("romans_cell")
    data = mujoco.MjData(sc.mj_model)
    mujoco.mj_resetDataKeyframe(sc.mj_model, data, sc.home_key_id)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            mujoco.mj_step(sc.mj_model, data)
        n += 100
    rate = n / (time.perf_counter() - t0)
    print(f"bare mj_step of the cell: {rate:,.0f} steps/s")
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--soak-s", type=float, default=60.0)
    ap.add_argument("--only", default="fast,rtt,realtime")
    ap.add_argument("--no-page", action="store_true", help="realtime run without the browser page")
    ap.add_argument("--modes", default="teleop", help="modes of the fast run, e.g. teleop,guided,fixed")
    ap.add_argument("--near", action="store_true", help="fast runs with the hand 3 cm from a grasp candidate")
    ap.add_argument(
        "--realtime-modes", default="teleop,guided,fixed,integral", help="modes of the realtime runs, one after another"
    )
    ap.add_argument("--trial", action="store_true", help="realtime runs inside a recorded trial")
    ap.add_argument("--burn", action="store_true", help="a CPU-burning process beside the console during the runs")
    args = ap.parse_args()
    global NEAR, TRIAL
    NEAR = args.near
    TRIAL = args.trial
    which = set(args.only.split(","))
    burner = None
    if args.burn:
        import subprocess

        burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        print(f"a CPU burner runs beside the console (pid {burner.pid})")
    try:
        _run(args, which)
    finally:
        if burner is not None:
            burner.kill()


def _run(args: argparse.Namespace, which: set[str]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        manager = SessionManager(data_dir=Path(tmp))
        with serve_in_thread(manager) as url:
            print(f"RSS with the API server up: {psutil.Process().memory_info().rss / 2**20:.0f} MB")
            if "fast" in which:
                bare = bench_bare_step()
                rates = bench_fast(manager, args.modes.split(","))
                base = rates.get("teleop")
                if base:
                    print(f"fast [teleop] / bare mj_step: {base / bare:.3f}")
                    for m, r in rates.items():
                        if m != "teleop":
                            print(
                                f"fast [{m}] / [teleop]: {r / base:.2f} "
                                "(targets: guided ≥ 0.80, integral ≥ 0.5, learned and coaching ≥ 1/1.2 = 0.83)"
                            )
            if "rtt" in which:
                bench_rtt(url)
            if "realtime" in which:
                bench_realtime(manager, args.soak_s, not args.no_page, args.realtime_modes.split(","))


if __name__ == "__main__":
    main()
