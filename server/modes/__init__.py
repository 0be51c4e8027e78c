"""Modes of the console (``shared/DESIGN.md``): one interface, one file each.

``MODES`` maps a mode name to its class; ``MODE_NAMES`` is the tuple of valid names (the wire
protocol checks ``mode`` messages against it). Later modes register here.
"""

from __future__ import annotations

from server.modes.base import Mode, ModeOutput, TickInput
from server.modes.coaching import CoachingMode
from server.modes.fixed import FixedMode
from server.modes.guided import GuidedMode
from server.modes.integral import IntegralMode
from server.modes.learned import LearnedMode
from server.modes.teleop import TeleopMode

MODES: dict[str, type[Mode]] = {
    m.name: m for m in (TeleopMode, FixedMode, GuidedMode, IntegralMode, LearnedMode, CoachingMode)
}
MODE_NAMES: tuple[str, ...] = tuple(MODES)

__all__ = [
    "MODES",
    "MODE_NAMES",
    "Mode",
    "ModeOutput",
    "TickInput",
    "TeleopMode",
    "FixedMode",
    "GuidedMode",
    "IntegralMode",
    "LearnedMode",
    "CoachingMode",
]
