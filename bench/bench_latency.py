"""Gizmo → cue latency: how long an operator's move takes to come back as a visible change.
Prints medians and percentiles; asserts nothing.

    python bench/bench_latency.py                  # both paths, 200 moves each
    python bench/bench_latency.py --only api --moves 500

Two paths, each on a ``realtime`` session of ``romans_cell`` in mode teleop with the hand at rest
between moves (so that the first update after a move is caused by it):

- ``page``: headless Chromium (Debian's, software WebGL, ``--rendering fast``) on the viser page,
  in control. A move is one step of a mouse drag of the hand gizmo's y arrow (the browser sends a
  ``TransformControlsUpdateMessage``); its latency is the time from the mouse step to the first
  websocket frame the page receives that moves the master handle node ``/master``
  (``SetPositionMessage``). Only the first step of each drag is counted (after a 1 s rest).
  Times are taken in this process when Playwright reports the input done and the frame
  received, so both ends include Playwright's relay (a few ms at most; the same on both ends).
  The page's drawing rate (``requestAnimationFrame`` callbacks per second) is printed too.
- ``api``: a websocket client subscribed at 120 Hz (the most a subscription allows) sends
  ``hand_pose`` and waits for the first ``state`` whose ``hand`` is that pose; the latency
  includes up to one subscription period (8.3 ms) of waiting for the next state.

The path of both: client → session (validation) → the cell process's command socket → the next
1 ms tick applies it → a snapshot is published (every 4 ticks) → the session → the client (the
page: the viser update thread's next 30 Hz frame, then viser's send window).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.client import ConsoleClient  # noqa: E402
from server.harness import free_port, serve_in_thread  # noqa: E402
from server.sessions import SessionManager  # noqa: E402

DOWN = [0.0, 0.0, 1.0, 0.0]
VIEWPORT = {"width": 1440, "height": 860}
REST_S = 1.0
FPS_JS = (
    "new Promise(r => { let n = 0; const t0 = performance.now();"
    " function f() { n++; if (performance.now() - t0 < 3000) requestAnimationFrame(f);"
    " else r(n * 1000 / (performance.now() - t0)); } requestAnimationFrame(f); })"
)


def summary(name: str, lat_s: list[float]) -> str:
    if not lat_s:
        return f"{name}: no moves measured"
    ms = np.array(lat_s) * 1e3
    return (
        f"{name} ({len(ms)} moves): p50 {np.percentile(ms, 50):.1f} ms, p95 {np.percentile(ms, 95):.1f} ms, "
        f"p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms, mean {statistics.fmean(ms):.1f} ms"
    )


# ------------------------------------------------------------------------------- api


def bench_api(moves: int) -> str:
    with tempfile.TemporaryDirectory() as tmp, serve_in_thread(SessionManager(data_dir=Path(tmp))) as url:
        client = ConsoleClient(url)
        sid = client.create_session(clock="realtime")
        lat: list[float] = []
        try:
            with client.connect(sid) as conn:
                conn.take_control()
                conn.subscribe(120.0)
                base = np.array([0.45, 0.0, 0.45])
                conn.hand_pose(base.tolist(), DOWN)
                time.sleep(REST_S)
                for k in range(moves):
                    p = (base + np.array([0.0, 0.01 * ((k % 5) - 2), 0.0])).tolist()
                    t0 = time.perf_counter()
                    conn.hand_pose(p, DOWN)
                    while True:
                        msg = conn.recv(timeout=5.0)
                        if msg.get("type") == "state" and np.allclose(msg["hand"]["position"], p, atol=1e-12):
                            lat.append(time.perf_counter() - t0)
                            break
                    time.sleep(0.03)  # the next move; hand poses also feed the 200 ms watchdog
        finally:
            client.delete_session(sid)
    return summary("api hand_pose → first state with that hand", lat)


# ------------------------------------------------------------------------------- page


def _decode(raw: bytes, dz: Any) -> list[dict[str, Any]]:
    import msgspec

    n = int.from_bytes(raw[:8], "little")
    c = int.from_bytes(raw[8:16], "little")
    inner = msgspec.msgpack.decode(dz.decompress(raw[16 : 16 + c], max_output_size=n))
    return list(inner["messages"])


def _moves_master(raw: Any, dz: Any) -> bool:
    if not isinstance(raw, bytes | bytearray):
        return False
    try:
        messages = _decode(bytes(raw), dz)
    except Exception:  # noqa: BLE001 - not a message frame
        return False
    return any(m.get("type") == "SetPositionMessage" and m.get("name") == "/master" for m in messages)


def _project(ui: Any, page: Any, p_w: np.ndarray) -> tuple[float, float]:
    """Page pixel of the world point ``p_w`` seen from the page's initial camera (+z up)."""
    from webui.headless import page_pixel

    return page_pixel(ui._server.initial_camera, page.locator("canvas").first.bounding_box(), p_w)


def bench_page(moves: int) -> list[str]:
    import zstandard
    from playwright.sync_api import sync_playwright

    from webui.console import ConsoleUI
    from webui.headless import CHROMIUM, CHROMIUM_ARGS

    dz = zstandard.ZstdDecompressor()
    received: list[float] = []  # times of frames that moved /master

    def on_ws(ws: Any) -> None:
        ws.on("framereceived", lambda payload: _moves_master(payload, dz) and received.append(time.perf_counter()))

    with tempfile.TemporaryDirectory() as tmp:
        manager = SessionManager(data_dir=Path(tmp))
        manager.start()
        session = manager.create(scene="romans_cell", clock="realtime")
        ui = ConsoleUI(session, port=free_port(), rendering="fast")
        ui.start()
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        lat: list[float] = []
        unsettled = 0
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.on("websocket", on_ws)
            page.goto(ui.url)
            page.wait_for_selector(".sim-time", timeout=180_000)
            page.get_by_role("button", name="Take control").click(timeout=120_000)
            page.wait_for_timeout(3000)
            fps_start = float(page.evaluate(FPS_JS))
            for k in range(moves):
                hand = np.array(session.snapshot().hand.position)
                grip = hand + np.array([0.0, 0.11, 0.0])  # on the y arrow of a gizmo of scale 0.2
                dy = 0.02 if k % 2 == 0 else -0.02
                a = _project(ui, page, grip)
                b = _project(ui, page, grip + np.array([0.0, dy, 0.0]))
                page.mouse.move(*a)
                page.mouse.down()
                page.wait_for_timeout(REST_S * 1000)  # at rest: the handle settles, frames stop moving it
                n_rest = len(received)
                page.wait_for_timeout(200)
                n0 = len(received)
                if n0 != n_rest:  # the handle still moving: this move would not be told apart
                    unsettled += 1
                    page.mouse.up()
                    continue
                t0 = time.perf_counter()
                page.mouse.move(*b, steps=1)
                end = t0 + 10.0
                while len(received) == n0 and time.perf_counter() < end:
                    page.wait_for_timeout(1)
                if len(received) > n0:
                    lat.append(received[n0] - t0)
                page.mouse.up()
            fps_end = float(page.evaluate(FPS_JS))
        finally:
            browser.close()
            pw.stop()
            ui.stop()
            manager.stop()
    return [
        summary("page gizmo step → first frame moving the handle", lat)
        + f"; {unsettled} moves skipped (the handle was still moving after the rest)",
        f"page drawing rate: {fps_start:.1f} frames/s before the moves, {fps_end:.1f} after",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--moves", type=int, default=200)
    ap.add_argument("--only", default="page,api", help="comma-separated: page, api")
    args = ap.parse_args()
    lines: list[str] = []
    only = args.only.split(",")
    if "api" in only:
        lines.append(bench_api(args.moves))
    if "page" in only:
        lines.extend(bench_page(args.moves))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
