"""The console a study talks to, started as a child process: launch, health wait, stop, no orphans.

:class:`ConsoleProcess` runs ``python -m server.cli serve --headless --no-scan --clock C
--api-port P --data-dir D --stop-on-stdin-eof`` (the same program as the ``teleop-console``
script, started with this interpreter, ``sys.executable``, so that it needs nothing on ``PATH``
and runs in the same environment), waits until ``GET /health`` answers, and stops it.

- **Same code as the client.** The directory that holds the imported ``server`` package is put
  first on the child's ``PYTHONPATH``, so a harness started from a source tree (``python
  bench/run_studies.py``, ``PYTHONPATH=...``) gets a console of that tree, not another install.
- **Start-up.** The port is a free loopback port picked just before the start; if the child exits
  before it answers (e.g. another process took the port) it is started again on a new port, up to
  ``START_ATTEMPTS`` times. It must answer within ``startup_timeout_s`` (120 s by default: a
  loaded machine); otherwise :class:`~study.errors.ConsoleUnavailable` carries the tail of the
  child's log (stdout and stderr, ``console.log`` in the data directory).
- **Stop.** :meth:`ConsoleProcess.stop` closes the child's stdin: the console then stops
  gracefully (SIGINT; its sessions and cell processes end); then, at the latest after
  ``stop_timeout_s``, whatever is left of the child's process group (it runs in a session of its
  own) is killed.
- **No orphans.** ``--stop-on-stdin-eof`` makes the console stop when the pipe's write end closes,
  which the kernel does when this process ends for any reason, ``kill -9`` included; the
  console's cells and workers die with it (``server/procs.py``).

The data directory (trials' series) is a fresh temporary one unless ``data_dir`` is given; a
temporary one is deleted at :meth:`ConsoleProcess.stop`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO

import server.client
from server.client import ClientError, ConsoleClient
from study.errors import ConsoleUnavailable

__all__ = ["START_ATTEMPTS", "ConsoleProcess", "console_command"]

START_ATTEMPTS = 3
LOG_TAIL_CHARS = 4000
SOURCE_ROOT = Path(server.client.__file__).resolve().parents[1]  # holds the server package this client imports


def console_command(port: int, data_dir: Path, clock: str = "lockstep") -> list[str]:
    """The command line of a headless console on ``127.0.0.1:port`` that stops at stdin EOF."""
    return [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--headless",
        "--no-scan",
        "--clock",
        clock,
        "--api-port",
        str(port),
        "--data-dir",
        str(data_dir),
        "--stop-on-stdin-eof",
    ]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ConsoleProcess:
    """A headless console in a child process (see the module docstring); a context manager.

    Attributes (after :meth:`start`): ``url`` (``http://127.0.0.1:PORT``), ``data_dir``, ``pid``.
    """

    def __init__(
        self,
        *,
        clock: str = "lockstep",
        data_dir: Path | None = None,
        startup_timeout_s: float = 120.0,
        stop_timeout_s: float = 30.0,
    ) -> None:
        self.clock = clock
        self._own_dir = data_dir is None
        self.data_dir = Path(data_dir) if data_dir is not None else Path(tempfile.mkdtemp(prefix="teleop-study-"))
        self.startup_timeout_s = float(startup_timeout_s)
        self.stop_timeout_s = float(stop_timeout_s)
        self.url = ""
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def log_path(self) -> Path:
        return self.data_dir / "console.log"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def log_tail(self, n_chars: int = LOG_TAIL_CHARS) -> str:
        """The end of the child's output (stdout and stderr)."""
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return text[-n_chars:]

    # ------------------------------------------------------------------ start
    def start(self) -> str:
        """Start the console and wait until it answers; returns its URL.

        Raises:
            ConsoleUnavailable: it exited ``START_ATTEMPTS`` times before answering, or did not
                answer within ``startup_timeout_s``.
        """
        if self.alive():
            return self.url
        self.data_dir.mkdir(parents=True, exist_ok=True)
        deadline = time.monotonic() + self.startup_timeout_s
        code: int | None = None
        for _attempt in range(START_ATTEMPTS):
            port = _free_port()
            self._spawn(port)
            url = f"http://127.0.0.1:{port}"
            if self._wait_healthy(url, deadline):
                self.url = url
                return url
            code = self._proc.poll() if self._proc is not None else None
            if code is None:  # still starting when the time ran out
                break
        tail = self.log_tail()
        self.stop()
        if code is None:
            raise ConsoleUnavailable(
                f"the console ({' '.join(console_command(port, self.data_dir, self.clock))}) did not answer "
                f"GET /health within {self.startup_timeout_s:.0f} s; the end of its log:\n{tail}"
            )
        raise ConsoleUnavailable(
            f"the console ({' '.join(console_command(port, self.data_dir, self.clock))}) exited with status "
            f"{code} before answering GET /health ({START_ATTEMPTS} attempts); the end of its log:\n{tail}"
        )

    def _spawn(self, port: int) -> None:
        if self._proc is not None and self._proc.stdin is not None:  # an attempt that exited
            self._proc.stdin.close()
        self._close_log()
        self._log = self.log_path.open("ab")
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SOURCE_ROOT), env.get("PYTHONPATH", "")) if p)
        self._proc = subprocess.Popen(
            console_command(port, self.data_dir, self.clock),
            stdin=subprocess.PIPE,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # its own process group: stop() can kill all of it; Ctrl-C goes through us
        )

    def _wait_healthy(self, url: str, deadline: float) -> bool:
        """True once ``GET /health`` answers; False when the child exited or the deadline passed."""
        client = ConsoleClient(url, timeout=2.0)
        while time.monotonic() < deadline:
            if self._proc is None or self._proc.poll() is not None:
                return False
            with contextlib.suppress(ClientError, OSError):
                if client.health().get("status") == "ok":
                    return True
            time.sleep(0.25)
        return False

    # ------------------------------------------------------------------ stop
    def stop(self) -> int | None:
        """Stop the console (stdin EOF → graceful; then SIGKILL to its group); returns its exit status."""
        proc, self._proc = self._proc, None
        code: int | None = None
        if proc is not None:
            if proc.stdin is not None:
                with contextlib.suppress(OSError):
                    proc.stdin.close()
            try:
                code = proc.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                code = None
            with contextlib.suppress(ProcessLookupError, PermissionError):  # the group: stragglers too
                os.killpg(proc.pid, signal.SIGKILL)
            if code is None:
                code = proc.wait()
        self._close_log()
        if self._own_dir:
            shutil.rmtree(self.data_dir, ignore_errors=True)
        return code

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> ConsoleProcess:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
