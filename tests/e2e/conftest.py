from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from server.harness import serve_in_thread
from server.sessions import SessionManager


@pytest.fixture(scope="module")
def api_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real uvicorn server on a free loopback port with a fresh session manager."""
    data: Path = tmp_path_factory.mktemp("runs")
    with serve_in_thread(SessionManager(data_dir=data)) as url:
        yield url
