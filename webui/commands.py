"""Operator input to the session: ``server.protocol`` messages to ``session.handle``, refusals shown.

Owns ``send``, the one way the page acts on its session (every button, slider, the gizmo, the
object clicks and the keep-alive ``Ping``): it builds the message from its fields (a field the
model refuses is the session's own ``BadMessage`` / ``OutOfRange``), hands it to
``session.handle`` and shows a refused command's error code and message in the tab as a
transient notification (``notify``); a ``NotController`` refusal also drops the tab's local
claim to control. A bug in the server is logged and shown, never raised into viser.
"""

from __future__ import annotations

import logging
from typing import Any, cast

import viser
from pydantic import ValidationError

from server import protocol
from server.errors import ConsoleError, NotController

from .session_view import SessionView
from .tab import Tab

__all__ = ["notify", "send"]

log = logging.getLogger(__name__)


def send(
    session: SessionView, tab: Tab, cls: type[protocol.ClientModel], *, quiet: bool = False, **fields: Any
) -> bool:
    """Build ``cls(**fields)`` (a ``server.protocol`` message) and pass it to
    ``session.handle``; a refusal is shown in the tab as a transient notification unless
    ``quiet``. Returns whether the session accepted it."""
    try:
        try:
            msg = cls(**fields)
        except ValidationError as e:
            raise protocol.errors_to_console_error(e, cls, cls.model_fields["type"].default) from None
        # cls is one of the client messages (protocol.CLIENT_MESSAGES), the members of ClientMessage
        session.handle(tab.cid, cast("protocol.ClientMessage", msg))
    except ConsoleError as e:
        if isinstance(e, NotController):
            tab.holds_control = False
        if not quiet:
            notify(tab.client, e.code, e.message)
        return False
    except Exception as e:  # noqa: BLE001 - a bug in the server must not kill the page
        log.exception("webui: session.handle failed")
        if not quiet:
            notify(tab.client, "internal", f"{type(e).__name__}: {e}")
        return False
    return True


def notify(client: viser.ClientHandle, title: str, body: str, color: Any = "red", seconds: float = 5.0) -> None:
    """A transient notification in one tab (dropped, and logged at debug, if the tab just closed)."""
    try:
        client.add_notification(title, body, color=color, auto_close_seconds=seconds, with_close_button=True)
    except Exception:  # noqa: BLE001 - the tab may have just closed
        log.debug("webui: notification to a closed tab dropped", exc_info=True)
