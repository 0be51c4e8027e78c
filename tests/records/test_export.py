"""Exports: Parquet, CSV and MCAP read back equal to what was recorded; no partial file; the CLI."""

from __future__ import annotations

import csv
import io
import json
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from records import export
from records.columns import segment_columns
from records.errors import BadQuery, UnknownTrial
from records.recorder import Recorder, wait_written
from records.store import Store

DT = 0.001
TICKS, SWITCH = 300, 120
STARTED = 1_700_000_000.25
NAN_TICK = 200
SEG0 = segment_columns(["joint_limits", "singularity"], ["cube", "bowl"], [])
SEG1 = segment_columns(["joint_limits"], ["cube"], ["alpha", "d_m"])  # no H_singularity, no bowl


@dataclass
class Trial:
    id: str
    rows: dict[int, dict[str, np.float32]] = field(default_factory=dict)  # tick → column → value
    events: list[list[object]] = field(default_factory=list)


def _row(columns: list[str], k: int) -> np.ndarray:
    """Smooth, distinct values; each pose's quaternion has distinct unit components (w, x, y, z)."""
    v = np.array([np.sin(0.01 * k + i) + 0.1 * i for i in range(len(columns))])
    for i, c in enumerate(columns):
        if c.endswith("_q_w"):
            q = np.array([0.9, 0.1 + 1e-3 * k, -0.3, 0.2 + 1e-4 * i])
            v[i : i + 4] = q / np.linalg.norm(q)
        elif c in ("clutch", "estop", "hold", "decoupled"):
            v[i] = float(k % 50 < 10)
        elif c == "mode_d_m" and k == NAN_TICK:
            v[i] = np.nan  # a cue undefined at one tick: NaN in the tables, null in MCAP's JSON
    return v


def _record(store: Store, tid: str, *, started: float, two_segments: bool, summary: dict[str, object]) -> Trial:
    meta = {
        "id": tid,
        "session": "default",
        "scene": "romans_cell",
        "seed": 3,
        "mode": "teleop",
        "task": "cube",
        "started": started,
        "dt": DT,
        "record": str(store.record_path(tid)),
        "tags": ["pilot"],
    }
    trial = Trial(tid)
    rec = Recorder(store.record_path(tid), meta, dt=DT)
    store.trial_started(meta)
    cols = SEG0
    rec.segment(cols, "teleop", 0)
    for k in range(TICKS):
        if two_segments and k == SWITCH:
            cols = SEG1
            rec.segment(cols, "guided", k)
        v = _row(cols, k)
        rec.row(k, k * DT, v)
        trial.rows[k] = dict(zip(cols, v.astype(np.float32), strict=True))
        if k % 40 == 5:
            data = {"type": "clutch", "engaged": k % 80 == 5, "gain": 0.5}
            rec.event(k, "cmd", data)
            trial.events.append([k, "cmd", data])
        if k % 100 == 99:
            assert wait_written(rec, k + 1)  # several rows blocks
    rec.close({"reason": "completed", **summary})
    store.trial_ended(tid, {"reason": "completed", **summary}, "complete")
    return trial


@pytest.fixture
def store_with_trials(tmp_path: Path) -> tuple[Store, Trial, Trial]:
    store = Store(tmp_path / "data")
    a = _record(
        store,
        "20231114T221320250-aaaaaaaa",
        started=STARTED,
        two_segments=True,
        summary={"success": True, "completion_time_s": 0.25, "ticks": TICKS, "in_bin": ["wooden_cube"]},
    )
    b = _record(
        store,
        "20231114T221330250-bbbbbbbb",
        started=STARTED + 10,
        two_segments=False,
        summary={"success": False, "ticks": TICKS},
    )
    store.define_dataset("pilot", {"task": "cube"})
    return store, a, b


def _check_ticks(table: dict[str, list[object]], trials: list[Trial]) -> None:
    n = 0
    for trial in trials:
        for k, want in trial.rows.items():
            assert table["trial_id"][n] == trial.id and table["tick"][n] == k
            assert table["t"][n] == pytest.approx(k * DT, abs=1e-12)
            assert table["segment"][n] == (1 if k >= SWITCH and "mode_alpha" in want else 0)
            for c in set(SEG0) | set(SEG1):
                got = table[c][n]
                if c in want:
                    assert got is not None, (trial.id, k, c)
                    assert np.array_equal(np.float32(got), want[c], equal_nan=True), (trial.id, k, c)  # type: ignore[arg-type]
                else:
                    assert got is None, (trial.id, k, c)
            n += 1
    assert n == len(table["tick"])


def test_parquet_round_trip(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    store, a, _ = store_with_trials
    paths = export.export_trials(store, [a.id], "parquet", tmp_path / "out" / "a.parquet", row_group_rows=100)
    assert [p.name for p in paths] == ["a.ticks.parquet", "a.events.parquet", "a.trials.parquet"]
    ticks = pq.ParquetFile(paths[0])
    groups = [ticks.metadata.row_group(i).num_rows for i in range(ticks.metadata.num_row_groups)]
    assert sum(groups) == TICKS and len(groups) >= 3 and max(groups) <= 100
    schema = ticks.schema_arrow
    assert schema.names[:5] == list(export.TICK_KEYS)
    assert schema.names[5:] == list(dict.fromkeys(SEG0 + SEG1))  # the union, in order of first appearance
    assert all(str(schema.field(c).type) == "float" for c in SEG0)
    table = ticks.read().to_pydict()
    _check_ticks(table, [a])
    assert set(table["mode"][:SWITCH]) == {"teleop"} and set(table["mode"][SWITCH:]) == {"guided"}

    events = pq.read_table(paths[1]).to_pydict()
    assert events["tick"] == [e[0] for e in a.events] and set(events["kind"]) == {"cmd"}
    assert [json.loads(d) for d in events["data"]] == [e[2] for e in a.events]
    assert events["t"] == pytest.approx([int(e[0]) * DT for e in a.events])  # type: ignore[call-overload]

    trials = pq.read_table(paths[2]).to_pylist()
    assert len(trials) == 1
    t = trials[0]
    assert t["id"] == a.id and t["scene"] == "romans_cell" and t["seed"] == 3 and t["tags"] == ["pilot"]
    assert t["status"] == "complete" and t["end_reason"] == "completed"
    assert t["started"].timestamp() == pytest.approx(STARTED, abs=1e-6)
    assert t["success"] is True and t["completion_time_s"] == 0.25 and t["ticks"] == TICKS
    assert json.loads(t["summary"])["in_bin"] == ["wooden_cube"] and "in_bin" not in t


def test_dataset_to_one_parquet_zip(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    store, a, b = store_with_trials
    (path,) = export.export_dataset(store, "pilot", None, "parquet", tmp_path / "pilot.zip")
    with zipfile.ZipFile(path) as zf:
        assert zf.namelist() == ["ticks.parquet", "events.parquet", "trials.parquet"]
        tables = {n: pq.read_table(io.BytesIO(zf.read(f"{n}.parquet"))).to_pydict() for n in export.TABLES}
    _check_ticks(tables["ticks"], [a, b])
    assert len(tables["events"]["tick"]) == len(a.events) + len(b.events)
    trials = tables["trials"]
    assert trials["id"] == [a.id, b.id] and trials["success"] == [True, False]
    assert trials["completion_time_s"] == [0.25, None]  # absent from b's summary


def test_csv_round_trip(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    store, a, _ = store_with_trials
    paths = export.export_trial(store.data_dir, a.id, "csv", tmp_path / "a.csv")  # a data directory
    assert [p.name for p in paths] == ["a.ticks.csv", "a.events.csv", "a.trials.csv"]
    with open(paths[0], newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [*export.TICK_KEYS, *dict.fromkeys(SEG0 + SEG1)]
    table: dict[str, list[object]] = {c: [] for c in rows[0]}
    for r in rows:
        for c, v in r.items():
            table[c].append(None if v == "" else v if c in ("trial_id", "mode") else float(v))
    _check_ticks(table, [a])
    with open(paths[1], newline="") as f:
        events = list(csv.DictReader(f))
    assert [int(e["tick"]) for e in events] == [e[0] for e in a.events]
    assert [json.loads(e["data"]) for e in events] == [e[2] for e in a.events]
    with open(paths[2], newline="") as f:
        (trial,) = list(csv.DictReader(f))
    assert trial["id"] == a.id and json.loads(trial["tags"]) == ["pilot"] and trial["success"] == "true"
    assert trial["started"].startswith("2023-11-14T22:13:20.25")


def _strict(token: str) -> None:
    raise ValueError(f"{token} is not JSON")


def _mcap(path_or_bytes: Path | bytes) -> tuple[dict[str, int], dict[str, str], list[dict[str, str]], dict]:
    """Per topic: message count and schema name; the metadata records; the decoded messages per topic."""
    f = io.BytesIO(path_or_bytes if isinstance(path_or_bytes, bytes) else path_or_bytes.read_bytes())
    reader = make_reader(f)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert all(summary.schemas[ch.schema_id].encoding == "jsonschema" for ch in summary.channels.values())
    assert all(ch.message_encoding == "json" for ch in summary.channels.values())
    meta = [dict(m.metadata) for m in reader.iter_metadata()]
    msgs: dict[str, list[tuple[int, dict]]] = {}
    for _, channel, message in reader.iter_messages():
        msgs.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data, parse_constant=_strict)))
    return counts, schemas, meta, msgs


POSES = ["hand", "master", "slave", "obj_cube", "obj_bowl"]


def test_mcap_round_trip(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    store, a, _ = store_with_trials
    (path,) = export.export_trial(store, a.id, "mcap", tmp_path / "a.mcap")
    counts, schemas, meta, msgs = _mcap(path)
    want = {"/tf": TICKS, "/cues": TICKS, "/events": len(a.events)}
    assert counts == want
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    frames = [[t["child_frame_id"] for t in m["transforms"]] for _, m in msgs["/tf"]]
    assert frames[0] == POSES and frames[-1] == [p for p in POSES if p != "obj_bowl"]  # bowl: first segment only
    assert sum("obj_bowl" in f for f in frames) == SWITCH
    assert (schemas["/cues"], schemas["/events"]) == ("teleop.Cues", "teleop.Event")
    assert meta[0]["id"] == a.id and meta[0]["topic_prefix"] == ""

    k = 150
    log, tf = msgs["/tf"][k]
    assert log == round(STARTED * 1e9) + round(k * DT * 1e9)
    (pose,) = [t for t in tf["transforms"] if t["child_frame_id"] == "slave"]
    stamp = {"sec": log // 10**9, "nsec": log % 10**9}
    assert pose["timestamp"] == stamp == tf["timestamp"] and pose["parent_frame_id"] == "world"
    row = a.rows[k]
    p, q = pose["translation"], pose["rotation"]
    assert [np.float32(p[x]) for x in "xyz"] == [row[f"slave_p_{x}"] for x in "xyz"]
    assert [np.float32(q[x]) for x in "xyzw"] == [row[f"slave_q_{x}"] for x in "xyzw"]  # wxyz → xyzw

    _, cues = msgs["/cues"][k]
    assert cues["tick"] == k and np.float32(cues["tau"]["torque"]["y"]) == row["tau_ty"]
    assert set(cues["H_terms"]) == {"joint_limits"} and np.float32(cues["mode"]["alpha"]) == row["mode_alpha"]
    assert len(cues["vibration"]) == 4 and cues["flags"]["clutch"] == row["clutch"]
    assert "singularity" in msgs["/cues"][0][1]["H_terms"] and "mode" not in msgs["/cues"][0][1]
    assert msgs["/cues"][NAN_TICK][1]["mode"]["d_m"] is None
    assert [np.float32(v) for v in cues["cam_q"]] == [row[f"cam_q{i}"] for i in range(1, 7)]
    assert [np.float32(v) for v in cues["q"]] == [row[f"q{i}"] for i in range(1, 7)]
    assert [(m["tick"], m["kind"], m["data"]) for _, m in msgs["/events"]] == [tuple(e) for e in a.events]
    # every value of every message equals the recorded float32 (orjson's shortest text reads back exact)
    for k, ((_, tf), (_, cues)) in enumerate(zip(msgs["/tf"], msgs["/cues"], strict=True)):
        row = a.rows[k]
        for t in tf["transforms"]:
            f = t["child_frame_id"]
            got = [t["translation"][x] for x in "xyz"] + [t["rotation"][x] for x in "wxyz"]
            want = [row[f"{f}_p_{x}"] for x in "xyz"] + [row[f"{f}_q_{x}"] for x in "wxyz"]
            assert [np.float32(v) for v in got] == want, (k, f)
        for w in ("tau", "tau_c", "tau_g", "hand_wrench"):
            got = [cues[w][part][x] for part in ("force", "torque") for x in "xyz"]
            assert [np.float32(v) for v in got] == [row[f"{w}_{c}"] for c in ("fx", "fy", "fz", "tx", "ty", "tz")]
        assert [np.float32(v) for v in cues["vibration"]] == [row[f"vib_{i}"] for i in range(4)]
        assert np.float32(cues["H"]) == row["H"] and cues["tick"] == k


def test_mcap_rate_and_dataset_topics(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    store, a, b = store_with_trials
    (path,) = export.export_dataset(store, "pilot", 1, "mcap", tmp_path / "pilot.mcap", rate_hz=100.0)
    counts, _, meta, msgs = _mcap(path)
    assert [m["id"] for m in meta] == [a.id, b.id]
    pa, pb = f"/trial/{a.id}", f"/trial/{b.id}"
    assert counts[f"{pa}/tf"] == counts[f"{pb}/tf"] == TICKS // 10
    bowl = sum(any(t["child_frame_id"] == "obj_bowl" for t in m["transforms"]) for _, m in msgs[f"{pa}/tf"])
    assert bowl == SWITCH // 10 and counts[f"{pa}/events"] == len(a.events)
    assert [m["tick"] for _, m in msgs[f"{pb}/cues"]] == list(range(0, TICKS, 10))


def test_stream_gives_the_file_exports_bytes(
    store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store, a, _ = store_with_trials
    spool = tmp_path / "spool"
    spool.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spool))
    chunks = list(export.stream(store, [a.id], "csv", chunk_bytes=4096))
    assert len(chunks) > 2 and list(spool.iterdir()) == []
    files = export.export_trial(store, a.id, "csv", tmp_path / "a.csv")
    with zipfile.ZipFile(io.BytesIO(b"".join(chunks))) as zf:
        assert zf.namelist() == ["ticks.csv", "events.csv", "trials.csv"]
        for name, path in zip(zf.namelist(), files, strict=True):
            assert zf.read(name) == path.read_bytes()
    counts, *_ = _mcap(b"".join(export.stream(store, [a.id], "mcap", rate_hz=50.0)))
    assert counts["/tf"] == TICKS // 20
    with pytest.raises(UnknownTrial):
        export.stream(store, [a.id, "nope"], "parquet")  # raised before any byte is streamed
    abandoned = export.stream(store, [a.id], "parquet", chunk_bytes=1024)
    next(abandoned)
    assert len(list(spool.iterdir())) == 1  # the events and trials tables' spool
    abandoned.close()  # the client went away
    assert list(spool.iterdir()) == []


def test_bad_format_and_rate_are_listed(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    store, a, _ = store_with_trials
    with pytest.raises(BadQuery, match="unknown format 'hdf5'; formats: parquet, csv, mcap"):
        export.export_trial(store, a.id, "hdf5", tmp_path / "x")
    with pytest.raises(BadQuery, match="rate_hz"):
        export.export_trial(store, a.id, "mcap", tmp_path / "x.mcap", rate_hz=-1.0)
    with pytest.raises(BadQuery, match="rate_hz: only for mcap"):
        export.stream(store, [a.id], "csv", rate_hz=100.0)
    assert list(tmp_path.iterdir()) == [tmp_path / "data"]


@pytest.mark.parametrize("fmt", ["parquet", "mcap", "csv"])
def test_a_failed_export_leaves_no_file(
    store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str
) -> None:
    store, a, b = store_with_trials
    calls = {"n": 0}
    real_tables, real_rows = export._TableWriter.write, export._write_rows

    def fail_later(real):  # type: ignore[no-untyped-def]
        def wrapped(*args, **kw):  # type: ignore[no-untyped-def]
            calls["n"] += 1
            if calls["n"] == 4:
                raise OSError("disk full (injected)")
            return real(*args, **kw)

        return wrapped

    monkeypatch.setattr(export._TableWriter, "write", fail_later(real_tables))
    monkeypatch.setattr(export, "_write_rows", fail_later(real_rows))
    out = tmp_path / "out"
    with pytest.raises(OSError, match="injected"):
        export.export_trials(store, [a.id, b.id], fmt, out / f"pilot.{fmt}", row_group_rows=50)
    assert calls["n"] == 4 and list(out.iterdir()) == []  # neither the final names nor a temporary file


def test_cli_export_prune_and_operators(store_with_trials: tuple[Store, Trial, Trial], tmp_path: Path) -> None:
    from server.cli import main

    store, a, _ = store_with_trials
    data = ["--data-dir", str(store.data_dir)]
    out = tmp_path / "a.mcap"
    assert main(["export", a.id, "--format", "mcap", "-o", str(out), "--rate-hz", "10", *data]) == 0
    assert _mcap(out)[0]["/tf"] == TICKS // 100
    assert main(["export", "--dataset", "pilot", "--format", "csv", "-o", str(tmp_path / "p.zip"), *data]) == 0
    assert zipfile.ZipFile(tmp_path / "p.zip").namelist() == ["ticks.csv", "events.csv", "trials.csv"]
    assert main(["export", "nope", "--format", "csv", "-o", str(tmp_path / "n.csv"), *data]) == 2
    assert main(["export", a.id, "--dataset", "pilot", "--format", "csv", "-o", str(tmp_path / "n.csv"), *data]) == 2
    assert main(["operators", "delete", "nobody", *data]) == 2
    with pytest.raises(SystemExit) as e:
        main(["prune", "--before", "last week", *data])
    assert e.value.code == 2
    assert main(["prune", "--before", "2023-11-14T22:13:25Z", *data]) == 0  # a started before, b after
    assert [t["id"] for t in store.list_trials()["trials"]] == [store_with_trials[2].id]
    assert not store.record_path(a.id).exists()
