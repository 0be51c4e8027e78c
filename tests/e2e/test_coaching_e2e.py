"""End to end over the real uvicorn server and websocket (lockstep): mode ``coaching`` (seed 004 §4.2).

A script teaches a transport path (a trial tagged ``taught_path``, the assistance off), enters mode
``coaching`` and runs one cycle in which it slows down in the middle and takes the handle 6 cm up
off the path before rejoining it: the cycle coaches, ζ rises to ζ_max and back, and the learned
path changes in the coached segment only; a new session resumes from the learned path. Bad input
first: ``coaching`` with no taught path is ``mode_unavailable`` and the mode is not entered.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.client import ClientError, ConsoleClient

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

OFF = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
ON = {k: True for k in OFF}


def _path(p0: np.ndarray, n: int) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    return p0 + np.stack([0.25 * mj, 0.10 * np.sin(np.pi * mj), -0.06 * mj], 1)


def test_coaching_changes_only_the_coached_segment(api_url: str) -> None:
    client = ConsoleClient(api_url, timeout=60.0)
    sid = client.create_session(clock="lockstep", seed=0)
    with client.connect(sid) as conn:
        conn.take_control()
        with pytest.raises(ClientError) as err:
            conn.mode("coaching")
        assert err.value.code == "mode_unavailable" and "taught_path" in err.value.message
        assert conn.step(5)["mode"] == "teleop"
        # teach: 2 s along the path, the cues off, held 0.5 s at its end
        conn.tune(OFF)
        st = conn.step(20)
        p0, wxyz = np.array(st["hand"]["position"]), st["hand"]["wxyz"]
        path = _path(p0, 200)
        n_trials = len(conn.trials)
        conn.send({"type": "trial_start", "task": "cube", "tags": ["taught_path"]})
        for k in range(200):
            conn.hand_pose(path[k].tolist(), wxyz)
            conn.step(10)
        conn.step(500)
        conn.trial_stop()
        for _ in range(50):
            if len(conn.trials) > n_trials:
                break
            conn.step(10)
        # §4.2: one demonstration, Σ = 0 and high gains (k_init at k_o/ε = 2,000 N/m: s₀ = 0)
        conn.tune({**ON, "coaching_k_init_N_per_m": 2000.0})
        conn.reset(seed=0)
        conn.step(20)
        conn.mode("coaching")
        st = conn.step(100)
        assert st["mode_state"]["path_version"] == 0 and st["mode_state"]["n_paths"] == 1
        before = conn.coaching_path
        assert before is not None and before["path_version"] == 0
        # one cycle: the taught speed to 40 %, then slowly 6 cm up and back (the coaching), then on
        rows = []
        for k in range(80):
            conn.hand_pose(path[k].tolist(), wxyz)
            rows.append(conn.step(10))
        up = path[80] + [0.0, 0.0, 0.06]
        detour = np.concatenate([np.linspace(path[80], up, 100), np.linspace(up, path[95], 100)])
        for q in detour:
            conn.hand_pose(q.tolist(), wxyz)
            rows.append(conn.step(10))
        for k in range(95, 200):
            conn.hand_pose(path[k].tolist(), wxyz)
            rows.append(conn.step(10))
        for _ in range(60):
            rows.append(conn.step(50))
            if rows[-1]["mode_state"]["path_version"] == 1:
                break
        after = conn.coaching_path
        conn.step(50)
        after = conn.coaching_path
    client.delete_session(sid)
    # the learned path outlives the session and its cell: a new session (a new cell process, the
    # same store) enters coaching on it, not on a fresh fit of the taught path
    sid2 = client.create_session(clock="lockstep", seed=0)
    with client.connect(sid2) as conn:
        conn.take_control()
        conn.mode("coaching")
        again = conn.step(100)["mode_state"]
        resumed = conn.coaching_path
    client.delete_session(sid2)
    assert again["path_version"] == 1 and again["cycle"] == 1
    assert resumed is not None and resumed["path_version"] == 1
    np.testing.assert_allclose(resumed["points"], after["points"], atol=1e-12)
    subs = [r["mode_state"]["substate"] for r in rows]
    assert subs[0] == "cooperate" and "coach" in subs
    zetas = [r["mode_state"]["zeta"] for r in rows if r["mode_state"].get("zeta") is not None]
    assert max(zetas) == pytest.approx(0.8) and min(zetas) == pytest.approx(0.4)
    assert rows[-1]["mode_state"]["path_version"] == 1 and rows[-1]["mode_state"]["cycle"] == 1
    assert after is not None and after["path_version"] == 1
    a, b = np.array(before["points"]), np.array(after["points"])
    zone = np.array(after["zone"])
    assert zone.any() and not zone[:20].any() and not zone[-20:].any()
    # the path's shape: each new point's distance to the old path (a shift along it is a timing)
    dense = np.concatenate([np.linspace(a[i], a[i + 1], 10, endpoint=False) for i in range(len(a) - 1)] + [a[-1:]])
    dist = np.linalg.norm(b[:, None, :] - dense[None, :, :], axis=2).min(axis=1)
    assert dist[zone].max() > 0.02  # the detour, learned with ζ up to 0.8
    assert (b[zone, 2] - a[zone, 2]).max() > 0.02  # upward
    far = np.ones(len(zone), bool)
    idx = np.flatnonzero(zone)
    far[max(0, idx[0] - 20) : idx[-1] + 20] = False
    # the rest of the path stays where it was, to the few mm eq. 19 learns (ζ = 0.4) of where the
    # handle left it: the hand follows the path its taught handle path came from, and near the start,
    # where ρ keeps the gains low, the handle follows the hand a few mm off the taught path
    assert dist[far].max() < 0.006, dist[far].max()
