"""The page keeps updating while many threads push scene and GUI updates (the issue's stall).

viser 1.1.1 wakes its websocket sender by calling ``asyncio.Event.set()`` from whatever thread
pushes a message (``infra/_async_message_buffer.py`` line 221). If that lands while the
event loop is between ``Event.wait()``'s flag check and its waiter registration, the waiter is
never woken and the connection's sender stalls for good (see ``webui.loopsafe``). Here
several bare websocket tabs (``tests.webui.wire``) are connected to a ConsoleUI while hammer
threads update scene nodes of every tab and of the shared scene from outside the loop, with the
interpreter's thread switch interval cut to 1 µs so that the loop thread is interrupted inside
that window often. Every round, marker nodes (one per tab, one shared) are moved and every tab
must receive them. Today's code stalls within seconds; nothing is asserted about speed.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from server.harness import free_port
from tests.waiting import wait_until
from tests.webui.wire import WireClient
from webui import ConsoleUI

pytestmark = [pytest.mark.slow, pytest.mark.e2e]

N_TABS = 3
N_HAMMERS = 6
NOISE_NODES = 4
CONTENTION_S = 20.0  # how long the hammer threads run
DELIVERY_TIMEOUT_S = 20.0  # generous: a marker not delivered by then is a stalled sender
SWITCH_INTERVAL_S = 1e-6


@pytest.fixture
def console_with_tabs(manager: Any) -> Iterator[tuple[ConsoleUI, list[WireClient]]]:
    session = manager.create(scene="romans_cell", clock="realtime")
    ui = ConsoleUI(session, port=free_port())
    ui.start()
    clients: list[WireClient] = []
    try:
        clients = [WireClient(ui.url) for _ in range(N_TABS)]
        assert wait_until(lambda: len(ui._tabs) == N_TABS, 60.0), f"{len(ui._tabs)} of {N_TABS} tabs built"
        yield ui, clients
    finally:
        for c in clients:
            c.close()
        ui.stop()
        manager.delete(session.id)


def _markers(ui: ConsoleUI) -> tuple[Any, list[Any]]:
    """A node in the shared scene and one in each tab's own scene, all named alike in every tab."""
    server = ui._server
    assert server is not None
    shared = server.scene.add_frame("/contention/shared_marker", axes_length=0.01, show_axes=False)
    per_tab = [
        t.client.scene.add_frame("/contention/tab_marker", axes_length=0.01, show_axes=False) for t in ui._tabs.values()
    ]
    return shared, per_tab


def _assert_markers_flow(shared: Any, per_tab: list[Any], clients: list[WireClient], rounds: range) -> None:
    """Move the markers from this (non-loop) thread; every tab must receive each move."""
    for r in rounds:
        pos = (float(r), 0.0, 0.0)
        shared.position = pos
        for m in per_tab:
            m.position = pos

        def delivered(pos: tuple[float, ...] = pos) -> bool:
            return all(
                c.position("/contention/shared_marker") == pos and c.position("/contention/tab_marker") == pos
                for c in clients
            )

        if not wait_until(delivered, DELIVERY_TIMEOUT_S):
            late = [
                (i, c.position("/contention/shared_marker"), c.position("/contention/tab_marker"))
                for i, c in enumerate(clients)
            ]
            pytest.fail(f"marker move {pos} not delivered in {DELIVERY_TIMEOUT_S:.0f} s (tab, shared, own): {late}")


def _pause_line() -> int:
    """The line of ``asyncio.Event.wait`` after its flag check, before it registers its waiter."""
    lines, first = inspect.getsourcelines(asyncio.Event.wait)
    return first + next(i for i, text in enumerate(lines) if "create_future" in text)


def test_a_push_while_a_sender_parks_does_not_stall_it(
    console_with_tabs: tuple[ConsoleUI, list[WireClient]],
) -> None:
    """The stall's interleaving, forced: viser's event loop is held inside ``Event.wait()`` of one
    tab's message buffer, between the flag check and the waiter registration (a thread switch
    can fall there), while this thread pushes an update to that tab; then updates must go on
    flowing to every tab. Today's code: the push sets the flag with no waiter to wake, the
    waiter registered next is never woken, and that tab gets nothing more, for good."""
    ui, clients = console_with_tabs
    shared, per_tab = _markers(ui)
    _assert_markers_flow(shared, per_tab, clients, range(1, 3))
    tab = next(iter(ui._tabs.values()))
    buffer = tab.client._websock_connection.get_message_buffer()
    wait_code = asyncio.Event.wait.__code__
    pause_line = _pause_line()
    parked, pushed = threading.Event(), threading.Event()

    def in_wait(frame: Any, event: str, arg: Any) -> Any:
        if (
            event == "line"
            and frame.f_lineno == pause_line
            and not parked.is_set()
            and frame.f_locals.get("self") is buffer.message_event
        ):
            parked.set()
            pushed.wait(10.0)  # releases the GIL: the push below runs here
        return in_wait

    def tracer(frame: Any, event: str, arg: Any) -> Any:
        return in_wait if frame.f_code is wait_code else None

    buffer.event_loop.call_soon_threadsafe(sys.settrace, tracer)
    try:
        assert parked.wait(30.0), "the tab's sender never waited for a message"
        per_tab[0].position = (0.5, 0.5, 0.5)  # pushed from this thread while the loop stands in wait()
    finally:
        pushed.set()
        buffer.event_loop.call_soon_threadsafe(sys.settrace, None)
    _assert_markers_flow(shared, per_tab, clients, range(3, 6))
    # Delivered because the wake-up went through the loop, not by the periodic repair.
    assert ui.page_stats()["lost_wakeups_repaired"] == 0


def test_updates_keep_flowing_under_contention(
    console_with_tabs: tuple[ConsoleUI, list[WireClient]], caplog: pytest.LogCaptureFixture
) -> None:
    """Hammer threads update scene nodes of every tab and of the shared scene in atomic blocks
    of 10-40 ms (as the page's frames do; viser's senders keep waking and parking while a block
    is open) with the switch interval at 1 µs, while the page's own threads run; the markers must
    keep arriving, no push may raise, and the page's threads must log no error. (The previous
    code: runs of 20 s to 60 s saw "deque mutated during iteration" raised out of pushes or logged
    by the update thread, "webui: frame update failed", as in the issue; the stall itself is rare
    this way, hence the forced test above.)"""
    ui, clients = console_with_tabs
    server = ui._server
    assert server is not None
    caplog.set_level(logging.ERROR, logger="webui")
    shared, per_tab = _markers(ui)
    scopes: list[tuple[Any, list[Any]]] = [
        (server, [server.scene.add_frame(f"/contention/shared_{i}", show_axes=False) for i in range(NOISE_NODES)])
    ]
    for t in ui._tabs.values():
        nodes = [t.client.scene.add_frame(f"/contention/tab_{i}", show_axes=False) for i in range(NOISE_NODES)]
        scopes.append((t.client, nodes))
    stop = threading.Event()
    errors: list[str] = []

    def hammer(k: int) -> None:
        rng = np.random.default_rng(k)
        while not stop.is_set():
            scope, nodes = scopes[int(rng.integers(len(scopes)))]
            block_end = time.monotonic() + float(rng.uniform(0.01, 0.04))
            with scope.atomic():
                while time.monotonic() < block_end and not stop.is_set():
                    try:
                        nodes[int(rng.integers(len(nodes)))].position = tuple(float(v) for v in rng.random(3))
                    except RuntimeError as e:  # today's code: "deque mutated during iteration"
                        errors.append(str(e))
                    time.sleep(0.0005)
            time.sleep(float(rng.uniform(0.0, 0.02)))

    hammers = [threading.Thread(target=hammer, args=(k,), name=f"hammer-{k}", daemon=True) for k in range(N_HAMMERS)]
    old_interval = sys.getswitchinterval()
    rounds = 0
    try:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        for t in hammers:
            t.start()
        end = time.monotonic() + CONTENTION_S
        while time.monotonic() < end:
            rounds += 1
            _assert_markers_flow(shared, per_tab, clients, range(rounds, rounds + 1))
    finally:
        stop.set()
        sys.setswitchinterval(old_interval)
        for t in hammers:
            t.join(timeout=5.0)
    print(f"\n{rounds} marker moves delivered to {len(clients)} tabs; pushes that raised: {len(errors)}")
    assert rounds > 3
    assert not errors, f"pushes raised: {sorted(set(errors))}"
    logged = [
        f"{r.getMessage()} {r.exc_info[1] if r.exc_info else ''}" for r in caplog.records if r.name.startswith("webui")
    ]
    assert not logged, f"the page's threads logged: {logged}"
    assert ui.page_stats()["frame_errors"] == 0
    # And the page's own updates go on after it.
    counts = [c.frames for c in clients]
    assert wait_until(lambda: all(c.frames > n for c, n in zip(clients, counts, strict=True)), DELIVERY_TIMEOUT_S)


def test_server_notes_a_tab_whose_messages_are_not_sent(
    console_with_tabs: tuple[ConsoleUI, list[WireClient]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Server side: a tab whose queued messages are not sent for STALL_AFTER_S is listed in
    ``page_stats()["stalled_clients"]`` (and logged), and leaves the list when they flow again."""
    import webui.loopsafe

    monkeypatch.setattr(webui.loopsafe, "STARTUP_GRACE_S", 0.0)
    ui, clients = console_with_tabs
    tab = next(iter(ui._tabs.values()))
    vid = tab.client.client_id
    assert wait_until(lambda: vid not in ui.page_stats()["stalled_clients"], 30.0), ui.page_stats()
    episodes = ui.page_stats()["stall_episodes"]
    with tab.client.atomic():  # viser sends nothing of the block until it ends: a held sender
        assert wait_until(lambda: vid in ui.page_stats()["stalled_clients"], 15.0), ui.page_stats()
    assert wait_until(lambda: vid not in ui.page_stats()["stalled_clients"], 15.0), ui.page_stats()
    assert ui.page_stats()["stall_episodes"] > episodes
    assert ui.page_stats()["lost_wakeups_repaired"] == 0
