"""Updates to a viser page from any thread, without losing the sender's wake-up (viser 1.1.1).

Why a page could stop updating for good (read in viser 1.1.1 and CPython 3.11's asyncio)
- Every viser update (a scene node's pose, a GUI element's content, ...) ends in
  ``AsyncMessageBuffer.push`` (``viser/infra/_async_message_buffer.py``), called in the
  thread that makes the update: the page's update thread, its keep-alive thread, or one of
  viser's 32 callback threads. ``push`` buffers the message and then calls
  ``self.message_event.set()`` from that thread (line 221); outside an atomic block it also
  calls ``event_loop.call_soon_threadsafe(self.message_event.set)`` (line 229), and
  ``atomic_end`` does the same (line 251).
- ``message_event`` is an ``asyncio.Event``, which is not thread-safe. Each connection's
  sender (``_message_producer``, ``viser/infra/_infra.py`` line 924, iterating the buffer's
  ``_window_loop``, line 305) parks in ``await self.message_event.wait()`` (line 376) once its
  buffer is drained, and calls ``self.message_event.clear()`` (line 377) when woken.
  ``Event.wait()`` (``asyncio/locks.py`` lines 200-216) returns at once if ``self._value``
  is set (line 207), else makes a future and appends it to ``self._waiters`` (lines 210-211)
  and awaits it; ``Event.set()`` (lines 182-192) does nothing if ``_value`` is already set,
  else sets it and resolves the futures in ``_waiters`` (line 190).
- A thread switch on the loop thread between line 207 and line 211, with the pushing
  thread's ``set()`` running in it, sets ``_value`` with no waiter yet to resolve. The sender
  then registers its future and parks. Every later ``set()``, the loop-side one of line 229 and
  ``atomic_end``'s included, finds ``_value`` set and returns without resolving it; only
  ``clear()`` re-arms the event, and the only caller of ``clear()`` is that parked sender. That
  connection's sender is stalled for good: messages go on being buffered, none is sent.
  A per-tab buffer has that one sender, so the tab's panel and its own scene nodes freeze; the
  shared scene's buffer has one sender per tab, and with one tab open it freezes the same way.
- The same race, falling instead while ``set()`` iterates ``_waiters`` (line 190) as the loop
  thread appends or removes a waiter, raises ``RuntimeError: deque mutated during iteration``
  out of ``push``, after the message was buffered and before line 229's wake-up: the error that
  the page's update thread logged. It and the stall are two outcomes of one cause: an
  ``asyncio.Event`` touched from two threads.

The fix, here and not in site-packages: each buffer's ``message_event`` is replaced by a
:class:`LoopSafeEvent`, whose ``set()`` on any thread but the loop's hands the ``set()`` to the
loop with ``call_soon_threadsafe``. The event is then only ever touched on the loop thread,
where ``wait()`` and ``set()`` cannot interleave, and every viser call keeps working from any
thread exactly as before (ordering, atomic blocks and viser's culling of superseded messages
are untouched: only the wake-up moves). ``call_soon_threadsafe`` writes to the loop's self-pipe,
so the sender wakes at once; the delay added is the loop's next iteration, well within a frame.
:class:`LoopSafety` installs it on the shared buffer at once and on each connection's buffer as
the connection opens (before its sender starts), and every ``CHECK_PERIOD_S`` on the loop
thread it re-checks every buffer (installing where a buffer was missed, waking a sender found
parked on a set event) and notes the connections whose queued messages are not being sent.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["CHECK_PERIOD_S", "LoopSafeEvent", "LoopSafety", "make_loop_safe", "wake_lost_waiters"]

CHECK_PERIOD_S = 0.5
STARTUP_GRACE_S = 10.0  # a new connection's first seconds (the browser loading the scene) are not a stall
LOG_STALL_AFTER_S = 10.0  # a stall is logged once it lasts this long (a starved browser holds a sender for seconds)


class LoopSafeEvent(asyncio.Event):
    """An ``asyncio.Event`` whose ``set()`` may be called from any thread.

    On the loop's own thread ``set()`` is the ordinary one; elsewhere it is scheduled on the
    loop (once: while a scheduled ``set()`` has not run yet, another is not scheduled, which is
    enough since the one scheduled runs after the caller's message was buffered). ``wait()`` and
    ``clear()`` are only called by viser on the loop thread.

    ``buffer``: the ``AsyncMessageBuffer`` it belongs to. A push inside one of its atomic blocks
    (``push`` calls ``set()`` holding the buffer's lock, which ``atomic_start``/``atomic_end``
    take too) wakes nothing: the sender sends nothing of a block before it ends, and
    ``atomic_end`` wakes it then (line 251). So a frame, one atomic block, wakes the loop once,
    not once per update.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, buffer: Any = None) -> None:
        super().__init__()
        self._owner = loop
        self._buffer = buffer
        self._wake_scheduled = False

    def set(self) -> None:
        if asyncio._get_running_loop() is self._owner:
            super().set()
            return
        if self._wake_scheduled or (self._buffer is not None and self._buffer.atomic_counter > 0):
            return
        self._wake_scheduled = True
        try:
            self._owner.call_soon_threadsafe(self._set_on_loop)
        except RuntimeError:  # the loop is closed (the server stopped): no sender left to wake
            self._wake_scheduled = False

    def _set_on_loop(self) -> None:
        # Clear the mark first: a set() that saw it still True was made before this runs.
        self._wake_scheduled = False
        super().set()


def wake_lost_waiters(event: asyncio.Event) -> bool:
    """Resolve the waiters of a set event (a lost wake-up); on the loop thread only.

    A set event with a pending waiter is the signature of the race in the module docstring:
    ``clear()`` then ``set()`` resolves them (a spurious wake-up of a sender is harmless: it
    re-reads the buffer). Returns whether there was one.
    """
    waiters = getattr(event, "_waiters", None) or ()
    if event.is_set() and any(not f.done() for f in waiters):
        event.clear()
        event.set()
        return True
    return False


def make_loop_safe(buffer: Any) -> bool:
    """Give viser's ``AsyncMessageBuffer`` a :class:`LoopSafeEvent`; on the loop thread only.

    Returns whether the buffer was changed. A sender parked on the old event is woken (also one
    that the race left parked on a set event) and parks on the new one next time.
    """
    old = buffer.message_event
    if isinstance(old, LoopSafeEvent):
        return False
    buffer.message_event = LoopSafeEvent(buffer.event_loop, buffer)
    old.clear()
    old.set()
    return True


@dataclass
class _Progress:
    """What a sender had sent at the last check, and since when it has not sent more."""

    cursor: int
    since: float
    born: float  # when the connection was first seen
    stalled: bool = False
    logged: bool = False


@dataclass
class LoopSafety:
    """Keeps every message buffer of one ``viser.ViserServer`` loop-safe (module docstring).

    ``install()`` from any thread; ``stop()`` before the server stops. ``stall_after_s``: a
    connection whose sender has queued messages and sent none for that long is listed in
    ``stalled()`` and counted (logged once it lasts LOG_STALL_AFTER_S); the page itself shows it
    too (``webui.heartbeat``).
    """

    server: Any
    stall_after_s: float = 2.0
    installed: int = 0  # buffers given a LoopSafeEvent
    woken: int = 0  # lost wake-ups found and repaired by the periodic check
    stalls: int = 0  # stall episodes seen (a connection whose sender sent nothing queued for stall_after_s)
    _progress: dict[tuple[int, int], _Progress] = field(default_factory=dict)
    _stalled: frozenset[int] = frozenset()
    _stop: threading.Event = field(default_factory=threading.Event)
    _check_failed: bool = False

    def install(self) -> bool:
        """Install on the shared buffer now and on every connection's as it opens; start the
        periodic check. False (and an error logged) if this viser's internals are not the ones
        this module knows, in which case nothing is changed."""
        ws = getattr(self.server, "_websock_server", None)
        buffer = ws.get_message_buffer() if ws is not None else None
        loop: Any = getattr(buffer, "event_loop", None)
        if ws is None or loop is None or not isinstance(getattr(buffer, "message_event", None), asyncio.Event):
            log.error("webui: this viser's message buffer is not the one of viser 1.1; updates from threads may stall")
            return False

        async def on_connection(conn: Any) -> None:
            # Runs on the loop before the connection's senders start.
            self._install(conn.get_message_buffer())

        ws.on_client_connect(on_connection)
        if asyncio._get_running_loop() is loop:
            self._install(buffer)
        else:
            asyncio.run_coroutine_threadsafe(self._install_async(buffer), loop).result(timeout=10.0)
        loop.call_soon_threadsafe(self._check)
        return True

    def stop(self) -> None:
        self._stop.set()

    def stalled(self) -> frozenset[int]:
        """viser client ids whose queued messages have not been sent for ``stall_after_s``."""
        return self._stalled

    async def _install_async(self, buffer: Any) -> None:
        self._install(buffer)

    def _install(self, buffer: Any) -> None:
        if make_loop_safe(buffer):
            self.installed += 1

    def _buffers(self) -> list[tuple[int, Any]]:
        """(client id, buffer) of each connection's own buffer and of the shared buffer for it."""
        shared = self.server._websock_server.get_message_buffer()
        out: list[tuple[int, Any]] = []
        for cid, client in self.server.get_clients().items():
            out.append((cid, client._websock_connection.get_message_buffer()))
            out.append((cid, shared))
        return out

    def _check(self) -> None:
        """On the loop thread, every CHECK_PERIOD_S: install, repair, note stalled senders."""
        if self._stop.is_set():
            return
        try:
            self._check_once(time.monotonic())
        except Exception:  # noqa: BLE001 - the check must keep running (logged once, not every 0.5 s)
            log.log(logging.DEBUG if self._check_failed else logging.ERROR, "webui: buffer check failed", exc_info=True)
            self._check_failed = True
        try:
            asyncio.get_running_loop().call_later(CHECK_PERIOD_S, self._check)
        except RuntimeError:  # loop stopping
            pass

    def _check_once(self, now: float) -> None:
        seen: set[tuple[int, int]] = set()
        stalled: set[int] = set()
        for cid, buffer in self._buffers():
            self._install(buffer)
            if wake_lost_waiters(buffer.message_event):
                self.woken += 1
                log.warning("webui: a sender of client %d was parked on a set event; woken", cid)
            key = (cid, id(buffer))
            seen.add(key)
            cursor = buffer.generator_cursors.get(cid)
            if cursor is None:  # its sender has not started yet
                continue
            queued = buffer.message_counter - 1 - cursor
            p = self._progress.get(key)
            if p is None or cursor != p.cursor or queued <= 0:
                if p is not None and p.logged:
                    log.warning("webui: client %d: sending again after %.1f s", cid, now - p.since)
                self._progress[key] = _Progress(cursor, now, p.born if p is not None else now)
                continue
            if now - p.since >= self.stall_after_s and now - p.born >= STARTUP_GRACE_S:
                stalled.add(cid)
                if not p.stalled:
                    p.stalled = True
                    self.stalls += 1
                if not p.logged and now - p.since >= LOG_STALL_AFTER_S:
                    p.logged = True
                    log.warning("webui: client %d: %d updates pushed, none sent for %.1f s", cid, queued, now - p.since)
        for key in set(self._progress) - seen:
            del self._progress[key]
        self._stalled = frozenset(stalled)
