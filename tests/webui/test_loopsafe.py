"""``webui.loopsafe``: the lost wake-up of an ``asyncio.Event`` set from another thread, and its fix.

No viser server here: an event loop in a thread, a consumer coroutine that waits and clears as
viser's sender does (``_window_loop``), and sets from this thread as viser's ``push`` makes them.
The interleaving of the stall is forced by holding the loop thread inside ``Event.wait()``
between its flag check and its waiter registration (a trace function), so these are exact.
"""

from __future__ import annotations

import asyncio
import inspect
import sys
import threading
import time
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest

from webui.loopsafe import LoopSafeEvent, make_loop_safe, wake_lost_waiters


@pytest.fixture
def loop() -> Iterator[asyncio.AbstractEventLoop]:
    lp = asyncio.new_event_loop()
    t = threading.Thread(target=lp.run_forever, name="test-loop", daemon=True)
    t.start()
    yield lp

    async def cancel_all() -> None:
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run_coroutine_threadsafe(cancel_all(), lp).result(timeout=5.0)
    lp.call_soon_threadsafe(lp.stop)
    t.join(timeout=5.0)
    lp.close()


def on_loop(loop: asyncio.AbstractEventLoop, fn: Any) -> Any:
    """Run ``fn()`` on the loop thread and return its result."""

    async def run() -> Any:
        return fn()

    return asyncio.run_coroutine_threadsafe(run(), loop).result(timeout=5.0)


class Consumer:
    """Waits on ``holder.event`` and clears it, counting wake-ups (viser's sender, in short)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, holder: Any) -> None:
        self.wakes = 0
        self._holder = holder
        self.task = asyncio.run_coroutine_threadsafe(self._run(), loop)

    async def _run(self) -> None:
        while True:
            await self._holder.event.wait()
            self._holder.event.clear()
            self.wakes += 1

    def woken_after(self, n: int, timeout_s: float = 3.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.wakes > n:
                return True
            time.sleep(0.01)
        return self.wakes > n


def _pause_line() -> int:
    lines, first = inspect.getsourcelines(asyncio.Event.wait)
    return first + next(i for i, text in enumerate(lines) if "create_future" in text)


def set_inside_wait(loop: asyncio.AbstractEventLoop, event: asyncio.Event) -> None:
    """Hold the loop thread in ``event.wait()`` after the flag check, before the waiter is
    registered, and call ``event.set()`` from this thread there, as a thread switch can."""
    line, code = _pause_line(), asyncio.Event.wait.__code__
    parked, done = threading.Event(), threading.Event()
    end = time.monotonic() + 5.0  # first the consumer parks in wait(), untraced
    while not on_loop(loop, lambda: len(event._waiters) == 1) and time.monotonic() < end:
        time.sleep(0.01)

    def in_wait(frame: Any, what: str, arg: Any) -> Any:
        if what == "line" and frame.f_lineno == line and frame.f_locals.get("self") is event and not parked.is_set():
            parked.set()
            done.wait(5.0)
        return in_wait

    def tracer(frame: Any, what: str, arg: Any) -> Any:
        return in_wait if frame.f_code is code else None

    loop.call_soon_threadsafe(sys.settrace, tracer)
    try:
        # Woken, the consumer comes back to wait(), traced: there it is held.
        loop.call_soon_threadsafe(event.set)
        assert parked.wait(5.0), "the consumer never came back to wait()"
        event.set()  # viser's push, line 221: from another thread
        loop.call_soon_threadsafe(event.set)  # and its line 229
    finally:
        done.set()
        loop.call_soon_threadsafe(sys.settrace, None)


def test_a_plain_event_set_from_a_thread_inside_wait_loses_the_wakeup(loop: asyncio.AbstractEventLoop) -> None:
    """The mechanism of the page's stall, shown on asyncio itself: after the forced interleaving
    the event is set, its waiter pending, and no later set() wakes it."""
    holder = SimpleNamespace(event=None)
    holder.event = on_loop(loop, asyncio.Event)
    consumer = Consumer(loop, holder)
    set_inside_wait(loop, holder.event)
    assert consumer.woken_after(0)  # the wake that brought it back to wait()
    n = consumer.wakes
    for _ in range(5):
        loop.call_soon_threadsafe(holder.event.set)
    assert not consumer.woken_after(n, 1.0), "the plain asyncio.Event did not lose the wake-up"
    assert on_loop(loop, lambda: holder.event.is_set() and len(holder.event._waiters) == 1)
    # The periodic check's repair wakes it.
    assert on_loop(loop, lambda: wake_lost_waiters(holder.event))
    assert consumer.woken_after(n)


def test_a_loop_safe_event_set_from_a_thread_inside_wait_wakes(loop: asyncio.AbstractEventLoop) -> None:
    holder = SimpleNamespace(event=LoopSafeEvent(loop))
    consumer = Consumer(loop, holder)
    set_inside_wait(loop, holder.event)
    assert consumer.woken_after(1)  # the wake back to wait(), then the one set inside wait()
    # and it goes on waking, from this thread
    for _ in range(3):
        n = consumer.wakes
        holder.event.set()
        assert consumer.woken_after(n)
    assert not on_loop(loop, lambda: wake_lost_waiters(holder.event))


def test_loop_safe_set_from_a_thread_is_done_on_the_loop(loop: asyncio.AbstractEventLoop) -> None:
    ev = LoopSafeEvent(loop)
    blocker = threading.Event()
    loop.call_soon_threadsafe(blocker.wait, 5.0)  # the loop is busy: nothing it schedules runs
    ev.set()
    ev.set()  # a second one while the first is on its way schedules nothing more
    assert not ev.is_set()
    blocker.set()
    assert on_loop(loop, ev.is_set)
    on_loop(loop, ev.clear)
    assert on_loop(loop, lambda: (ev.set(), ev.is_set())[1])  # on the loop: the plain set()


def test_loop_safe_set_inside_an_atomic_block_wakes_nothing(loop: asyncio.AbstractEventLoop) -> None:
    """Inside one of the buffer's atomic blocks a push wakes nothing (atomic_end will)."""
    buffer = SimpleNamespace(atomic_counter=1)
    ev = LoopSafeEvent(loop, buffer)
    ev.set()
    assert not on_loop(loop, ev.is_set)  # the loop has run everything scheduled before
    buffer.atomic_counter = 0
    ev.set()
    assert on_loop(loop, ev.is_set)


def test_loop_safe_set_after_the_loop_closed_does_nothing() -> None:
    lp = asyncio.new_event_loop()
    lp.close()
    LoopSafeEvent(lp).set()  # viser's push after stop(): no error


def test_make_loop_safe_wakes_a_sender_left_parked_on_a_set_event(loop: asyncio.AbstractEventLoop) -> None:
    """Installing on a buffer whose sender the race has already stalled unblocks it."""
    buffer = SimpleNamespace(event_loop=loop, message_event=None, atomic_counter=0)
    buffer.message_event = on_loop(loop, asyncio.Event)

    class Holder:
        @property
        def event(self) -> asyncio.Event:
            return buffer.message_event  # read at every wait(), as viser does

    consumer = Consumer(loop, Holder())
    set_inside_wait(loop, buffer.message_event)
    assert consumer.woken_after(0)
    n = consumer.wakes
    assert not consumer.woken_after(n, 0.5)
    assert on_loop(loop, lambda: make_loop_safe(buffer))
    assert isinstance(buffer.message_event, LoopSafeEvent)
    assert consumer.woken_after(n)
    n = consumer.wakes
    buffer.message_event.set()  # from this thread, now safe
    assert consumer.woken_after(n)
    assert not on_loop(loop, lambda: make_loop_safe(buffer))  # once
