"""Typed errors of the ``perception`` package: one base, messages that say what is allowed.

Every error that ``perception`` raises on purpose is a :class:`PerceptionError`; each concrete
class also derives from the built-in a caller would catch (``ValueError``, ``KeyError``,
``RuntimeError``). :class:`ScanError` and :class:`GraspError` are the parameter errors of the
scan (:mod:`perception.scan` and its stages) and of the grasp detector
(:mod:`perception.grasps` and its stages); the errors of ``control`` (:mod:`control.errors`) and
of ``scenes`` that a perception function lets through keep their own types.
"""

from __future__ import annotations

__all__ = ["GraspError", "ParameterError", "PerceptionError", "RenderError", "ScanError", "UnknownNameError"]


class PerceptionError(Exception):
    """Base class of every error raised by ``perception``."""


class ParameterError(PerceptionError, ValueError):
    """A parameter or an input outside its allowed range or shape; the message names it and the range."""


class ScanError(ParameterError):
    """Bad scan parameters or inputs; the message says what was wrong and what is allowed."""


class GraspError(ParameterError):
    """Invalid input to the grasp detector; the message says what was wrong and what is allowed."""


class UnknownNameError(PerceptionError, KeyError):
    """An unknown camera, object or target name; the message lists the valid names."""


class RenderError(PerceptionError, RuntimeError):
    """A camera backend that cannot render (unavailable here, or closed)."""
