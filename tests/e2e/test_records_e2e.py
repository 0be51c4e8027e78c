"""Records survive kill -9 of the whole console: the partial trial recovered and marked interrupted,
finished trials byte-identical, trial ids never reused (a real console process, real websocket)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from records.reader import read_record
from server.client import ClientError, ConsoleClient
from server.harness import free_port

pytestmark = [pytest.mark.e2e, pytest.mark.slow]
DOWN = [0.0, 1.0, 0.0, 0.0]


def _start(port: int, data: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--headless", "--no-scan", "--clock", "realtime"]
        + ["--api-port", str(port), "--data-dir", str(data)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "TELEOP_CONSOLE_TOKEN": ""},
        start_new_session=True,
    )


def _wait_up(client: ConsoleClient, deadline_s: float = 120.0) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        with contextlib.suppress(ClientError):
            client.get_session("default")
            return
        time.sleep(0.2)
    raise AssertionError("the console did not come up")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_kill_9_mid_trial_then_restart_recovers_it(tmp_path: Path) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    client = ConsoleClient(url)
    proc = _start(port, tmp_path)
    try:
        _wait_up(client)
        with client.connect("default") as conn:
            conn.take_control()
            conn.trial_start("cube")
            conn.hand_pose([0.5, 0.05, 0.5], DOWN)
            time.sleep(0.5)
            conn.trial_stop()
            end = time.monotonic() + 10
            while not conn.trials and time.monotonic() < end:
                conn.request_state()
            assert conn.trials, "no trial summary"
            finished = conn.trials[-1]
            conn.trial_start("cube")
            for k in range(40):  # a second trial, 2 s of motion, killed in the middle
                conn.hand_pose([0.5, 0.05 + 0.002 * k, 0.5], DOWN)
                time.sleep(0.05)
            live = client.request("GET", "/trials?status=recording")
            assert live["total"] == 1
            victim = live["trials"][0]["id"]
        done_path = Path(finished["record"])
        done_sha = _sha(done_path)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        time.sleep(0.5)  # the cell dies with its parent (PDEATHSIG)
        proc = _start(port, tmp_path)
        _wait_up(client)
        t = client.request("GET", f"/trials/{victim}")
        assert t["status"] == "interrupted" and t["end_reason"] == "interrupted"
        rec = read_record(Path(t["record_path"]))
        assert rec.summary is None and not rec.scan.torn  # a torn tail, if any, was cut off
        assert 500 < rec.rows == t["summary"]["ticks"]  # about 2 s recorded, up to its last block
        first = client.request("GET", f"/trials/{finished['id']}")
        assert first["status"] == "complete" and _sha(done_path) == done_sha  # never altered
        with client.connect("default") as conn:  # a new trial gets a new id
            conn.take_control()
            conn.trial_start("cube")
            time.sleep(0.2)
            ids = {x["id"] for x in client.request("GET", "/trials")["trials"]}
            assert len(ids) == 3 and {victim, finished["id"]} < ids
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
