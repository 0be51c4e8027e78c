"""Process helpers for the tests that start consoles as child processes (``tests/e2e``, ``tests/study``)."""

from __future__ import annotations

import os


def alive(pid: int) -> bool:
    """True while process ``pid`` runs; a zombie (exited, not yet reaped by its parent) is dead."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False
