"""The FastAPI application: REST for sessions, one websocket per client (``docs/protocol.md``).

Thin by design: handlers parse, enqueue commands into a ``Session`` and read its latest
immutable ``Snapshot``. The one blocking call, ``Session.step`` (lockstep), runs in a worker
thread; manager calls that may load a scene or join a thread run there too.

The ``SessionManager`` (``server/sessions.py``) and ``Session`` (``server/session.py``) are
used through the small protocols below.
"""

from __future__ import annotations

import asyncio
import builtins
import contextlib
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Collection, Mapping
from typing import Any, Protocol

from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect

from records.errors import RecordError
from server import records_api, training_api
from server.errors import (
    CellCrashed,
    ConsoleError,
    Forbidden,
    FrameTooLarge,
    RateLimited,
    RecordingFailed,
    UnknownSession,
    WrongClock,
)
from server.identity import INSTRUCTOR, Principal, resolve
from server.modes import MODES
from server.protocol import (
    ACKED_TYPES,
    PROTOCOL_VERSION,
    CreateSessionRequest,
    GetState,
    Mode,
    Ping,
    Reset,
    Step,
    Subscribe,
    TakeControl,
    TrialStart,
    Tune,
    decode_json,
    message_type_of,
    parse_create_request,
    validate_client_message,
)
from server.snapshot import Snapshot
from server.tuning import table as tuning_table

logger = logging.getLogger(__name__)

#: messages whose handling may read trial records from disk (a mode's demonstrations: entering it,
#: a reset after an aggregation, a new T; an exercise's trial): handled on a worker thread, so
#: that the event loop goes on serving every other connection meanwhile
SLOW_HANDLED = (Mode, Reset, Tune, TrialStart)
MAX_FRAME_BYTES = 64 * 1024
MAX_MESSAGES_PER_S = 1000.0
CLOSE_UNAUTHORIZED = 4401
CLOSE_FORBIDDEN = 4403
CLOSE_UNKNOWN_SESSION = 4404

_HTTP_STATUS = {
    "unauthorized": 401,
    "forbidden": 403,
    "unknown_session": 404,
    "mode_unavailable": 409,
    "internal": 500,
}


class SessionLike(Protocol):
    """What the app uses of ``server.session.Session``."""

    @property
    def id(self) -> str: ...
    @property
    def clock(self) -> str: ...
    @property
    def owner(self) -> str | None: ...
    @property
    def regions(self) -> dict[str, Any]: ...
    def connect(self) -> str: ...
    def disconnect(self, client_id: str) -> None: ...
    def handle(self, client_id: str, msg: Any) -> None: ...
    def step(self, client_id: str, n: int) -> Snapshot: ...
    async def step_async(self, client_id: str, n: int) -> Snapshot: ...
    def snapshot(self) -> Snapshot: ...
    def summary(self) -> dict[str, Any]: ...
    def add_listener(self, fn: Any) -> None: ...
    def remove_listener(self, fn: Any) -> None: ...


class SessionManagerLike(Protocol):
    """What the app uses of ``server.sessions.SessionManager``."""

    def create(
        self,
        scene: str = ...,
        clock: str = ...,
        seed: int = ...,
        *,
        objects: tuple[str, ...] | None = ...,
        mode: str | None = ...,
        scan: bool | None = ...,
        owner: str | None = ...,
    ) -> SessionLike: ...
    def get(self, session_id: str) -> SessionLike: ...
    def list(self) -> builtins.list[dict[str, Any]]: ...
    def delete(self, session_id: str) -> None: ...
    def scenes(self) -> builtins.list[str]: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...


# --------------------------------------------------------------------------------------
# Wire helpers
# --------------------------------------------------------------------------------------


def error_message(exc: ConsoleError, of: str | None = None) -> dict[str, Any]:
    """The wire ``error`` message of ``exc``."""
    return {"type": "error", "code": exc.code, "message": exc.message, "of": of}


def _plain(obj: Any) -> Any:
    """json.dumps fallback: numpy scalars and arrays (e.g. in a trial summary) as lists/numbers."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _encode(msg: Mapping[str, Any]) -> str:
    return json.dumps(msg, allow_nan=False, separators=(",", ":"), default=_plain)


def _error_response(exc: ConsoleError) -> JSONResponse:
    return JSONResponse(error_message(exc), status_code=_HTTP_STATUS.get(exc.code, 400))


class _TokenBucket:
    """``rate`` tokens per second, bursts up to ``rate`` (one second's worth)."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.tokens = rate
        self.t = time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.rate, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _frame_bytes(raw: str | bytes, limit: int) -> int:
    if isinstance(raw, bytes):
        return len(raw)
    if len(raw) > limit or 4 * len(raw) <= limit:  # UTF-8: 1..4 bytes per character
        return len(raw)
    return len(raw.encode("utf-8", "surrogatepass"))


# --------------------------------------------------------------------------------------
# One websocket connection
# --------------------------------------------------------------------------------------


class _Connection:
    """Reader loop, optional sender task and trial bookkeeping of one websocket client."""

    def __init__(
        self,
        ws: WebSocket,
        session: SessionLike,
        client_id: str,
        *,
        max_frame_bytes: int,
        max_messages_per_s: float,
        principal: Principal = INSTRUCTOR,
        store: Any = None,
    ) -> None:
        self.ws = ws
        self.principal = principal
        self.store = store  # records.store.Store: resolves a trainee's trial_start operator
        self.session = session
        self.client_id = client_id
        self.max_frame_bytes = max_frame_bytes
        self.max_messages_per_s = max_messages_per_s
        self.lockstep = session.clock == "lockstep"
        self._bucket = _TokenBucket(max_messages_per_s)
        self._last_rate_error = -math.inf
        self._send_lock = asyncio.Lock()
        self._sender: asyncio.Task[None] | None = None
        self._closed = False
        snap0 = session.snapshot()
        self._trial_seq = snap0.trial_seq
        self._grasps_seq = snap0.perception.seq if snap0.perception is not None else 0
        self._plan_key: str | None = None
        self._loop = asyncio.get_running_loop()
        session.add_listener(self._on_session_event)

    def _on_session_event(self, event: str, payload: Any) -> None:
        """Session events (any thread): a crashed cell or a failed recording is reported to this client at once."""
        if self._closed:
            return
        err: ConsoleError
        if event == "crashed":
            text = str(payload).strip().splitlines()
            err = CellCrashed(
                f"session {self.session.id!r}: the cell process crashed ({text[-1] if text else 'it ended'}); "
                "send reset to start a fresh one"
            )
        elif event == "recording_failed":
            err = RecordingFailed(
                f"trial {payload.get('trial_id')}: its record could not be written ({payload.get('message')}); "
                "the loop goes on and the trial will end incomplete"
            )
        else:
            return

        def report() -> None:
            task = asyncio.ensure_future(self.send_error(err))
            task.add_done_callback(lambda t: t.exception() if not t.cancelled() else None)

        with contextlib.suppress(RuntimeError):  # the event loop is closed: the server is going away
            self._loop.call_soon_threadsafe(report)

    # --- sending ---------------------------------------------------------------------

    async def send(self, msg: Mapping[str, Any]) -> None:
        try:
            text = _encode(msg)
        except (ValueError, TypeError):  # NaN/inf or an odd type: a server bug, report it
            logger.error("cannot encode a %s message of session %s", msg.get("type"), self.session.id, exc_info=True)
            text = _encode(
                {
                    "type": "error",
                    "code": "internal",
                    "of": msg.get("of"),
                    "message": f"the server could not encode a {msg.get('type')} message (a non-finite "
                    "value or an unsupported type)",
                }
            )
        async with self._send_lock:
            if self._closed:
                return
            await self.ws.send_text(text)

    async def send_error(self, exc: ConsoleError, of: str | None = None) -> None:
        await self.send(error_message(exc, of))

    async def send_state(self, snap: Snapshot, of: str | None) -> None:
        """Send ``snap`` as a state, preceded by a ``trial`` message if a trial ended."""
        await self.check_trial(snap)
        msg = snap.state_message(self.client_id)
        msg["of"] = of
        await self.send(msg)

    async def send_grasps(self, snap: Snapshot) -> None:
        per = snap.perception
        if per is not None:
            self._grasps_seq = per.seq
            await self.send(per.grasps_message())

    async def check_trial(self, snap: Snapshot) -> None:
        """Send ``grasps`` / ``plan`` if they changed and ``trial`` if a trial ended."""
        per = snap.perception
        if per is not None and per.seq != self._grasps_seq:
            await self.send_grasps(snap)
        plan = snap.plan
        if plan is not None and plan.get("key") != self._plan_key:
            self._plan_key = plan.get("key")
            await self.send(plan)
        if snap.trial_seq != self._trial_seq:
            self._trial_seq = snap.trial_seq
            await self.send({"type": "trial", "summary": snap.trial_summary or {}})

    async def close(self, exc: ConsoleError | None, code: int) -> None:
        """Send ``error`` (if ``exc``), then close the websocket with ``code``."""
        if exc is not None:
            with contextlib.suppress(Exception):
                await self.send_error(exc)
        async with self._send_lock:
            if not self._closed:
                self._closed = True
                with contextlib.suppress(Exception):
                    await self.ws.close(code=code, reason=exc.code if exc else "")

    # --- subscription ----------------------------------------------------------------

    def _subscribe(self, rate_hz: float) -> None:
        self._stop_sender()
        if not self.lockstep:
            self._sender = asyncio.create_task(self._send_states(1.0 / rate_hz))

    def _stop_sender(self) -> None:
        if self._sender is not None:
            self._sender.cancel()
            self._sender = None

    async def _send_states(self, period_s: float) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        try:
            while not self._closed:
                await self.send_state(self.session.snapshot(), None)
                due += period_s
                now = loop.time()
                if due < now:  # fell behind: skip, don't burst
                    due = now
                await asyncio.sleep(due - now)
        except (WebSocketDisconnect, RuntimeError):
            pass  # the client went away; the reader loop notices and cleans up
        except Exception:
            logger.exception("state sender of session %s failed", self.session.id)

    # --- reading ---------------------------------------------------------------------

    async def run(self) -> None:
        try:
            while True:
                event = await self.ws.receive()
                if event["type"] == "websocket.disconnect":
                    return
                raw = event.get("text")
                if raw is None:
                    raw = event.get("bytes")
                if raw is None:
                    continue
                await self._on_frame(raw)
        except WebSocketDisconnect:
            return
        finally:
            self._stop_sender()
            self.session.remove_listener(self._on_session_event)

    async def _on_frame(self, raw: str | bytes) -> None:
        if not self._bucket.take():
            now = time.monotonic()
            if now - self._last_rate_error >= 1.0:
                self._last_rate_error = now
                await self.send_error(
                    RateLimited(
                        f"more than {self.max_messages_per_s:g} messages/s: excess messages are "
                        "dropped (at most one rate_limited error per second)"
                    )
                )
            return
        size = _frame_bytes(raw, self.max_frame_bytes)
        if size > self.max_frame_bytes:
            await self.send_error(
                FrameTooLarge(f"frame of {size} bytes dropped: at most {self.max_frame_bytes} bytes allowed")
            )
            return
        of: str | None = None
        try:
            obj = decode_json(raw)
            of = message_type_of(obj)
            await self._dispatch(validate_client_message(obj))
        except ConsoleError as e:
            await self.send_error(e, of)
        except (WebSocketDisconnect, asyncio.CancelledError):
            raise
        except Exception as e:  # a bug in a session; report it and keep serving
            logger.exception("handling %s for session %s failed", of, self.session.id)
            await self.send_error(ConsoleError(f"{type(e).__name__}: {e}"), of)

    def _own_trial(self, msg: TrialStart) -> TrialStart:
        """A trainee's trial is their own: no other operator's name, no ``reference`` tag."""
        me = self.principal.operator_id
        if msg.operator is not None and self.store is not None:
            try:
                other = self.store.operator(msg.operator)["id"]
            except RecordError:
                other = None
            if other != me:
                raise Forbidden(f"a trainee records their own trials only, not {msg.operator!r}'s")
        if "reference" in msg.tags:
            raise Forbidden("only the instructor tags a reference trial")
        return msg.model_copy(update={"operator": me})

    async def _dispatch(self, msg: Any) -> None:
        session = self.session
        if isinstance(msg, Step):
            if not self.lockstep:
                raise WrongClock(
                    f"step needs a lockstep session; this one runs on the {session.clock!r} "
                    "clock (use subscribe to receive states)"
                )
            snap = await session.step_async(self.client_id, msg.n)
            await self.send_state(snap, "step")
        elif isinstance(msg, GetState):
            await self.send_state(session.snapshot(), "get_state")
        elif isinstance(msg, Subscribe):
            await self.send({"type": "ack", "of": "subscribe"})
            await self.send_grasps(session.snapshot())
            self._subscribe(msg.rate_hz)
            if self.lockstep:
                await self.send_state(session.snapshot(), None)
        else:
            if isinstance(msg, TrialStart) and not self.principal.instructor:
                msg = self._own_trial(msg)
            if isinstance(msg, TakeControl) and msg.override:
                self.principal.require_instructor("take_control with override (taking over a trainee)")
            if isinstance(msg, SLOW_HANDLED):
                await run_in_threadpool(session.handle, self.client_id, msg)
            else:
                session.handle(self.client_id, msg)
            if isinstance(msg, Ping):
                await self.send({"type": "pong"})
            elif msg.type in ACKED_TYPES:
                await self.send({"type": "ack", "of": msg.type})
                await self.check_trial(session.snapshot())


# --------------------------------------------------------------------------------------
# The application
# --------------------------------------------------------------------------------------


def create_app(
    manager: SessionManagerLike,
    *,
    token: str | None,
    max_frame_bytes: int = MAX_FRAME_BYTES,
    max_messages_per_s: float = MAX_MESSAGES_PER_S,
    allowed_origins: Collection[str] = (),
) -> FastAPI:
    """The console API over ``manager``; ``lifespan`` starts and stops the manager.

    Args:
        manager: the session manager (``server.sessions.SessionManager``).
        token: if set, every REST call but ``/health`` needs ``Authorization: Bearer <token>``
            or ``?token=<token>``, and a websocket needs ``?token=<token>``.
        max_frame_bytes: larger websocket frames are dropped with ``frame_too_large``.
        max_messages_per_s: sustained websocket message rate per connection (bursts up to
            one second's worth); the excess is dropped with ``rate_limited``.
        allowed_origins: browser origins allowed besides the server's own, without a token.

    A manager with a ``store`` (``records.store.Store``) also serves the trial records
    (``server/records_api.py``).
    """
    connections: dict[str, set[_Connection]] = {}

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await run_in_threadpool(manager.start)
        try:
            yield
        finally:
            for conns in list(connections.values()):
                for conn in list(conns):
                    await conn.close(None, 1001)  # going away: the server shuts down
            await run_in_threadpool(manager.stop)

    app = FastAPI(
        title="Teleoperation console",
        version=str(PROTOCOL_VERSION),
        lifespan=lifespan,
        description="Sessions over REST, one websocket per client: see docs/protocol.md.",
    )

    @app.exception_handler(ConsoleError)
    async def _console_error(request: Request, exc: ConsoleError) -> JSONResponse:
        return _error_response(exc)

    @app.exception_handler(RecordError)
    async def _record_error(request: Request, exc: RecordError) -> JSONResponse:
        return records_api.error_response(exc)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        logger.exception("%s %s failed", request.method, request.url.path)
        return _error_response(ConsoleError(f"{type(exc).__name__}: {exc}"))

    store = getattr(manager, "store", None)  # the trial records (docs/protocol.md, "Trial records")

    def authorize(request: Request) -> Principal:
        """The request's principal (``server.identity``), kept on ``request.state.principal``."""
        principal = resolve(token, store, allowed_origins, request.headers, request.query_params)
        request.state.principal = principal
        return principal

    def own_session(principal: Principal, session_id: str) -> SessionLike:
        session = manager.get(session_id)
        principal.require_operator(session.owner, f"session {session_id!r}")
        return session

    @app.get("/health")
    async def health() -> dict[str, Any]:
        return {"status": "ok", "protocol": PROTOCOL_VERSION, "auth": token is not None}

    @app.get("/tunables")
    async def tunables(request: Request) -> list[dict[str, Any]]:
        """Every live-tunable gain and threshold (``tune`` message): name, unit, range, default."""
        authorize(request)
        return tuning_table()

    @app.get("/modes")
    async def modes(request: Request) -> list[dict[str, Any]]:
        """Every mode: its name, seed reference, sub-states (``mode_substate``), whether it needs
        demonstrations (``mode_unavailable`` without) and whether it has a plan (``plan_reset``)."""
        authorize(request)
        return [
            {
                "name": name,
                "seed_ref": m.seed_ref,
                "substates": list(m.substates),
                "needs_demonstrations": m.needs_demonstrations,
                "has_plan": m.has_plan,
            }
            for name, m in MODES.items()
        ]

    @app.get("/scenes")
    async def scenes(request: Request) -> list[str]:
        authorize(request)
        return list(manager.scenes())

    @app.get("/sessions")
    async def list_sessions(request: Request) -> list[dict[str, Any]]:
        """Every session (a trainee: their own)."""
        principal = authorize(request)
        items = manager.list()
        if principal.instructor:
            return items
        return [s for s in items if s.get("owner") == principal.operator_id]

    @app.post(
        "/sessions",
        status_code=201,
        openapi_extra={
            "requestBody": {
                "content": {"application/json": {"schema": CreateSessionRequest.model_json_schema()}},
                "required": False,
            }
        },
    )
    async def create_session(request: Request) -> dict[str, Any]:
        """A new session; a trainee's is their own (only they and the instructor may use it)."""
        principal = authorize(request)
        body = parse_create_request(await request.body())
        kwargs = body.model_dump(exclude_none=True)
        if not principal.instructor:
            kwargs["owner"] = principal.operator_id
        session = await run_in_threadpool(manager.create, **kwargs)
        return {"id": session.id}

    @app.get("/sessions/{session_id}")
    async def get_session(session_id: str, request: Request) -> dict[str, Any]:
        return own_session(authorize(request), session_id).summary()

    @app.delete("/sessions/{session_id}")
    async def delete_session(session_id: str, request: Request) -> dict[str, Any]:
        own_session(authorize(request), session_id)
        await run_in_threadpool(manager.delete, session_id)
        for conn in list(connections.pop(session_id, ())):
            await conn.close(UnknownSession(f"session {session_id!r} was deleted"), CLOSE_UNKNOWN_SESSION)
        return {"id": session_id, "deleted": True}

    if store is not None:
        app.include_router(records_api.router(store, authorize))
        app.include_router(training_api.router(store, authorize))  # docs/protocol.md, "Training"

    @app.websocket("/ws/{session_id}")
    async def websocket(ws: WebSocket, session_id: str) -> None:
        await ws.accept()
        try:
            principal = resolve(token, store, allowed_origins, ws.headers, ws.query_params)
            session = own_session(principal, session_id)
        except ConsoleError as e:
            code = {"unauthorized": CLOSE_UNAUTHORIZED, "forbidden": CLOSE_FORBIDDEN}.get(e.code, CLOSE_UNKNOWN_SESSION)
            with contextlib.suppress(Exception):
                await ws.send_text(_encode(error_message(e)))
                await ws.close(code=code, reason=e.code)
            return
        client_id = session.connect()
        conn = _Connection(
            ws,
            session,
            client_id,
            max_frame_bytes=max_frame_bytes,
            max_messages_per_s=max_messages_per_s,
            principal=principal,
            store=store,
        )
        connections.setdefault(session_id, set()).add(conn)
        try:
            await conn.send(
                {
                    "type": "hello",
                    "protocol": PROTOCOL_VERSION,
                    "session_id": session.id,
                    "client_id": client_id,
                    "clock": session.clock,
                    "regions": session.regions,
                    "limits": {
                        "max_frame_bytes": max_frame_bytes,
                        "max_messages_per_s": max_messages_per_s,
                    },
                }
            )
            await conn.run()
        except WebSocketDisconnect:
            pass
        finally:
            conns = connections.get(session_id)
            if conns is not None:
                conns.discard(conn)
                if not conns:
                    connections.pop(session_id, None)
            try:
                session.disconnect(client_id)
            except Exception:
                logger.debug("disconnect of %s from session %s failed", client_id, session_id, exc_info=True)

    return app
