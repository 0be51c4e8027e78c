"""Unit tests of the wire protocol: every good message parses, every bad kind gets its code."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from server import errors, protocol
from server.protocol import (
    ERROR_CODES,
    Ack,
    Clutch,
    EStop,
    GetState,
    Gripper,
    HandPose,
    HandWrench,
    Mode,
    Ping,
    PlanReset,
    ReleaseControl,
    Reset,
    Scan,
    SelectObject,
    State,
    Step,
    Subscribe,
    TakeControl,
    TrialStart,
    TrialStop,
    Tune,
    parse_client_message,
)
from server.snapshot import Health, Pose, Snapshot, TrialStatus

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _mode_names(monkeypatch: pytest.MonkeyPatch) -> None:
    """The protocol reads ``server.modes.MODE_NAMES`` lazily; pin it for these unit tests."""
    stub = types.ModuleType("server.modes")
    stub.MODE_NAMES = ("teleop", "guided")  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "server.modes", stub)


GOOD = [
    ({"type": "take_control"}, TakeControl),
    ({"type": "release_control"}, ReleaseControl),
    ({"type": "ping"}, Ping),
    ({"type": "hand_pose", "position": [0.4, -0.1, 0.3], "wxyz": [1, 0, 0, 0]}, HandPose),
    ({"type": "hand_pose", "position": [10, -10, 0], "wxyz": [0, 0, 0, 2]}, HandPose),
    ({"type": "hand_wrench", "force": [0, 0, -200], "torque": [20, 0, 0]}, HandWrench),
    ({"type": "clutch", "engaged": True}, Clutch),
    ({"type": "gripper", "command": "open"}, Gripper),
    ({"type": "gripper", "command": "close"}, Gripper),
    ({"type": "gripper", "width_m": 0}, Gripper),
    ({"type": "gripper", "width_m": 0.1}, Gripper),
    ({"type": "mode", "mode": "teleop"}, Mode),
    ({"type": "estop", "engaged": False}, EStop),
    ({"type": "reset"}, Reset),
    ({"type": "reset", "seed": 7}, Reset),
    ({"type": "trial_start", "task": "cube"}, TrialStart),
    ({"type": "trial_start", "task": "all"}, TrialStart),
    ({"type": "trial_start", "exercise": "seed-t-cube", "tags": ["demonstration", "reference"]}, TrialStart),
    ({"type": "trial_stop"}, TrialStop),
    ({"type": "subscribe", "rate_hz": 1}, Subscribe),
    ({"type": "subscribe", "rate_hz": 120.0}, Subscribe),
    ({"type": "step", "n": 1}, Step),
    ({"type": "step", "n": 100000}, Step),
    ({"type": "get_state"}, GetState),
    ({"type": "reset", "objects": ["wooden_cube"]}, Reset),
    ({"type": "select_object", "object": "wooden_cube"}, SelectObject),
    ({"type": "tune", "params": {"rho_p_N": 3, "guidance_variant": "continuous", "guidance_fade": False}}, Tune),
    ({"type": "scan"}, Scan),
    ({"type": "plan_reset"}, PlanReset),
    ({"type": "mode_substate", "substate": "demonstrate"}, protocol.ModeSubstate),
    ({"type": "reset", "seed": 0, "fixture": "box"}, Reset),
]


@pytest.mark.parametrize(("obj", "cls"), GOOD)
def test_good_messages_parse(obj: dict, cls: type) -> None:
    text = json.dumps(obj)
    for raw in (text, text.encode()):
        msg = parse_client_message(raw)
        assert type(msg) is cls
        assert msg.type == obj["type"]


def test_every_client_message_has_a_good_example() -> None:
    assert {cls for _, cls in GOOD} == set(protocol.CLIENT_MESSAGES)


def test_quaternion_is_normalised_and_ints_become_floats() -> None:
    msg = parse_client_message('{"type":"hand_pose","position":[1,2,3],"wxyz":[0,0,0,2]}')
    assert isinstance(msg, HandPose)
    assert msg.wxyz == (0.0, 0.0, 0.0, 1.0)
    assert all(type(c) is float for c in msg.position)


def test_models_accept_lists_and_numpy_from_python() -> None:
    msg = HandPose(position=np.array([0.1, 0.2, 0.3]), wxyz=[1, 0, 0, 0])  # type: ignore[arg-type]
    assert msg.position == (0.1, 0.2, 0.3)


BAD = [
    # mode learned's
    ('{"type": "mode_substate"}', "bad_message"),
    ('{"type": "mode_substate", "substate": ""}', "bad_message"),
    ('{"type": "reset", "fixture": "table"}', "out_of_range"),
    # the issue-3 messages
    ('{"type": "tune", "params": {}}', "bad_message"),
    ('{"type": "tune", "params": {"rho_p_N": NaN}}', "bad_message"),
    ('{"type": "tune", "params": {"rho_p_N": [1]}}', "bad_message"),
    ('{"type": "tune"}', "bad_message"),
    ('{"type": "select_object"}', "bad_message"),
    ('{"type": "select_object", "object": ""}', "bad_message"),
    ('{"type": "select_object", "object": 3}', "bad_message"),
    ('{"type": "reset", "objects": []}', "bad_message"),
    ('{"type": "reset", "objects": "wooden_cube"}', "bad_message"),
    ('{"type": "scan", "now": true}', "bad_message"),
    # malformed JSON / not an object / type
    ("{", "bad_message"),
    ("", "bad_message"),
    ("[1, 2]", "bad_message"),
    ('"ping"', "bad_message"),
    ("{}", "bad_message"),
    ('{"type": 3}', "bad_message"),
    ('{"type": "fly"}', "bad_message"),
    ('{"type": "ping", "type": "ping"}', "bad_message"),
    (b"\xff\xfe", "bad_message"),
    ("[" * 100_000 + "]" * 100_000, "bad_message"),
    # unknown fields
    ('{"type": "ping", "id": 1}', "bad_message"),
    ('{"type": "step", "n": 1, "m": 2}', "bad_message"),
    # wrong types
    ('{"type": "step", "n": 1.0}', "bad_message"),
    ('{"type": "step", "n": "3"}', "bad_message"),
    ('{"type": "step", "n": true}', "bad_message"),
    ('{"type": "clutch", "engaged": 1}', "bad_message"),
    ('{"type": "clutch"}', "bad_message"),
    ('{"type": "subscribe", "rate_hz": "10"}', "bad_message"),
    ('{"type": "hand_pose", "position": [0, "0", 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [0, true, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": {"x": 0}, "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "gripper", "command": 1}', "bad_message"),
    ('{"type": "mode", "mode": 1}', "bad_message"),
    ('{"type": "reset", "seed": 1.5}', "bad_message"),
    # wrong shapes
    ('{"type": "hand_pose", "position": [0, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [0, 0, 0, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [0, 0, 0], "wxyz": [1, 0, 0]}', "bad_message"),
    ('{"type": "hand_wrench", "force": [0, 0, 0], "torque": [[0], 0, 0]}', "bad_message"),
    ('{"type": "gripper"}', "bad_message"),
    ('{"type": "gripper", "command": "open", "width_m": 0.05}', "bad_message"),
    # non-finite
    ('{"type": "hand_pose", "position": [NaN, 0, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [Infinity, 0, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [-Infinity, 0, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "hand_pose", "position": [1e999, 0, 0], "wxyz": [1, 0, 0, 0]}', "bad_message"),
    ('{"type": "subscribe", "rate_hz": -1e999}', "bad_message"),
    ('{"type": "step", "n": 1' + "0" * 5000 + "}", "bad_message"),
    # out of range
    ('{"type": "hand_pose", "position": [10.01, 0, 0], "wxyz": [1, 0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_pose", "position": [0, 0, -11], "wxyz": [1, 0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_pose", "position": [0, 0, 0], "wxyz": [0, 0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_pose", "position": [0, 0, 0], "wxyz": [0.49, 0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_pose", "position": [0, 0, 0], "wxyz": [2, 0.1, 0, 0]}', "out_of_range"),
    ('{"type": "hand_wrench", "force": [150, 150, 0], "torque": [0, 0, 0]}', "out_of_range"),
    ('{"type": "hand_wrench", "force": [0, 0, 0], "torque": [0, 0, -20.5]}', "out_of_range"),
    ('{"type": "gripper", "width_m": -0.001}', "out_of_range"),
    ('{"type": "gripper", "width_m": 0.11}', "out_of_range"),
    ('{"type": "gripper", "command": "half"}', "out_of_range"),
    ('{"type": "reset", "seed": -1}', "out_of_range"),
    ('{"type": "reset", "seed": 9223372036854775808}', "out_of_range"),
    ('{"type": "trial_start", "task": "sphere"}', "out_of_range"),
    ('{"type": "subscribe", "rate_hz": 0.5}', "out_of_range"),
    ('{"type": "subscribe", "rate_hz": 121}', "out_of_range"),
    ('{"type": "step", "n": 0}', "out_of_range"),
    ('{"type": "step", "n": 100001}', "out_of_range"),
    # unknown mode
    ('{"type": "mode", "mode": "warp"}', "unknown_mode"),
]


@pytest.mark.parametrize(("raw", "code"), BAD)
def test_bad_messages_get_their_code(raw: str | bytes, code: str) -> None:
    with pytest.raises(errors.ConsoleError) as info:
        parse_client_message(raw)
    assert info.value.code == code, info.value.message
    assert info.value.message


def test_error_classes_match_codes() -> None:
    with pytest.raises(errors.BadMessage):
        parse_client_message('{"type": "ping", "x": 1}')
    with pytest.raises(errors.OutOfRange):
        parse_client_message('{"type": "step", "n": 0}')


@pytest.mark.parametrize(
    ("raw", "words"),
    [
        ('{"type": "step", "n": 0}', ["step.n", "[1, 100000]", "got 0"]),
        ('{"type": "hand_pose", "position": [0, 0, 12], "wxyz": [1, 0, 0, 0]}', ["hand_pose.position[2]", "[-10, 10]"]),
        ('{"type": "hand_pose", "position": [0, 0, 0], "wxyz": [0.1, 0, 0, 0]}', ["hand_pose.wxyz", "[0.5, 2]"]),
        ('{"type": "hand_wrench", "force": [300, 0, 0], "torque": [0, 0, 0]}', ["hand_wrench.force", "200"]),
        ('{"type": "ping", "extra": 1}', ["ping.extra", "unknown field"]),
        ('{"type": "fly"}', ["'fly'", "hand_pose", "step"]),
        ('{"type": "mode", "mode": "warp"}', ["'warp'", "teleop, guided"]),
        ('{"type": "gripper", "width_m": 1}', ["gripper.width_m", "[0, 0.10]"]),
        ('{"type": "x", "v": NaN}', ["NaN", "finite"]),
    ],
)
def test_messages_name_the_field_and_the_allowed_range(raw: str, words: list[str]) -> None:
    with pytest.raises(errors.ConsoleError) as info:
        parse_client_message(raw)
    for w in words:
        assert w in info.value.message, info.value.message


def test_decode_checks_finiteness_after_parsing(monkeypatch: pytest.MonkeyPatch) -> None:
    # Even if a float slipped through the parse hooks, the post-parse walk catches it.
    monkeypatch.setattr(protocol, "_parse_float", float)
    with pytest.raises(errors.BadMessage, match=r"position\[0\]"):
        protocol.decode_json('{"position": [1e999]}')


def test_error_code_table_is_complete() -> None:
    codes = {
        cls.code for cls in vars(errors).values() if isinstance(cls, type) and issubclass(cls, errors.ConsoleError)
    }
    assert codes <= set(ERROR_CODES)
    assert set(ERROR_CODES) == set(protocol.ErrorCode.__args__)  # type: ignore[attr-defined]
    assert set(protocol.ACKED_TYPES) == set(Ack.model_fields["of"].annotation.__args__)  # type: ignore[union-attr]


def test_create_session_request() -> None:
    assert protocol.parse_create_request(b"").model_dump() == {
        "scene": None,
        "clock": None,
        "seed": None,
        "objects": None,
        "mode": None,
        "scan": None,
    }
    req = protocol.parse_create_request(b'{"scene": "romans_cell", "clock": "fast", "seed": 3}')
    assert (req.scene, req.clock, req.seed) == ("romans_cell", "fast", 3)
    req = protocol.parse_create_request(b'{"objects": ["wooden_cube"], "mode": "guided", "scan": true}')
    assert (req.objects, req.mode, req.scan) == (("wooden_cube",), "guided", True)
    for body, code in [
        (b'{"sceen": "x"}', "bad_message"),
        (b'{"clock": "slow"}', "out_of_range"),
        (b'{"seed": -2}', "out_of_range"),
        (b'{"objects": []}', "bad_message"),
        (b'{"scan": 1}', "bad_message"),
        (b"[]", "bad_message"),
    ]:
        with pytest.raises(errors.ConsoleError) as info:
            protocol.parse_create_request(body)
        assert info.value.code == code


def make_snapshot(**over: object) -> Snapshot:
    pose = Pose(position=np.zeros(3), wxyz=np.array([1.0, 0, 0, 0]))
    fields: dict[str, object] = dict(
        tick=0,
        t=0.0,
        clock="lockstep",
        mode="teleop",
        q=np.zeros(6),
        slave=pose,
        master=pose,
        hand=pose,
        H=0.0,
        H_terms={"joint_limits": 0.0},
        tau_c=np.zeros(6),
        tau=np.zeros(6),
        vibration=np.zeros(4),
        gripper_width_m=0.08,
        clutch=False,
        estop=False,
        controller=None,
        watchdog_hold=False,
        trial=TrialStatus(),
        health=Health(),
        geom_xpos=np.zeros((1, 3)),
        geom_wxyz=np.zeros((1, 4)),
        objects={"cube": pose},
    )
    fields.update(over)
    return Snapshot(**fields)  # type: ignore[arg-type]


def test_state_model_matches_snapshot_state_message() -> None:
    msg = make_snapshot(controller="c1").state_message("c1")
    msg["of"] = "step"
    state = State.model_validate(msg)
    assert state.controller and state.controlled
    assert set(State.model_fields) == set(msg)


def test_schema_covers_every_message() -> None:
    schema = protocol.export_json_schema()
    defs = schema["$defs"]
    for cls in (*protocol.CLIENT_MESSAGES, *protocol.SERVER_MESSAGES):
        assert cls.__name__ in defs
        assert defs[cls.__name__]["required"][0] == "type"
    assert math.isfinite(defs["HandWrench"]["properties"]["force"]["maxItems"])


def test_committed_schema_is_current() -> None:
    committed = (ROOT / "docs" / "protocol.schema.json").read_text(encoding="utf-8")
    assert committed == protocol.schema_text(), (
        "regenerate: python -m server.protocol --schema > docs/protocol.schema.json"
    )


def test_schema_cli() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "server.protocol", "--schema"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert json.loads(out) == protocol.export_json_schema()
