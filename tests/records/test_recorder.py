"""The record file: blocks, checksums, the writer thread, torn tails, the reader."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from records import blockfile as bf
from records.errors import RecordCorrupt
from records.reader import read_blobs, read_record, truncate_torn
from records.recorder import Recorder, wait_written

DT = 0.001


def _record(path: Path, ticks: int = 300, switch_at: int | None = None, **kw: object) -> Recorder:
    rec = Recorder(path, {"id": path.stem, "task": "cube"}, dt=DT, **kw)  # type: ignore[arg-type]
    rec.segment(["a", "b"], "teleop", 0)
    for k in range(ticks):
        if switch_at is not None and k == switch_at:
            rec.segment(["a", "b", "c"], "guided", k)
        ncol = 2 if switch_at is None or k < switch_at else 3
        rec.row(k, k * DT, np.arange(ncol, dtype=float) + k)
        if k % 100 == 0:
            rec.event(k, "cmd", {"type": "clutch", "engaged": k % 200 == 0})
    return rec


def test_shuffle_round_trip() -> None:
    cols = np.random.default_rng(0).normal(size=(5, 37)).astype(np.float32)
    assert np.array_equal(bf.unshuffle_columns(bf.shuffle_rows(cols.T), 5, 37), cols)


def test_round_trip_with_segments_events_and_end(tmp_path: Path) -> None:
    p = tmp_path / "t1.tcr"
    rec = _record(p, 300, switch_at=120)
    rec.blob(150, "job", {"what": "plan"}, {"x": np.arange(3)})
    rec.close({"reason": "completed", "ticks": 300})
    r = read_record(p)
    assert r.meta == {"id": "t1", "task": "cube"}
    assert [s.mode for s in r.segments] == ["teleop", "guided"]
    a, b = r.segments
    assert a.columns == ["a", "b"] and b.columns == ["a", "b", "c"]
    assert np.array_equal(a.ticks, np.arange(120)) and np.array_equal(b.ticks, np.arange(120, 300))
    assert np.allclose(b.t, np.arange(120, 300) * DT)
    assert np.array_equal(b.column("c"), (np.arange(120, 300) + 2).astype(np.float32))
    assert [e[0] for e in r.events] == [0, 100, 200]
    assert r.blobs == [{"tick": 150, "kind": "job", "info": {"what": "plan"}, "seq": 3}]
    assert r.summary == {"reason": "completed", "ticks": 300}
    assert not r.scan.torn


def test_blobs_keep_their_bytes_and_their_place_among_the_events(tmp_path: Path) -> None:
    import pickle

    p = tmp_path / "tb.tcr"
    rec = Recorder(p, {"id": "tb"}, dt=DT)
    rec.segment(["a"], "teleop", 0)
    rec.event(0, "cmd", {"n": 0})
    rec.blob(0, "job", {"what": "scan"}, {"x": np.arange(3.0)})
    pre = pickle.dumps(("came", "pickled"))
    assert wait_written(rec, 0)
    rec.event(5, "cmd", {"n": 1})
    rec.event(5, "cmd", {"n": 2})
    rec.blob(6, "job", {"what": "plan"}, object(), pickled=pre)  # its bytes as given, obj not pickled
    rec.close({"reason": "completed"})
    blobs = read_blobs(p)
    assert [h["seq"] for h, _ in blobs] == [1, 3]
    assert blobs[1][1] == pre
    x = pickle.loads(blobs[0][1])["x"]
    assert np.array_equal(x, np.arange(3.0))
    r = read_record(p)
    assert [e[2]["n"] for e in r.events] == [0, 1, 2] and r.blobs == [h for h, _ in blobs]


def test_rows_reach_disk_while_the_trial_runs(tmp_path: Path) -> None:
    p = tmp_path / "t2.tcr"
    rec = _record(p, 50)
    assert wait_written(rec, 50)
    r = read_record(p)  # the file is readable mid-trial, without END
    assert r.rows == 50 and r.summary is None
    rec.close(None)


@pytest.mark.parametrize("cut", [1, 7, 15, 40])
def test_a_torn_last_block_is_dropped_not_read(tmp_path: Path, cut: int) -> None:
    p = tmp_path / "t3.tcr"
    rec = _record(p, 100)
    assert wait_written(rec, 100)
    rec.row(100, 0.1, np.array([1.0, 2.0]))
    rec.close(None)
    whole = read_record(p)
    size = p.stat().st_size
    last = bf.encode_rows(0, 101, 0.101, np.ones((10, 2), np.float32))
    tail = last[: len(last) - cut]
    with open(p, "ab") as f:  # a block torn by a kill: only its first bytes written
        f.write(tail)
    torn = read_record(p)
    assert torn.scan.torn and torn.rows == whole.rows
    assert truncate_torn(p) == len(tail)
    assert p.stat().st_size == size and not read_record(p).scan.torn


def test_a_corrupted_block_is_not_read(tmp_path: Path) -> None:
    p = tmp_path / "t4.tcr"
    rec = _record(p, 100)
    rec.close({"reason": "stopped"})
    data = bytearray(p.read_bytes())
    data[-3] ^= 0xFF  # flip bits inside the END block's payload: its CRC no longer matches
    p.write_bytes(bytes(data))
    r = read_record(p)
    assert r.scan.torn and r.summary is None and r.rows == 100


def test_not_a_record(tmp_path: Path) -> None:
    p = tmp_path / "x.tcr"
    p.write_bytes(b"hello world")
    with pytest.raises(RecordCorrupt):
        read_record(p)


def test_disk_full_marks_the_recorder_failed_and_never_raises_on_the_tick(tmp_path: Path) -> None:
    p = tmp_path / "t5.tcr"
    written: list[bytes] = []

    def write(data: bytes) -> None:
        if written:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written.append(data)

    rec = _record(p, 10, write=write)
    for k in range(10, 200):
        rec.row(k, k * DT, np.zeros(2))  # the tick goes on appending
    rec.close({"reason": "completed"})
    assert rec.failed is not None and "No space left" in rec.failed


def test_an_unwritable_directory_fails_at_open(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    rec = _record(blocker / "t6.tcr", 10)  # the data directory is a file
    rec.close(None)
    assert rec.failed is not None


def test_a_record_written_before_blobs_blocks_still_reads_its_blob(tmp_path: Path) -> None:
    import json
    import pickle
    import struct

    p = tmp_path / "old.tcr"
    rec = Recorder(p, {"id": "old"}, dt=DT)
    rec.segment(["a"], "teleop", 0)
    rec.row(0, 0.0, [1.0])
    rec.close(None)
    head = json.dumps({"tick": 0, "kind": "job", "info": {"job": "scan"}}).encode()
    data = pickle.dumps({"x": 1})
    with open(p, "ab") as f:  # the BLOB block of the first record format: one blob, no seq
        f.write(bf.encode_block(bf.Kind.BLOB, struct.pack("<I", len(head)) + head + data))
    ((h, d),) = read_blobs(p)
    assert h == {"tick": 0, "kind": "job", "info": {"job": "scan"}} and pickle.loads(d) == {"x": 1}
    assert read_record(p).blobs == [h]
