"""Typed errors of the ``control`` package: one base, messages that say what is allowed.

Every error that ``control`` raises on purpose is a :class:`ControlError`; the concrete classes
also derive from the built-in a caller would catch (``ValueError``, ``TypeError``). The server
maps them to its wire codes (``server.errors``), so their names and bases are part of the API.
"""

from __future__ import annotations

__all__ = ["ControlError", "DeclarationError", "ParameterError", "ShapeError"]


class ControlError(Exception):
    """Base class of every error raised by ``control``."""


class ParameterError(ControlError, ValueError):
    """A parameter (or ``dt``) is outside its allowed range; the message names field and range."""


class ShapeError(ControlError, ValueError):
    """An array argument has the wrong shape; the message gives the expected shape."""


class DeclarationError(ControlError, TypeError):
    """A parameter dataclass declares a tunable field wrongly (a bug in the code, raised on first use)."""
