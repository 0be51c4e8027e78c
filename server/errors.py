"""Typed errors of the server layer (``server``, ``webui`` and the client), all under one base.

Every error carries a stable ``code`` (the wire-level ``error.code`` of ``docs/protocol.md``)
and a message saying what was wrong and what is allowed. The errors a client receives are the
subclasses below with their wire codes; :class:`ConfigError` (a bad setting given to the server
or the page at start-up) and :class:`ServerFault` (an internal failure: a cell process gone, a
snapshot that does not fit, a tunable declared twice) never reach the wire with a code of their
own (a fault is reported as ``internal`` or, for a dead cell, as ``cell_crashed``). The client
(:class:`server.client.ClientError`) raises under the same base. The other layers have one root
each: ``control.errors.ControlError``, ``perception.errors.PerceptionError`` and
``scenes.SceneError``.
"""

from __future__ import annotations


class ConsoleError(Exception):
    """Base of every error the console reports to a client."""

    code: str = "internal"

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code


class ConfigError(ConsoleError, ValueError):
    """A bad setting given to the server or the page (a constructor or CLI argument).

    Raised at start-up, never in answer to a client: were one to reach a client, it is an
    ``internal`` error of the server."""

    code = "internal"


class ServerFault(ConsoleError, RuntimeError):
    """An internal failure of the server, not caused by the client's message."""

    code = "internal"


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


class ModeUnavailable(ConsoleError):
    """A mode that cannot be entered now (mode ``learned`` without usable demonstrations)."""

    code = "mode_unavailable"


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


class Forbidden(ConsoleError):
    """A trainee asking for another operator's data or an instructor's action (HTTP 403)."""

    code = "forbidden"


class CellCrashed(ConsoleError):
    """The session's cell process died; ``reset`` starts a fresh one."""

    code = "cell_crashed"


class RecordingFailed(ConsoleError):
    """A trial's record could not be written; the loop goes on and the trial ends incomplete."""

    code = "recording_failed"


class CellGone(ServerFault):
    """Inside the server: the cell process is not running (it crashed or was stopped).

    The session turns it into :class:`CellCrashed` for its clients.
    """

    code = "cell_crashed"


class SnapshotTooLarge(ServerFault, ValueError):
    """A snapshot larger than the shared-memory slot it must fit in."""


class SessionClosing(ConsoleError):
    """A command to a session that is being closed."""

    code = "session_closing"


class TooManySessions(BadMessage):
    """Creating a session beyond ``--max-sessions`` (wire code ``bad_message``, as before)."""
