"""The page end to end: a real Session and ConsoleUI, Debian's headless Chromium through Playwright.

Run with ``pytest -m e2e tests/webui``. Writes a screenshot of the page to ``$CONSOLE_SCREENSHOT``
(default: the pytest temporary folder; the README's ``docs/screenshot.png`` is made with
``CONSOLE_SCREENSHOT=docs/screenshot.png pytest -m e2e tests/webui -k live``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from records.store import TrialQuery
from server import protocol as P
from server.harness import free_port
from tests.waiting import wait_until
from webui import ConsoleUI
from webui.headless import page_pixel

pytestmark = [
    pytest.mark.slow,
    pytest.mark.e2e,
]

# How long a tab may take to show its status panel: a wait, not a figure (software WebGL on a
# loaded 2-core machine can take a minute to warm up; bench/bench_page.py measures it).
PAGE_READY_MS = 180_000
# How long a condition the page shows may take to appear once the tab is up (the same reason).
PAGE_WAIT_S = 60.0

VIEWPORT = {"width": 1440, "height": 860}
HAND_FAR_M = (0.85, 0.45, 0.85)  # far and high: romans_cell draws a large, mostly downward cue
HAND_MID_M = (0.48, 0.0, 0.45)  # above the table, clear of the panels and the notifications


def open_page(browser: Any, url: str) -> Any:
    page = browser.new_page(viewport=VIEWPORT)
    # Every Playwright action and navigation may wait as long as a tab's warm-up: with a CPU
    # burner beside two software-rendered tabs, a click's "scheduled navigations" check and the
    # first load were seen to take over 30 s (Playwright's default).
    page.set_default_timeout(PAGE_READY_MS)
    page.set_default_navigation_timeout(PAGE_READY_MS)
    page.goto(url)
    page.wait_for_selector("canvas", timeout=PAGE_READY_MS)
    return page


def status(page: Any, key: str) -> str:
    return str(page.locator(f".status-{key}").first.inner_text(timeout=PAGE_READY_MS))


def close_notifications(page: Any) -> None:
    page.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")


def project(ui: ConsoleUI, page: Any, p_w: np.ndarray) -> tuple[float, float]:
    """Page pixel of the world point ``p_w`` (m) seen from the page's initial camera (+z up)."""
    cam = ui._server.initial_camera if ui._server is not None else None
    assert cam is not None
    return page_pixel(cam, page.locator("canvas").first.bounding_box(), p_w)


def drag_gizmo_y(ui: ConsoleUI, page: Any, hand: np.ndarray, dy_m: float) -> None:
    """Drag the hand gizmo's y arrow (world +y: the gripper's rest orientation keeps y) by dy_m."""
    grip = hand + np.array([0.0, 0.11, 0.0])  # on the y arrow of a gizmo of scale 0.2
    a, b = project(ui, page, grip), project(ui, page, grip + np.array([0.0, dy_m, 0.0]))
    page.mouse.move(*a)
    page.mouse.down()
    # Four moves: each waits for a software-rendered tab to take the event (seconds on a loaded
    # machine with two tabs), and the gizmo follows the pointer from the first.
    for k in range(1, 5):
        page.mouse.move(a[0] + (b[0] - a[0]) * k / 4, a[1] + (b[1] - a[1]) * k / 4)
        time.sleep(0.05)
    page.mouse.up()


def move_hand(session: Any, target_m: tuple[float, float, float], duration_s: float = 1.2) -> None:
    """Ramp the hand to ``target_m`` as the controlling page's gizmo would (its client id)."""
    cid = session.snapshot().controller
    start = np.array(session.snapshot().hand.position)
    wxyz = tuple(float(v) for v in session.snapshot().hand.wxyz)
    for a in np.linspace(0.0, 1.0, int(duration_s / 0.03)):
        pos = tuple(float(v) for v in start + a * (np.array(target_m) - start))
        session.handle(cid, P.HandPose(position=pos, wxyz=wxyz))
        time.sleep(0.03)


def settle(page: Any, seconds: float) -> None:
    """Let SwiftShader catch up before a picture. Under its load the plots may not redraw
    while the page is left alone; an input event and two animation frames make them."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        page.mouse.move(VIEWPORT["width"] // 2, VIEWPORT["height"] - 5)
        page.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        time.sleep(0.25)


@pytest.fixture(scope="module")
def console(manager: Any) -> Iterator[tuple[Any, ConsoleUI]]:
    session = manager.create(scene="romans_cell", clock="realtime")
    ui = ConsoleUI(session, port=free_port(), rendering="fast")
    ui.start()
    yield session, ui
    ui.stop()


def test_page_is_live_and_takes_control_and_a_second_tab_sees_it(
    console: tuple[Any, ConsoleUI], browser: Any, tmp_path: Path
) -> None:
    """One tab: live, takes control, keeps the watchdog fed, its gizmo drives the hand, the cue
    shows (the README's screenshot). A second tab beside it: sees another tab in control, is
    refused control with a notification, and its gizmo moves nothing. (One test: a software-
    rendered tab takes tens of seconds to warm up on a loaded machine.)"""
    session, ui = console
    page = open_page(browser, ui.url)
    second = None
    try:
        page.wait_for_selector(".sim-time", timeout=PAGE_READY_MS)
        assert page.locator("canvas").count() >= 1
        t1 = status(page, "sim-time")
        assert wait_until(lambda: status(page, "sim-time") != t1, PAGE_WAIT_S), "sim time does not advance"
        assert status(page, "control") == "nobody"

        page.get_by_role("button", name="Take control").click()
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
        cids = {tab.cid for tab in ui._tabs.values()}
        assert session.snapshot().controller in cids
        # The page keeps the 200 ms watchdog fed with pings while it holds control (polled: on a
        # loaded machine a ping can come late and the watchdog hold for a moment).
        time.sleep(1.0)
        assert wait_until(lambda: not session.snapshot().watchdog_hold, PAGE_WAIT_S)
        # (the panel is re-rendered at 10 Hz and may still show the hold of the moment before)
        assert wait_until(lambda: status(page, "watchdog") == "ok", PAGE_WAIT_S), status(page, "watchdog")

        # Drag the gizmo: the page sends the hand pose.
        hand0 = np.array(session.snapshot().hand.position)
        drag_gizmo_y(ui, page, hand0, 0.1)
        assert wait_until(lambda: session.snapshot().hand.position[1] - hand0[1] > 0.05, PAGE_WAIT_S), (
            f"hand did not follow the drag: {hand0} -> {session.snapshot().hand.position}"
        )

        # The update thread runs (its cost per frame is a figure of bench/bench_page.py, not a test).
        assert ui.frame_stats()["frames"] > 10

        # Move the hand (as the gizmo would, with the page's client id) far and high, where the
        # arm nears a singularity: the cue pulls the handle back.
        move_hand(session, HAND_FAR_M)
        assert wait_until(lambda: np.linalg.norm(session.snapshot().tau_c[:3]) > 1.0, PAGE_WAIT_S)

        close_notifications(page)
        settle(page, 2.5)
        shot = os.environ.get("CONSOLE_SCREENSHOT") or str(tmp_path / "screenshot.png")
        page.screenshot(path=shot)
        assert Path(shot).stat().st_size > 20_000

        second = open_page(browser, ui.url)
        second.wait_for_selector(".sim-time", timeout=PAGE_READY_MS)
        assert wait_until(lambda: status(second, "control") == "another tab", PAGE_WAIT_S)
        second.get_by_role("button", name="Take control").click()
        second.get_by_text("control_taken").first.wait_for(timeout=PAGE_READY_MS)  # the transient notification
        assert status(page, "control") == "you"
        # Dragging the gizmo in a tab that does not hold control moves nothing.
        move_hand(session, HAND_MID_M)
        close_notifications(second)
        time.sleep(0.5)
        hand0 = np.array(session.snapshot().hand.position)
        drag_gizmo_y(ui, second, hand0, 0.1)
        # (the page also shows a "Take control to move the hand" hint at the drag's end; it is
        # not awaited here: under a loaded CI machine the notification can come late)
        time.sleep(1.0)
        np.testing.assert_allclose(session.snapshot().hand.position, hand0, atol=1e-9)

        page.get_by_role("button", name="Release control").click()
        assert wait_until(lambda: session.snapshot().controller is None, PAGE_WAIT_S)
        page.get_by_role("button", name="Take control").click()
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
    finally:
        page.close()
        if second is not None:
            second.close()
    # Closing the tabs disconnects their session clients, which releases control.
    assert wait_until(lambda: session.snapshot().controller is None, PAGE_WAIT_S)


def test_page_shows_when_updates_stall(console: tuple[Any, ConsoleUI], browser: Any, tmp_path: Path) -> None:
    """The badge turns to "updates stalled" (and a banner shows over the view) when nothing
    reaches the tab for STALL_AFTER_S, with the server's sender held (as a stuck sender would
    be), by the browser's clock alone; and back to "live" when updates flow again."""
    session, ui = console
    page = open_page(browser, ui.url)
    try:
        # (polled, not wait_for_selector: the badge is replaced 10 times a second)
        # (and together: on a loaded machine a slow tab may show a short stall before it is live)
        assert wait_until(
            lambda: (
                page.locator(".hb-tab .hb-live").first.is_visible()
                and not page.locator(".hb-tab .hb-stalled").first.is_visible()
                and not page.locator(".hb-tab ~ .hb-banner").first.is_visible()
            ),
            60.0,
        ), "badge not live"
        assert wait_until(lambda: bool(ui._tabs), PAGE_WAIT_S)
        tab = next(iter(ui._tabs.values()))
        server = ui._server
        assert server is not None
        # viser sends nothing of an atomic block until it ends: the tab's own buffer and the
        # shared one are both held, while the update thread goes on pushing into them.
        with tab.client.atomic(), server.atomic():
            stalled = page.locator(".hb-tab .hb-stalled").first
            assert wait_until(stalled.is_visible, PAGE_WAIT_S), "no stall shown"
            assert not page.locator(".hb-tab .hb-live").first.is_visible()
            assert page.locator(".hb-tab ~ .hb-banner").first.is_visible()
            # the shared scene's banner too: its own heartbeat times out on its own clock, a moment
            # after the tab's on a loaded machine (seen in a clean-clone run), so it is polled
            assert wait_until(page.locator(".hb-shared .hb-banner").first.is_visible, PAGE_WAIT_S)
            assert "stalled" in page.locator(".hb-tab").first.inner_text()
        assert wait_until(
            lambda: (
                page.locator(".hb-tab .hb-live").first.is_visible()
                and not page.locator(".hb-tab ~ .hb-banner").first.is_visible()
                and not page.locator(".hb-shared .hb-banner").first.is_visible()
            ),
            60.0,
        ), "badge not live again"
    finally:
        page.close()


QUICK = {
    "name": "quick-drill",
    "title": "Quick drill",
    "task": "cube",
    "mode": "teleop",
    "time_limit_s": 4.0,
    "metrics": [{"name": "completion_time_s", "weight": 2}, {"name": "drops", "weight": 1}],
    "pass_level": 60,
}


def _canvas_pixels(page: Any) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(page.locator("canvas").first.screenshot())).convert("L"), dtype=np.int16)


def test_a_trainee_signs_in_runs_an_exercise_sees_the_score_card_and_replays_it(manager: Any, browser: Any) -> None:
    """The token dialog takes a trainee's token (not a wrong one); the Training tab starts an
    exercise as that trainee; when it ends (its time limit) the tab shows the score card against
    the reference and the progress; a reload goes straight in, still signed in. The replay page
    (its own token dialog) lists only the trainee's trials, opens the trial and plays it: the
    arm moves on the canvas as it moved in the trial."""
    from server.training import Desk
    from tests.server.trials import ended_trial
    from webui.replay_page import ReplayUI

    store = manager.store
    store.put_exercise(QUICK["name"], QUICK, create=True)
    for k, t in enumerate((10.0, 12.0, 14.0)):  # an expert's completed reference trials
        ended_trial(store, k, "expert", t, {"drops": 0.0}, exercise="quick-drill", tags=("reference",))
    store.add_operator("ana")
    token = store.issue_token("ana")["token"]
    session = manager.create(scene="romans_cell", clock="realtime")
    desk = Desk(store)
    ui = ConsoleUI(session, port=free_port(), token="s3cret-token", rendering="fast", training=desk)
    replay_ui = ReplayUI(desk, session.scene, port=free_port(), token="s3cret-token")
    ui.start()
    replay_ui.start()
    page = open_page(browser, ui.url)
    replay = None
    try:
        dialog = page.get_by_role("dialog")
        dialog.wait_for(timeout=PAGE_READY_MS)
        assert page.locator(".sim-time").count() == 0
        field = dialog.locator("input").first
        field.fill("wrong")
        dialog.get_by_role("button", name="Enter").click()
        page.get_by_text("Wrong token").first.wait_for(timeout=PAGE_READY_MS)
        assert page.locator(".sim-time").count() == 0
        assert ui._gate.check("s3cret-token") == (True, None)  # the instructor's opens it too
        field.fill(token)
        dialog.get_by_role("button", name="Enter").click()
        # (polled: the status is re-rendered 10 times a second, which can starve wait_for_selector)
        assert wait_until(lambda: page.locator(".sim-time").count() > 0, PAGE_WAIT_S)

        page.get_by_role("tab", name="Training").click()
        assert "ana" in page.locator(".signed-in").first.inner_text(timeout=PAGE_READY_MS)
        page.get_by_role("button", name="Take control").click()
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
        page.locator("input[value='seed-t-cube']").first.click()
        page.get_by_role("option", name="quick-drill").click()
        page.get_by_role("button", name="Start exercise").click()
        assert wait_until(lambda: session.snapshot().trial.active, PAGE_WAIT_S)
        move_hand(session, HAND_MID_M, duration_s=1.5)  # as the tab's gizmo would: the arm follows
        # The trial times out (4 s): not completed, so not passed, but scored against the reference.
        verdict = page.locator(".score-card .score-verdict").first
        verdict.wait_for(timeout=PAGE_READY_MS)
        assert "NOT PASSED" in verdict.inner_text()
        card = page.locator(".score-card").first.inner_text()
        assert "quick-drill" in card and "completion_time_s" in card and "drops" in card
        assert "%" in page.locator(".score-overall").first.inner_text()
        assert "1 trial of quick-drill" in page.locator(".progress-text").first.inner_text()
        (trial,) = store.list_trials(TrialQuery(operator="ana"))["trials"]
        assert (trial["operator"], trial["exercise"], trial["end_reason"]) == ("ana", "quick-drill", "time_limit")

        # The token is remembered by the tab's browser: a reload goes straight in, signed in.
        page.reload()
        page.wait_for_selector("canvas", timeout=PAGE_READY_MS)
        assert wait_until(lambda: page.locator(".sim-time").count() > 0, PAGE_WAIT_S)
        assert page.get_by_role("dialog").count() == 0
        assert wait_until(lambda: any(t.operator and t.operator["name"] == "ana" for t in ui._tabs.values()), 10)
        page.close()

        replay = open_page(browser, replay_ui.url)
        dialog = replay.get_by_role("dialog")
        dialog.wait_for(timeout=PAGE_READY_MS)
        dialog.locator("input").first.fill(token)
        dialog.get_by_role("button", name="Enter").click()
        replay.wait_for_selector(".replay-status", timeout=PAGE_READY_MS)
        assert wait_until(lambda: bool(replay_ui._tabs), PAGE_WAIT_S)
        (rtab,) = replay_ui._tabs.values()
        assert list(rtab.trials.values()) == [trial["id"]]  # not the expert's
        replay.get_by_role("button", name="Open").click()
        assert wait_until(lambda: "t = 0.00" in replay.locator(".replay-status").first.inner_text(), PAGE_WAIT_S)
        settle(replay, 1.0)
        before = _canvas_pixels(replay)
        speed = replay.locator("input[value='1×']").first
        speed.click()
        replay.get_by_role("option", name="4×").click()
        replay.get_by_role("button", name="Play").click()
        assert wait_until(lambda: "paused" in replay.locator(".replay-status").first.inner_text()
                          and rtab.t >= rtab.replay.duration_s, PAGE_WAIT_S)  # fmt: skip
        settle(replay, 1.0)
        after = _canvas_pixels(replay)
        changed = float(np.mean(np.abs(after - before) > 16))
        assert changed > 0.002, f"the replayed scene did not move ({changed:.4%} of the pixels changed)"
    finally:
        page.close()
        if replay is not None:
            replay.close()
        replay_ui.stop()
        ui.stop()
        manager.delete(session.id)


def test_an_instructor_tab_picks_a_trainees_live_session_and_takes_over(manager: Any, browser: Any) -> None:
    """The page serves any session: the instructor's tab picks the trainee's session in its Session
    dropdown, sees its running trial in the status, takes over control from the trainee (who is
    then refused), annotates the trial, and goes back to the page's own session (releasing it)."""
    from server.errors import NotController
    from server.training import Desk

    store = manager.store
    ana = store.operator("bea", create=True)["id"]  # (the module's manager: ana is taken)
    own = manager.create(scene="romans_cell", clock="realtime")
    theirs = manager.create(scene="romans_cell", clock="realtime", owner=ana)
    trainee = theirs.connect()
    theirs.handle(trainee, P.TakeControl())
    theirs.handle(trainee, P.TrialStart(task="cube", operator=ana))
    ui = ConsoleUI(own, port=free_port(), rendering="fast", training=Desk(store, manager.list), sessions=manager)
    ui.start()
    page = open_page(browser, ui.url)
    try:
        assert wait_until(lambda: page.locator(".sim-time").count() > 0, PAGE_WAIT_S)
        assert wait_until(lambda: bool(ui._tabs), PAGE_WAIT_S)
        (tab,) = ui._tabs.values()
        ids = ui._sessions_of(tab)  # the page's own first (the module's manager may hold others)
        assert tab.session is own and ids[0] == own.id and theirs.id in ids
        assert status(page, "trial") == "idle"
        page.get_by_label("Session").click()
        page.get_by_role("option", name=theirs.id).click()
        assert wait_until(lambda: tab.session is theirs, PAGE_WAIT_S)
        assert wait_until(lambda: "cube" in status(page, "trial"), PAGE_WAIT_S)  # the trainee's trial
        assert status(page, "control") == "another tab"
        page.get_by_role("tab", name="Training").click()
        page.get_by_role("button", name="Take over control").click()
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
        with pytest.raises(NotController):
            theirs.handle(trainee, P.Clutch(engaged=True))
        tab.h["note"].value = "took over"  # (typed into the field; the button reads it)
        page.get_by_role("button", name="Annotate the running trial").click()
        trial_id = theirs.snapshot().recording.trial_id
        assert trial_id is not None
        assert wait_until(lambda: [n["text"] for n in store.annotations(trial_id)] == ["took over"], PAGE_WAIT_S)
        page.get_by_label("Session").click()
        page.get_by_role("option", name=own.id).click()
        assert wait_until(lambda: tab.session is own, PAGE_WAIT_S)
        assert wait_until(lambda: theirs.snapshot().controller is None, PAGE_WAIT_S)  # left: released
        assert wait_until(lambda: status(page, "trial") == "idle", PAGE_WAIT_S)
    finally:
        page.close()
        ui.stop()
        theirs.disconnect(trainee)
        manager.delete(theirs.id)
        manager.delete(own.id)
