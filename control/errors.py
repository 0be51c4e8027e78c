"""Typed errors of the ``control`` package: one base, messages that say what is allowed."""

from __future__ import annotations

__all__ = ["ControlError", "ParameterError", "ShapeError"]


class ControlError(Exception):
    """Base class of every error raised by ``control``."""


class ParameterError(ControlError, ValueError):
    """A parameter (or ``dt``) is outside its allowed range; the message names field and range."""


class ShapeError(ControlError, ValueError):
    """An array argument has the wrong shape; the message gives the expected shape."""
