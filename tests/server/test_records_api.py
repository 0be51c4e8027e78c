"""The records REST API (``server/records_api.py``) over a real store, with no session and no cell.

The app is built on a ``SessionManager`` that is never started (no lifespan: the ``TestClient``
is not entered), and the store is filled directly: records written by ``records.recorder`` and
indexed with ``trial_started`` / ``trial_ended``, as a session does.
"""

from __future__ import annotations

import sqlite3
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from records.recorder import Recorder, wait_written
from records.store import STATUSES, Store, new_trial_id
from server.app import create_app
from server.sessions import SessionManager

T0 = 1_800_000_000.0  # 2027-01-15T08:00:00Z


def _meta(store: Store, tid: str, **kw: Any) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "id": tid,
        "session": "default",
        "scene": "romans_cell",
        "seed": 0,
        "mode": "teleop",
        "task": "cube",
        "started": T0,
        "dt": 0.001,
        "record": str(store.record_path(tid)),
    }
    meta.update(kw)
    return meta


def _trial(
    store: Store,
    started: float = T0,
    *,
    status: str = "complete",
    reason: str = "completed",
    record: bool = True,
    tags: tuple[str, ...] = (),
    **meta: Any,
) -> str:
    """A trial of 10 rows (columns a, b) and two events, indexed as ``status``."""
    tid = new_trial_id(started)
    m = _meta(store, tid, started=started, tags=list(tags), **meta)
    rec = None
    if record:
        rec = Recorder(store.record_path(tid), m, dt=0.001)
        rec.segment(["a", "b"], m["mode"], 0)
        for k in range(10):
            rec.row(k, k * 0.001, np.array([k, -k], float))
        rec.event(0, "trial_start", {"task": "cube"})
        rec.event(3, "tune", {"rho_p_N": float("nan")})
    store.trial_started(m)
    if status != "recording":
        if rec is not None:
            rec.close({"reason": reason})
        store.trial_ended(tid, {"reason": reason, "completion_time_s": float("nan")}, status)
    elif rec is not None:
        assert wait_written(rec, 10)
    return tid


def _db(store: Store) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of every table, through a connection of its own (what a rejected request must not change)."""
    conn = sqlite3.connect(store.path)
    try:
        tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        return {t: sorted(conn.execute(f"SELECT * FROM {t}").fetchall(), key=repr) for t in tables}
    finally:
        conn.close()


def _fields(r: Any) -> set[str]:
    body = r.json()
    assert r.status_code == 422 and body["type"] == "error" and body["code"] == "bad_query", body
    return {f["field"] for f in body["fields"]}


# ----------------------------------------------------------------------------- trials


def test_list_filters_and_pages(client: TestClient, store: Store) -> None:
    ada = store.add_operator("ada")
    for k in range(150):
        _trial(
            store,
            T0 + k,
            record=False,
            mode="guided" if k % 2 else "teleop",
            operator_id=ada["id"] if k % 3 == 0 else None,
            exercise="pick" if k % 5 == 0 else None,
            tags=("reference", "day1") if k % 10 == 0 else (),
            status="interrupted" if k == 7 else "complete",
            reason="interrupted" if k == 7 else "completed",
        )
    page = client.get("/trials").json()
    assert (page["total"], page["limit"], page["offset"], len(page["trials"])) == (150, 50, 0, 50)
    starts = [t["started"] for t in page["trials"]]
    assert starts == sorted(starts, reverse=True)  # newest first
    seen = set()
    for offset in range(0, 150, 40):
        p = client.get("/trials", params={"limit": 40, "offset": offset}).json()
        seen |= {t["id"] for t in p["trials"]}
    assert len(seen) == 150

    def total(**params: Any) -> int:
        r = client.get("/trials", params=params)
        assert r.status_code == 200, r.json()
        return int(r.json()["total"])

    assert total(mode="guided") == 75
    assert total(operator="ada") == 50 and total(operator=ada["id"]) == 50
    assert total(exercise="pick") == 30
    assert total(tag=["reference", "day1"]) == 15 and total(tag="reference", mode="teleop") == 15
    assert total(status="interrupted") == 1 and total(end_reason="interrupted") == 1
    assert total(since="2027-01-15T08:00:10Z", until="2027-01-15T08:00:20Z") == 10
    assert total(session="default", task="cube") == 150 and total(session="other") == 0
    one = client.get("/trials", params={"tag": "reference", "limit": 1}).json()["trials"][0]
    assert one["tags"] == ["day1", "reference"] and one["summary"]["completion_time_s"] is None  # NaN → null


def test_bad_query_lists_every_bad_field(client: TestClient) -> None:
    r = client.get(
        "/trials",
        params={"colour": "red", "status": "lost", "since": "yesterday", "limit": 0, "offset": -1, "mode": ""},
    )
    assert _fields(r) == {"colour", "status", "since", "limit", "offset", "mode"}
    assert "operator" in next(f["message"] for f in r.json()["fields"] if f["field"] == "colour")  # lists filters
    assert _fields(client.get("/trials?mode=a&mode=b&end_reason=bored")) == {"mode", "end_reason"}
    assert _fields(client.get("/trials?since=2027-01-02&until=2027-01-01")) == {"until"}


def test_trial_detail_events_and_segments(client: TestClient, store: Store) -> None:
    tid = _trial(store, tags=("x",))
    r = client.get(f"/trials/{tid}")
    assert r.status_code == 200
    t = r.json()
    assert (t["id"], t["status"], t["end_reason"], t["tags"]) == (tid, "complete", "completed", ["x"])
    assert t["segments"] == [{"index": 0, "mode": "teleop", "columns": ["a", "b"], "tick0": 0, "rows": 10}]
    assert t["record"]["readable"] and t["record"]["ended"] and t["record"]["rows"] == 10
    assert t["events_total"] == 2 and t["events"][1] == [3, "tune", {"rho_p_N": None}]
    page = client.get(f"/trials/{tid}", params={"events_offset": 1, "events_limit": 5}).json()
    assert page["events"] == [[3, "tune", {"rho_p_N": None}]]
    assert _fields(client.get(f"/trials/{tid}?events_limit=-1&events_offset=x&colour=1")) == {
        "events_limit",
        "events_offset",
        "colour",
    }
    gone = _trial(store, record=False)  # its record never reached the disk
    assert client.get(f"/trials/{gone}").json()["record"]["readable"] is False


def test_unknown_ids_are_404_naming_the_id(client: TestClient) -> None:
    for method, path, code in [
        ("GET", "/trials/20270101T000000000-deadbeef", "unknown_trial"),
        ("GET", "/trials/20270101T000000000-deadbeef/series", "unknown_trial"),
        ("DELETE", "/trials/20270101T000000000-deadbeef", "unknown_trial"),
        ("GET", "/datasets/nothing-here", "unknown_dataset"),
        ("DELETE", "/operators/nobody-here", "unknown_operator"),
    ]:
        r = client.request(method, path)
        assert r.status_code == 404, (path, r.json())
        body = r.json()
        assert body["type"] == "error" and body["code"] == code and body["of"] is None
        assert path.split("/")[2] in body["message"]
    r = client.post("/trials/20270101T000000000-deadbeef/tags", json={"add": ["a"]})
    assert (r.status_code, r.json()["code"]) == (404, "unknown_trial")


def test_series_pages(client: TestClient, store: Store) -> None:
    tid = new_trial_id(T0)
    m = _meta(store, tid)
    rec = Recorder(store.record_path(tid), m, dt=0.001)
    rec.segment(["a", "b"], "teleop", 0)
    for k in range(1500):
        rec.row(k, k * 0.001, np.array([k, 2 * k], float))
    assert wait_written(rec, 1500)  # a block boundary at row 1500
    for k in range(1500, 2500):
        rec.row(k, k * 0.001, np.array([k, np.inf if k == 1600 else 2 * k], float))
    rec.segment(["a", "c"], "guided", 2500)
    for k in range(2500, 2800):
        rec.row(k, k * 0.001, np.array([k, -k], float))
    rec.close({"reason": "stopped"})
    store.trial_started(m)
    store.trial_ended(tid, {"reason": "stopped"}, "complete")

    r = client.get(f"/trials/{tid}/series", params={"offset": 1400, "limit": 200})
    assert r.status_code == 200
    page = r.json()
    assert (page["segment"], page["mode"], page["columns"]) == (0, "teleop", ["a", "b"])
    assert (page["offset"], page["limit"], page["total"]) == (1400, 200, 2500)
    assert page["tick"] == list(range(1400, 1600))  # across the block boundary
    assert page["values"]["a"] == [float(k) for k in range(1400, 1600)]
    assert np.allclose(page["t"], np.arange(1400, 1600) * 0.001)
    inf = client.get(f"/trials/{tid}/series", params={"offset": 1599, "limit": 3, "columns": "b"}).json()
    assert inf["values"] == {"b": [3198.0, None, 3202.0]}  # a non-finite value is null
    default = client.get(f"/trials/{tid}/series").json()
    assert (default["limit"], len(default["tick"])) == (1000, 1000)
    tail = client.get(f"/trials/{tid}/series", params={"segment": 1, "offset": 250, "columns": "c"}).json()
    assert (tail["total"], tail["columns"], tail["tick"][0]) == (300, ["c"], 2750)
    assert tail["values"] == {"c": [float(-k) for k in range(2750, 2800)]}
    past = client.get(f"/trials/{tid}/series", params={"offset": 5000}).json()
    assert (past["total"], past["tick"]) == (2500, [])

    assert _fields(client.get(f"/trials/{tid}/series?segment=2&limit=0&offset=-3")) == {"segment", "limit", "offset"}
    r = client.get(f"/trials/{tid}/series?columns=a,zz,yy&limit=x")
    assert _fields(r) == {"columns", "limit"}
    assert sum(f["field"] == "columns" for f in r.json()["fields"]) == 2  # each bad column
    assert _fields(client.get(f"/trials/{tid}/series?segment=one&columns=a,,b")) == {"segment", "columns"}


def test_tags_add_and_remove_all_or_nothing(client: TestClient, store: Store) -> None:
    tid = _trial(store, tags=("old",))
    r = client.post(f"/trials/{tid}/tags", json={"add": ["good", "pilot"], "remove": ["old"]})
    assert r.status_code == 200 and r.json() == {"id": tid, "tags": ["good", "pilot"]}
    before = _db(store)
    bodies: list[Any] = [
        {"add": ["fine", ""], "remove": ["x" * 300]},  # one bad tag refuses the whole request
        {"add": ["fine", 3]},
        {"add": "fine"},
        {"add": ["fine"], "colour": "red"},
        [],
    ]
    for body in bodies:
        assert client.post(f"/trials/{tid}/tags", json=body).status_code == 422, body
    assert _fields(client.post(f"/trials/{tid}/tags", json={"add": ["ok", ""], "remove": [""], "x": 1})) == {
        "add.1",
        "remove.0",
        "x",
    }
    r = client.post(f"/trials/{tid}/tags", content=b'{"add": [NaN]}', headers={"content-type": "application/json"})
    assert _fields(r) == {"body"}
    assert _db(store) == before
    assert client.get(f"/trials/{tid}").json()["tags"] == ["good", "pilot"]


def test_delete_a_trial_and_its_record_not_while_recording(client: TestClient, store: Store) -> None:
    done = _trial(store)
    live = _trial(store, T0 + 1, status="recording")
    assert store.record_path(done).exists()
    r = client.delete(f"/trials/{done}")
    assert r.status_code == 200 and r.json() == {"id": done, "deleted": True}
    assert not store.record_path(done).exists()
    assert client.get(f"/trials/{done}").status_code == 404
    before = _db(store)
    r = client.delete(f"/trials/{live}")
    assert (r.status_code, r.json()["code"]) == (409, "conflict")
    assert store.record_path(live).exists() and _db(store) == before
    page = client.get(f"/trials/{live}/series").json()  # a recording trial is readable as it grows
    assert page["total"] == 10


# ----------------------------------------------------------------------------- datasets, operators, storage


def test_datasets_are_versioned(client: TestClient, store: Store) -> None:
    for k in range(6):
        _trial(store, T0 + k, record=False, mode="guided" if k % 2 else "teleop", tags=("ref",) if k < 4 else ())
    r = client.post("/datasets", json={"name": "refs", "query": {"tag": ["ref"]}})
    assert r.status_code == 201
    v1 = r.json()
    assert (v1["name"], v1["version"], len(v1["trials"])) == ("refs", 1, 4)
    v2 = client.post("/datasets", json={"name": "refs", "query": {"tag": "ref", "mode": "teleop"}}).json()
    assert (v2["version"], len(v2["trials"]), v2["query"]) == (2, 2, {"mode": "teleop", "tag": ["ref"]})
    assert len(client.post("/datasets", json={"name": "all"}).json()["trials"]) == 6
    assert client.get("/datasets").json() == [{"name": "all", "latest": 1}, {"name": "refs", "latest": 2}]
    assert client.get("/datasets/refs").json()["version"] == 2
    assert client.get("/datasets/refs", params={"version": 1}).json()["trials"] == v1["trials"]
    r = client.get("/datasets/refs", params={"version": 3})
    assert r.status_code == 404 and "version 3" in r.json()["message"]
    assert _fields(client.get("/datasets/refs?version=0&colour=1")) == {"version", "colour"}

    before = _db(store)
    body = {"name": "", "query": {"colour": "red", "status": "lost", "since": "soon"}, "owner": "me"}
    assert _fields(client.post("/datasets", json=body)) == {
        "name",
        "query.colour",
        "query.status",
        "query.since",
        "owner",
    }
    assert _fields(client.post("/datasets", json={"query": {"status": "lost"}})) == {"name", "query.status"}
    assert _fields(client.post("/datasets", json={"name": "x", "query": ["mode"]})) == {"query"}
    assert _db(store) == before


def test_operators_and_cascading_delete(client: TestClient, store: Store) -> None:
    r = client.post("/operators", json={"name": "ada"})
    assert r.status_code == 201
    ada = r.json()
    assert ada["name"] == "ada" and ada["id"].startswith("op-")
    bo = client.post("/operators", json={"name": "bo"}).json()
    r = client.post("/operators", json={"name": "ada"})
    assert (r.status_code, r.json()["code"]) == (409, "conflict") and "ada" in r.json()["message"]
    assert _fields(client.post("/operators", json={"name": ""})) == {"name"}
    assert _fields(client.post("/operators", json={"nom": "x"})) == {"name", "nom"}
    ids = [_trial(store, T0 + k, operator_id=ada["id"]) for k in range(3)]
    other = _trial(store, T0 + 5, operator_id=bo["id"])
    ops = {o["name"]: o for o in client.get("/operators").json()}
    assert (ops["ada"]["trials"], ops["bo"]["trials"]) == (3, 1)

    live = _trial(store, T0 + 6, operator_id=bo["id"], status="recording")
    before = _db(store)
    r = client.delete("/operators/bo")
    assert (r.status_code, r.json()["code"]) == (409, "conflict") and live in r.json()["message"]
    assert _db(store) == before and store.record_path(other).exists()

    r = client.delete(f"/operators/{ada['id']}")
    assert r.status_code == 200 and r.json()["deleted_trials"] == 3
    assert all(not store.record_path(t).exists() for t in ids)
    assert client.get("/trials", params={"operator": "bo"}).json()["total"] == 2
    assert [o["name"] for o in client.get("/operators").json()] == ["bo"]


def test_storage(client: TestClient, store: Store) -> None:
    _trial(store)
    _trial(store, T0 + 1, status="interrupted", reason="interrupted")
    _trial(store, T0 + 2, status="recording")
    s = client.get("/storage").json()
    assert s["trials"] == {"recording": 1, "complete": 1, "interrupted": 1, "incomplete": 0}
    assert set(s["trials"]) == set(STATUSES)
    assert s["records_bytes"] > 0 and s["database_bytes"] > 0 and s["free_bytes"] > 0
    assert Path(s["data_dir"]) == store.data_dir
    assert _fields(client.get("/storage?verbose=1")) == {"verbose"}
    paths = client.get("/openapi.json").json()["paths"]
    assert {"/trials", "/trials/{trial_id}/series", "/datasets/{name}/export", "/storage"} <= set(paths)
    assert "requestBody" in paths["/datasets"]["post"]


def test_token_guards_every_records_route(manager: SessionManager, store: Store) -> None:
    tid = _trial(store)
    c = TestClient(create_app(manager, token="s3cret"))
    for method, path in [
        ("GET", "/trials"),
        ("GET", f"/trials/{tid}"),
        ("GET", f"/trials/{tid}/series"),
        ("DELETE", f"/trials/{tid}"),
        ("GET", "/datasets"),
        ("GET", "/operators"),
        ("GET", "/storage"),
    ]:
        r = c.request(method, path)
        assert (r.status_code, r.json()["code"]) == (401, "unauthorized"), path
    r = c.post("/operators", json={"name": "eve"})
    assert r.status_code == 401 and store.operators() == []
    assert c.get("/trials", headers={"Authorization": "Bearer s3cret"}).json()["total"] == 1
    assert c.get("/trials?token=s3cret&mode=teleop").json()["total"] == 1  # token is not an unknown filter


# ----------------------------------------------------------------------------- exports


@pytest.fixture
def fake_export(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[tuple[Any, ...]]]:
    """A stand-in ``records.export`` of the agreed interface; records its calls."""
    calls: list[tuple[Any, ...]] = []
    mod = types.ModuleType("records.export")

    def stream(store: Store, trial_ids: list[str], fmt: str, rate_hz: float | None = None) -> Iterator[bytes]:
        calls.append((list(trial_ids), fmt, rate_hz))
        yield b"head,"
        yield ",".join(trial_ids).encode()

    mod.FORMATS = ("parquet", "csv", "mcap")  # type: ignore[attr-defined]
    mod.stream = stream  # type: ignore[attr-defined]
    mod.MEDIA_TYPES = {"csv": "text/csv", "parquet": "application/zip", "mcap": "application/x-mcap"}  # type: ignore[attr-defined]
    mod.DOWNLOAD_SUFFIXES = {"csv": ".csv", "parquet": ".parquet", "mcap": ".mcap"}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "records.export", mod)
    yield calls


def test_export_endpoints_stream_with_a_filename(
    client: TestClient, store: Store, fake_export: list[tuple[Any, ...]]
) -> None:
    a = _trial(store, tags=("ref",))
    b = _trial(store, T0 + 1, tags=("ref",))
    r = client.get(f"/trials/{a}/export", params={"format": "csv", "rate_hz": 100})
    assert r.status_code == 200 and r.content == f"head,{a}".encode()
    assert r.headers["content-type"].startswith("text/csv")
    assert r.headers["content-disposition"].startswith(f'attachment; filename="{a}.csv"')
    assert fake_export == [([a], "csv", 100.0)]
    client.post("/datasets", json={"name": "réf", "query": {"tag": "ref"}})
    r = client.get("/datasets/réf/export", params={"format": "parquet", "version": 1})
    assert r.status_code == 200 and r.content == f"head,{a},{b}".encode()
    assert 'filename="r_f-v1.parquet"' in r.headers["content-disposition"]
    assert "filename*=UTF-8''r%C3%A9f-v1.parquet" in r.headers["content-disposition"]
    n = len(fake_export)
    assert _fields(client.get(f"/trials/{a}/export?format=xlsx&rate_hz=-1&colour=1")) == {
        "format",
        "rate_hz",
        "colour",
    }
    assert _fields(client.get("/datasets/réf/export?version=x&rate_hz=nan")) == {"version", "rate_hz"}
    assert client.get("/trials/20270101T000000000-deadbeef/export").status_code == 404
    assert client.get("/datasets/none/export").status_code == 404
    assert len(fake_export) == n  # nothing was exported for a rejected request


def test_export_of_a_trial_with_the_real_module(client: TestClient, store: Store) -> None:
    export = pytest.importorskip("records.export")
    tid = _trial(store)
    for fmt in export.FORMATS:
        r = client.get(f"/trials/{tid}/export", params={"format": fmt})
        assert r.status_code == 200 and len(r.content) > 0, fmt
        assert "attachment" in r.headers["content-disposition"]
