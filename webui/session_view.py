"""What the page reads of its session: the typed interface ``SessionView``.

Owns the one declaration of the session's surface that ``webui`` uses, as a ``typing.Protocol``:
exactly the attributes and methods that the page reads or calls, with the types of
``server.session.Session`` (which satisfies it structurally; mypy checks that below). The page
holds a ``SessionView``, never ``Any``, and never looks an attribute up with ``getattr``. Every
member may be called from any thread (``server.session``'s contract).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import scenes
    from control.params import TuneValue
    from server.protocol import ClientMessage
    from server.session import Session, Status
    from server.sessions import SessionManager
    from server.snapshot import Snapshot

__all__ = ["SessionDirectory", "SessionView"]


class SessionView(Protocol):
    """The session as the page sees it (``server/session.py`` documents each member).

    ``scene``: the cell's scene (its ``mj_model`` for the drawings and the initial camera, its
    ``objects`` for the clickable targets, the whole scene for the camera arm's image);
    ``tuning``: name -> value (SI) of the live tunables, the tuning folder's initial values;
    ``status``: ``running``, ``paused``, ``crashed`` or ``closing`` (the status table's loop row).
    ``connect()`` gives a tab its session client id, ``disconnect(client_id)`` releases it;
    ``handle(client_id, msg)`` applies a ``server.protocol`` message or raises a ``ConsoleError``;
    ``snapshot()`` is the latest immutable snapshot and never blocks. ``id``: the session's id;
    ``owner``: the trainee operator id whose session it is, or None (the instructor's);
    ``demonstration_count(tag)``: the trials of the session's scene tagged ``tag`` (default
    ``demonstration``: mode learned's dataset; ``taught_path``: mode coaching's) in the store
    (cached for a second, so a panel may ask every refresh); ``dataset_names()``: the store's
    datasets by name (what ``mode {dataset}`` accepts; cached likewise).
    """

    @property
    def id(self) -> str: ...

    @property
    def owner(self) -> str | None: ...

    @property
    def scene(self) -> scenes.Scene: ...

    @property
    def tuning(self) -> Mapping[str, TuneValue]: ...

    @property
    def status(self) -> Status: ...

    def connect(self) -> str: ...

    def disconnect(self, client_id: str) -> None: ...

    def handle(self, client_id: str, msg: ClientMessage) -> None: ...

    def snapshot(self) -> Snapshot: ...

    def demonstration_count(self, tag: str = ...) -> int: ...

    def dataset_names(self) -> list[str]: ...


class SessionDirectory(Protocol):
    """The live sessions a page may show (``server.sessions.SessionManager``): ``live()`` lists them."""

    def live(self) -> Sequence[SessionView]: ...


if TYPE_CHECKING:

    def _session_is_a_session_view(session: Session) -> SessionView:
        return session  # mypy: the real session satisfies the protocol

    def _manager_is_a_directory(manager: SessionManager) -> SessionDirectory:
        return manager
