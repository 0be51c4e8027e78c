"""The token dialog of a protected page: who may open it, and as whom.

Owns ``TokenGate``, shared by the console page (``webui.console``) and the replay page
(``webui.replay_page``). viser 1.1 does not pass the page URL or its query string to the server
(the websocket path arrives as ``/``), so ``?token=`` cannot be checked. With a token set, a tab
sees a modal asking for it; the token is remembered in the tab's browser localStorage, so that a
reload goes straight in. The console's own token opens the page as the instructor; with a
desk that signs trainees in (``SignIn``: ``server.training.Desk``) a live trainee token opens it too, signed in
as that trainee. With no token set, every tab is let in at once (loopback only: ``server.identity``).
"""

from __future__ import annotations

import hmac
import logging
from collections.abc import Callable
from typing import Any, Protocol

import viser

from .commands import notify

__all__ = ["TOKEN_KEY", "TokenGate"]

log = logging.getLogger(__name__)

TOKEN_KEY = "haptic_console_token"
# How long a connecting tab's browser may take to answer the read of its stored token. A tab that
# has just (re)loaded the page on a loaded machine with software WebGL answered after more than
# 3 s, and was then asked for the token again although it had it; a slow answer only delays
# that one tab (this runs in viser's callback for it).
TOKEN_READ_TIMEOUT_S = 20.0


class SignIn(Protocol):
    """What the gate needs of a desk: the operator (``id``, ``name``) a trainee token signs in, or None."""

    def sign_in(self, token: str) -> dict[str, Any] | None: ...


Admit = Callable[[viser.ClientHandle, "dict[str, Any] | None"], None]


class TokenGate:
    """Lets a tab in (``admit(client, operator)``: ``operator`` the signed-in trainee or None)."""

    def __init__(self, token: str | None, desk: SignIn | None = None) -> None:
        self.token = token
        self.desk = desk

    def check(self, given: str) -> tuple[bool, dict[str, Any] | None] | None:
        """``(True, None)`` for the console's token, ``(True, operator)`` for a live trainee token
        (with a desk), ``None`` for anything else."""
        if self.token is not None and hmac.compare_digest(given.encode(), self.token.encode()):
            return True, None
        if self.desk is not None and given:
            try:
                op = self.desk.sign_in(given)
            except Exception:  # noqa: BLE001 - a store error is a refused token, not a dead dialog
                log.exception("webui: trainee sign-in failed")
                return None
            if op is not None:
                return True, {"id": op["id"], "name": op["name"]}
        return None

    def on_connect(self, client: viser.ClientHandle, admit: Admit) -> None:
        """Admit the tab now (no token, or its remembered token is good), or ask it for one."""
        if self.token is None:
            admit(client, None)
            return
        try:
            stored = client.local_storage.get_item(TOKEN_KEY, timeout=TOKEN_READ_TIMEOUT_S)
        except (RuntimeError, TimeoutError):
            stored = None
        signed = self.check(stored) if stored is not None else None
        if signed is not None:
            admit(client, signed[1])
        else:
            self._ask(client, admit)

    def _ask(self, client: viser.ClientHandle, admit: Admit) -> None:
        with client.gui.add_modal("Access token required") as modal:
            client.gui.add_markdown(
                "This console is protected. Enter the access token printed by the server"
                + (", or your trainee token." if self.desk is not None else ".")
            )
            text = client.gui.add_text("Token", "")
            button = client.gui.add_button("Enter", icon=viser.Icon.LOCK_OPEN)

        @button.on_click
        def _(event: Any) -> None:
            del event
            given = text.value.strip()
            signed = self.check(given)
            if signed is not None:
                if modal.closed:  # a double click
                    return
                modal.close()
                client.local_storage.set_item(TOKEN_KEY, given)
                admit(client, signed[1])
            else:
                notify(client, "unauthorized", "Wrong token: ask whoever started the server.")
