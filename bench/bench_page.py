"""Page benchmark: the viser console's frame cost and how fast the page gets its updates.
Prints its figures; asserts nothing.

    python bench/bench_page.py                # one tab, 20 s
    python bench/bench_page.py --seconds 60 --tabs 2
    python bench/bench_page.py --rendering full,fast  # both lightings, one after the other

A realtime session whose hand a session client moves along a path at 50 Hz (cues, arrows and the
gizmo change all the time), a ConsoleUI on it and headless Chromium tabs (Debian's, software
WebGL) on the page; after a 5 s warm-up, for ``--seconds``:
- ``frame cost``: compute time of the page's update frames (``ConsoleUI.frame_stats``; the
  last 600 frames at most), median, p95, p99, max, and the update thread's frame rate;
- ``page updates``: websocket frames received per second by the first tab, and the heartbeat
  badges it applied per second (``data-seq`` of the badge, re-sent by every slow refresh, 10 Hz);
  how often the badge showed "updates stalled" when sampled twice a second;
- ``page health``: ``ConsoleUI.page_stats`` (failed frames, lost wake-ups repaired, stalls);
- ``browser``: how long the first tab took from loading to its status panel, and the frames per
  second it draws (``requestAnimationFrame`` callbacks counted over 3 s, at the start of the
  measurement and at its end), for each ``--rendering`` (``webui.rendering.RENDERINGS``: headless
  Chromium renders WebGL in software, where "full"'s shadow passes cost most).
Targets: frame cost mean < 30 ms (a 30 Hz frame is 33 ms; this figure was a test assertion,
which a loaded machine failed), median well below it; badges 10/s; the badge never stalled.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server import protocol as P  # noqa: E402
from server.harness import free_port  # noqa: E402
from server.sessions import SessionManager  # noqa: E402
from webui.console import ConsoleUI  # noqa: E402
from webui.headless import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from webui.rendering import RENDERINGS  # noqa: E402

DOWN = [0.0, 0.0, 1.0, 0.0]
VIEWPORT = {"width": 1440, "height": 860}
WARMUP_S = 5.0


def hand_at(t: float) -> list[float]:
    return [0.5 + 0.08 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.45 + 0.05 * math.sin(1.3 * t)]


def badge_seq(page: Any) -> int | None:
    """The sequence number of the heartbeat badge the page shows now (None before it has one)."""
    seq = page.evaluate("(() => { const b = document.querySelector('.hb-tab'); return b ? b.dataset.seq : null })()")
    return int(seq) if seq is not None else None


def badge_stalled(page: Any) -> bool:
    return bool(
        page.evaluate(
            "(() => { const s = document.querySelector('.hb-tab .hb-stalled');"
            " return !!s && getComputedStyle(s).visibility === 'visible' })()"
        )
    )


FPS_JS = (
    "new Promise(r => { let n = 0; const t0 = performance.now();"
    " function f() { n++; if (performance.now() - t0 < 3000) requestAnimationFrame(f);"
    " else r(n * 1000 / (performance.now() - t0)); } requestAnimationFrame(f); })"
)


def count(counter: list[int]) -> None:
    counter[0] += 1


def bench_page(seconds: float, tabs: int, rendering: str) -> None:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        manager = SessionManager(data_dir=Path(tmp))
        manager.start()
        s = manager.create(scene="romans_cell", clock="realtime")
        cid = s.connect()
        s.handle(cid, P.TakeControl(type="take_control"))
        ui = ConsoleUI(s, port=free_port(), rendering=rendering)
        ui.start()
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        frames_received = [0]
        try:
            pages = []
            load0 = time.perf_counter()
            for k in range(tabs):
                page = browser.new_page(viewport=VIEWPORT)
                if k == 0:
                    page.on("websocket", lambda ws: ws.on("framereceived", lambda _: count(frames_received)))
                page.goto(ui.url)
                page.wait_for_selector("canvas", timeout=60_000)
                pages.append(page)
            page = pages[0]
            wall0 = time.perf_counter()
            while badge_seq(page) is None and time.perf_counter() - wall0 < 120.0:
                time.sleep(0.2)
            page.wait_for_selector(".sim-time", timeout=120_000)
            load_s = time.perf_counter() - load0
            end_warmup = time.perf_counter() + WARMUP_S
            while time.perf_counter() < end_warmup:
                s.handle(cid, P.HandPose(type="hand_pose", position=hand_at(time.perf_counter()), wxyz=DOWN))
                time.sleep(0.02)

            fps_start = float(page.evaluate(FPS_JS))
            seq0, ws0, t0 = badge_seq(page) or 0, frames_received[0], time.perf_counter()
            stalled_samples, samples = 0, 0
            next_sample = t0 + 0.5
            while time.perf_counter() - t0 < seconds:
                s.handle(cid, P.HandPose(type="hand_pose", position=hand_at(time.perf_counter()), wxyz=DOWN))
                time.sleep(0.02)  # the operator's hand at 50 Hz (also feeds the watchdog)
                if time.perf_counter() >= next_sample:
                    samples += 1
                    stalled_samples += badge_stalled(page)
                    next_sample += 0.5
            seq1, ws1, t1 = badge_seq(page) or 0, frames_received[0], time.perf_counter()
            fps_end = float(page.evaluate(FPS_JS))
            stats = ui.frame_stats()
            health = ui.page_stats()
            tick_p99_ms = s.snapshot().health.tick_p99_s * 1e3
        finally:
            browser.close()
            pw.stop()
            ui.stop()
            manager.stop()

    dt = t1 - t0
    print(
        f"browser [{rendering}]: status panel {load_s:.1f} s after loading; "
        f"{fps_start:.1f} frames/s drawn at the start, {fps_end:.1f} at the end"
    )
    print(
        f"frame cost ({tabs} tab{'s' if tabs > 1 else ''}, last {stats['frames']:.0f} frames): "
        f"median {stats['p50_ms']:.2f} ms, p95 {stats['p95_ms']:.2f} ms, p99 {stats['p99_ms']:.2f} ms, "
        f"max {stats['max_ms']:.2f} ms, mean {stats['mean_ms']:.2f} ms; update thread {stats['rate_hz']:.1f} frames/s"
    )
    print(
        f"page updates (first tab, {dt:.0f} s): {(ws1 - ws0) / dt:.1f} websocket frames/s received, "
        f"{(seq1 - seq0) / dt:.1f} heartbeat badges/s applied; badge stalled in {stalled_samples} of {samples} samples"
    )
    print(
        "page health: " + ", ".join(f"{k} {v}" for k, v in health.items()) + f"; session tick p99 {tick_p99_ms:.2f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--tabs", type=int, default=1)
    ap.add_argument("--rendering", default="fast", help=f"comma-separated, of {', '.join(RENDERINGS)}")
    args = ap.parse_args()
    for rendering in args.rendering.split(","):
        bench_page(args.seconds, max(1, args.tabs), rendering)


if __name__ == "__main__":
    main()
