"""The session manager: creates, lists and deletes sessions; one scene load per scene name."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from scenes import Scene, UnknownSceneError, load, names
from server.errors import BadMessage, UnknownScene, UnknownSession
from server.loop import CLOCKS, configure_interpreter
from server.session import Session

DEFAULT_SCENE = "romans_cell"
MAX_SESSIONS = 16


class SessionManager:
    """Thread-safe registry of sessions; ``start``/``stop`` run from the app's lifespan."""

    def __init__(self, *, data_dir: Path | None = None) -> None:
        self._sessions: dict[str, Session] = {}
        self._scenes: dict[str, Scene] = {}
        self._lock = threading.Lock()
        self.data_dir = data_dir
        self._started = False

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
    ) -> Session:
        if clock not in CLOCKS:
            raise BadMessage(f"unknown clock {clock!r}; clocks: {', '.join(CLOCKS)}")
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise BadMessage("seed must be a non-negative integer")
        sc = self.scene(scene or DEFAULT_SCENE)
        with self._lock:
            if len(self._sessions) >= MAX_SESSIONS:
                raise BadMessage(f"too many sessions (at most {MAX_SESSIONS}); delete one first")
            if session_id is not None and session_id in self._sessions:
                raise BadMessage(f"session {session_id!r} exists already")
        s = Session(
            sc,
            clock=clock,
            seed=seed,
            session_id=session_id,
            data_dir=self.data_dir,
            mode=mode or "teleop",
            objects=tuple(objects) if objects is not None else None,
            scan=bool(scan),
        )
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

    def list(self) -> list[dict[str, Any]]:
        with self._lock:
            items = list(self._sessions.values())
        return [s.summary() for s in items]

    def delete(self, session_id: str) -> None:
        s = self.get(session_id)
        with self._lock:
            self._sessions.pop(session_id, None)
        s.close()

    def start(self) -> None:
        configure_interpreter()
        self._started = True
        with self._lock:
            items = list(self._sessions.values())
        for s in items:
            s.start()

    def stop(self) -> None:
        self._started = False
        with self._lock:
            items = list(self._sessions.values())
        for s in items:
            s.close()
