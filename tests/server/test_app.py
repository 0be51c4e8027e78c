"""App-layer tests of ``server/app.py`` and ``server/client.py`` against a fake session.

The fake implements the ``Session``/``SessionManager`` contract with no simulation, so these
tests check the transport only: REST, frame size, rate limit, close codes, tokens, lockstep and
subscribe semantics, trial messages. End-to-end tests with a real Session live elsewhere.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import uvicorn
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from records.store import Store
from server import protocol as P
from server.app import create_app
from server.client import ClientError, ConsoleClient
from server.errors import (
    BadMessage,
    ControlTaken,
    NotController,
    UnknownScene,
    UnknownSession,
    WrongClock,
)
from server.identity import TokenRequired, is_loopback, require_token_for_host
from server.snapshot import Health, Pose, Snapshot, TrialStatus

_POSE = Pose(position=np.zeros(3), wxyz=np.array([1.0, 0.0, 0.0, 0.0]))
_BASE = Snapshot(
    tick=0,
    t=0.0,
    clock="lockstep",
    mode="teleop",
    q=np.zeros(6),
    slave=_POSE,
    master=_POSE,
    hand=_POSE,
    H=0.0,
    H_terms={},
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
    geom_xpos=np.zeros((0, 3)),
    geom_wxyz=np.zeros((0, 4)),
)
REGIONS = {
    "bin": {"center_m": [0.4, -0.58, 0.1], "half_m": [0.13, 0.13, 0.1]},
    "workspace": {"center_m": [0.55, -0.15, 0.32], "half_m": [0.45, 0.62, 0.42]},
}
MOTION = (P.HandPose, P.HandWrench, P.Clutch, P.Gripper, P.Mode, P.Reset, P.TrialStart, P.TrialStop)


class FakeSession:
    """Contract of server/session.py with no physics: a tick counter and a trial counter."""

    def __init__(self, sid: str, clock: str) -> None:
        self.id = sid
        self.clock = clock
        self.owner: str | None = None
        self.regions = REGIONS
        self.clients: set[str] = set()
        self.controller: str | None = None
        self.handled: list[tuple[str, Any]] = []
        self.disconnected: list[str] = []
        self._n = 0
        self._lock = threading.Lock()
        self._snap = dataclasses.replace(_BASE, clock=clock)
        self._pending_trial_stop = False
        self.listeners: list[Any] = []

    def connect(self) -> str:
        with self._lock:
            self._n += 1
            cid = f"c{self._n}"
            self.clients.add(cid)
            return cid

    def disconnect(self, client_id: str) -> None:
        with self._lock:
            self.clients.discard(client_id)
            self.disconnected.append(client_id)
            if self.controller == client_id:
                self.controller = None

    def handle(self, client_id: str, msg: Any) -> None:
        with self._lock:
            if isinstance(msg, P.TakeControl):
                if self.controller not in (None, client_id) and not msg.override:
                    raise ControlTaken("another client holds control")
                self.controller = client_id
            elif isinstance(msg, MOTION) and self.controller != client_id:
                raise NotController(f"{msg.type}: send take_control first")
            elif isinstance(msg, P.TrialStop):
                self._pending_trial_stop = True
            self.handled.append((client_id, msg))

    def step(self, client_id: str, n: int) -> Snapshot:
        if self.clock != "lockstep":
            raise WrongClock("lockstep only")
        with self._lock:
            s = self._snap
            seq, summary = s.trial_seq, s.trial_summary
            if self._pending_trial_stop:
                self._pending_trial_stop = False
                seq, summary = seq + 1, {"reason": "stopped", "tick": s.tick + n}
            self._snap = dataclasses.replace(
                s,
                tick=s.tick + n,
                t=(s.tick + n) * 1e-3,
                controller=self.controller,
                trial_seq=seq,
                trial_summary=summary,
            )
            return self._snap

    async def step_async(self, client_id: str, n: int) -> Snapshot:
        return self.step(client_id, n)

    def snapshot(self) -> Snapshot:
        return self._snap

    def summary(self) -> dict[str, Any]:
        return {"id": self.id, "clock": self.clock, "tick": self._snap.tick, "owner": self.owner}

    def add_listener(self, fn: Any) -> None:
        self.listeners.append(fn)

    def remove_listener(self, fn: Any) -> None:
        self.listeners.remove(fn)


class FakeManager:
    def __init__(self) -> None:
        self.sessions: dict[str, FakeSession] = {}
        self.started = self.stopped = False
        self.created: list[dict[str, Any]] = []

    def create(
        self, scene: str = "romans_cell", clock: str = "realtime", seed: int = 0, owner: str | None = None
    ) -> Any:
        if scene not in self.scenes():
            raise UnknownScene(f"unknown scene {scene!r}; scenes: {', '.join(self.scenes())}")
        if clock not in ("realtime", "fast", "lockstep"):
            raise BadMessage(f"unknown clock {clock!r}")
        self.created.append({"scene": scene, "clock": clock, "seed": seed})
        sid = f"s{len(self.created)}"
        self.sessions[sid] = FakeSession(sid, clock)
        self.sessions[sid].owner = owner
        return self.sessions[sid]

    def get(self, session_id: str) -> Any:
        try:
            return self.sessions[session_id]
        except KeyError:
            raise UnknownSession(f"no session {session_id!r}") from None

    def list(self) -> list[dict[str, Any]]:
        return [s.summary() for s in self.sessions.values()]

    def delete(self, session_id: str) -> None:
        self.get(session_id)
        del self.sessions[session_id]

    def scenes(self) -> list[str]:
        return ["romans_cell"]

    def start(self) -> None:
        self.started = True

    def stop(self) -> None:
        self.stopped = True


@pytest.fixture
def manager() -> FakeManager:
    return FakeManager()


@pytest.fixture
def client(manager: FakeManager) -> Iterator[TestClient]:
    with TestClient(create_app(manager, token=None, max_messages_per_s=200)) as c:
        yield c


def _hello(ws: Any) -> dict[str, Any]:
    msg = ws.receive_json()
    assert msg["type"] == "hello", msg
    return msg


# ----------------------------------------------------------------------------- REST


def test_lifespan_starts_and_stops_the_manager(manager: FakeManager) -> None:
    with TestClient(create_app(manager, token=None)) as c:
        assert manager.started and not manager.stopped
        assert c.get("/health").json()["status"] == "ok"
    assert manager.stopped


def test_rest_sessions(client: TestClient, manager: FakeManager) -> None:
    assert client.get("/scenes").json() == ["romans_cell"]
    r = client.post("/sessions", json={"scene": "romans_cell", "clock": "lockstep", "seed": 3})
    assert r.status_code == 201
    sid = r.json()["id"]
    assert manager.created[-1] == {"scene": "romans_cell", "clock": "lockstep", "seed": 3}
    assert client.post("/sessions").status_code == 201  # empty body: the manager's defaults
    assert manager.created[-1] == {"scene": "romans_cell", "clock": "realtime", "seed": 0}
    assert [s["id"] for s in client.get("/sessions").json()] == [sid, "s2"]
    assert client.get(f"/sessions/{sid}").json()["clock"] == "lockstep"
    assert client.delete(f"/sessions/{sid}").status_code == 200
    r = client.get(f"/sessions/{sid}")
    assert r.status_code == 404
    assert r.json() == {"type": "error", "code": "unknown_session", "message": f"no session {sid!r}", "of": None}
    assert client.delete("/sessions/nope").status_code == 404


@pytest.mark.parametrize(
    ("body", "status", "code"),
    [
        ({"scene": "romans_cell", "colour": "red"}, 400, "bad_message"),
        ({"clock": "slow"}, 400, "out_of_range"),
        ({"seed": -1}, 400, "out_of_range"),
        ({"seed": "1"}, 400, "bad_message"),
        ({"scene": "mars"}, 400, "unknown_scene"),
    ],
)
def test_rest_create_rejects_bad_bodies(client: TestClient, body: dict[str, Any], status: int, code: str) -> None:
    r = client.post("/sessions", json=body)
    assert r.status_code == status
    assert r.json()["type"] == "error" and r.json()["code"] == code


def test_rest_create_rejects_nan(client: TestClient) -> None:
    r = client.post("/sessions", content=b'{"seed": NaN}', headers={"content-type": "application/json"})
    assert (r.status_code, r.json()["code"]) == (400, "bad_message")


# ----------------------------------------------------------------------------- tokens


def test_token_rest_and_websocket(manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    with TestClient(create_app(manager, token="s3cret")) as c:
        assert c.get("/health").status_code == 200  # health stays open
        r = c.get("/sessions")
        assert (r.status_code, r.json()["code"]) == (401, "unauthorized")
        assert c.get("/sessions", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/sessions", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert c.get("/sessions?token=s3cret").status_code == 200
        with c.websocket_connect("/ws/s1") as ws:
            assert ws.receive_json()["code"] == "unauthorized"
            with pytest.raises(WebSocketDisconnect) as info:
                ws.receive_json()
            assert info.value.code == 4401
        with c.websocket_connect("/ws/s1?token=s3cret") as ws:
            assert _hello(ws)["client_id"] == "c1"


def test_trainee_sessions_are_their_own(tmp_path: Any) -> None:
    """A trainee (server.identity) lists, opens and joins only their own sessions; their
    trial_start records as them, never as another operator nor as a reference."""
    manager = FakeManager()
    manager.store = Store(tmp_path)  # type: ignore[attr-defined]
    ana = manager.store.add_operator("ana")["id"]  # type: ignore[attr-defined]
    manager.store.add_operator("ben")  # type: ignore[attr-defined]
    token = manager.store.issue_token("ana")["token"]  # type: ignore[attr-defined]
    boss = {"Authorization": "Bearer s3cret"}
    me = {"Authorization": f"Bearer {token}"}
    manager.create(clock="realtime")  # the instructor's s1
    with TestClient(create_app(manager, token="s3cret")) as c:
        r = c.post("/sessions", json={"clock": "realtime"}, headers=me)
        assert r.status_code == 201
        mine = r.json()["id"]
        assert manager.sessions[mine].owner == ana
        assert [s["id"] for s in c.get("/sessions", headers=me).json()] == [mine]
        assert len(c.get("/sessions", headers=boss).json()) == 2
        for r in (c.get("/sessions/s1", headers=me), c.delete("/sessions/s1", headers=me)):
            assert (r.status_code, r.json()["code"]) == (403, "forbidden")
        assert "s1" in manager.sessions
        with c.websocket_connect(f"/ws/s1?token={token}") as ws:
            assert ws.receive_json()["code"] == "forbidden"
            with pytest.raises(WebSocketDisconnect) as info:
                ws.receive_json()
            assert info.value.code == 4403
        with c.websocket_connect(f"/ws/{mine}?token={token}") as ws:
            _hello(ws)
            ws.send_json({"type": "take_control"})
            assert ws.receive_json()["type"] == "ack"
            for bad in ({"operator": "ben"}, {"operator": "nobody"}, {"tags": ["reference"]}):
                ws.send_json({"type": "trial_start", "task": "cube", **bad})
                reply = ws.receive_json()
                assert reply["code"] == "forbidden" and reply["of"] == "trial_start", reply
            ws.send_json({"type": "trial_start", "task": "cube", "operator": "ana"})
            assert ws.receive_json()["type"] == "ack"
            ws.send_json({"type": "trial_start", "task": "cube"})
            assert ws.receive_json()["type"] == "ack"
            ws.send_json({"type": "take_control", "override": True})  # a trainee may not take over
            reply = ws.receive_json()
            assert reply["code"] == "forbidden" and reply["of"] == "take_control", reply
            with c.websocket_connect(f"/ws/{mine}?token=s3cret") as boss_ws:  # the instructor joins any session
                _hello(boss_ws)
                boss_ws.send_json({"type": "take_control"})
                assert boss_ws.receive_json()["code"] == "control_taken"
                boss_ws.send_json({"type": "take_control", "override": True})  # and takes over
                assert boss_ws.receive_json()["type"] == "ack"
                assert manager.sessions[mine].controller not in (None, "c1")
        starts = [m for _, m in manager.sessions[mine].handled if isinstance(m, P.TrialStart)]
        assert [m.operator for m in starts] == [ana, ana]  # the refused ones never reached the session


def test_cross_origin_browser_requests_refused_without_token(client: TestClient, manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    evil = {"Origin": "http://evil.example"}
    assert client.post("/sessions", headers=evil).status_code == 401
    assert client.post("/sessions", headers={"Origin": "http://testserver"}).status_code == 201
    with client.websocket_connect("/ws/s1", headers=evil) as ws:
        assert ws.receive_json()["code"] == "unauthorized"
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_json()
        assert info.value.code == 4401


def test_require_token_for_host(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TELEOP_CONSOLE_TOKEN", raising=False)
    for host in ("127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost", "LOCALHOST"):
        assert is_loopback(host)
        assert require_token_for_host(host, None) is None
    for host in ("0.0.0.0", "::", "192.168.1.5", "example.org"):
        assert not is_loopback(host)
        with pytest.raises(TokenRequired, match="TELEOP_CONSOLE_TOKEN"):
            require_token_for_host(host, None)
    assert require_token_for_host("0.0.0.0", "t") == "t"
    monkeypatch.setenv("TELEOP_CONSOLE_TOKEN", "envtok")
    assert require_token_for_host("0.0.0.0", None) == "envtok"
    assert require_token_for_host("0.0.0.0", "t") == "t"


# ----------------------------------------------------------------------------- websocket


def test_unknown_session_closes_4404(client: TestClient) -> None:
    with client.websocket_connect("/ws/nope") as ws:
        msg = ws.receive_json()
        assert (msg["type"], msg["code"]) == ("error", "unknown_session")
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_json()
        assert info.value.code == 4404


def test_frame_too_large_keeps_the_connection(client: TestClient, manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    with client.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        ws.send_text('{"type":"ping","pad":"' + "x" * (64 * 1024) + '"}')
        msg = ws.receive_json()
        assert (msg["type"], msg["code"]) == ("error", "frame_too_large")
        ws.send_bytes(b"\x00" * (64 * 1024 + 1))
        assert ws.receive_json()["code"] == "frame_too_large"
        ws.send_text("é" * (32 * 1024 + 1))  # 64 KiB + 2 bytes of UTF-8
        assert ws.receive_json()["code"] == "frame_too_large"
        ws.send_json({"type": "ping"})
        assert ws.receive_json() == {"type": "pong"}


def test_rate_limit_drops_excess_with_one_error(manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    with TestClient(create_app(manager, token=None, max_messages_per_s=20)) as c, c.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        t0 = time.monotonic()
        for _ in range(60):
            ws.send_text('{"type":"ping"}')
        burst_s = time.monotonic() - t0
        time.sleep(0.15)  # refill >= 2 tokens for the marker
        ws.send_text('{"type":"get_state"}')
        pongs = errors = 0
        while True:
            msg = ws.receive_json()
            if msg["type"] == "state":
                break
            if msg["type"] == "pong":
                pongs += 1
            else:
                assert msg["code"] == "rate_limited"
                errors += 1
        assert 20 <= pongs <= 20 + 20 * burst_s + 1
        assert errors == 1


def test_bad_messages_get_errors_and_the_connection_stays(client: TestClient, manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    with client.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        for raw, code, of in [
            ("{nope", "bad_message", None),
            ('{"type":"step","n":0}', "out_of_range", "step"),
            ('{"type":"hand_pose","position":[0,0,NaN],"wxyz":[1,0,0,0]}', "bad_message", None),
            ('{"type":"hand_pose","position":[0,0,0],"wxyz":[1,0,0,0]}', "not_controller", "hand_pose"),
            ('{"type":"warp"}', "bad_message", "warp"),
        ]:
            ws.send_text(raw)
            msg = ws.receive_json()
            assert (msg["type"], msg["code"], msg["of"]) == ("error", code, of), msg
        ws.send_json({"type": "ping"})
        assert ws.receive_json() == {"type": "pong"}


def test_lockstep_subscribe_and_step(client: TestClient, manager: FakeManager) -> None:
    session = manager.create(clock="lockstep")
    with client.websocket_connect("/ws/s1") as ws:
        hello = _hello(ws)
        assert hello["clock"] == "lockstep" and hello["session_id"] == "s1"
        assert hello["regions"] == REGIONS  # the session's bin and master workspace (additive field)
        P.Hello.model_validate(hello)
        ws.send_json({"type": "subscribe", "rate_hz": 60})
        assert ws.receive_json() == {"type": "ack", "of": "subscribe"}
        state = ws.receive_json()
        assert (state["type"], state["tick"], state["of"]) == ("state", 0, None)
        P.State.model_validate(state)
        ws.send_json({"type": "take_control"})
        assert ws.receive_json() == {"type": "ack", "of": "take_control"}
        ws.send_json({"type": "hand_pose", "position": [0.1, 0, 0.3], "wxyz": [2, 0, 0, 0]})
        ws.send_json({"type": "step", "n": 5})
        state = ws.receive_json()  # the hand pose had no reply; exactly one state per step
        assert (state["type"], state["tick"], state["of"], state["controller"]) == ("state", 5, "step", True)
        ws.send_json({"type": "trial_stop"})
        assert ws.receive_json() == {"type": "ack", "of": "trial_stop"}
        ws.send_json({"type": "step", "n": 1})
        trial = ws.receive_json()  # a trial that ended during the step comes before its state
        assert trial == {"type": "trial", "summary": {"reason": "stopped", "tick": 6}}
        assert ws.receive_json()["tick"] == 6
        ws.send_json({"type": "step", "n": 1})
        assert ws.receive_json()["tick"] == 7  # no second trial message
        ws.send_json({"type": "ping"})
        assert ws.receive_json() == {"type": "pong"}
    hand = [m for _, m in session.handled if isinstance(m, P.HandPose)]
    assert hand[0].wxyz == (1.0, 0.0, 0.0, 0.0)
    assert session.disconnected == ["c1"] and session.controller is None


def test_realtime_subscribe_streams_and_step_is_wrong_clock(client: TestClient, manager: FakeManager) -> None:
    manager.create(clock="realtime")
    with client.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        ws.send_json({"type": "step", "n": 1})
        msg = ws.receive_json()
        assert (msg["code"], msg["of"]) == ("wrong_clock", "step")
        ws.send_json({"type": "subscribe", "rate_hz": 100})
        t0 = time.monotonic()
        kinds = [ws.receive_json()["type"] for _ in range(6)]
        assert kinds[0] == "ack" and kinds[1:] == ["state"] * 5
        assert time.monotonic() - t0 < 1.0
        ws.send_json({"type": "subscribe", "rate_hz": 1})  # re-rate
        ws.send_json({"type": "get_state"})
        got = []
        while not got or got[-1].get("of") != "get_state":
            got.append(ws.receive_json())
        assert {"type": "ack", "of": "subscribe"} in got


def test_control_taken_between_two_clients(client: TestClient, manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    with client.websocket_connect("/ws/s1") as a, client.websocket_connect("/ws/s1") as b:
        _hello(a), _hello(b)
        a.send_json({"type": "take_control"})
        assert a.receive_json()["type"] == "ack"
        b.send_json({"type": "take_control"})
        assert b.receive_json()["code"] == "control_taken"


def test_delete_closes_connected_websockets(client: TestClient, manager: FakeManager) -> None:
    manager.create(clock="lockstep")
    with client.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        assert client.delete("/sessions/s1").status_code == 200
        assert ws.receive_json()["code"] == "unknown_session"
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_json()
        assert info.value.code == 4404


def test_non_finite_state_is_reported_not_sent(client: TestClient, manager: FakeManager) -> None:
    session = manager.create(clock="lockstep")
    session._snap = dataclasses.replace(session._snap, H=float("nan"))
    with client.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        ws.send_json({"type": "get_state"})
        msg = ws.receive_json()
        assert (msg["type"], msg["code"], msg["of"]) == ("error", "internal", "get_state")


# ----------------------------------------------------------------------------- the client


@pytest.fixture(scope="module")
def server_url() -> Iterator[tuple[str, FakeManager]]:
    """A real uvicorn on a free loopback port, serving the app over a fake manager."""
    mgr = FakeManager()
    config = uvicorn.Config(create_app(mgr, token="tok"), host="127.0.0.1", port=0, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 5
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield f"http://127.0.0.1:{port}", mgr
    server.should_exit = True
    thread.join(5)


def test_client_end_to_end_over_a_fake_session(server_url: tuple[str, FakeManager]) -> None:
    url, mgr = server_url
    with pytest.raises(ClientError) as info:
        ConsoleClient(url).create_session()
    assert (info.value.code, info.value.status) == ("unauthorized", 401)
    client = ConsoleClient(url, token="tok")
    assert client.health()["status"] == "ok"
    assert client.scenes() == ["romans_cell"]
    with pytest.raises(ClientError) as info:
        client.create_session(scene="mars")
    assert info.value.code == "unknown_scene"
    sid = client.create_session(seed=2)
    assert mgr.created[-1] == {"scene": "romans_cell", "clock": "lockstep", "seed": 2}
    with client.connect(sid) as conn, client.connect(sid) as other:
        assert conn.clock == "lockstep" and conn.regions == REGIONS
        assert conn.request_state()["tick"] == 0
        conn.hand_pose([0.1, 0.0, 0.2], [1, 0, 0, 0])  # not the controller yet: async error
        conn.take_control()
        with pytest.raises(ClientError) as info:
            other.take_control()
        assert info.value.code == "control_taken"
        conn.gripper(command="close")
        conn.trial_stop()
        state = conn.step(10)
        assert (state["tick"], state["controller"]) == (10, True)
        assert conn.trials == [{"reason": "stopped", "tick": 10}]
        assert conn.expect_error(0.5)["code"] == "not_controller"
        with pytest.raises(TimeoutError):
            conn.expect_error(0.05)
        with pytest.raises(ClientError) as info:
            conn.step(0)
        assert info.value.code == "out_of_range"
        conn.subscribe(30)
        assert conn.recv(1.0)["type"] == "state"  # lockstep: one state on subscribe
        assert conn.ping() < 1.0
        conn.send({"type": "hand_pose", "position": [0, 0, 0], "wxyz": [0, 0, 0, 0]})
        assert conn.expect_error(1.0, code="out_of_range")["of"] == "hand_pose"
    with pytest.raises(ClientError) as info:
        client.connect("nope")
    assert info.value.code == "unknown_session"
    client.delete_session(sid)
    assert client.list_sessions() == []


def test_numpy_values_in_a_trial_summary_are_sent(client: TestClient, manager: FakeManager) -> None:
    session = manager.create(clock="lockstep")
    with client.websocket_connect("/ws/s1") as ws:
        _hello(ws)
        session._snap = dataclasses.replace(
            session._snap, trial_seq=1, trial_summary={"t": np.float64(1.5), "n": np.int64(2)}
        )
        ws.send_json({"type": "get_state"})
        assert ws.receive_json() == {"type": "trial", "summary": {"t": 1.5, "n": 2}}
        assert ws.receive_json()["of"] == "get_state"


def test_a_mode_entry_reading_records_does_not_stall_the_other_connections(
    client: TestClient, manager: FakeManager
) -> None:
    """Entering a mode may read many trial records (its demonstrations): it is handled on a worker
    thread, so another connection's ping is answered while it runs (on the event loop it would wait)."""
    import threading

    session = manager.create(clock="lockstep")
    entered, gate = threading.Event(), threading.Event()
    released: list[bool] = []
    plain = session.handle

    def slow_handle(client_id: str, msg: Any) -> None:
        if isinstance(msg, P.Mode):
            entered.set()
            released.append(gate.wait(timeout=20.0))  # until the other connection was answered
        plain(client_id, msg)

    session.handle = slow_handle  # type: ignore[method-assign]
    with client.websocket_connect("/ws/s1") as a, client.websocket_connect("/ws/s1") as b:
        _hello(a), _hello(b)
        a.send_json({"type": "take_control"})
        assert a.receive_json()["type"] == "ack"
        a.send_json({"type": "mode", "mode": "teleop"})
        assert entered.wait(timeout=20.0)
        b.send_json({"type": "ping"})
        assert b.receive_json()["type"] == "pong"
        gate.set()
        assert a.receive_json() == {"type": "ack", "of": "mode"}
    assert released == [True]
