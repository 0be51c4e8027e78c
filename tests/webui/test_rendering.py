"""The page's two lightings (``webui.rendering.RENDERINGS``) as they reach a tab on the wire.

"full" is viser's default (environment map and cascaded shadows): the page sends nothing for
it. "fast" (for browsers without a GPU) turns the default lights' shadows and the environment
map off for the tab before anything else; switching a tab back sends the default map again.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import pytest

from server.harness import free_port
from tests.waiting import wait_until
from tests.webui.wire import WireClient
from webui import ConsoleUI
from webui.rendering import apply_rendering

pytestmark = [pytest.mark.slow, pytest.mark.e2e]


@pytest.fixture
def session(manager: Any) -> Iterator[Any]:
    s = manager.create(scene="romans_cell", clock="lockstep")
    yield s
    manager.delete(s.id)


@contextlib.contextmanager
def _tab(session: Any, rendering: str) -> Iterator[tuple[ConsoleUI, WireClient]]:
    ui = ConsoleUI(session, port=free_port(), rendering=rendering)
    ui.start()
    client = WireClient(ui.url)
    try:
        assert wait_until(lambda: len(ui._tabs) == 1, 60.0), "the tab was not built"
        yield ui, client
    finally:
        client.close()
        ui.stop()


def _shadows_and_map(messages: list[dict[str, Any]]) -> tuple[bool | None, bool | None]:
    """The last default-lights shadow flag and whether the last environment map is set."""
    shadow = next((m["cast_shadow"] for m in reversed(messages) if m["type"] == "EnableLightsMessage"), None)
    env = next((m["hdri_data"] is not None for m in reversed(messages) if m["type"] == "EnvironmentMapMessage"), None)
    return shadow, env


def test_fast_rendering_turns_shadows_and_the_map_off_and_back(session: Any) -> None:
    with _tab(session, "fast") as (ui, client):
        assert wait_until(lambda: _shadows_and_map(client.lighting_messages()) == (False, False), 20.0), (
            client.lighting_messages()
        )
        tab = next(iter(ui._tabs.values()))
        assert tab.h["fast_render"].value is True
        apply_rendering(tab.client, "full")  # what the tab's "Fast rendering" checkbox does
        assert wait_until(lambda: _shadows_and_map(client.lighting_messages()) == (True, True), 20.0)


def test_full_rendering_sends_viser_defaults_untouched(session: Any) -> None:
    with _tab(session, "full") as (ui, client):
        tab = next(iter(ui._tabs.values()))
        assert wait_until(lambda: client.frames > 5, 20.0)
        assert tab.h["fast_render"].value is False
        assert client.lighting_messages() == []


def test_unknown_rendering_is_refused(session: Any) -> None:
    with pytest.raises(ValueError, match="rendering must be one of"):
        ConsoleUI(session, port=free_port(), rendering="raytraced")
