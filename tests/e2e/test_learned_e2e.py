"""End to end over the real uvicorn server and websocket (lockstep): mode ``learned`` (seed 003).

A script records demonstrations of reaching the wooden cube (trials tagged ``demonstration``, the
assistance switched off: τ = 0), resets the cell, switches to mode ``learned`` and, holding its
hand where the handle rests, feels the handle drawn down along the demonstrations' mean approach.
Bad input first: ``learned`` with no usable demonstration is ``mode_unavailable`` (saying why the
one tagged trial, too short, was refused) and the mode is not entered.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from server.client import ClientError, ConsoleClient, ConsoleConnection

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

OFF = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
ON = {k: True for k in OFF}


def _demonstrate(conn: ConsoleConnection, goal: np.ndarray, steps: int) -> dict[str, Any]:
    """One demonstration from the home pose: the hand moved in a straight line to ``goal`` over
    ``steps`` × 10 ms, then the gripper closed; returns the trial's summary."""
    conn.reset(seed=0)
    st = conn.step(20)
    n_trials = len(conn.trials)
    conn.send({"type": "trial_start", "task": "cube", "tags": ["demonstration"]})
    st = conn.step(50)
    start, wxyz = np.array(st["hand"]["position"]), st["hand"]["wxyz"]
    for k in range(1, steps + 1):
        conn.hand_pose((start + (goal - start) * k / steps).tolist(), wxyz)
        conn.step(10)
    conn.gripper("close")
    conn.step(200)
    conn.trial_stop()
    for _ in range(50):
        conn.step(10)
        if len(conn.trials) > n_trials:
            break
    assert len(conn.trials) > n_trials, "no trial summary"
    return conn.trials[-1]


def test_demonstrations_then_the_handle_is_drawn_along_the_learned_approach(api_url: str) -> None:
    client = ConsoleClient(api_url, timeout=60.0)
    sid = client.create_session(clock="lockstep", seed=0)
    with client.connect(sid) as conn:
        conn.take_control()
        st = conn.step(5)
        cube = np.array(st["objects"]["wooden_cube"]["position"])
        conn.tune(OFF)
        # a demonstration too short (2 cm in 0.1 s) is refused with why, and learned is unavailable
        short = _demonstrate(conn, np.array(st["hand"]["position"]) + [0.0, 0.0, -0.02], 10)
        with pytest.raises(ClientError) as err:
            conn.mode("learned")
        assert err.value.code == "mode_unavailable"
        assert short["id"] in err.value.message and "at least 0.5 s and 5 cm" in err.value.message
        assert conn.step(5)["mode"] == "teleop"
        # three demonstrations down to 12 cm above the cube, from slightly different sides
        for dy in (-0.02, 0.0, 0.02):
            _demonstrate(conn, cube + [0.0, dy, 0.12], 150)
        conn.tune({**ON, "learned_aggregate": "always"})  # Algorithm 1 as the paper ran it
        conn.reset(seed=0)
        st = conn.step(20)
        p0, hand, wxyz = np.array(st["master"]["position"]), st["hand"]["position"], st["hand"]["wxyz"]
        conn.mode("learned")
        n_trials = len(conn.trials)
        conn.trial_start("cube")  # an execution
        rows = []
        for _ in range(25):  # 2.5 s, the hand held where it was
            conn.hand_pose(hand, wxyz)
            rows.append(conn.step(100))
        conn.gripper("close")
        after = conn.step(100)["mode_state"]
        conn.trial_stop()
        for _ in range(50):
            if len(conn.trials) > n_trials:
                break
            conn.step(10)
        execution = conn.trials[-1]
        conn.reset(seed=0)  # the next execution runs on the grown dataset
        grown = conn.step(5)["mode_state"]
        tags = client.request("GET", f"/trials/{execution['id']}")["tags"]
    client.delete_session(sid)
    # the execution's information gain, aggregated (tagged), the next one on 4 demonstrations
    assert after["executing"] is False and after["information_gain"] > 0.0 and after["aggregate"] is True
    info = execution["mode_info"]
    assert info["dataset_version"] == rows[-1]["mode_state"]["dataset_version"] and info["n_demos"] == 3
    assert info["information_gain"] == after["information_gain"] and info["aggregate"] is True
    assert "demonstration" in tags
    assert grown["n_demos"] == 4 and grown["dataset_version"] != info["dataset_version"]
    ms = rows[-1]["mode_state"]
    assert rows[-1]["mode"] == "learned" and ms["n_demos"] == 3 and len(ms["dataset_version"]) == 12
    assert ms["fade"] == 1.0 and ms["phase"] > 0.5
    # drawn down toward the cube along the mean (the demonstrations went 45 cm down), the gripper with it
    dz = [r["master"]["position"][2] - p0[2] for r in rows]
    assert min(dz) < -0.08, dz
    assert rows[-1]["slave"]["position"][2] - p0[2] < -0.08
    assert max(abs(r["mode_state"]["tau_learn"][2]) for r in rows) > 2.0
