"""Reading a trial record (``records.blockfile``) back: whole, or one block at a time.

:func:`read_record` loads a record into memory (a 60 s trial is about 60,000 rows); exports use
:func:`iter_record` to walk the blocks without holding the whole series. A torn tail is never
read; :func:`truncate_torn` cuts it off (recovery of an interrupted trial).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from records import blockfile as bf
from records.blockfile import Kind
from records.errors import RecordCorrupt


@dataclass
class Segment:
    """The rows of one segment: its mode, column names, ticks and values."""

    index: int
    mode: str
    columns: list[str]
    tick0: int
    ticks: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    t: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    values: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 0), np.float32))  # (n, ncols)

    def column(self, name: str) -> NDArray[np.float32]:
        try:
            return self.values[:, self.columns.index(name)]
        except ValueError:
            raise RecordCorrupt(f"segment {self.index} has no column {name!r}") from None


@dataclass
class Record:
    """A whole record: metadata, segments, events, blobs' headers and, if the trial ended, its summary."""

    path: Path
    meta: dict[str, Any]
    segments: list[Segment]
    events: list[list[Any]]
    blobs: list[dict[str, Any]]
    summary: dict[str, Any] | None
    scan: bf.Scan

    @property
    def rows(self) -> int:
        return sum(len(s.ticks) for s in self.segments)

    @property
    def ended(self) -> bool:
        return self.summary is not None


@dataclass(frozen=True)
class RowsItem:
    segment: Segment  # the segment's declaration (no values)
    ticks: NDArray[np.int64]
    t: NDArray[np.float64]
    values: NDArray[np.float32]  # (n, ncols)


@dataclass(frozen=True)
class Item:
    kind: Kind
    data: Any  # META / SEGMENT / END: the JSON; EVENTS: the list; BLOB: one blob's header; ROWS: RowsItem


def iter_record(path: Path, scan: bf.Scan | None = None, *, blob_bytes: bool = False) -> Iterator[Item]:
    """The record's blocks in order, decoded (rows as :class:`RowsItem`); stops before a torn tail.

    Each blob of a BLOBS block is one ``BLOB`` item: its header, or with ``blob_bytes`` its
    (header, bytes)."""
    segs: dict[int, Segment] = {}
    dt = None
    with open(path, "rb") as f:
        for block in bf.iter_blocks(f, scan):
            if block.kind == Kind.META:
                meta = bf.decode_json(block.raw)
                dt = float(meta.get("dt", 0.001))
                yield Item(Kind.META, meta)
            elif block.kind == Kind.SEGMENT:
                d = bf.decode_json(block.raw)
                seg = Segment(int(d["index"]), str(d["mode"]), list(d["columns"]), int(d["tick0"]))
                segs[seg.index] = seg
                yield Item(Kind.SEGMENT, seg)
            elif block.kind == Kind.ROWS:
                rb = bf.decode_rows(block.raw, {i: len(s.columns) for i, s in segs.items()})
                n = rb.columns.shape[1]
                ticks = rb.tick0 + np.arange(n, dtype=np.int64)
                t = rb.t0 + np.arange(n, dtype=np.float64) * (dt if dt is not None else 0.001)
                yield Item(Kind.ROWS, RowsItem(segs[rb.segment], ticks, t, rb.columns.T))
            elif block.kind == Kind.EVENTS:
                yield Item(Kind.EVENTS, bf.decode_json(block.raw))
            elif block.kind == Kind.BLOBS:
                for head, data in bf.decode_blobs(block.raw):
                    yield Item(Kind.BLOB, (head, data) if blob_bytes else head)
            elif block.kind == Kind.BLOB:
                head, data = bf.decode_blob(block.raw)
                yield Item(Kind.BLOB, (head, data) if blob_bytes else head)
            elif block.kind == Kind.END:
                yield Item(Kind.END, bf.decode_json(block.raw))


def read_record(path: Path) -> Record:
    """The whole readable part of a record (raises :class:`RecordCorrupt` if it is not a record)."""
    scan = bf.Scan()
    meta: dict[str, Any] | None = None
    segments: list[Segment] = []
    parts: dict[int, list[RowsItem]] = {}
    events: list[list[Any]] = []
    blobs: list[dict[str, Any]] = []
    summary = None
    for item in iter_record(Path(path), scan):
        if item.kind == Kind.META:
            meta = item.data
        elif item.kind == Kind.SEGMENT:
            segments.append(item.data)
            parts[item.data.index] = []
        elif item.kind == Kind.ROWS:
            parts[item.data.segment.index].append(item.data)
        elif item.kind == Kind.EVENTS:
            events.extend(item.data)
        elif item.kind == Kind.BLOB:
            blobs.append(item.data)
        elif item.kind == Kind.END:
            summary = item.data
    if meta is None:
        raise RecordCorrupt(f"{path}: no metadata block")
    for seg in segments:
        p = parts[seg.index]
        if p:
            seg.ticks = np.concatenate([r.ticks for r in p])
            seg.t = np.concatenate([r.t for r in p])
            seg.values = np.concatenate([r.values for r in p])
        else:
            seg.values = np.zeros((0, len(seg.columns)), np.float32)
    return Record(Path(path), meta, segments, events, blobs, summary, scan)


def read_blobs(path: Path) -> list[tuple[dict[str, Any], bytes]]:
    """Every blob of a record: (header ``{"tick", "kind", "info", "seq"}``, its pickled bytes), in order."""
    return [item.data for item in iter_record(Path(path), blob_bytes=True) if item.kind == Kind.BLOB]


def truncate_torn(path: Path) -> int:
    """Cut a torn tail off a record; returns the bytes removed (0 if the record was whole)."""
    scan = bf.Scan()
    with open(path, "rb") as f:
        for _ in bf.iter_blocks(f, scan):
            pass
    if scan.torn_bytes:
        with open(path, "r+b") as f:
            f.truncate(scan.valid_end)
            f.flush()
            os.fsync(f.fileno())
    return scan.torn_bytes
