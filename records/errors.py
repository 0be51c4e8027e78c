"""The records layer's errors: one root, :class:`RecordError`, each with a stable wire ``code``.

The server answers a REST request that raised one of these with its HTTP ``status`` and
``{"error": {"code", "message"}}`` (``docs/protocol.md``).
"""

from __future__ import annotations


class RecordError(Exception):
    """Base of every error of the records layer."""

    code: str = "record_error"
    status: int = 500

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class BadValue(RecordError, ValueError):
    """One bad value of a filter or a name (collected, with the others, into a :class:`BadQuery`)."""

    code = "bad_query"
    status = 422


class RecordCorrupt(RecordError):
    """A record file that is not a record, or a block that does not decode."""

    code = "record_corrupt"


class StoreTooNew(RecordError):
    """The database was written by a newer version of the console (its schema is ahead)."""

    code = "store_too_new"


class UnknownTrial(RecordError):
    code = "unknown_trial"
    status = 404


class UnknownOperator(RecordError):
    code = "unknown_operator"
    status = 404


class UnknownToken(RecordError):
    code = "unknown_token"
    status = 404


class UnknownDataset(RecordError):
    code = "unknown_dataset"
    status = 404


class UnknownExercise(RecordError):
    code = "unknown_exercise"
    status = 404


class NotReexecutable(RecordError):
    """A trial whose record cannot be re-executed (recorded without a start state, or unreadable)."""

    code = "not_reexecutable"
    status = 409


class BadQuery(RecordError):
    """Invalid filters, tags or names; ``fields`` lists every bad one (``{"field", "message"}``)."""

    code = "bad_query"
    status = 422

    def __init__(self, fields: list[dict[str, str]]) -> None:
        super().__init__("; ".join(f"{f['field']}: {f['message']}" for f in fields))
        self.fields = fields


class Conflict(RecordError):
    """The request would break a rule of the store (a name taken, a trial still recording)."""

    code = "conflict"
    status = 409


class RecordingFailed(RecordError):
    """A record could not be written (disk full, unwritable directory)."""

    code = "recording_failed"
