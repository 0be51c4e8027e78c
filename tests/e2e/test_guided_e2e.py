"""End to end over the real uvicorn server: scan, grasp candidates, and mode guided (SH).

A scripted client starts 5 cm off a candidate (backed off along its approach axis, with the
candidate's orientation), lets go of the handle (a passive hand: zero hand wrench) and is
drawn by the guidance of seed 001 eq. 11-18 to within d0 of that candidate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from control.rotations import log_so3, quat_to_matrix
from server.client import ConsoleClient

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

D0_M = 0.005


def test_passive_hand_is_drawn_onto_a_candidate(api_url: str) -> None:
    client = ConsoleClient(api_url, timeout=180.0)
    sid = client.create_session(clock="lockstep", seed=0, scan=True)
    with client.connect(sid) as conn:
        conn.subscribe(30)
        grasps = conn.wait_grasps(timeout=180.0)
        assert grasps["status"] == "ready"
        cands = grasps["candidates"]
        assert len(cands) >= 4
        named = {c["object"] for c in cands} - {None}
        assert "wooden_cube" in named
        conn.take_control()
        conn.mode("guided")
        # the candidate farthest (eq. 16) from every other: candidates that differ by a tilt of
        # the hand on one object attract each other's basins (eq. 15 sums them all)
        P_all = np.array([c["position"] for c in cands])
        R_all = np.array([quat_to_matrix(np.array(c["wxyz"])) for c in cands])
        D = np.linalg.norm(P_all[:, None] - P_all[None], axis=2) + 0.05 * np.array(
            [[np.linalg.norm(log_so3(Ra.T @ Rb)) for Rb in R_all] for Ra in R_all]
        )
        np.fill_diagonal(D, np.inf)
        index = int(np.argmax(D.min(axis=1)))
        cube = cands[index]
        p_g, R_g = P_all[index], R_all[index]
        start = p_g - 0.05 * R_g[:, 2]  # 5 cm back along the approach axis
        conn.gripper(command="open")
        # reach the start pose in a few segments (the hand is the desired pose, scale 1)
        s0 = conn.step(1)
        p0 = np.array(s0["hand"]["position"])
        for k in range(1, 41):
            conn.hand_pose((p0 + (start - p0) * k / 40).tolist(), cube["wxyz"])
            conn.step(50)
        st = conn.step(1500)
        p_s = np.array(st["slave"]["position"])
        assert np.linalg.norm(p_s - start) < 0.015, "the slave did not reach the start pose"
        # let go: the hand applies no wrench; only the feedback moves the master
        conn.hand_wrench([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        seen_guide = False
        dist = []
        for _ in range(60):
            st = conn.step(100)
            p_s = np.array(st["slave"]["position"])
            dist.append(float(np.linalg.norm(p_s - p_g)))
            seen_guide |= st["guide_index"] == index and np.linalg.norm(st["tau_g"][:3]) > 0.1
        assert seen_guide, "the guidance never pulled toward the chosen candidate"
        assert st["guide_index"] == index
        assert dist[-1] < D0_M, f"ended {dist[-1] * 1e3:.1f} mm from the candidate (path {dist[::10]})"
        assert dist[-1] < 0.25 * dist[0]
    client.delete_session(sid)


def test_grasps_message_and_bad_guided_input(api_url: str) -> None:
    client = ConsoleClient(api_url, timeout=180.0)
    sid = client.create_session(clock="lockstep", seed=0, mode="guided")
    with client.connect(sid) as conn:
        conn.subscribe(30)
        g = conn.wait_grasps(timeout=180.0)  # guided scans by itself (cached after the first test)
        assert g["status"] == "ready" and g["candidates"]
        for c in g["candidates"]:
            assert len(c["position"]) == 3 and abs(np.linalg.norm(c["wxyz"]) - 1) < 1e-9
        conn.take_control()
        q0 = np.array(conn.step(10)["q"])
        for bad in (
            {"type": "tune", "params": {"rho_p_N": float("1e999")}},
            {"type": "tune", "params": {"d0_m": 0.5}},
            {"type": "select_object", "object": "teapot"},
            {"type": "reset", "objects": ["teapot"]},
        ):
            conn._ws.send(json.dumps(bad).replace("Infinity", "1e999"))  # raw: the client helpers check input
            err = conn.expect_error(timeout=5.0)
            assert err["code"] in ("bad_message", "out_of_range", "unknown_object"), err
        st = conn.step(100)
        np.testing.assert_allclose(st["q"], q0, atol=1e-5)  # nothing moved
        conn.tune({"rho_p_N": 6.0, "guidance_variant": "continuous"})
        assert conn.step(1)["mode"] == "guided"
    client.delete_session(sid)
