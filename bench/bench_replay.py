"""Replay page benchmark: how fast a recorded trial opens and how it plays. Prints; asserts nothing.

    python bench/bench_replay.py                 # a 60 s record, 1 tab, 15 s of play at 1x
    python bench/bench_replay.py --seconds 120 --play-s 30

A synthetic trial of ``--seconds`` (``bench/bench_records.py``'s record, the console's columns)
in a temporary store, the replay page (``webui.replay_page.ReplayUI``, fast rendering) and one
tab of Debian's headless Chromium (software WebGL). Figures:
- ``open``: a tab opens with the newest trial (the first time: the record read, the first
  snapshot and the cell's meshes sent: ``ReplayTab.open_ms``); then, with the trial played to its
  end, from a click on Open (the record read again, the scene moved back) to the page showing
  ``t = 0.00``: what the user waits for when choosing a trial; target < 1 s;
- ``play at 1×``: the play head's speed against the wall clock (1.00 is real time), the
  snapshots drawn per second against the page's frame rate (``rate_hz``, 30), the browser's
  frames per second (``requestAnimationFrame`` over 3 s).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_records  # noqa: E402

import scenes  # noqa: E402
from records.store import Store  # noqa: E402
from server.harness import free_port  # noqa: E402
from server.training import Desk  # noqa: E402
from webui.headless import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from webui.replay_page import ReplayUI  # noqa: E402

RAF_FPS_JS = """() => new Promise(done => { let n = 0; const t0 = performance.now();
  function f(t) { n++; if (t - t0 < 3000) requestAnimationFrame(f); else done(n / ((t - t0) / 1000)); }
  requestAnimationFrame(f); })"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="the recorded trial's length")
    ap.add_argument("--play-s", type=float, default=15.0, help="how long to play at 1x")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        store = Store(Path(tmp))
        tid = bench_records.record_trial(store, args.seconds)
        ui = ReplayUI(Desk(store), scenes.load("romans_cell"), port=free_port(), rendering="fast")
        ui.start()
        try:
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1440, "height": 860})
                page.set_default_timeout(180_000)
                t0 = time.monotonic()
                page.goto(ui.url)
                page.wait_for_selector(".replay-status")
                print(f"page ready in {time.monotonic() - t0:.1f} s")
                while not ui._tabs:
                    time.sleep(0.05)
                (tab,) = ui._tabs.values()
                assert list(tab.trials.values()) == [tid]
                status = page.locator(".replay-status").first
                while "t = 0.00" not in status.inner_text():
                    time.sleep(0.02)
                print(f"the tab's first open of the newest trial (server): {tab.open_ms:.0f} ms")
                tab.t = tab.replay.duration_s if tab.replay is not None else 0.0
                while "t = 0.00" in status.inner_text():
                    time.sleep(0.02)
                t0 = time.monotonic()
                page.get_by_role("button", name="Open").click()
                while "t = 0.00" not in status.inner_text():
                    time.sleep(0.02)
                shown = time.monotonic() - t0
                print(f"open a {args.seconds:.0f} s trial: shown after {1e3 * shown:.0f} ms "
                      f"(server part {tab.open_ms:.0f} ms); target < 1000 ms")  # fmt: skip
                page.get_by_role("button", name="Play").click()
                time.sleep(2.0)  # let the play settle
                f0, p0, w0 = tab.frames, tab.t, time.monotonic()
                fps = float(page.evaluate(RAF_FPS_JS))
                time.sleep(max(0.0, args.play_s - 3.0))
                f1, p1, w1 = tab.frames, tab.t, time.monotonic()
                wall = w1 - w0
                rate = (f1 - f0) / wall
                print(f"play at 1x for {wall:.1f} s: play head {(p1 - p0) / wall:.2f}x real time, "
                      f"{rate:.1f} snapshots drawn/s ({rate / 30.0:.0%} of the page's 30 Hz), "
                      f"browser {fps:.1f} frames/s")  # fmt: skip
                print(f"replay frame errors: {ui.frame_errors}")
                browser.close()
        finally:
            ui.stop()
            store.close()


if __name__ == "__main__":
    main()
