"""The study's errors, under one base: :class:`StudyError`; each message says what was wrong and what is allowed."""

from __future__ import annotations

__all__ = ["ConsoleUnavailable", "ModeUnavailable", "RegionsMissing", "StudyError"]


class StudyError(Exception):
    """A study cannot run as asked; the message says what is missing and what is allowed."""


class ModeUnavailable(StudyError):
    """A condition needs a mode that the server does not have."""


class ConsoleUnavailable(StudyError):
    """The console the study started did not come up (the message carries the tail of its log)."""


class RegionsMissing(StudyError):
    """The console's ``hello`` had no ``regions`` (bin and master workspace): a server older than the study."""
