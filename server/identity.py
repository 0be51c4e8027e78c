"""Who is asking: the instructor or one trainee (``docs/protocol.md``, "Identity").

The console's own token (``--token`` / ``$TELEOP_CONSOLE_TOKEN``) is the instructor's. The
instructor issues each operator sign-in tokens (``POST /operators/{id}/tokens``, shown once,
stored as a scrypt digest: ``records.tokens``); a request bearing one is that trainee's, who sees
only their own sessions, trials, scores and progress (anything else: 403 ``forbidden``) and may
change nothing but their own sessions. With no console token (loopback only), a request with no
token is the instructor's: the single-user demo keeps working, and a trainee may still sign in.

A token travels as ``Authorization: Bearer <token>`` or ``?token=<token>`` (websockets: the
query only). A browser request from another origin is refused unless a token is required.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Protocol
from urllib.parse import urlsplit

from server.errors import Forbidden, Unauthorized

TOKEN_ENV = "TELEOP_CONSOLE_TOKEN"


class TokenRequired(Unauthorized):
    """Binding a non-loopback address without a token."""


class TokenBook(Protocol):
    """What identity needs of ``records.store.Store``: the operator a trainee token signs in."""

    def token_operator(self, token: str) -> str | None: ...


@dataclass(frozen=True)
class Principal:
    """The one a request acts for: ``operator_id`` ``None`` is the instructor."""

    operator_id: str | None = None

    @property
    def instructor(self) -> bool:
        return self.operator_id is None

    @property
    def role(self) -> str:
        return "instructor" if self.operator_id is None else "trainee"

    def require_instructor(self, what: str) -> None:
        if not self.instructor:
            raise Forbidden(f"{what}: the instructor's only")

    def require_operator(self, operator_id: str | None, what: str) -> None:
        """Refuse a trainee anything of another operator's (or of no operator's)."""
        if not self.instructor and operator_id != self.operator_id:
            raise Forbidden(f"{what} belongs to another operator")


INSTRUCTOR = Principal()


def is_loopback(host: str) -> bool:
    """True for ``localhost``, 127.0.0.0/8 and ::1 (brackets allowed)."""
    name = host.strip().strip("[]").rstrip(".").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def require_token_for_host(host: str, token: str | None) -> str | None:
    """The token to use when serving on ``host``: ``token``, else ``$TELEOP_CONSOLE_TOKEN``.

    Raises:
        TokenRequired: ``host`` is not loopback (127.0.0.0/8, ::1, localhost) and no token
            was given: anyone on the network could otherwise drive the robot cell.
    """
    effective = token or os.environ.get(TOKEN_ENV) or None
    if effective is None and not is_loopback(host):
        raise TokenRequired(
            f"serving on {host!r}, which is not a loopback address, needs a token: pass "
            f"--token or set {TOKEN_ENV}, or bind 127.0.0.1 / ::1 / localhost"
        )
    return effective


def presented_token(headers: Mapping[str, str], query: Mapping[str, str]) -> str | None:
    """The token a request bears (a bearer header first, then ``?token=``), else ``None``."""
    scheme, _, value = headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    given = query.get("token")
    return given or None


def _origin_ok(headers: Mapping[str, str], allowed: Collection[str]) -> bool:
    """Refuse browser requests from other sites (no ``Origin`` = not a browser = fine)."""
    origin = headers.get("origin")
    if origin is None or origin in allowed:
        return True
    return urlsplit(origin).netloc.lower() == headers.get("host", "").lower()


def resolve(
    token: str | None,
    book: TokenBook | None,
    allowed_origins: Collection[str],
    headers: Mapping[str, str],
    query: Mapping[str, str],
) -> Principal:
    """The principal of a request.

    Args:
        token: the console's (instructor's) token, or ``None`` (loopback, no token required).
        book: the trainee tokens (the store), or ``None`` (a console without one: no trainees).

    Raises:
        Unauthorized: no token where one is required, a token that is neither the console's nor a
            live trainee's, or (no console token) a browser request from another origin.
    """
    given = presented_token(headers, query)
    if given is None:
        if token is not None:
            raise Unauthorized("missing token: send 'Authorization: Bearer <token>' or '?token=<token>'")
        if not _origin_ok(headers, allowed_origins):
            raise Unauthorized(
                f"cross-origin request from {headers.get('origin')!r} refused: configure a "
                "token, or list the origin in allowed_origins"
            )
        return INSTRUCTOR
    if token is not None and hmac.compare_digest(given.encode(), token.encode()):
        return INSTRUCTOR
    operator_id = book.token_operator(given) if book is not None else None
    if operator_id is not None:
        return Principal(operator_id)
    if token is None and not _origin_ok(headers, allowed_origins):
        raise Unauthorized(f"cross-origin request from {headers.get('origin')!r} refused")
    raise Unauthorized("wrong token: neither the console's nor a live trainee token (it may have been revoked)")
