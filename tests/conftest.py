"""Every test's console writes its records under a temporary data directory, never the user's."""

from __future__ import annotations

import os
import tempfile


def pytest_configure() -> None:
    if "TELEOP_CONSOLE_DATA" not in os.environ:
        os.environ["TELEOP_CONSOLE_DATA"] = tempfile.mkdtemp(prefix="teleop-console-test-")
