"""Identity: the instructor's console token, trainee tokens (issued once, stored as a scrypt
digest, revocable) and what a trainee may see and do over REST (``server.identity``)."""

from __future__ import annotations

import hashlib
import sqlite3
from typing import Any

import pytest
from fastapi.testclient import TestClient

from records import tokens
from records.store import Store
from server.app import create_app
from server.identity import INSTRUCTOR, Principal, presented_token, resolve
from server.sessions import SessionManager
from tests.server.trials import ended_trial

INSTR = "instructor-secret"
BOSS = {"Authorization": f"Bearer {INSTR}"}


def _trial(store: Store, k: int, operator: str) -> str:
    return ended_trial(store, k, operator, 20.0 + k, {"drops": 0.0}, exercise="seed-t-cube")


@pytest.fixture
def guarded(manager: SessionManager) -> TestClient:
    return TestClient(create_app(manager, token=INSTR))


def _bearer(token: str) -> dict[str, str]:
    return {"authorization": f"Bearer {token}"}


def _issue(c: TestClient, operator: str) -> str:
    r = c.post(f"/operators/{operator}/tokens", json={"label": "bench 2"}, headers=BOSS)
    assert r.status_code == 201, r.text
    return str(r.json()["token"])


def _code(r: Any, status: int, code: str) -> None:
    body = r.json()
    got = body.get("code") or body.get("error", {}).get("code")
    assert r.status_code == status and got == code, (r.status_code, body)


def test_a_token_is_shown_once_and_stored_only_as_its_scrypt_digest(guarded: TestClient, store: Store) -> None:
    store.add_operator("ana")
    token = _issue(guarded, "ana")
    again = _issue(guarded, "ana")
    assert token != again and tokens.split(token) is not None
    listed = guarded.get("/operators/ana/tokens", headers=BOSS).json()
    assert [t["label"] for t in listed] == ["bench 2", "bench 2"]
    assert all("token" not in t and "digest" not in t and "salt" not in t for t in listed)
    # The database holds the salt and the scrypt digest of the secret, never the secret.
    db = sqlite3.connect(store.path)
    rows = db.execute("SELECT id, kdf, salt, digest FROM operator_tokens").fetchall()
    raw = open(store.path, "rb").read() + (store.path.with_name(store.path.name + "-wal").read_bytes())
    tid, secret = tokens.split(token)  # type: ignore[misc]
    assert secret.encode() not in raw and token.encode() not in raw
    (row,) = [r for r in rows if r[0] == tid]
    assert row[1] == tokens.KDF == "scrypt:n=16384,r=8,p=1"
    expect = hashlib.scrypt(secret.encode(), salt=row[2], n=16384, r=8, p=1, dklen=32)
    assert row[3] == expect and len(row[2]) == 16
    # The salt is the token's own: the same secret under another salt derives another digest.
    assert tokens.derive(secret, bytes(16)) != expect
    db.close()


def test_resolve_instructor_trainee_and_refusals(store: Store) -> None:
    op = store.add_operator("ben")["id"]
    token = store.issue_token("ben")["token"]
    ok: dict[str, str] = {}
    assert resolve(INSTR, store, (), _bearer(INSTR), ok) == INSTRUCTOR
    assert resolve(INSTR, store, (), ok, {"token": token}) == Principal(op)
    assert resolve(None, store, (), ok, ok).instructor  # loopback demo: no token, the instructor
    assert resolve(None, store, (), _bearer(token), ok) == Principal(op)  # a trainee signs in there too
    for token_set in (INSTR, None):
        for bad in ("nope", token[:-1] + ("A" if token[-1] != "A" else "B"), "tc_00000000_" + "x" * 32):
            with pytest.raises(Exception, match="wrong token") as info:
                resolve(token_set, store, (), _bearer(bad), ok)
            assert getattr(info.value, "code", None) == "unauthorized"
    with pytest.raises(Exception, match="missing token"):
        resolve(INSTR, store, (), ok, ok)
    assert presented_token({"authorization": "Bearer  abc "}, {"token": "q"}) == "abc"
    assert presented_token({}, {"token": "q"}) == "q"


def test_a_trainee_sees_only_their_own_data(guarded: TestClient, store: Store) -> None:
    mine = [_trial(store, k, "cleo") for k in range(2)]
    theirs = _trial(store, 5, "dev")
    me = _bearer(_issue(guarded, "cleo"))
    who = guarded.get("/whoami", headers=me).json()
    assert who["role"] == "trainee" and who["operator"]["name"] == "cleo"
    assert guarded.get("/whoami", headers=BOSS).json() == {"role": "instructor", "operator": None}

    listed = guarded.get("/trials", headers=me).json()
    assert sorted(t["id"] for t in listed["trials"]) == sorted(mine)
    assert len(guarded.get("/trials", headers=BOSS).json()["trials"]) == 3
    _code(guarded.get("/trials?operator=dev", headers=me), 403, "forbidden")
    assert guarded.get("/trials?operator=cleo", headers=me).status_code == 200
    for path in (
        f"/trials/{theirs}",
        f"/trials/{theirs}/score",
        f"/trials/{theirs}/series",
        f"/trials/{theirs}/annotations",
        f"/trials/{theirs}/export?format=csv",
        "/operators/dev/progress?exercise=seed-t-cube",
    ):
        _code(guarded.get(path, headers=me), 403, "forbidden")
    assert guarded.get(f"/trials/{mine[0]}/score", headers=me).status_code == 200
    assert guarded.get("/operators/cleo/progress?exercise=seed-t-cube", headers=me).status_code == 200
    assert [o["name"] for o in guarded.get("/operators", headers=me).json()] == ["cleo"]
    assert {o["name"] for o in guarded.get("/operators", headers=BOSS).json()} == {"cleo", "dev"}
    _code(guarded.get("/trials/nope", headers=me), 404, "unknown_trial")  # unknown before forbidden


def test_a_trainee_changes_nothing(guarded: TestClient, store: Store) -> None:
    mine = _trial(store, 0, "eve")
    me = _bearer(_issue(guarded, "eve"))
    before = guarded.get(f"/trials/{mine}", headers=BOSS).json()
    refused = [
        guarded.post(f"/trials/{mine}/tags", json={"add": ["reference"]}, headers=me),
        guarded.delete(f"/trials/{mine}", headers=me),
        guarded.post(f"/trials/{mine}/annotations", json={"t": 1.0, "text": "mine"}, headers=me),
        guarded.post("/operators", json={"name": "mallory"}, headers=me),
        guarded.delete("/operators/eve", headers=me),
        guarded.post("/operators/eve/tokens", headers=me),
        guarded.get("/operators/eve/tokens", headers=me),
        guarded.post("/exercises", json={"name": "x", "task": "cube", "mode": "teleop"}, headers=me),
        guarded.delete("/exercises/seed-t-cube", headers=me),
        guarded.get("/datasets", headers=me),
        guarded.post("/datasets", json={"name": "d"}, headers=me),
        guarded.get("/storage", headers=me),
    ]
    for r in refused:
        _code(r, 403, "forbidden")
    after = guarded.get(f"/trials/{mine}", headers=BOSS).json()
    assert after == before
    assert [o["name"] for o in store.operators()] == ["eve"] and store.datasets() == []
    assert guarded.get(f"/trials/{mine}/annotations", headers=me).json() == []


def test_annotations_and_revocation(guarded: TestClient, store: Store) -> None:
    tid = _trial(store, 0, "fay")
    token = _issue(guarded, "fay")
    me = _bearer(token)
    for t, text in ((4.5, "late grasp"), (1.0, "good approach")):
        r = guarded.post(f"/trials/{tid}/annotations", json={"t": t, "text": text}, headers=BOSS)
        assert r.status_code == 201, r.text
    notes = guarded.get(f"/trials/{tid}/annotations", headers=me).json()
    assert [(n["t"], n["text"], n["author"]) for n in notes] == [
        (1.0, "good approach", "instructor"),
        (4.5, "late grasp", "instructor"),
    ]
    for bad in ({"t": -1, "text": "x"}, {"t": 1.0, "text": ""}, {"t": "1", "text": "x"}, {"text": "x"}):
        _code(guarded.post(f"/trials/{tid}/annotations", json=bad, headers=BOSS), 422, "bad_query")
    _code(guarded.post("/trials/nope/annotations", json={"t": 1, "text": "x"}, headers=BOSS), 404, "unknown_trial")
    assert len(store.annotations(tid)) == 2

    (listed,) = store.tokens("fay")
    assert guarded.get("/whoami", headers=me).status_code == 200
    r = guarded.delete(f"/operators/fay/tokens/{listed['id']}", headers=BOSS)
    assert r.status_code == 200 and r.json()["revoked"]
    _code(guarded.get("/whoami", headers=me), 401, "unauthorized")
    assert store.tokens("fay")[0]["revoked"] is not None
    _code(guarded.delete("/operators/fay/tokens/deadbeef", headers=BOSS), 404, "unknown_token")
    _code(guarded.post("/operators/nobody/tokens", headers=BOSS), 404, "unknown_operator")


def test_tokens_and_notes_survive_a_restart_and_go_with_their_operator(manager: SessionManager) -> None:
    store = manager.store
    _trial(store, 0, "gus")
    token = store.issue_token("gus")["token"]
    op = store.operator("gus")["id"]
    reopened = Store(store.data_dir)
    try:
        assert reopened.token_operator(token) == op
        reopened.delete_operator("gus")
        assert reopened.token_operator(token) is None
        assert sqlite3.connect(reopened.path).execute("SELECT COUNT(*) FROM operator_tokens").fetchone()[0] == 0
    finally:
        reopened.close()
