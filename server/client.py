"""A small synchronous Python client of the console API (``docs/protocol.md``).

Example (lockstep, deterministic)::

    with ConsoleClient("http://127.0.0.1:8000") as client:
        sid = client.create_session(clock="lockstep", seed=0)
        with client.connect(sid) as conn:
            conn.take_control()
            conn.hand_pose([0.4, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0])
            state = conn.step(100)          # exactly one state per step
            print(state["slave"]["position"], conn.errors)

Every message the server sends is either returned to the caller or kept: ``error``
messages that no helper was waiting for go to ``conn.errors`` (see ``expect_error``),
every ``trial`` summary goes to ``conn.trials``, the newest ``state`` to ``conn.last_state``,
anything else to the queue that ``recv`` reads first.

REST goes through ``urllib`` (stdlib), the websocket through ``websockets.sync.client``.
Environment proxies are ignored: the console is usually on this machine or on a lab LAN.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.parse
import urllib.request
from collections import deque
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection
from websockets.sync.client import connect as ws_connect

from server.errors import ConsoleError

DEFAULT_URL = "http://127.0.0.1:8000"


SLOW_CALL_TIMEOUT_S = 120.0  # creating or deleting a session (a cell process starts or stops)


class ClientError(ConsoleError):
    """The server answered with an error (``code`` as in docs/protocol.md).

    ``code`` is a server error code, or ``"closed"`` when the connection closed
    (``close_code`` then holds the websocket close code, e.g. 4404, 4401). Under the server
    layer's one root, :class:`server.errors.ConsoleError`.
    """

    def __init__(
        self,
        code: str,
        message: str,
        *,
        status: int | None = None,
        close_code: int | None = None,
        of: str | None = None,
    ) -> None:
        super().__init__(f"{code}: {message}", code=code)
        self.message = message
        self.status = status
        self.close_code = close_code
        self.of = of

    @classmethod
    def from_message(cls, msg: dict[str, Any]) -> ClientError:
        return cls(str(msg.get("code")), str(msg.get("message")), of=msg.get("of"))


class ClientUsageError(ClientError, ValueError):
    """A call that would send a malformed message (code ``bad_message``); raised before anything is sent."""

    def __init__(self, message: str) -> None:
        super().__init__("bad_message", message)


def _floats(v: Sequence[float], n: int, name: str) -> list[float]:
    out = [float(x) for x in v]
    if len(out) != n:
        raise ClientUsageError(f"{name} needs {n} numbers, got {len(out)}")
    return out


class ConsoleConnection:
    """One websocket connection to one session (from ``ConsoleClient.connect``).

    Attributes:
        session_id, client_id, clock: from the server's ``hello``.
        regions: the session's ``bin`` and master ``workspace`` boxes from the ``hello``
            (``{"bin": {"center_m": [3], "half_m": [3]}, "workspace": {...}}``, m, W), or None
            from a server that does not send them.
        errors: ``error`` messages not yet consumed by a helper, oldest first.
        trials: every ``trial`` summary received (dicts), oldest first.
        last_state: the newest ``state`` message received, or None.
        grasps: the newest ``grasps`` message (grasp candidates), or None.
        plan: the newest ``plan`` message (mode integral's trajectory), or None; ``plans`` keeps
            the last 1,000 (clear it to collect new ones); learned_path: the newest
            ``learned_path`` message (mode learned's fitted distribution), or None; coaching_path:
            the newest ``coaching_path`` (mode coaching's learned path), or None.
    """

    def __init__(self, ws: ClientConnection, *, timeout: float = 10.0) -> None:
        self._ws = ws
        self.timeout = timeout
        self.errors: list[dict[str, Any]] = []
        self.trials: list[dict[str, Any]] = []
        self.last_state: dict[str, Any] | None = None
        self.grasps: dict[str, Any] | None = None  # the newest ``grasps`` message
        self.plan: dict[str, Any] | None = None  # the newest ``plan`` message (mode integral)
        self.plans: deque[dict[str, Any]] = deque(maxlen=1000)  # recent ones, oldest first
        self.learned_path: dict[str, Any] | None = None  # the newest ``learned_path`` (mode learned)
        self.coaching_path: dict[str, Any] | None = None  # the newest ``coaching_path`` (mode coaching)
        self._pending: deque[dict[str, Any]] = deque(maxlen=10_000)
        hello = self._read(timeout)
        if hello.get("type") == "error":
            self.close()
            raise ClientError.from_message(hello)
        if hello.get("type") != "hello":
            self.close()
            raise ClientError("bad_message", f"expected a hello message, got {hello!r}")
        self.hello = hello
        self.session_id: str = hello["session_id"]
        self.client_id: str = hello["client_id"]
        self.clock: str = hello["clock"]
        self.regions: dict[str, Any] | None = hello.get("regions")

    # --- raw I/O -----------------------------------------------------------------------

    def send(self, msg: dict[str, Any]) -> None:
        """Send one message (a JSON object with a ``type``)."""
        try:
            self._ws.send(json.dumps(msg, allow_nan=False))
        except ConnectionClosed as e:
            raise self._closed_error(e) from None

    def _closed_error(self, e: ConnectionClosed) -> ClientError:
        rcvd = e.rcvd
        code = rcvd.code if rcvd is not None else None
        reason = rcvd.reason if rcvd is not None else ""
        return ClientError("closed", f"connection closed ({code} {reason})".strip(), close_code=code)

    def _read(self, timeout: float | None) -> dict[str, Any]:
        try:
            raw = self._ws.recv(timeout=timeout)
        except ConnectionClosed as e:
            raise self._closed_error(e) from None
        msg: dict[str, Any] = json.loads(raw)
        if msg.get("type") == "trial":
            self.trials.append(msg.get("summary") or {})
        elif msg.get("type") == "state":
            self.last_state = msg
        elif msg.get("type") == "grasps":
            self.grasps = msg
        elif msg.get("type") == "plan":
            self.plan = msg
            self.plans.append(msg)
        elif msg.get("type") == "learned_path":
            self.learned_path = msg
        elif msg.get("type") == "coaching_path":
            self.coaching_path = msg
        return msg

    def recv(self, timeout: float | None = None) -> dict[str, Any]:
        """The next message of any type (queued ones first).

        Raises:
            TimeoutError: nothing arrived within ``timeout`` s (default ``self.timeout``).
        """
        if self._pending:
            return self._pending.popleft()
        return self._read(self.timeout if timeout is None else timeout)

    def _wait(self, want: Callable[[dict[str, Any]], bool], timeout: float | None, what: str) -> dict[str, Any]:
        """Read until ``want(msg)``; keep everything else (errors, states, acks...)."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        for i, msg in enumerate(self._pending):
            if want(msg):
                del self._pending[i]
                return msg
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {what} within the timeout")
            msg = self._read(left)
            if want(msg):
                return msg
            kind = msg.get("type")
            if kind == "error":
                self.errors.append(msg)
            elif kind not in ("state", "trial", "grasps", "plan"):
                self._pending.append(msg)

    def _request(self, msg: dict[str, Any], reply: str, timeout: float | None) -> dict[str, Any]:
        """Send ``msg`` and wait for ``reply`` (or ``ack`` of it) or an error of it."""
        kind = msg["type"]
        self.send(msg)

        def want(m: dict[str, Any]) -> bool:
            t = m.get("type")
            if t == "error":
                return m.get("of") == kind
            if t == "ack":
                return reply == "ack" and m.get("of") == kind
            if t == "state":
                return reply == "state" and m.get("of") == kind
            return t == reply

        got = self._wait(want, timeout, f"reply to {kind}")
        if got.get("type") == "error":
            raise ClientError.from_message(got)
        return got

    def expect_error(self, timeout: float = 1.0, code: str | None = None) -> dict[str, Any]:
        """The oldest unconsumed ``error`` (with ``code``, if given), waiting up to ``timeout`` s.

        Raises:
            TimeoutError: none arrived.
        """
        for i, e in enumerate(self.errors):
            if code is None or e.get("code") == code:
                return self.errors.pop(i)
        return self._wait(
            lambda m: m.get("type") == "error" and (code is None or m.get("code") == code),
            timeout,
            f"error {code or ''}".strip(),
        )

    # --- requests with a reply ---------------------------------------------------------

    def ping(self, timeout: float | None = None) -> float:
        """Round-trip time, s."""
        t0 = time.perf_counter()
        self._request({"type": "ping"}, "pong", timeout)
        return time.perf_counter() - t0

    def request_state(self, timeout: float | None = None) -> dict[str, Any]:
        """The session's latest ``state`` (any clock)."""
        return self._request({"type": "get_state"}, "state", timeout)

    def step(self, n: int = 1, timeout: float | None = None) -> dict[str, Any]:
        """Lockstep: advance ``n`` ticks (1 ms each) and return the ``state`` after them.

        ``trial`` messages that arrive go to ``self.trials``.

        Raises:
            ClientError: the server refused the step (``wrong_clock``, ``out_of_range``...).
        """
        wait = (10.0 + 1e-3 * n) if timeout is None else timeout
        return self._request({"type": "step", "n": int(n)}, "state", wait)

    def take_control(self, timeout: float | None = None) -> None:
        """Raises ClientError(``control_taken``) when another client holds control."""
        self._request({"type": "take_control"}, "ack", timeout)

    def release_control(self, timeout: float | None = None) -> None:
        self._request({"type": "release_control"}, "ack", timeout)

    def mode(
        self, name: str, timeout: float | None = None, *, dataset: str | None = None, dataset_version: int | None = None
    ) -> None:
        """Switch mode; modes learned and coaching on a store dataset's trials when ``dataset`` is given."""
        msg: dict[str, Any] = {"type": "mode", "mode": name}
        if dataset is not None:
            msg["dataset"] = dataset
        if dataset_version is not None:
            msg["dataset_version"] = dataset_version
        self._request(msg, "ack", timeout)

    def estop(self, engaged: bool = True, timeout: float | None = None) -> None:
        self._request({"type": "estop", "engaged": bool(engaged)}, "ack", timeout)

    def reset(
        self,
        seed: int | None = None,
        objects: Sequence[str] | None = None,
        timeout: float | None = None,
        fixture: str | None = None,
        bin_offset_m: Sequence[float] | None = None,
    ) -> None:
        """Reset the cell; ``objects``: the objects on the table (the others leave the cell);
        ``fixture``: ``"box"`` stands the wooden cube on a 16 cm box; ``bin_offset_m`` (dx, dy)
        moves the bin from its place."""
        msg: dict[str, Any] = {"type": "reset"}
        if fixture is not None:
            msg["fixture"] = fixture
        if bin_offset_m is not None:
            msg["bin_offset_m"] = [float(v) for v in bin_offset_m]
        if seed is not None:
            msg["seed"] = int(seed)
        if objects is not None:
            msg["objects"] = [str(o) for o in objects]
        self._request(msg, "ack", timeout)

    def select_object(self, name: str, timeout: float | None = None) -> None:
        """Mode fixed: the object the approach axis points at."""
        self._request({"type": "select_object", "object": name}, "ack", timeout)

    def tune(self, params: dict[str, float | bool | str], timeout: float | None = None) -> None:
        """Change gains/thresholds live (names and ranges: ``GET /tunables``)."""
        self._request({"type": "tune", "params": dict(params)}, "ack", timeout)

    def plan_reset(self, timeout: float | None = None) -> None:
        """Mode integral: plan a new approach trajectory from the gripper's pose (a ``plan`` follows)."""
        self._request({"type": "plan_reset"}, "ack", timeout)

    def scan(self, timeout: float | None = None) -> None:
        """Rescan the cell; the new candidates arrive as a ``grasps`` message (lockstep: after a step)."""
        self._request({"type": "scan"}, "ack", 120.0 if timeout is None else timeout)

    def wait_grasps(self, timeout: float = 120.0) -> dict[str, Any]:
        """The newest ``grasps`` message with status ``ready`` (or ``failed``), waiting for it."""
        if self.grasps is not None and self.grasps.get("status") in ("ready", "failed"):
            return self.grasps
        return self._wait(
            lambda m: m.get("type") == "grasps" and m.get("status") in ("ready", "failed"), timeout, "grasps"
        )

    def trial_start(self, task: str = "cube", timeout: float | None = None) -> None:
        self._request({"type": "trial_start", "task": task}, "ack", timeout)

    def trial_stop(self, timeout: float | None = None) -> None:
        """Stop the trial; its summary arrives later in ``self.trials``."""
        self._request({"type": "trial_stop"}, "ack", timeout)

    def subscribe(self, rate_hz: float, timeout: float | None = None) -> None:
        """Stream states at ``rate_hz`` (realtime/fast); in lockstep, one state now.

        Streamed states update ``self.last_state`` and are returned by ``recv``.
        """
        self._request({"type": "subscribe", "rate_hz": float(rate_hz)}, "ack", timeout)

    # --- fire-and-forget motion commands (errors land in self.errors) -------------------

    def hand_pose(self, position: Sequence[float], wxyz: Sequence[float]) -> None:
        """The hand pose in the world frame: position (3,) m, quaternion wxyz (4,)."""
        self.send({"type": "hand_pose", "position": _floats(position, 3, "position"), "wxyz": _floats(wxyz, 4, "wxyz")})

    def hand_wrench(self, force: Sequence[float], torque: Sequence[float]) -> None:
        """A hand wrench in the world frame: force (3,) N, torque (3,) N·m."""
        self.send({"type": "hand_wrench", "force": _floats(force, 3, "force"), "torque": _floats(torque, 3, "torque")})

    def clutch(self, engaged: bool) -> None:
        """``True`` decouples master and slave."""
        self.send({"type": "clutch", "engaged": bool(engaged)})

    def gripper(self, command: str | None = None, width_m: float | None = None) -> None:
        """``command`` "open"/"close", or ``width_m`` in [0, 0.10] (exactly one)."""
        if (command is None) == (width_m is None):
            raise ClientUsageError("give exactly one of command and width_m")
        msg: dict[str, Any] = {"type": "gripper"}
        if command is not None:
            msg["command"] = command
        else:
            msg["width_m"] = float(width_m)  # type: ignore[arg-type]
        self.send(msg)

    # --- lifetime ----------------------------------------------------------------------

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> ConsoleConnection:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class ConsoleClient:
    """REST calls and websocket connections to one console server."""

    def __init__(self, base_url: str = DEFAULT_URL, token: str | None = None, *, timeout: float = 10.0) -> None:
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout = timeout
        self._opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))

    # --- REST --------------------------------------------------------------------------

    def _headers(self) -> dict[str, str]:
        headers = {"Accept": "application/json"}
        if self.token is not None:
            headers["Authorization"] = f"Bearer {self.token}"
        return headers

    def request(
        self, method: str, path: str, body: dict[str, Any] | None = None, *, timeout: float | None = None
    ) -> Any:
        """One REST call; returns the decoded JSON body (``timeout``: this call's, else the client's).

        Raises:
            ClientError: the server answered 4xx/5xx (``status`` set) or could not be reached.
        """
        data = None
        headers = self._headers()
        if body is not None:
            data = json.dumps(body, allow_nan=False).encode()
            headers["Content-Type"] = "application/json"
        req = urllib.request.Request(self.base_url + path, data=data, method=method, headers=headers)
        try:
            with self._opener.open(req, timeout=self.timeout if timeout is None else timeout) as resp:
                payload = resp.read()
        except urllib.error.HTTPError as e:
            text = e.read().decode("utf-8", "replace")
            try:
                err = json.loads(text)
                code, message = str(err["code"]), str(err["message"])
            except (ValueError, KeyError, TypeError):
                code, message = "http_error", text[:500]
            raise ClientError(code, message, status=e.code) from None
        except urllib.error.URLError as e:
            raise ClientError("unreachable", f"{self.base_url}: {e.reason}") from None
        return json.loads(payload) if payload else None

    def health(self) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", "/health")
        return result

    def scenes(self) -> list[str]:
        result: list[str] = self.request("GET", "/scenes")
        return result

    def list_sessions(self) -> list[dict[str, Any]]:
        result: list[dict[str, Any]] = self.request("GET", "/sessions")
        return result

    def get_session(self, session_id: str) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", f"/sessions/{_quote(session_id)}")
        return result

    def create_session(
        self,
        scene: str | None = None,
        clock: str = "lockstep",
        seed: int = 0,
        *,
        objects: Sequence[str] | None = None,
        mode: str | None = None,
        scan: bool | None = None,
    ) -> str:
        """Create a session and return its id (``scene=None``: the server's default).

        ``objects``: the objects on the table (default all); ``scan``: scan and detect grasps now.
        """
        body: dict[str, Any] = {"clock": clock, "seed": int(seed)}
        if scene is not None:
            body["scene"] = scene
        if objects is not None:
            body["objects"] = [str(o) for o in objects]
        if mode is not None:
            body["mode"] = mode
        if scan is not None:
            body["scan"] = bool(scan)
        # a session starts a process (and a scan, if asked): slower than a plain call on a loaded machine
        return str(self.request("POST", "/sessions", body, timeout=max(self.timeout, SLOW_CALL_TIMEOUT_S))["id"])

    def delete_session(self, session_id: str) -> None:
        self.request("DELETE", f"/sessions/{_quote(session_id)}", timeout=max(self.timeout, SLOW_CALL_TIMEOUT_S))

    # --- websocket ---------------------------------------------------------------------

    def ws_url(self, session_id: str) -> str:
        parts = urllib.parse.urlsplit(self.base_url)
        scheme = {"http": "ws", "https": "wss"}.get(parts.scheme, parts.scheme)
        query = urllib.parse.urlencode({"token": self.token}) if self.token is not None else ""
        path = f"{parts.path}/ws/{_quote(session_id)}"
        return urllib.parse.urlunsplit((scheme, parts.netloc, path, query, ""))

    def connect(self, session_id: str) -> ConsoleConnection:
        """Open a websocket to ``session_id``; waits for the server's ``hello``.

        Raises:
            ClientError: ``unknown_session`` or ``unauthorized`` (the server then closes).
        """
        ws = ws_connect(
            self.ws_url(session_id),
            proxy=None,
            compression=None,  # small frames at up to 1 kHz: latency over bytes
            max_size=16 * 2**20,
            open_timeout=self.timeout,
            additional_headers=({"Authorization": f"Bearer {self.token}"} if self.token is not None else None),
        )
        return ConsoleConnection(ws, timeout=self.timeout)

    def __enter__(self) -> ConsoleClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        pass


def _quote(s: str) -> str:
    return urllib.parse.quote(s, safe="")
