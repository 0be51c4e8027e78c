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


def _record_taught_path(manager: Any) -> None:
    """A taught path for mode coaching in the manager's store: a lockstep session, the cues off, a
    trial tagged ``taught_path`` with the hand along a curve over 2 s."""
    s = manager.create(scene="romans_cell", clock="lockstep")
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    off = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
    s.handle(cid, P.Tune(type="tune", params=off))
    snap = s.step(cid, 20)
    p0, wxyz = np.array(snap.hand.position), tuple(snap.hand.wxyz)
    s.handle(cid, P.TrialStart(type="trial_start", task="cube", tags=("taught_path",)))
    for k in range(1, 201):
        u = k / 200
        p = p0 + [0.22 * u, 0.10 * np.sin(np.pi * u), -0.08 * u]
        s.handle(cid, P.HandPose(type="hand_pose", position=tuple(p), wxyz=wxyz))
        s.step(cid, 10)
    s.step(cid, 400)
    s.handle(cid, P.TrialStop(type="trial_stop"))
    s.step(cid, 50)
    manager.delete(s.id)


def test_coaching_page_draws_the_path_and_the_reference(manager: Any, browser: Any, tmp_path: Path) -> None:
    """Mode coaching on the page: the taught path coloured by stiffness with its compliance tube,
    the reference's ghost and path frame, the Coaching folder's line and the mode's plots; a store
    dataset picked in the Demonstrations folder's dropdown re-enters the mode on its trials."""
    _record_taught_path(manager)
    session = manager.create(scene="romans_cell", clock="realtime", mode="coaching")
    ui = ConsoleUI(session, port=free_port(), rendering="fast")
    ui.start()
    page = open_page(browser, ui.url)
    try:
        page.wait_for_selector(".sim-time", timeout=PAGE_READY_MS)
        assert wait_until(lambda: (session.snapshot().plan or {}).get("type") == "coaching_path", PAGE_WAIT_S)
        view = lambda: ui._shared.coaching if ui._shared is not None else None  # noqa: E731
        assert wait_until(lambda: view() is not None and view().path.visible and view().ghost.visible, PAGE_WAIT_S)
        take_control_as_tab(ui, session)
        assert wait_until(lambda: status(page, "control") == "you", PAGE_WAIT_S)
        page.get_by_text("Coaching (seed 004)").first.click()
        assert wait_until(lambda: "1 taught path in this scene" in page.inner_text("body"), PAGE_WAIT_S)
        assert wait_until(
            lambda: "cycle" in page.inner_text("body") and "path v0" in page.inner_text("body"), PAGE_WAIT_S
        )
        assert "Coaching over the cycle: ν (eq. 27), ζ (eq. 30)" in page.inner_text("body")
        move_hand(session, tuple(np.array(session.snapshot().hand.position) + [0.05, 0.02, -0.02]))
        close_notifications(page)
        settle(page, 2.0)
        shot = os.environ.get("CONSOLE_SCREENSHOT_COACHING") or str(tmp_path / "coaching.png")
        page.screenshot(path=shot)
        assert Path(shot).stat().st_size > 20_000
        # the Dataset dropdown: a store dataset picked re-enters the mode on its trials
        manager.store.define_dataset("paths", {"tag": "taught_path"})
        page.get_by_text("Demonstrations (learned)").first.click()
        dropdown = page.locator("input[value='every tagged trial']").first
        assert wait_until(lambda: "paths" in session.dataset_names(), PAGE_WAIT_S)
        dropdown.click()
        page.get_by_role("option", name="paths").click()
        picked = lambda: (session.snapshot().extras.get("mode") or {}).get("dataset")  # noqa: E731
        assert wait_until(lambda: picked() == {"name": "paths", "version": 1}, PAGE_WAIT_S)
        assert session.snapshot().mode == "coaching"
        if os.environ.get("CONSOLE_SCREENSHOT_DATASET"):
            settle(page, 1.0)
            page.screenshot(path=os.environ["CONSOLE_SCREENSHOT_DATASET"])
    finally:
        page.close()
        ui.stop()
        manager.delete(session.id)
