"""The study's console launcher (study/console.py): start, a study on it, stop, no orphans, clear errors.

Slow: each test starts real consoles (``python -m server.cli serve --headless``) as child processes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from server.client import ConsoleClient
from study import runner
from study.console import ConsoleProcess
from study.errors import ConsoleUnavailable
from tests.procs import alive
from tests.structure import ROOT

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

WAIT_S = 120.0  # deadline for a process to go away on a loaded machine (polled, not a timing claim)


def _family(pid: int) -> list[int]:
    import psutil

    return [pid, *(c.pid for c in psutil.Process(pid).children(recursive=True))]


def _wait_gone(pids: list[int]) -> list[int]:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.2)
    return [p for p in pids if alive(p)]


def test_console_starts_answers_with_regions_and_stops(tmp_path: Path) -> None:
    console = ConsoleProcess(data_dir=tmp_path / "data")
    console.start()
    try:
        assert console.alive() and console.pid is not None
        client = ConsoleClient(console.url)
        assert client.health()["status"] == "ok"
        family = _family(console.pid)
        info = client.get_session("default")
        assert info["clock"] == "lockstep"
        with client.connect("default") as conn:
            assert conn.regions == info["regions"]
            assert set(conn.regions) == {"bin", "workspace"}
    finally:
        code = console.stop()
    assert code == 0, console.log_tail()  # stdin EOF: the graceful stop (SIGINT), not the SIGKILL
    assert not console.alive()
    assert _wait_gone(family) == [], "processes of the console outlived stop()"
    assert (tmp_path / "data" / "console.log").exists()  # a given data directory is kept


def test_a_study_on_its_own_console_writes_results_and_leaves_nothing(tmp_path: Path) -> None:
    cfg = runner.StudyConfig("exp1", subjects=1, reps=1, conditions=("T",))
    records = runner.run_study(cfg, tmp_path / "out", workers=1, progress=None)
    assert len(records) == 1 and records[0]["success"] is True, records
    assert records[0]["reason"] == "completed"
    assert {p.name for p in (tmp_path / "out").iterdir()} >= {"results.jsonl", "results.csv", "results.json"}
    assert "console" not in runner._WORKER  # the serial run stopped the console it started


def test_killing_the_harness_takes_its_console_along(tmp_path: Path) -> None:
    """kill -9 of the process that started a console: the console (and its cells) stop too."""
    script = textwrap.dedent(
        """
        import json, sys, time
        from study.console import ConsoleProcess
        c = ConsoleProcess(data_dir=sys.argv[1])  # given: a killed harness cannot delete a temporary one
        c.start()
        print(json.dumps({"pid": c.pid, "url": c.url}), flush=True)
        time.sleep(3600)
        """
    )
    harness = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path / "data")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    family: list[int] = []
    try:
        assert harness.stdout is not None
        line = harness.stdout.readline()
        assert line, "the harness did not start its console"
        info = json.loads(line)
        family = _family(int(info["pid"]))
        assert ConsoleClient(info["url"]).health()["status"] == "ok"
        os.kill(harness.pid, signal.SIGKILL)
        harness.wait(30)
        assert _wait_gone(family) == [], "the console outlived the harness that started it"
    finally:
        for pid in [harness.pid, *family]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_console_that_cannot_start_is_a_clear_error(tmp_path: Path) -> None:
    console = ConsoleProcess(clock="sundial", data_dir=tmp_path)  # not a clock: the CLI refuses it
    with pytest.raises(ConsoleUnavailable, match=r"(?s)exited with status 2.*invalid choice: 'sundial'"):
        console.start()
    assert not console.alive()
