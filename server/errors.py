"""Typed errors of the console, all under one base.

Every error carries a stable ``code`` (the wire-level ``error.code`` of ``docs/protocol.md``)
and a message saying what was wrong and what is allowed.
"""

from __future__ import annotations


class ConsoleError(Exception):
    """Base of every error the console reports to a client."""

    code: str = "internal"

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else self.code


class BadMessage(ConsoleError):
    """Malformed JSON, wrong shape/type, NaN/Inf, unknown field or message type."""

    code = "bad_message"


class OutOfRange(ConsoleError):
    """A well-formed value outside its allowed range."""

    code = "out_of_range"


class NotController(ConsoleError):
    """A motion command from a client that does not hold control."""

    code = "not_controller"


class ControlTaken(ConsoleError):
    """take_control while another client holds control."""

    code = "control_taken"


class WrongClock(ConsoleError):
    """A command that the session's clock does not allow (``step`` outside lockstep)."""

    code = "wrong_clock"


class UnknownSession(ConsoleError):
    code = "unknown_session"


class UnknownScene(ConsoleError):
    code = "unknown_scene"


class UnknownMode(ConsoleError):
    code = "unknown_mode"


class UnknownObject(ConsoleError):
    """An object name that is not in the session's cell."""

    code = "unknown_object"


class EStopEngaged(ConsoleError):
    """A motion command while the emergency stop is engaged."""

    code = "estop_engaged"


class RateLimited(ConsoleError):
    code = "rate_limited"


class FrameTooLarge(ConsoleError):
    code = "frame_too_large"


class Unauthorized(ConsoleError):
    code = "unauthorized"


class CellCrashed(ConsoleError):
    """The session's cell process died; ``reset`` starts a fresh one."""

    code = "cell_crashed"


class SessionClosing(ConsoleError):
    """A command to a session that is being closed."""

    code = "session_closing"


class TooManySessions(BadMessage):
    """Creating a session beyond ``--max-sessions`` (wire code ``bad_message``, as before)."""
