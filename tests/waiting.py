"""Polling for a condition in tests (never a fixed sleep: a loaded machine is slow, not wrong)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(pred: Callable[[], object], timeout_s: float = 30.0, period_s: float = 0.02) -> bool:
    """True as soon as ``pred()`` is truthy; after ``timeout_s``, its last answer."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period_s)
    return bool(pred())
