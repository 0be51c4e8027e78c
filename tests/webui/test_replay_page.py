"""The replay page's pieces without a browser: the trial picker's labels, the annotations, and
the reference ghost on a real viser scene (``webui.replay_page``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

import scenes
from server.harness import free_port
from server.sim import Simulation
from webui.geoms import drawings
from webui.replay_page import GhostView, _notes_html, trial_label


def test_trial_labels_and_notes() -> None:
    t = {"id": "20270101T000000000-ab12cd34", "started": "2027-01-01T00:00:00+00:00", "exercise": "seed-t-cube",
         "operator": "ana", "end_reason": "completed", "status": "complete"}  # fmt: skip
    assert trial_label(t) == "2027-01-01 00:00:00 · seed-t-cube · ana · completed · ab12cd34"
    plain = trial_label({**t, "exercise": None, "operator": None, "task": "all", "end_reason": None})
    assert "task all · no operator · complete" in plain
    assert "No annotations" in _notes_html([])
    assert "<b>4.5 s</b> late &lt;grasp&gt;" in _notes_html([{"t": 4.5, "text": "late <grasp>"}])


def test_the_ghost_draws_the_gripper_arm_only_and_follows_its_trial() -> None:
    import viser

    scene = scenes.load("romans_cell")
    m = scene.mj_model
    prefix = scene.gripper_arm.prefix
    arm = {g for g in range(m.ngeom) if str(m.body(int(m.geom_bodyid[g])).name).startswith(prefix)}
    sim = Simulation(scene)
    xpos, wxyz = sim.geom_poses()
    server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        geoms = drawings(m)
        ghost = GhostView(server.scene, geoms, SimpleNamespace(geom_xpos=xpos, geom_wxyz=wxyz), arm)  # type: ignore[arg-type]
        drawn = {g for g, _ in ghost._nodes}
        assert drawn and drawn <= arm and drawn == {d.geom_id for d in geoms} & arm
        moved = xpos + np.array([0.0, 0.0, 0.1])
        ghost.update(SimpleNamespace(geom_xpos=moved, geom_wxyz=wxyz))  # type: ignore[arg-type]
        for g, node in ghost._nodes:
            np.testing.assert_allclose(node.position, moved[g], atol=1e-6)
        ghost.remove()
        assert ghost._nodes == []
    finally:
        server.stop()
