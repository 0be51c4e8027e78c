"""The session manager: creates, lists and deletes sessions; one scene load per scene name.

- At most ``max_sessions`` sessions (default 4 per core), checked and reserved atomically: a
  slow creation (a cell process starting) holds a place, so concurrent creates cannot overshoot.
- A session with no client for ``idle_timeout_s`` (default 15 min) is closed and its trial ended
  as ``abandoned``; the session ``default`` is kept.
"""

from __future__ import annotations

import builtins
import logging
import os
import threading
from pathlib import Path
from typing import Any

from records.store import Store, open_store
from scenes import Scene, UnknownSceneError, load, names
from server import procs
from server.errors import BadMessage, ConfigError, TooManySessions, UnknownScene, UnknownSession
from server.loop import CLOCKS
from server.session import Session

logger = logging.getLogger(__name__)
DEFAULT_SCENE = "romans_cell"
KEEP = "default"
SESSIONS_PER_CORE = 4
IDLE_TIMEOUT_S = 15 * 60.0


def default_max_sessions() -> int:
    return SESSIONS_PER_CORE * (os.cpu_count() or 1)


class SessionManager:
    """Thread-safe registry of sessions; ``start``/``stop`` run from the app's lifespan."""

    def __init__(
        self,
        *,
        data_dir: Path | None = None,
        max_sessions: int | None = None,
        idle_timeout_s: float = IDLE_TIMEOUT_S,
    ) -> None:
        if max_sessions is not None and max_sessions < 1:
            raise ConfigError("max_sessions must be at least 1")
        if not idle_timeout_s > 0:
            raise ConfigError("idle_timeout_s must be > 0")
        self._sessions: dict[str, Session] = {}
        self._reserved = 0
        self._scenes: dict[str, Scene] = {}
        self._lock = threading.Lock()
        self.store: Store = open_store(data_dir)
        self.data_dir = self.store.data_dir
        self.max_sessions = max_sessions if max_sessions is not None else default_max_sessions()
        self.idle_timeout_s = float(idle_timeout_s)
        self._started = False
        self._stop = threading.Event()
        self._reaper: threading.Thread | None = None

    def scenes(self) -> list[str]:
        return names()

    def scene(self, name: str) -> Scene:
        with self._lock:
            if name not in self._scenes:
                try:
                    self._scenes[name] = load(name)
                except UnknownSceneError as e:
                    raise UnknownScene(str(e)) from None
            return self._scenes[name]

    def create(
        self,
        scene: str | None = None,
        clock: str = "realtime",
        seed: int = 0,
        *,
        session_id: str | None = None,
        objects: tuple[str, ...] | None = None,
        mode: str | None = None,
        scan: bool | None = None,
        owner: str | None = None,
    ) -> Session:
        if clock not in CLOCKS:
            raise BadMessage(f"unknown clock {clock!r}; clocks: {', '.join(CLOCKS)}")
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise BadMessage("seed must be a non-negative integer")
        sc = self.scene(scene or DEFAULT_SCENE)
        with self._lock:  # check and reserve at once
            if len(self._sessions) + self._reserved >= self.max_sessions:
                raise TooManySessions(f"too many sessions (at most {self.max_sessions}); delete one first")
            if session_id is not None and session_id in self._sessions:
                raise BadMessage(f"session {session_id!r} exists already")
            self._reserved += 1
        try:
            s = Session(
                sc,
                clock=clock,
                seed=seed,
                session_id=session_id,
                data_dir=self.data_dir,
                store=self.store,
                mode=mode or "teleop",
                objects=tuple(objects) if objects is not None else None,
                scan=bool(scan),
                owner=owner,
            )
        finally:
            with self._lock:
                self._reserved -= 1
        with self._lock:
            self._sessions[s.id] = s
        if self._started:
            s.start()
        return s

    def get(self, session_id: str) -> Session:
        with self._lock:
            s = self._sessions.get(session_id)
        if s is None:
            raise UnknownSession(
                f"unknown session {session_id!r}; sessions: {', '.join(sorted(self._sessions)) or 'none'}"
            )
        return s

    def live(self) -> builtins.list[Session]:
        """The live sessions (the page's session picker, ``webui.session_view.SessionDirectory``)."""
        with self._lock:
            return [s for s in self._sessions.values() if s.status != "closing"]

    def list(self) -> list[dict[str, Any]]:
        with self._lock:
            items = list(self._sessions.values())
        return [s.summary() for s in items]

    def delete(self, session_id: str, reason: str = "session_closed") -> None:
        s = self.get(session_id)
        with self._lock:
            self._sessions.pop(session_id, None)
        s.close(reason)

    def reap_idle(self) -> builtins.list[str]:
        """Close every session (but ``default``) with no client for ``idle_timeout_s``; their ids."""
        with self._lock:
            idle = [s for s in self._sessions.values() if s.id != KEEP and s.idle_s() >= self.idle_timeout_s]
        closed = []
        for s in idle:
            logger.info("session %s: no client for %.0f s, closed", s.id, s.idle_s())
            try:
                self.delete(s.id, reason="abandoned")
                closed.append(s.id)
            except UnknownSession:
                pass
        return closed

    def _reap_loop(self) -> None:
        period = min(1.0, self.idle_timeout_s / 4)
        while not self._stop.wait(period):
            try:
                self.reap_idle()
            except Exception:  # noqa: BLE001 - the reaper must keep running
                logger.exception("idle-session reaper failed")

    def start(self) -> None:
        procs.warm_up()
        self._started = True
        self._stop.clear()
        with self._lock:
            items = list(self._sessions.values())
        for s in items:
            s.start()
        if self._reaper is None or not self._reaper.is_alive():
            self._reaper = threading.Thread(target=self._reap_loop, name="session-reaper", daemon=True)
            self._reaper.start()

    def stop(self) -> None:
        self._started = False
        self._stop.set()
        with self._lock:
            items = list(self._sessions.values())
        for s in items:
            s.close()
