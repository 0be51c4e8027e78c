"""The SQLite store: trials indexed, recovered, tagged, queried; migrations; a newer schema refused."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from records import store as st
from records.errors import BadQuery, StoreTooNew, UnknownTrial
from records.recorder import Recorder, wait_written


def _meta(s: st.Store, tid: str, **kw: object) -> dict[str, object]:
    m: dict[str, object] = {
        "id": tid,
        "session": "default",
        "scene": "romans_cell",
        "seed": 0,
        "mode": "teleop",
        "task": "cube",
        "started": time.time(),
        "record": str(s.record_path(tid)),
    }
    m.update(kw)
    return m


def test_ids_are_unique_and_time_ordered() -> None:
    ids = [st.new_trial_id(1_000_000.0 + k) for k in range(50)]
    assert len(set(ids)) == 50 and ids == sorted(ids)


def test_recover_marks_a_dead_consoles_trial_interrupted(tmp_path: Path) -> None:
    s = st.Store(tmp_path)
    tid = st.new_trial_id()
    meta = _meta(s, tid, pid=2**22 + 12345)  # a pid no process has
    rec = Recorder(s.record_path(tid), meta, dt=0.001)
    rec.segment(["a"], "teleop", 0)
    for k in range(120):
        rec.row(k, k * 0.001, np.array([k], float))
    assert wait_written(rec, 120)
    s.trial_started(meta)
    rec.close(None)  # the writer died before the END block
    with open(s.record_path(tid), "ab") as f:
        f.write(b"TCB1\x03\x00\x00\x00")  # and a torn header after it
    s.close()
    s2 = st.Store(tmp_path)
    assert s2.recover() == [tid]
    t = s2.get_trial(tid)
    assert t["status"] == "interrupted" and t["end_reason"] == "interrupted"
    assert t["summary"]["ticks"] == 120 and t["summary"]["torn_bytes_dropped"] == 8


def test_orphan_record_files_are_indexed(tmp_path: Path) -> None:
    s = st.Store(tmp_path)
    tid = st.new_trial_id()
    rec = Recorder(s.record_path(tid), _meta(s, tid), dt=0.001)
    rec.close({"reason": "completed", "success": True})  # ended, but the database never heard of it
    assert s.recover() == [tid]
    t = s.get_trial(tid)
    assert t["status"] == "complete" and t["summary"]["success"] is True


def test_queries_tags_paging_and_datasets(tmp_path: Path) -> None:
    s = st.Store(tmp_path)
    op = s.operator("ada", create=True)
    for k in range(12):
        tid = st.new_trial_id(1_700_000_000.0 + k)
        m = _meta(s, tid, mode="guided" if k % 2 else "teleop", started=1_700_000_000.0 + k, operator_id=op["id"])
        s.trial_started(m)
        s.trial_ended(tid, {"reason": "completed"}, "complete")
        if k % 3 == 0:
            s.tag(tid, add=["reference"])
    page = s.list_trials(st.parse_query({"mode": "guided"}), limit=4, offset=0)
    assert page["total"] == 6 and len(page["trials"]) == 4
    assert page["trials"][0]["started"] > page["trials"][-1]["started"]
    refs = s.list_trials(st.parse_query({"tag": "reference", "operator": "ada"}))
    assert refs["total"] == 4 and all(t["tags"] == ["reference"] for t in refs["trials"])
    d1 = s.define_dataset("refs", {"tag": ["reference"]})
    d2 = s.define_dataset("refs", {"tag": ["reference"], "mode": "teleop"})
    assert (d1["version"], d2["version"]) == (1, 2)
    assert len(s.dataset("refs", 1)["trials"]) == 4 and len(s.dataset("refs")["trials"]) == 2


def test_bad_filters_are_listed_all_at_once() -> None:
    with pytest.raises(BadQuery) as e:
        st.parse_query({"colour": "red", "since": "yesterday", "status": "lost", "tag": ""})
    assert sorted(f["field"] for f in e.value.fields) == ["colour", "since", "status", "tag"]


def test_unknown_trial(tmp_path: Path) -> None:
    with pytest.raises(UnknownTrial, match="nope"):
        st.Store(tmp_path).get_trial("nope")


def test_migration_from_the_first_version_keeps_the_data(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / st.DB_NAME, isolation_level=None)
    st.migrate(conn, target=1)
    conn.execute(
        "INSERT INTO trials (id, session, scene, seed, layout, mode, clock, tuning, task, started, status, "
        "record_path) VALUES ('old', 'default', 'romans_cell', 3, '{}', 'teleop', 'fast', '{}', 'cube', 1.0, "
        "'complete', 'x')"
    )
    conn.close()
    s = st.Store(tmp_path)
    assert s.found_version == 1
    t = s.get_trial("old")
    assert t["seed"] == 3 and t["exercise"] is None and t["assistance"] == {}
    assert int(s._conn.execute("PRAGMA user_version").fetchone()[0]) == st.SCHEMA_VERSION


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    st.Store(tmp_path).close()
    conn = sqlite3.connect(tmp_path / st.DB_NAME)
    conn.execute(f"PRAGMA user_version = {st.SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(StoreTooNew, match="newer console"):
        st.Store(tmp_path)


def test_delete_operator_deletes_their_trials(tmp_path: Path) -> None:
    s = st.Store(tmp_path)
    op = s.operator("bo", create=True)
    tid = st.new_trial_id()
    Recorder(s.record_path(tid), {"id": tid}, dt=0.001).close({"reason": "stopped"})
    s.trial_started(_meta(s, tid, operator_id=op["id"]))
    s.trial_ended(tid, {"reason": "stopped"}, "complete")
    assert s.delete_operator("bo")["deleted_trials"] == 1
    assert not s.record_path(tid).exists()
    with pytest.raises(UnknownTrial):
        s.get_trial(tid)


def test_the_console_refuses_a_newer_store_with_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from server import cli

    st.Store(tmp_path).close()
    conn = sqlite3.connect(tmp_path / st.DB_NAME)
    conn.execute(f"PRAGMA user_version = {st.SCHEMA_VERSION + 5}")
    conn.close()
    assert cli.main(["serve", "--headless", "--no-scan", "--data-dir", str(tmp_path)]) == 2
    assert "newer console" in capsys.readouterr().err


def test_what_a_mode_keeps_survives_a_reopen_and_the_latest_wins(tmp_path: Path) -> None:
    s = st.Store(tmp_path)
    assert s.kept("romans_cell", "coaching", "v1") is None
    s.put_kept("romans_cell", "coaching", "v1", b"first")
    s.put_kept("romans_cell", "coaching", "v1", b"second")
    s.put_kept("romans_cell", "coaching", "v2", b"other")
    s.close()
    s = st.Store(tmp_path)
    assert s.kept("romans_cell", "coaching", "v1") == b"second" and s.kept("romans_cell", "coaching", "v2") == b"other"
    assert s.kept("romans_cell", "learned", "v1") is None
