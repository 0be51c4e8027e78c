"""Fixtures of the page tests: a real session on a free port and Debian's headless Chromium."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from webui.headless import CHROMIUM, CHROMIUM_ARGS


def pytest_configure(config: pytest.Config) -> None:
    # pyproject registers them; repeated here so that this folder also runs on its own.
    config.addinivalue_line("markers", "slow: slow end-to-end tests (real server, browser)")
    config.addinivalue_line("markers", "e2e: end-to-end tests over the real server or the real page")


@pytest.fixture(scope="module")
def manager(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from server.sessions import SessionManager

    m = SessionManager(data_dir=tmp_path_factory.mktemp("runs"))
    m.start()
    yield m
    m.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).exists():
        pytest.fail("Debian's chromium is not installed: run `bash scripts/setup.sh --test` (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()
