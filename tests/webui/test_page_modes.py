"""The page in modes guided and integral: a real Session and ConsoleUI, Debian's headless Chromium.

Kept apart from test_page.py so that its module-scoped console (a realtime session and its page
server) is not running beside these on the two cores.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server import protocol as P
from server.harness import free_port
from tests.webui.test_page import (
    PAGE_READY_MS,
    PAGE_WAIT_S,
    close_notifications,
    move_hand,
    open_page,
    settle,
    status,
    wait_until,
)
from webui import ConsoleUI

pytestmark = [
    pytest.mark.slow,
    pytest.mark.e2e,
]


def take_control_as_tab(ui: ConsoleUI, session: Any) -> None:
    """Take control with the page tab's session client (the button click itself is tested in
    test_page_is_live_and_takes_control_and_a_second_tab_sees_it; here a second realtime session and page share the two
    cores and a click can wait for the starved renderer longer than Playwright's timeout)."""
    assert wait_until(lambda: bool(ui._tabs), PAGE_WAIT_S)
    tab = next(iter(ui._tabs.values()))
    session.handle(tab.cid, P.TakeControl(type="take_control"))
    tab.holds_control = True
    tab.took_control_at = time.monotonic()


def _changed_pixels(a: Path, b: Path, box: dict[str, float]) -> int:
    """Pixels inside ``box`` (the 3D canvas) that differ clearly between two screenshots."""
    from PIL import Image

    x0, y0 = int(box["x"]), int(box["y"])
    x1, y1 = x0 + int(box["width"]), y0 + int(box["height"])
    ia = np.asarray(Image.open(a).convert("RGB"), dtype=int)[y0:y1, x0:x1]
    ib = np.asarray(Image.open(b).convert("RGB"), dtype=int)[y0:y1, x0:x1]
    return int((np.abs(ia - ib).max(axis=2) > 60).sum())


def test_guided_page_draws_cloud_and_candidates(manager: Any, browser: Any, tmp_path: Path) -> None:
    """Mode guided on the page: the scanned cloud, the candidates (blue), the guiding one (red)."""
    session = manager.create(scene="romans_cell", clock="realtime", mode="guided")
    assert wait_until(lambda: session.perception_state.status == "ready", 120.0), session.perception_state
    per = session.perception_state
    assert len(per.grasp_p) >= 4 and len(per.points) > 1000
    ui = ConsoleUI(session, port=free_port(), rendering="fast")
    ui.start()
    page = open_page(browser, ui.url)
    try:
        page.wait_for_selector(".sim-time", timeout=PAGE_READY_MS)
        assert wait_until(lambda: "candidates" in status(page, "scan"), PAGE_WAIT_S), status(page, "scan")
        take_control_as_tab(ui, session)
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
        # bring the gripper 2 cm above the cube's best candidate: it starts guiding
        i = max((k for k, o in enumerate(per.grasp_object) if o == "wooden_cube"), key=lambda k: per.scores[k])
        target = per.grasp_p[i] - 0.02 * per.grasp_R[i][:, 2]
        cid = next(iter(ui._tabs.values())).cid
        from control.rotations import matrix_to_quat

        q = tuple(float(v) for v in matrix_to_quat(per.grasp_R[i]))
        start = np.array(session.snapshot().hand.position)
        for k in range(1, 31):
            p = start + (target - start) * k / 30
            session.handle(cid, P.HandPose(type="hand_pose", position=tuple(p), wxyz=q))
            time.sleep(0.05)
        assert wait_until(lambda: session.snapshot().guide_index is not None, PAGE_WAIT_S)
        assert wait_until(lambda: "guiding" in status(page, "scan"), 30.0), status(page, "scan")
        close_notifications(page)
        settle(page, 2.5)
        shot = Path(os.environ.get("CONSOLE_SCREENSHOT_GUIDED") or str(tmp_path / "guided.png"))
        page.screenshot(path=str(shot))
        # hide the candidates and the cloud from the page: the picture must change where they were
        tab = next(iter(ui._tabs.values()))
        for view in ui._views(tab):  # what the two checkboxes do (see take_control_as_tab on clicks)
            view.show_grasps = False
            view.show_cloud = False
        assert wait_until(lambda: ui._shared is not None and not ui._shared.grasps.visible, PAGE_WAIT_S)
        settle(page, 2.0)
        bare = tmp_path / "guided_hidden.png"
        page.screenshot(path=str(bare))
        box = page.locator("canvas").first.bounding_box()
        changed = _changed_pixels(shot, bare, box)
        print(f"\npixels changed by hiding candidates and cloud: {changed}")
        assert changed > 2000, "hiding the candidates and the cloud changed (almost) nothing on the page"
    finally:
        page.close()
        ui.stop()
        manager.delete(session.id)


def test_integral_page_draws_the_plan(manager: Any, browser: Any, tmp_path: Path) -> None:
    """Mode integral on the page: the planned trajectory, its control points and final pose."""
    session = manager.create(scene="romans_cell", clock="realtime", mode="integral")
    ui = ConsoleUI(session, port=free_port(), rendering="fast")
    ui.start()
    page = open_page(browser, ui.url)
    try:
        page.wait_for_selector(".sim-time", timeout=PAGE_READY_MS)
        assert wait_until(lambda: session.snapshot().plan is not None, PAGE_WAIT_S)
        assert wait_until(lambda: ui._shared is not None and ui._shared.plan_current.visible, PAGE_WAIT_S)
        take_control_as_tab(ui, session)
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
        assert wait_until(lambda: "future H" in status(page, "plan"), PAGE_WAIT_S)
        move_hand(session, tuple(np.array(session.snapshot().hand.position) + [0.06, 0.0, 0.0]))
        close_notifications(page)
        settle(page, 2.5)
        shot = os.environ.get("CONSOLE_SCREENSHOT_INTEGRAL") or str(tmp_path / "integral.png")
        page.screenshot(path=shot)
        assert Path(shot).stat().st_size > 20_000
    finally:
        page.close()
        ui.stop()
        manager.delete(session.id)
