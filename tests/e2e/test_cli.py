"""The console script: ``teleop-console serve`` starts, serves the default session, stops."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest

from server.harness import free_port
from tests.procs import alive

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
        info = _get(port, "/sessions/default")
        # a fast session with no client pauses (no CPU burnt for nobody) ...
        assert info["clock"] == "fast" and info["status"] == "paused" and info["tick"] == 0, info
        # ... and runs while one is connected
        from server.client import ConsoleClient

        with ConsoleClient(f"http://127.0.0.1:{port}").connect("default"):
            # (polled: how many ticks a second a loaded machine runs is not this test's business)
            end = time.monotonic() + 60.0
            info = _get(port, "/sessions/default")
            while not (info["status"] == "running" and info["tick"] > 1000) and time.monotonic() < end:
                time.sleep(0.2)
                info = _get(port, "/sessions/default")
            assert info["status"] == "running" and info["tick"] > 1000, info
        time.sleep(0.5)
        tick = _get(port, "/sessions/default")["tick"]
        time.sleep(0.5)
        info = _get(port, "/sessions/default")
        assert info["status"] == "paused" and info["tick"] == tick, info
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    assert "API   http://127.0.0.1:" in out
    assert proc.returncode == 0, out


def _get(port: int, path: str) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5) as r:
        return json.loads(r.read())


def test_kill_9_of_the_console_leaves_no_process_and_no_shared_memory(tmp_path) -> None:
    port = free_port()
    shm_before = set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
    proc = subprocess.Popen(
        _cli("serve", "--headless", "--no-scan", "--api-port", str(port), "--data-dir", str(tmp_path)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "TELEOP_CONSOLE_TOKEN": ""},
        start_new_session=True,  # its own process group: nothing of it survives the test
    )
    try:
        deadline = time.monotonic() + 90
        info = None
        while time.monotonic() < deadline:
            try:
                info = _get(port, "/sessions/default")
                break
            except OSError:
                time.sleep(0.2)
        assert info is not None, "the API did not come up"
        pids = [info["processes"]["cell"], info["processes"]["worker"]]
        assert all(isinstance(p, int) for p in pids) and all(alive(p) for p in pids)
        import psutil

        family = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        assert set(pids) <= set(family)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(alive(p) for p in family):
            time.sleep(0.1)
        assert not [p for p in family if alive(p)], "processes of the console outlived it"
        shm_after = set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
        assert not {n for n in shm_after - shm_before if "teleop" in n or n.startswith("psm_")}
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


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
