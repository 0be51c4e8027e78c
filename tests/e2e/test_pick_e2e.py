"""End to end over the real uvicorn server and websocket: pick the cube into the bin."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from records.reader import read_record
from server.client import ConsoleClient
from server.protocol import Hello
from study.scripted import ScriptedOperator

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_pick_cube_into_bin_over_websocket(api_url: str) -> None:
    client = ConsoleClient(api_url)
    sid = client.create_session(clock="lockstep", seed=0)
    with client.connect(sid) as conn:
        Hello.model_validate(conn.hello)
        assert conn.regions is not None and conn.regions == client.get_session(sid)["regions"]
        conn.take_control()
        op = ScriptedOperator(conn)  # drops above the centre of regions["bin"]
        conn.trial_start("cube")
        op.pick_and_place("wooden_cube")
        for _ in range(10):
            if conn.trials:
                break
            op.wait(0.5)
        assert conn.trials, "no trial summary arrived"
        s = conn.trials[-1]
        state = op.state
    client.delete_session(sid)
    assert s["success"] is True and s["reason"] == "completed"
    assert s["in_bin"] == ["wooden_cube"]
    assert s["lifted"] == ["wooden_cube"]
    # the scripted pick takes about 9 s of simulated time from first motion to release
    assert 5.0 < s["completion_time_s"] < 15.0
    # TCP path: home → over the cube → down → up → bin: well over 1 m, under 3 m
    assert 1.0 < s["linear_path_m"] < 3.0
    assert 0.0 < s["angular_motion_rad"] < 3.0
    assert s["mean_operator_force_N"] > 0.0
    assert s["peak_operator_force_N"] <= 60.0 + 1e-9  # the hand wrench cap
    cube = np.array(state["objects"]["wooden_cube"]["position"])
    assert np.linalg.norm(cube[:2] - [0.40, -0.58]) < 0.13 and cube[2] < 0.05
    rec = read_record(Path(s["record"]))
    assert rec.rows == s["ticks"] and s["status"] == "complete"
    assert np.all(np.diff(np.concatenate([seg.t for seg in rec.segments])) > 0)


def test_lockstep_is_deterministic(api_url: str) -> None:
    client = ConsoleClient(api_url)
    runs = []
    for _ in range(2):
        sid = client.create_session(clock="lockstep", seed=4)
        with client.connect(sid) as conn:
            conn.take_control()
            states = []
            for k in range(30):
                conn.hand_pose([0.48 + 0.003 * k, 0.002 * k, 0.61 - 0.002 * k], [0.0, 0.0, 1.0, 0.0])
                if k == 10:
                    conn.gripper(width_m=0.03)
                if k == 20:
                    conn.clutch(True)
                states.append(conn.step(7))
            runs.append(states)
        client.delete_session(sid)
    for a, b in zip(*runs, strict=True):
        for key in ("tick", "q", "slave", "master", "hand", "H", "tau", "tau_c", "gripper_width_m", "objects"):
            assert a[key] == b[key], key
    assert runs[0][-1]["q"] != runs[0][0]["q"]
