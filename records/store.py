"""The embedded store: one SQLite database (WAL) under the data directory, indexing the records.

Layout of a data directory (:func:`default_data_dir`: ``$XDG_DATA_HOME/teleop-console``, else
``~/.local/share/teleop-console``; ``--data-dir`` and ``TELEOP_CONSOLE_DATA`` override)::

    console.db           the database (with -wal / -shm while open)
    records/<id>.tcr     one record per trial (records.blockfile)

The database holds operators (id, name), trials (id, session, scene, seed, layout, mode, tuning,
grasp set id, task, exercise, operator, start/end, end reason, status, summary metrics, the
training metrics computed from the record once, record location and size), tags per trial,
datasets (a named, versioned query over trials) and the trainers' exercises (a name and the
exercise as JSON, which ``server.exercises`` reads; the store does not), the trainees' sign-in
tokens (only a salted scrypt digest of each: ``records.tokens``), the instructors' annotations
of trials (a note at a time point) and what a mode learned that outlives its cell (``mode_kept``:
mode coaching's learned path by scene and dataset version, pickled by the session). A trial id is a
key made of its start time and random bits: never a position, never reused after a restart.

Trial ``status``: ``recording`` (in progress), ``complete`` (ended, record whole), ``interrupted``
(the console or its cell died: recovered to the last whole block), ``incomplete`` (recording
failed: disk full, unwritable directory). ``end_reason`` is the trial's own (``completed``,
``stopped``, ``abandoned``, ``interrupted``, ``session_closed``, ``reset``, ``restarted``,
``time_limit``: an exercise's).

The schema is versioned (``PRAGMA user_version``) with forward migrations (:data:`MIGRATIONS`);
a database newer than the code is refused (:class:`~records.errors.StoreTooNew`). Every
connection is used under one lock: the console's threads (sessions' event threads, REST
handlers) share it.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import secrets
import shutil
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from records import reader, tokens
from records.blockfile import Kind
from records.errors import (
    BadQuery,
    BadValue,
    Conflict,
    RecordCorrupt,
    StoreTooNew,
    UnknownDataset,
    UnknownExercise,
    UnknownOperator,
    UnknownToken,
    UnknownTrial,
)
from records.jsonable import to_json

DB_NAME = "console.db"
RECORDS_DIR = "records"
RECORD_SUFFIX = ".tcr"
STATUSES = ("recording", "complete", "interrupted", "incomplete")
END_REASONS = (
    "completed",
    "stopped",
    "abandoned",
    "interrupted",
    "session_closed",
    "reset",
    "restarted",
    "time_limit",
)
MAX_PAGE = 1000
NAME_MAX = 200


def default_data_dir() -> Path:
    """``TELEOP_CONSOLE_DATA``, else ``$XDG_DATA_HOME/teleop-console``, else ``~/.local/share/teleop-console``."""
    env = os.environ.get("TELEOP_CONSOLE_DATA")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_DATA_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "share"
    return base / "teleop-console"


def new_trial_id(now: float | None = None) -> str:
    """A unique, time-ordered trial id: ``YYYYMMDDTHHMMSSmmm-<8 hex>`` (UTC)."""
    t = time.time() if now is None else now
    stamp = dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y%m%dT%H%M%S")
    return f"{stamp}{int(t * 1000) % 1000:03d}-{secrets.token_hex(4)}"


# ---------------------------------------------------------------------- schema

_V1 = """
CREATE TABLE operators (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    created REAL NOT NULL
);
CREATE TABLE trials (
    id TEXT PRIMARY KEY,
    session TEXT NOT NULL,
    operator_id TEXT REFERENCES operators(id) ON DELETE CASCADE,
    scene TEXT NOT NULL,
    seed INTEGER NOT NULL,
    layout TEXT NOT NULL,
    mode TEXT NOT NULL,
    clock TEXT NOT NULL,
    tuning TEXT NOT NULL,
    grasp_set_id TEXT,
    task TEXT NOT NULL,
    started REAL NOT NULL,
    ended REAL,
    status TEXT NOT NULL,
    end_reason TEXT,
    summary TEXT,
    record_path TEXT NOT NULL,
    record_bytes INTEGER NOT NULL DEFAULT 0,
    owner_pid INTEGER
);
CREATE INDEX trials_started ON trials(started);
CREATE TABLE tags (
    trial_id TEXT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    tag TEXT NOT NULL,
    PRIMARY KEY (trial_id, tag)
);
CREATE INDEX tags_tag ON tags(tag);
"""

_V2 = """
ALTER TABLE trials ADD COLUMN exercise TEXT;
ALTER TABLE trials ADD COLUMN assistance TEXT NOT NULL DEFAULT '{}';
CREATE INDEX trials_mode ON trials(mode, started);
CREATE TABLE datasets (
    name TEXT NOT NULL,
    version INTEGER NOT NULL,
    query TEXT NOT NULL,
    created REAL NOT NULL,
    PRIMARY KEY (name, version)
);
"""

_V3 = """
CREATE TABLE exercises (
    name TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    created REAL NOT NULL,
    updated REAL NOT NULL
);
ALTER TABLE trials ADD COLUMN metrics TEXT;
CREATE INDEX trials_exercise ON trials(exercise, started);
"""

_V4 = """
CREATE TABLE operator_tokens (
    id TEXT PRIMARY KEY,
    operator_id TEXT NOT NULL REFERENCES operators(id) ON DELETE CASCADE,
    label TEXT NOT NULL,
    kdf TEXT NOT NULL,
    salt BLOB NOT NULL,
    digest BLOB NOT NULL,
    created REAL NOT NULL,
    revoked REAL
);
CREATE INDEX operator_tokens_operator ON operator_tokens(operator_id);
CREATE TABLE annotations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    trial_id TEXT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    t REAL NOT NULL,
    text TEXT NOT NULL,
    author TEXT NOT NULL,
    created REAL NOT NULL
);
CREATE INDEX annotations_trial ON annotations(trial_id, t);
"""

_V5 = """
CREATE TABLE mode_kept (
    scene TEXT NOT NULL,
    mode TEXT NOT NULL,
    key TEXT NOT NULL,
    blob BLOB NOT NULL,
    updated REAL NOT NULL,
    PRIMARY KEY (scene, mode, key)
);
"""

MIGRATIONS: tuple[str, ...] = (_V1, _V2, _V3, _V4, _V5)
"""``MIGRATIONS[k]`` takes a database from version ``k`` to ``k + 1`` (version 0: empty)."""
SCHEMA_VERSION = len(MIGRATIONS)


def migrate(conn: sqlite3.Connection, target: int = SCHEMA_VERSION) -> int:
    """Bring ``conn``'s schema forward to ``target``; refuses a newer one. Returns the version found."""
    found = int(conn.execute("PRAGMA user_version").fetchone()[0])
    if found > SCHEMA_VERSION:
        raise StoreTooNew(
            f"the trial database has schema version {found}, this console knows up to {SCHEMA_VERSION}: "
            "it was written by a newer console; upgrade the console or point --data-dir elsewhere"
        )
    for version in range(found, target):
        with conn:
            conn.executescript(f"BEGIN;\n{MIGRATIONS[version]}\nPRAGMA user_version = {version + 1};\nCOMMIT;")
    return found


# ---------------------------------------------------------------------- queries

FILTER_FIELDS = ("operator", "mode", "exercise", "tag", "session", "status", "end_reason", "task", "since", "until")


@dataclass(frozen=True)
class TrialQuery:
    """A validated filter over trials (every field optional; ``tag`` may list several, all required)."""

    operator: str | None = None  # an operator id or name
    mode: str | None = None
    exercise: str | None = None
    tag: tuple[str, ...] = ()
    session: str | None = None
    status: str | None = None
    end_reason: str | None = None
    task: str | None = None
    since: float | None = None  # unix seconds, inclusive
    until: float | None = None  # unix seconds, exclusive

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k in FILTER_FIELDS:
            v = getattr(self, k)
            if v is None or v == ():
                continue
            if k in ("since", "until"):
                v = dt.datetime.fromtimestamp(v, dt.UTC).isoformat()
            out[k] = list(v) if isinstance(v, tuple) else v
        return out


def _parse_time(value: Any) -> float:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        try:
            d = dt.datetime.fromisoformat(value)
        except ValueError:
            raise BadValue(f"{value!r} is not an ISO date or time (e.g. 2026-12-17T10:00:00Z)") from None
        if d.tzinfo is None:
            d = d.replace(tzinfo=dt.UTC)
        return d.timestamp()
    raise BadValue(f"{value!r} is not a date")


def check_name(value: Any, what: str) -> str:
    """A free-text name (tag, dataset, operator): non-empty, at most 200 characters, printable."""
    if not isinstance(value, str) or not value.strip():
        raise BadValue(f"{what} must be a non-empty string")
    if len(value) > NAME_MAX or not value.isprintable():
        raise BadValue(f"{what} must be at most {NAME_MAX} printable characters")
    return value.strip()


def parse_query(raw: dict[str, Any]) -> TrialQuery:
    """Validate a filter dict (REST query parameters, a dataset's query); :class:`BadQuery` lists every bad field."""
    bad: list[dict[str, str]] = []
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if value is None:
            continue
        if key not in FILTER_FIELDS:
            bad.append({"field": key, "message": f"unknown filter; filters: {', '.join(FILTER_FIELDS)}"})
            continue
        try:
            if key in ("since", "until"):
                out[key] = _parse_time(value)
            elif key == "tag":
                tags = value if isinstance(value, (list, tuple)) else [value]
                out[key] = tuple(check_name(t, "tag") for t in tags)
            elif key == "status":
                if value not in STATUSES:
                    raise BadValue(f"must be one of {', '.join(STATUSES)}")
                out[key] = value
            elif key == "end_reason":
                if value not in END_REASONS:
                    raise BadValue(f"must be one of {', '.join(END_REASONS)}")
                out[key] = value
            else:
                out[key] = check_name(value, key)
        except ValueError as exc:
            bad.append({"field": key, "message": str(exc)})
    if "since" in out and "until" in out and out["since"] >= out["until"]:
        bad.append({"field": "until", "message": "must be after since"})
    if bad:
        raise BadQuery(bad)
    return TrialQuery(**out)


def _int_or_none(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def parse_paging(limit: Any, offset: Any) -> tuple[int, int]:
    """A validated page: ``limit`` in [1, MAX_PAGE], ``offset`` ≥ 0 (:class:`BadQuery` lists both if bad)."""
    bad = []
    lim, off = _int_or_none(limit), _int_or_none(offset)
    if lim is None or not 1 <= lim <= MAX_PAGE:
        bad.append({"field": "limit", "message": f"must be an integer in [1, {MAX_PAGE}]"})
    if off is None or off < 0:
        bad.append({"field": "offset", "message": "must be a non-negative integer"})
    if bad or lim is None or off is None:
        raise BadQuery(bad)
    return lim, off


# ---------------------------------------------------------------------- the store

_TRIAL_COLS = (
    "id, session, operator_id, scene, seed, layout, mode, clock, tuning, grasp_set_id, task, started, ended, "
    "status, end_reason, summary, record_path, record_bytes, exercise, assistance"
)


class Store:
    """The trial database of one data directory (see the module docstring). Thread-safe."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = Path(data_dir)
        self.records_dir = self.data_dir / RECORDS_DIR
        self.records_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.data_dir / DB_NAME
        self._lock = threading.RLock()
        self.recovered: list[str] = []  # the trials :func:`open_store` recovered
        self._verified: dict[str, bytes] = {}  # token id -> SHA-256 of the token last verified
        self._conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30.0)
        self._conn.row_factory = sqlite3.Row
        try:
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            self.found_version = migrate(self._conn)
        except BaseException:
            self._conn.close()
            raise

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def _query(self, sql: str, args: Iterable[Any] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._conn.execute(sql, tuple(args)).fetchall()

    def record_path(self, trial_id: str) -> Path:
        return self.records_dir / f"{trial_id}{RECORD_SUFFIX}"

    # ------------------------------------------------------------------ operators
    def operator(self, name_or_id: str, *, create: bool = False) -> dict[str, Any]:
        """The operator with this id or name; ``create``: add one by that name if none exists."""
        rows = self._query("SELECT * FROM operators WHERE id = ? OR name = ?", (name_or_id, name_or_id))
        if rows:
            return dict(rows[0])
        if not create:
            raise UnknownOperator(f"no operator {name_or_id!r}")
        return self.add_operator(name_or_id)

    def add_operator(self, name: str) -> dict[str, Any]:
        try:
            name = check_name(name, "name")
        except ValueError as exc:
            raise BadQuery([{"field": "name", "message": str(exc)}]) from None
        op = {"id": "op-" + secrets.token_hex(6), "name": name, "created": time.time()}
        try:
            with self._tx() as c:
                c.execute("INSERT INTO operators (id, name, created) VALUES (:id, :name, :created)", op)
        except sqlite3.IntegrityError:
            raise Conflict(f"an operator named {name!r} exists") from None
        return op

    def operators(self) -> list[dict[str, Any]]:
        rows = self._query(
            "SELECT o.*, (SELECT COUNT(*) FROM trials t WHERE t.operator_id = o.id) AS trials "
            "FROM operators o ORDER BY o.name"
        )
        return [dict(r) for r in rows]

    def delete_operator(self, name_or_id: str) -> dict[str, Any]:
        """Delete an operator and all their trials (rows and record files). Refused while one records."""
        op = self.operator(name_or_id)
        ids = [r["id"] for r in self._query("SELECT id FROM trials WHERE operator_id = ?", (op["id"],))]
        self._refuse_recording(ids)
        with self._tx() as c:
            c.execute("DELETE FROM operators WHERE id = ?", (op["id"],))
        for tid in ids:
            self.record_path(tid).unlink(missing_ok=True)
        return {"operator": op, "deleted_trials": len(ids)}

    # ------------------------------------------------------------------ sign-in tokens
    def issue_token(self, name_or_id: str, label: str = "") -> dict[str, Any]:
        """A new sign-in token for the operator; the answer holds the token, the store only its digest."""
        op = self.operator(name_or_id)
        if not isinstance(label, str) or len(label) > 200:
            raise BadQuery([{"field": "label", "message": "a string of at most 200 characters"}])
        new = tokens.new_token()
        row = {"id": new.id, "operator_id": op["id"], "label": label, "created": time.time()}
        with self._tx() as c:
            c.execute(
                "INSERT INTO operator_tokens (id, operator_id, label, kdf, salt, digest, created) "
                "VALUES (:id, :operator_id, :label, :kdf, :salt, :digest, :created)",
                {**row, "kdf": tokens.KDF, "salt": new.salt, "digest": new.digest},
            )
        return {**row, "operator": op["name"], "token": new.token}

    def tokens(self, name_or_id: str) -> list[dict[str, Any]]:
        """The operator's tokens, without secrets or digests (``revoked``: when, or ``None``)."""
        op = self.operator(name_or_id)
        rows = self._query(
            "SELECT id, operator_id, label, created, revoked FROM operator_tokens WHERE operator_id = ? "
            "ORDER BY created",
            (op["id"],),
        )
        return [dict(r) for r in rows]

    def revoke_token(self, name_or_id: str, token_id: str) -> dict[str, Any]:
        op = self.operator(name_or_id)
        with self._tx() as c:
            n = c.execute(
                "UPDATE operator_tokens SET revoked = COALESCE(revoked, ?) WHERE id = ? AND operator_id = ?",
                (time.time(), token_id, op["id"]),
            ).rowcount
        if not n:
            raise UnknownToken(f"operator {op['name']!r} has no token {token_id!r}")
        with self._lock:
            self._verified.pop(token_id, None)
        return {"id": token_id, "operator_id": op["id"], "revoked": True}

    def token_operator(self, token: str) -> str | None:
        """The id of the operator a live (issued, not revoked) token signs in, else ``None``.

        The first sign-in with a token derives its digest (tens of milliseconds, by design); a
        token already verified costs one indexed lookup (its revocation is read every time).
        """
        parts = tokens.split(token)
        if parts is None:
            return None
        tid, secret = parts
        rows = self._query(
            "SELECT operator_id, kdf, salt, digest FROM operator_tokens WHERE id = ? AND revoked IS NULL", (tid,)
        )
        if not rows:
            return None
        r = rows[0]
        seen = hashlib.sha256(token.encode()).digest()
        with self._lock:
            if self._verified.get(tid) == seen:
                return str(r["operator_id"])
        if not tokens.matches(secret, r["salt"], r["digest"], r["kdf"]):
            return None
        with self._lock:
            self._verified[tid] = seen
        return str(r["operator_id"])

    # ------------------------------------------------------------------ annotations
    def annotate(self, trial_id: str, t: float, text: str, author: str) -> dict[str, Any]:
        """Add a note at time ``t`` (s from the trial's start) to a trial."""
        self._get_row(trial_id)
        row = {"trial_id": trial_id, "t": float(t), "text": text, "author": author, "created": time.time()}
        with self._tx() as c:
            row["id"] = c.execute(
                "INSERT INTO annotations (trial_id, t, text, author, created) "
                "VALUES (:trial_id, :t, :text, :author, :created)",
                row,
            ).lastrowid
        return row

    def annotations(self, trial_id: str) -> list[dict[str, Any]]:
        self._get_row(trial_id)
        rows = self._query(
            "SELECT id, trial_id, t, text, author, created FROM annotations WHERE trial_id = ? ORDER BY t, id",
            (trial_id,),
        )
        return [dict(r) for r in rows]

    # ------------------------------------------------------------------ trials: the recording side
    def trial_started(self, meta: dict[str, Any]) -> None:
        """Index a trial whose record has been created (``meta`` is the record's META block)."""
        row = {
            "id": meta["id"],
            "session": meta["session"],
            "operator_id": meta.get("operator_id"),
            "scene": meta["scene"],
            "seed": int(meta["seed"]),
            "layout": json.dumps(meta.get("layout", {})),
            "mode": meta["mode"],
            "clock": meta.get("clock", ""),
            "tuning": json.dumps(meta.get("tuning", {})),
            "grasp_set_id": meta.get("grasp_set_id"),
            "task": meta["task"],
            "started": float(meta["started"]),
            "status": "recording",
            "record_path": str(Path(meta.get("record", self.record_path(meta["id"])))),
            "exercise": meta.get("exercise"),
            "assistance": json.dumps(meta.get("assistance", {})),
            "owner_pid": meta.get("pid"),
        }
        with self._tx() as c:
            c.execute(
                "INSERT OR IGNORE INTO trials (id, session, operator_id, scene, seed, layout, mode, clock, tuning, "
                "grasp_set_id, task, started, status, record_path, exercise, assistance, owner_pid) VALUES (:id, "
                ":session, :operator_id, :scene, :seed, :layout, :mode, :clock, :tuning, :grasp_set_id, :task, "
                ":started, :status, :record_path, :exercise, :assistance, :owner_pid)",
                row,
            )
            for tag in meta.get("tags", ()):
                c.execute("INSERT OR IGNORE INTO tags (trial_id, tag) VALUES (?, ?)", (meta["id"], tag))

    def trial_ended(self, trial_id: str, summary: dict[str, Any], status: str) -> None:
        """Store a finished trial's summary and status (``complete``, ``incomplete`` or ``interrupted``)."""
        path = self._get_row(trial_id)["record_path"]
        size = Path(path).stat().st_size if Path(path).exists() else 0
        with self._tx() as c:
            c.execute(
                "UPDATE trials SET ended = ?, status = ?, end_reason = ?, summary = ?, record_bytes = ? "
                "WHERE id = ? AND status = 'recording'",
                (time.time(), status, summary.get("reason"), json.dumps(to_json(summary)), size, trial_id),
            )

    def recover_trial(self, trial_id: str, now: float | None = None) -> dict[str, Any]:
        """End a trial whose writer died: cut its torn tail, summarise what the record holds, ``interrupted``.

        A record with an END block (the trial had ended; only the database update was lost) keeps
        its own summary and ends ``complete``. Returns the stored summary.
        """
        row = self._get_row(trial_id)
        path = Path(row["record_path"])
        summary: dict[str, Any]
        status = "interrupted"
        try:
            cut = reader.truncate_torn(path)
            rec = reader.read_record(path)
        except (OSError, RecordCorrupt) as exc:
            summary = {"reason": "interrupted", "recovery": f"record unreadable: {exc}", "ticks": 0}
        else:
            if rec.summary is not None:
                summary, status = dict(rec.summary), "complete" if not rec.summary.get("incomplete") else "incomplete"
            else:
                summary = recovered_summary(rec, cut)
        with self._tx() as c:
            c.execute(
                "UPDATE trials SET ended = ?, status = ?, end_reason = ?, summary = ?, record_bytes = ? WHERE id = ?",
                (
                    time.time() if now is None else now,
                    status,
                    summary.get("reason", "interrupted"),
                    json.dumps(to_json(summary)),
                    path.stat().st_size if path.exists() else 0,
                    trial_id,
                ),
            )
        return summary

    def recover(self) -> list[str]:
        """At start: end every trial left ``recording`` and index record files without a row.

        Returns the ids recovered. Call before any session starts recording in this data directory.
        """
        ids = [
            r["id"]
            for r in self._query("SELECT id, owner_pid FROM trials WHERE status = 'recording'")
            if not _alive(r["owner_pid"])
        ]
        known = {r["id"] for r in self._query("SELECT id FROM trials")}
        for path in sorted(self.records_dir.glob(f"*{RECORD_SUFFIX}")):
            tid = path.stem
            if tid in known:
                continue
            try:
                meta = next(item.data for item in reader.iter_record(path) if item.kind == Kind.META)
            except (OSError, RecordCorrupt, StopIteration):
                continue  # not a record of ours (or its metadata never reached the disk)
            if meta.get("id") != tid or _alive(meta.get("pid")):
                continue
            meta["record"] = str(path)
            self.trial_started(meta)
            ids.append(tid)
        for tid in ids:
            self.recover_trial(tid)
        return ids

    # ------------------------------------------------------------------ trials: the reading side
    def _get_row(self, trial_id: str) -> sqlite3.Row:
        rows = self._query(f"SELECT {_TRIAL_COLS} FROM trials WHERE id = ?", (trial_id,))
        if not rows:
            raise UnknownTrial(f"no trial {trial_id!r}")
        return rows[0]

    def _tags(self, ids: list[str]) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {i: [] for i in ids}
        for k in range(0, len(ids), 500):
            chunk = ids[k : k + 500]
            q = f"SELECT trial_id, tag FROM tags WHERE trial_id IN ({','.join('?' * len(chunk))}) ORDER BY tag"
            for r in self._query(q, chunk):
                out[r["trial_id"]].append(r["tag"])
        return out

    def _trial_dict(self, r: sqlite3.Row, tags: list[str], operators: dict[str, str]) -> dict[str, Any]:
        d = dict(r)
        for k in ("layout", "tuning", "summary", "assistance"):
            d[k] = json.loads(d[k]) if d.get(k) else ({} if k != "summary" else None)
        d["operator"] = operators.get(d["operator_id"]) if d["operator_id"] else None
        d["tags"] = tags
        for k in ("started", "ended"):
            if d[k] is not None:
                d[k] = dt.datetime.fromtimestamp(d[k], dt.UTC).isoformat()
        return d

    def _operator_names(self) -> dict[str, str]:
        return {r["id"]: r["name"] for r in self._query("SELECT id, name FROM operators")}

    def _where(self, q: TrialQuery) -> tuple[str, list[Any]]:
        conds: list[str] = []
        args: list[Any] = []
        if q.operator is not None:
            conds.append("t.operator_id IN (SELECT id FROM operators WHERE id = ? OR name = ?)")
            args += [q.operator, q.operator]
        for col in ("mode", "exercise", "session", "status", "end_reason", "task"):
            v = getattr(q, col)
            if v is not None:
                conds.append(f"t.{col} = ?")
                args.append(v)
        for tag in q.tag:
            conds.append("EXISTS (SELECT 1 FROM tags g WHERE g.trial_id = t.id AND g.tag = ?)")
            args.append(tag)
        if q.since is not None:
            conds.append("t.started >= ?")
            args.append(q.since)
        if q.until is not None:
            conds.append("t.started < ?")
            args.append(q.until)
        return (" WHERE " + " AND ".join(conds)) if conds else "", args

    def list_trials(self, q: TrialQuery = TrialQuery(), limit: int = 50, offset: int = 0) -> dict[str, Any]:
        """One page of trials matching ``q``, newest first: ``{"total", "limit", "offset", "trials"}``."""
        where, args = self._where(q)
        with self._lock:
            total = int(self._conn.execute(f"SELECT COUNT(*) FROM trials t{where}", args).fetchone()[0])
            rows = self._conn.execute(
                f"SELECT {_TRIAL_COLS} FROM trials t{where} ORDER BY t.started DESC, t.id DESC LIMIT ? OFFSET ?",
                [*args, limit, offset],
            ).fetchall()
        ids = [r["id"] for r in rows]
        tags, ops = self._tags(ids), self._operator_names()
        return {
            "total": total,
            "limit": limit,
            "offset": offset,
            "trials": [self._trial_dict(r, tags[r["id"]], ops) for r in rows],
        }

    def count_trials(self, q: TrialQuery, *, scene: str | None = None) -> int:
        """How many trials match ``q`` (and were recorded in ``scene``, if given)."""
        where, args = self._where(q)
        if scene is not None:
            where = f"{where} AND t.scene = ?" if where else " WHERE t.scene = ?"
            args = [*args, scene]
        return int(self._query(f"SELECT COUNT(*) FROM trials t{where}", args)[0][0])

    def trial_ids(self, q: TrialQuery) -> list[str]:
        where, args = self._where(q)
        return [r["id"] for r in self._query(f"SELECT t.id FROM trials t{where} ORDER BY t.started, t.id", args)]

    def get_trial(self, trial_id: str) -> dict[str, Any]:
        r = self._get_row(trial_id)
        return self._trial_dict(r, self._tags([trial_id])[trial_id], self._operator_names())

    def tag(self, trial_id: str, add: Iterable[str] = (), remove: Iterable[str] = ()) -> list[str]:
        """Add and remove tags of a trial (all validated first); returns its tags."""
        self._get_row(trial_id)
        bad: list[dict[str, str]] = []
        adds: list[str] = []
        removes: list[str] = []
        for field, values, out in (("add", add, adds), ("remove", remove, removes)):
            for v in values:
                try:
                    out.append(check_name(v, "tag"))
                except ValueError as exc:
                    bad.append({"field": field, "message": f"{v!r}: {exc}"})
        if bad:
            raise BadQuery(bad)
        with self._tx() as c:
            c.executemany("INSERT OR IGNORE INTO tags (trial_id, tag) VALUES (?, ?)", [(trial_id, t) for t in adds])
            c.executemany("DELETE FROM tags WHERE trial_id = ? AND tag = ?", [(trial_id, t) for t in removes])
        return self._tags([trial_id])[trial_id]

    def _refuse_recording(self, ids: list[str]) -> None:
        busy = [i for i in ids if self._get_row(i)["status"] == "recording"]
        if busy:
            raise Conflict(f"trial {busy[0]} is still recording; stop it first")

    def delete_trial(self, trial_id: str) -> None:
        row = self._get_row(trial_id)
        self._refuse_recording([trial_id])
        with self._tx() as c:
            c.execute("DELETE FROM trials WHERE id = ?", (trial_id,))
        Path(row["record_path"]).unlink(missing_ok=True)

    def prune(self, before: float) -> int:
        """Delete every ended trial that started before ``before`` (unix s); returns how many."""
        rows = self._query("SELECT id, record_path FROM trials WHERE started < ? AND status != 'recording'", (before,))
        with self._tx() as c:
            c.executemany("DELETE FROM trials WHERE id = ?", [(r["id"],) for r in rows])
        for r in rows:
            Path(r["record_path"]).unlink(missing_ok=True)
        return len(rows)

    def storage(self) -> dict[str, Any]:
        """Disk usage: the database, the records, the free space; trial counts by status."""
        db = sum(p.stat().st_size for p in self.data_dir.glob(DB_NAME + "*") if p.is_file())
        recs = sum(p.stat().st_size for p in self.records_dir.glob(f"*{RECORD_SUFFIX}"))
        du = shutil.disk_usage(self.data_dir)
        counts = {r["status"]: r["n"] for r in self._query("SELECT status, COUNT(*) AS n FROM trials GROUP BY status")}
        return {
            "data_dir": str(self.data_dir),
            "database_bytes": db,
            "records_bytes": recs,
            "free_bytes": du.free,
            "trials": {s: int(counts.get(s, 0)) for s in STATUSES},
            "schema_version": SCHEMA_VERSION,
        }

    # ------------------------------------------------------------------ what modes keep
    def put_kept(self, scene: str, mode: str, key: str, blob: bytes) -> None:
        """Keep what mode ``mode`` learned in ``scene`` under ``key`` (e.g. mode coaching's learned
        path under its dataset's version), replacing an older one."""
        with self._tx() as c:
            c.execute(
                "INSERT OR REPLACE INTO mode_kept (scene, mode, key, blob, updated) VALUES (?, ?, ?, ?, ?)",
                (scene, mode, key, sqlite3.Binary(blob), time.time()),
            )

    def kept(self, scene: str, mode: str, key: str) -> bytes | None:
        """What :meth:`put_kept` kept for ``(scene, mode, key)``, or None."""
        rows = self._query("SELECT blob FROM mode_kept WHERE scene = ? AND mode = ? AND key = ?", (scene, mode, key))
        return bytes(rows[0]["blob"]) if rows else None

    # ------------------------------------------------------------------ exercises and metrics
    def exercises(self) -> list[dict[str, Any]]:
        """The stored exercises' specs (JSON), by name."""
        return [json.loads(r["spec"]) for r in self._query("SELECT spec FROM exercises ORDER BY name")]

    def exercise(self, name: str) -> dict[str, Any]:
        rows = self._query("SELECT spec FROM exercises WHERE name = ?", (name,))
        if not rows:
            raise UnknownExercise(f"no exercise {name!r}")
        return dict(json.loads(rows[0]["spec"]))

    def put_exercise(self, name: str, spec: dict[str, Any], *, create: bool) -> None:
        """Store ``spec`` as exercise ``name``: a new one (``create``; :class:`Conflict` if the name
        is taken) or a replacement (:class:`UnknownExercise` if there is none)."""
        now = time.time()
        text = json.dumps(spec)
        with self._tx() as c:
            exists = c.execute("SELECT 1 FROM exercises WHERE name = ?", (name,)).fetchone() is not None
            if create and exists:
                raise Conflict(f"exercise {name!r} exists")
            if not create and not exists:
                raise UnknownExercise(f"no exercise {name!r}")
            if create:
                c.execute(
                    "INSERT INTO exercises (name, spec, created, updated) VALUES (?, ?, ?, ?)", (name, text, now, now)
                )
            else:
                c.execute("UPDATE exercises SET spec = ?, updated = ? WHERE name = ?", (text, now, name))

    def delete_exercise(self, name: str) -> None:
        with self._tx() as c:
            if c.execute("DELETE FROM exercises WHERE name = ?", (name,)).rowcount == 0:
                raise UnknownExercise(f"no exercise {name!r}")

    def set_trial_metrics(self, trial_id: str, metrics: dict[str, Any]) -> None:
        """Keep a trial's training metrics (computed once from its record)."""
        with self._tx() as c:
            if (
                c.execute(
                    "UPDATE trials SET metrics = ? WHERE id = ?", (json.dumps(to_json(metrics)), trial_id)
                ).rowcount
                == 0
            ):
                raise UnknownTrial(f"no trial {trial_id!r}")

    def scoring_rows(self, q: TrialQuery) -> list[dict[str, Any]]:
        """The trials matching ``q``, oldest first, with what scoring needs: ``id``, ``started`` (unix
        s), ``status``, ``exercise``, ``record_path``, ``summary`` and ``metrics`` (parsed; None when
        absent), ``tags``."""
        where, args = self._where(q)
        return self._scoring(where, args)

    def scoring_row(self, trial_id: str) -> dict[str, Any]:
        """:meth:`scoring_rows`' row of one trial (:class:`UnknownTrial` if there is none)."""
        rows = self._scoring(" WHERE t.id = ?", [trial_id])
        if not rows:
            raise UnknownTrial(f"no trial {trial_id!r}")
        return rows[0]

    def _scoring(self, where: str, args: list[Any]) -> list[dict[str, Any]]:
        rows = self._query(
            f"SELECT t.id, t.started, t.status, t.exercise, t.record_path, t.summary, t.metrics FROM trials t{where} "
            "ORDER BY t.started, t.id",
            args,
        )
        tags = self._tags([r["id"] for r in rows])
        return [
            {
                "id": r["id"],
                "started": r["started"],
                "status": r["status"],
                "exercise": r["exercise"],
                "record_path": r["record_path"],
                "summary": json.loads(r["summary"]) if r["summary"] else None,
                "metrics": json.loads(r["metrics"]) if r["metrics"] else None,
                "tags": tags[r["id"]],
            }
            for r in rows
        ]

    def define_dataset(self, name: str, query: dict[str, Any]) -> dict[str, Any]:
        """Save ``query`` as the next version of dataset ``name`` (version 1 if new)."""
        bad = []
        try:
            name = check_name(name, "name")
        except ValueError as exc:
            bad.append({"field": "name", "message": str(exc)})
        try:
            q = parse_query(query)
        except BadQuery as exc:
            bad += [{"field": f"query.{f['field']}", "message": f["message"]} for f in exc.fields]
        if bad:
            raise BadQuery(bad)
        with self._tx() as c:
            v = c.execute("SELECT COALESCE(MAX(version), 0) FROM datasets WHERE name = ?", (name,)).fetchone()[0]
            c.execute(
                "INSERT INTO datasets (name, version, query, created) VALUES (?, ?, ?, ?)",
                (name, v + 1, json.dumps(q.to_json()), time.time()),
            )
        return self.dataset(name, v + 1)

    def dataset(self, name: str, version: int | None = None) -> dict[str, Any]:
        """A dataset version (default: the latest) with its query and the ids of its trials."""
        if version is None:
            rows = self._query("SELECT * FROM datasets WHERE name = ? ORDER BY version DESC LIMIT 1", (name,))
        else:
            rows = self._query("SELECT * FROM datasets WHERE name = ? AND version = ?", (name, version))
        if not rows:
            raise UnknownDataset(f"no dataset {name!r}" + ("" if version is None else f" version {version}"))
        r = rows[0]
        query = json.loads(r["query"])
        return {
            "name": r["name"],
            "version": r["version"],
            "query": query,
            "created": dt.datetime.fromtimestamp(r["created"], dt.UTC).isoformat(),
            "trials": self.trial_ids(parse_query(query)),
        }

    def datasets(self) -> list[dict[str, Any]]:
        rows = self._query("SELECT name, MAX(version) AS latest FROM datasets GROUP BY name ORDER BY name")
        return [{"name": r["name"], "latest": r["latest"]} for r in rows]


def _alive(pid: int | None) -> bool:
    """Whether another live process (a console still recording) has this pid."""
    if not pid or pid == os.getpid():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recovered_summary(rec: reader.Record, torn_bytes: int) -> dict[str, Any]:
    """What an interrupted record says: ticks, simulated duration, the torn bytes dropped."""
    ticks = rec.rows
    t0 = min((float(s.t[0]) for s in rec.segments if len(s.t)), default=None)
    t1 = max((float(s.t[-1]) for s in rec.segments if len(s.t)), default=None)
    return {
        "reason": "interrupted",
        "task": rec.meta.get("task"),
        "ticks": ticks,
        "duration_s": 0.0 if t0 is None or t1 is None else t1 - t0,
        "segments": len(rec.segments),
        "events": len(rec.events),
        "torn_bytes_dropped": torn_bytes,
        "recovered": True,
    }


_OPEN: dict[Path, Store] = {}
_OPEN_LOCK = threading.Lock()


def open_store(data_dir: Path | None = None) -> Store:
    """The process's one :class:`Store` of ``data_dir`` (default :func:`default_data_dir`).

    The first open in a process also recovers what a dead console left recording
    (:meth:`Store.recover`).
    """
    path = Path(data_dir if data_dir is not None else default_data_dir()).resolve()
    with _OPEN_LOCK:
        s = _OPEN.get(path)
        if s is None:
            s = _OPEN[path] = Store(path)
            s.recovered = s.recover()
        return s
