"""Trainee sign-in tokens: made once, shown once, stored only as a salted scrypt digest.

A token reads ``tc_<id>_<secret>``: ``id`` (8 hex digits) names the row of the store's
``operator_tokens`` table, so a sign-in costs one lookup and one key derivation; ``secret``
(32 URL-safe characters, 192 bits from :mod:`secrets`) is never stored. The digest is
``hashlib.scrypt`` (RFC 7914) of the secret with a 16-byte salt of its own; :data:`KDF` names
the parameters, stored beside each digest so that they can be raised later without
invalidating the tokens already issued.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass

from records.errors import StoreTooNew

PREFIX = "tc_"
KDF = "scrypt:n=16384,r=8,p=1"
_SALT_BYTES = 16
_DKLEN = 32
_SHAPE = re.compile(r"^tc_([0-9a-f]{8})_([A-Za-z0-9_-]{32})$")


@dataclass(frozen=True)
class NewToken:
    """A token just made: ``token`` is the only copy of the secret (give it to the trainee)."""

    id: str
    token: str
    salt: bytes
    digest: bytes


def _params(kdf: str) -> tuple[int, int, int]:
    name, _, rest = kdf.partition(":")
    if name != "scrypt":
        raise StoreTooNew(f"a token digest under an unknown key derivation {kdf!r}: written by a newer console")
    kv = dict(part.split("=", 1) for part in rest.split(","))
    return int(kv["n"]), int(kv["r"]), int(kv["p"])


def derive(secret: str, salt: bytes, kdf: str = KDF) -> bytes:
    """The stored digest of ``secret`` under ``kdf`` (scrypt with its parameters)."""
    n, r, p = _params(kdf)
    return hashlib.scrypt(secret.encode(), salt=salt, n=n, r=r, p=p, dklen=_DKLEN, maxmem=64 * 1024 * 1024)


def new_token() -> NewToken:
    tid = secrets.token_hex(4)
    secret = secrets.token_urlsafe(24)  # 24 bytes: 32 characters of [A-Za-z0-9_-]
    salt = secrets.token_bytes(_SALT_BYTES)
    return NewToken(id=tid, token=f"{PREFIX}{tid}_{secret}", salt=salt, digest=derive(secret, salt))


def split(token: str) -> tuple[str, str] | None:
    """``(id, secret)`` of a well-formed token, else ``None``."""
    m = _SHAPE.match(token)
    return (m.group(1), m.group(2)) if m else None


def matches(secret: str, salt: bytes, digest: bytes, kdf: str) -> bool:
    """Whether ``secret`` derives to ``digest`` (compared in constant time)."""
    return hmac.compare_digest(derive(secret, salt, kdf), digest)
