"""Bad input over the real websocket: a typed error back, the loop keeps running, nothing moves.

The strongest check of "a rejected command never moves the robot": a session that received
every kind of bad message ends in exactly the same state as a clean session that got only the
same good commands.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.client import ConsoleClient
from server.harness import serve_in_thread
from server.sessions import SessionManager

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

HUGE = json.dumps({"type": "ping", "pad": "x" * 70_000})
BAD = [
    ("not json at all", "bad_message"),
    ("[1, 2, 3]", "bad_message"),
    ('"hand_pose"', "bad_message"),
    ('{"position": [0.5, 0, 0.3], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "fly_to_the_moon"}', "bad_message"),
    ('{"type": "hand_pose", "position": [0.5, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": ["a", 0, 0.3], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [NaN, 0, 0.3], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [Infinity, 0, 0.3], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [1e999, 0, 0.3], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [0.1, 0, 0.3], "wxyz": [1, 0, 0, 0], "speed": 3}', "bad_message"),
    ('{"type": "hand_pose", "position": [0.1, 0, 0.3], "wxyz": [0, 0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_pose", "position": [99, 0, 0.3], "wxyz": [1, 0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_wrench", "force": [1e6, 0, 0], "torque": [0, 0, 0]}', "out_of_range"),
    ('{"type": "gripper", "width_m": 0.5}', "out_of_range"),
    ('{"type": "gripper", "command": "squeeze"}', "out_of_range"),  # a value outside its enum
    ('{"type": "gripper", "command": "open", "width_m": 0.02}', "bad_message"),
    ('{"type": "clutch", "engaged": "yes"}', "bad_message"),
    ('{"type": "subscribe", "rate_hz": 500}', "out_of_range"),
    ('{"type": "step", "n": 0}', "out_of_range"),
    ('{"type": "step", "n": 1.5}', "bad_message"),
    ('{"type": "trial_start", "task": "everything"}', "out_of_range"),
    (HUGE, "frame_too_large"),
]


def _error(ws, timeout: float = 5.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = json.loads(ws.recv(timeout=end - time.monotonic()))
        if m["type"] == "error":
            return m
    raise AssertionError("no error message")


def _good_sequence(conn) -> dict:
    conn.hand_pose([0.50, 0.02, 0.55], [0.0, 0.0, 1.0, 0.0])
    conn.step(100)
    conn.gripper(width_m=0.05)
    return conn.step(200)


def test_each_bad_message_gets_its_error_and_changes_nothing(api_url: str) -> None:
    client = ConsoleClient(api_url)
    clean_id = client.create_session(clock="lockstep", seed=2)
    dirty_id = client.create_session(clock="lockstep", seed=2)
    with client.connect(clean_id) as conn:
        conn.take_control()
        conn.step(10)
        clean = _good_sequence(conn)
    ws_url = client.ws_url(dirty_id)
    with connect(ws_url, max_size=None) as ws, client.connect(dirty_id) as conn:
        conn.take_control()
        conn.step(10)
        for raw, code in BAD:
            ws.send(raw)
            err = _error(ws)
            assert err["code"] == code, (raw[:80], err)
            assert err["message"]
        # motion commands from a client without control are refused too
        ws.send(json.dumps({"type": "hand_pose", "position": [0.3, 0.3, 0.3], "wxyz": [1, 0, 0, 0]}))
        assert _error(ws)["code"] == "not_controller"
        ws.send(json.dumps({"type": "take_control"}))
        assert _error(ws)["code"] == "control_taken"
        ws.send(json.dumps({"type": "mode", "mode": "warp_drive"}))
        assert _error(ws)["code"] in ("unknown_mode", "bad_message")
        # the connection is still usable: ping
        ws.send(json.dumps({"type": "ping"}))
        assert json.loads(ws.recv(timeout=5))["type"] == "pong"
        dirty = _good_sequence(conn)
    for key in ("tick", "q", "slave", "master", "hand", "gripper_width_m", "objects", "tau"):
        assert dirty[key] == clean[key], key
    client.delete_session(clean_id)
    client.delete_session(dirty_id)


def test_rate_limit_and_unknown_session(tmp_path: Path) -> None:
    # Its own server with a low limit (20 messages/s, bursts of 20): the excess of 200 pings
    # sent at once is dropped however slowly a loaded machine reads them (it would have to
    # read fewer than 20 a second for the bucket to refill in time).
    rate = 20.0
    with serve_in_thread(SessionManager(data_dir=tmp_path), max_messages_per_s=rate) as url:
        client = ConsoleClient(url)
        sid = client.create_session(clock="lockstep")
        with connect(client.ws_url(sid)) as ws:
            t0 = time.monotonic()
            for _ in range(200):
                ws.send('{"type": "ping"}')
            seen = []
            while True:
                try:
                    m = json.loads(ws.recv(timeout=1.5))
                except TimeoutError:
                    break
                seen.append(m["type"] if m["type"] != "error" else m["code"])
            elapsed = time.monotonic() - t0
            limited = seen.count("rate_limited")
            assert 1 <= limited <= elapsed + 1  # at most one rate_limited error per second
            assert rate <= seen.count("pong") <= rate * (1 + elapsed)
            assert set(seen) <= {"hello", "pong", "rate_limited"}
        client.delete_session(sid)
        with connect(client.ws_url("no-such-session")) as ws:
            m = json.loads(ws.recv(timeout=5))
            assert m["type"] == "error" and m["code"] == "unknown_session"
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=5)
            assert e.value.rcvd is not None and e.value.rcvd.code == 4404
