"""Run the real API server (uvicorn) in a background thread: for tests, examples and benchmarks.

``with serve_in_thread(manager) as base_url: ...`` binds uvicorn to a free loopback port, waits
until it accepts connections, and shuts it down (running the app's lifespan) on exit.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator

import uvicorn

from server.app import MAX_MESSAGES_PER_S, create_app
from server.errors import ServerFault
from server.sessions import SessionManager


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def serve_in_thread(
    manager: SessionManager,
    *,
    host: str = "127.0.0.1",
    port: int | None = None,
    token: str | None = None,
    max_messages_per_s: float = MAX_MESSAGES_PER_S,
) -> Iterator[str]:
    port = port or free_port(host)
    app = create_app(manager, token=token, max_messages_per_s=max_messages_per_s)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", ws="websockets-sansio", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise ServerFault(f"uvicorn did not start on {host}:{port}")
        time.sleep(0.02)
    try:
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(10)
