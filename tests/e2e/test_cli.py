"""The console script: ``teleop-console serve`` starts, serves the default session, stops."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest

from server.harness import free_port

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "server.cli", *args]


def test_serve_headless_answers_and_stops_on_sigint(tmp_path) -> None:
    port = free_port()
    env = {**os.environ, "TELEOP_CONSOLE_TOKEN": ""}
    proc = subprocess.Popen(
        _cli("serve", "--headless", "--api-port", str(port), "--clock", "fast", "--data-dir", str(tmp_path)),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 60
        body = None
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/sessions", timeout=2) as r:
                    body = json.loads(r.read())
                break
            except OSError:
                time.sleep(0.2)
        assert body is not None, "the API did not come up"
        ids = [s["id"] for s in body] if isinstance(body, list) else [s["id"] for s in body["sessions"]]
        assert "default" in ids
        time.sleep(1.0)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/sessions/default", timeout=2) as r:
            info = json.loads(r.read())
        assert info["clock"] == "fast" and info["tick"] > 1000  # the fast loop runs on its own
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    assert "API   http://127.0.0.1:" in out
    assert proc.returncode == 0, out


def test_non_loopback_without_token_is_refused() -> None:
    env = {k: v for k, v in os.environ.items() if k != "TELEOP_CONSOLE_TOKEN"}
    r = subprocess.run(
        _cli("serve", "--headless", "--host", "0.0.0.0"), capture_output=True, text=True, env=env, timeout=60
    )
    assert r.returncode == 2
    assert "token" in r.stderr.lower()


def test_unknown_scene_lists_the_scenes() -> None:
    r = subprocess.run(_cli("serve", "--headless", "--scene", "nope"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "romans_cell" in r.stderr
