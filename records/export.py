"""Exporting trials: a trial or a dataset of the store to Parquet, CSV or MCAP, streamed block by block.

Every export walks the records with :func:`records.reader.iter_record` (one block in memory at a
time, never a whole trial) and writes as it goes. Three tables describe trials (Parquet and CSV):

- **ticks**: one row per recorded tick: ``trial_id`` (string), ``segment`` (int32), ``mode``
  (string), ``tick`` (int64), ``t`` (float64, simulated s), then every record column
  (``records.columns``: SI units, quaternions scalar first ``…_q_w, _q_x, _q_y, _q_z``) as
  float32, the union over the segments and trials exported, in order of first appearance; a
  column absent from a row's segment is null. Knowing the union takes a first pass over the
  records that decodes only their segment declarations (every block is still decompressed);
- **events**: ``trial_id``, ``tick`` (int64), ``t`` (float64: the event's tick's simulated time,
  from the rows block before it; ``tick·dt`` before any row), ``kind``, ``data`` (JSON text);
- **trials**: the store's fields of each trial: ``id``, ``session``, ``operator``,
  ``operator_id``, ``scene``, ``seed``, ``layout``, ``mode``, ``clock``, ``tuning`` (JSON text),
  ``assistance`` (JSON text), ``grasp_set_id``, ``task``, ``exercise``, ``started``, ``ended``
  (Parquet: timestamp[us, UTC]; CSV: ISO 8601 text), ``status``, ``end_reason``, ``record_bytes``,
  ``tags`` (Parquet: list<string>; CSV: JSON text), ``summary`` (JSON text), then each flat
  numeric metric of the summaries (``success``, ``completion_time_s``, …) as its own column
  (bool if every trial's value is a bool, int64 if every one is an int, else float64; null where
  a trial's summary lacks it; a key that is one of the fields above stays in ``summary`` only).

Layouts (:func:`output_paths`):

- **Parquet** (zstd; floats byte-stream-split, text dictionary-encoded): one file per table,
  ``<base>.ticks.parquet``, ``<base>.events.parquet``, ``<base>.trials.parquet`` where
  ``<base>`` is the output path without a ``.parquet`` suffix; an output path ending in ``.zip``
  gives one uncompressed zip of ``ticks.parquet``, ``events.parquet`` and ``trials.parquet``
  instead, the download that :func:`stream` produces. The ticks table has a row group per
  ``ROW_GROUP_ROWS`` rows (the record's blocks of one segment batched);
- **CSV**: the same three tables as ``<base>.ticks.csv`` … or a zip of ``ticks.csv``,
  ``events.csv``, ``trials.csv``; a header row, then rows; null is an empty field;
- **MCAP** (zstd chunks, JSON messages with JSON-schema channels, for Foxglove): one file; per
  trial the channels of :mod:`records.mcap_messages` (``/tf`` as ``foxglove.FrameTransforms``,
  every pose of a tick in one message, ``/cues`` with the joints, ``/events``). Log and publish time, and each
  message's ``timestamp``: the trial's start (META ``started``, unix s) plus the tick's simulated
  time ``t``. ``rate_hz`` keeps the ticks that are a multiple of ``k = round(1 / (rate_hz · dt))``
  (at least 1; default every tick: 1 kHz); events are all kept. An export of several trials
  (every dataset export) prefixes each trial's topics with ``/trial/<id>`` (trials may overlap
  in time); an MCAP metadata record ``trial`` per trial holds its store fields (as text) and its
  ``topic_prefix``.

A file export never leaves a partial file under its final name: each file is written under a
temporary name in the same directory (``.<name>.<random>.part``), flushed and ``fsync``\\ ed, then
renamed with :func:`os.replace`; an exception deletes the temporary files. :func:`stream` yields
the same bytes as the zip or MCAP file export, as they are produced (no temporary file for the
ticks; the events and trials tables are spooled to a temporary directory and follow the ticks in
the zip).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Generator, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal, cast, get_args

import foxglove
import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from foxglove.mcap import MCAPWriteOptions
from numpy.typing import NDArray

from records import blockfile as bf
from records.blockfile import Kind
from records.errors import BadQuery, RecordCorrupt
from records.jsonable import finite
from records.mcap_messages import SCHEMAS, Layout, message_layouts
from records.reader import RowsItem, Segment, iter_record
from records.store import Store, open_store

Format = Literal["parquet", "csv", "mcap"]
FORMATS: tuple[Format, ...] = get_args(Format)
TABLES = ("ticks", "events", "trials")
MEDIA_TYPES: dict[Format, str] = {"parquet": "application/zip", "csv": "application/zip", "mcap": "application/x-mcap"}
DOWNLOAD_SUFFIXES: dict[Format, str] = {"parquet": ".parquet.zip", "csv": ".csv.zip", "mcap": ".mcap"}
ROW_GROUP_ROWS = 16_384  # ticks per Parquet row group (~13 MB of float32 at 200 columns)
CHUNK_BYTES = 1 << 20  # the size :func:`stream` yields (at least, but for the last chunk)
TICK_KEYS = ("trial_id", "segment", "mode", "tick", "t")
EVENTS_SCHEMA = pa.schema(
    [("trial_id", pa.string()), ("tick", pa.int64()), ("t", pa.float64()), ("kind", pa.string()), ("data", pa.string())]
)
CONVENTIONS = (
    "SI units; poses <prefix>_p_x.._p_z (m), <prefix>_q_w.._q_z (unit quaternion, scalar first); records/columns.py"
)


# ---------------------------------------------------------------------- arguments


def check_format(fmt: str) -> Format:
    """``fmt`` if it is one of :data:`FORMATS`, else :class:`BadQuery` listing them."""
    if fmt not in FORMATS:
        raise BadQuery([{"field": "format", "message": f"unknown format {fmt!r}; formats: {', '.join(FORMATS)}"}])
    return cast(Format, fmt)


def check_rate(rate_hz: float | None, fmt: Format) -> float | None:
    """A positive, finite MCAP rate (Hz), or None (every tick); the tables (Parquet, CSV) keep every tick."""
    if rate_hz is None:
        return None
    if fmt != "mcap":
        raise BadQuery([{"field": "rate_hz", "message": f"only for mcap; a {fmt} export has every tick"}])
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (0 < rate_hz < math.inf):
        raise BadQuery([{"field": "rate_hz", "message": f"must be a positive number of Hz, got {rate_hz!r}"}])
    return float(rate_hz)


def output_paths(fmt: Format, out_path: Path) -> list[Path]:
    """The files a file export of ``fmt`` to ``out_path`` writes (module docstring, Layouts)."""
    out = Path(out_path)
    if fmt == "mcap" or out.suffix == ".zip":
        return [out]
    base = out.with_suffix("") if out.suffix == f".{fmt}" else out
    return [base.with_name(f"{base.name}.{table}.{fmt}") for table in TABLES]


@dataclass(frozen=True)
class Source:
    """One trial to export: its store fields (:meth:`Store.get_trial`) and its record file."""

    trial: dict[str, Any]
    path: Path

    @property
    def id(self) -> str:
        return str(self.trial["id"])


def sources(store: Store, trial_ids: Iterable[str]) -> list[Source]:
    """The trials to export, in order; :class:`UnknownTrial` for an unknown id, RecordCorrupt for a lost file."""
    out = []
    for tid in trial_ids:
        trial = store.get_trial(tid)
        path = Path(trial["record_path"])
        if not path.is_file():
            raise RecordCorrupt(f"trial {tid}: its record {path} is missing")
        out.append(Source(trial, path))
    return out


def _store(store: Store | Path) -> Store:
    return store if isinstance(store, Store) else open_store(Path(store))


# ---------------------------------------------------------------------- the public entry points


def export_trial(
    store: Store | Path, trial_id: str, fmt: str, out_path: Path, *, rate_hz: float | None = None
) -> list[Path]:
    """Export one trial of ``store`` (a Store or a data directory); returns the files written.

    MCAP topics are not prefixed (one trial).
    """
    return export_trials(_store(store), [trial_id], fmt, out_path, rate_hz=rate_hz, trial_topics=False)


def export_dataset(
    store: Store | Path, name: str, version: int | None, fmt: str, out_path: Path, *, rate_hz: float | None = None
) -> list[Path]:
    """Export every trial of a dataset version (None: the latest); MCAP topics per ``/trial/<id>``."""
    s = _store(store)
    ids = s.dataset(name, version)["trials"]
    return export_trials(s, ids, fmt, out_path, rate_hz=rate_hz, trial_topics=True)


def export_trials(
    store: Store,
    trial_ids: Sequence[str],
    fmt: str,
    out_path: Path,
    *,
    rate_hz: float | None = None,
    trial_topics: bool | None = None,
    row_group_rows: int = ROW_GROUP_ROWS,
) -> list[Path]:
    """Export ``trial_ids`` to the files :func:`output_paths` names, atomically; returns them.

    ``trial_topics``: prefix MCAP topics with ``/trial/<id>`` (None: if more than one trial).
    """
    f = check_format(fmt)
    rate = check_rate(rate_hz, f)
    srcs = sources(store, trial_ids)
    paths = output_paths(f, Path(out_path))
    prefixed = len(srcs) != 1 if trial_topics is None else trial_topics
    with _atomic(paths) as files:
        if f == "mcap":
            for _ in write_mcap(srcs, files[0], rate_hz=rate, trial_topics=prefixed):
                pass
        elif len(files) == 1:  # a zip
            for chunk in _zip_stream(srcs, f, CHUNK_BYTES, row_group_rows):
                files[0].write(chunk)
        else:
            for _ in write_tables(srcs, f, dict(zip(TABLES, files, strict=True)), row_group_rows=row_group_rows):
                pass
    return paths


def stream(
    store: Store,
    trial_ids: Sequence[str],
    fmt: str,
    *,
    rate_hz: float | None = None,
    trial_topics: bool | None = None,
    chunk_bytes: int = CHUNK_BYTES,
) -> Generator[bytes, None, None]:
    """The bytes of one download of ``trial_ids`` (a zip for Parquet and CSV, an MCAP file), in chunks.

    Arguments and trials are checked before this returns (a bad format, rate or trial raises
    here, not from the iterator), so a REST handler can answer an error before streaming.
    Media type and file suffix: :data:`MEDIA_TYPES`, :data:`DOWNLOAD_SUFFIXES`. Closing the
    generator early (the client went away) deletes its temporary files.
    """
    f = check_format(fmt)
    rate = check_rate(rate_hz, f)
    srcs = sources(store, trial_ids)
    if f == "mcap":
        prefixed = len(srcs) != 1 if trial_topics is None else trial_topics
        return _mcap_stream(srcs, rate, prefixed, chunk_bytes)
    return _zip_stream(srcs, f, chunk_bytes, ROW_GROUP_ROWS)


def export_selection(
    store: Store,
    fmt: str,
    out_path: Path,
    *,
    trial_id: str | None = None,
    dataset: str | None = None,
    version: int | None = None,
    rate_hz: float | None = None,
) -> list[Path]:
    """The command line's export: exactly one of ``trial_id`` and ``dataset`` (``version`` only with a dataset)."""
    bad = []
    if (trial_id is None) == (dataset is None):
        bad.append({"field": "trial_id", "message": "give either a trial id or a dataset name, not both or neither"})
    if version is not None and dataset is None:
        bad.append({"field": "version", "message": "only with a dataset"})
    if bad:
        raise BadQuery(bad)
    if dataset is not None:
        return export_dataset(store, dataset, version, fmt, out_path, rate_hz=rate_hz)
    assert trial_id is not None
    return export_trial(store, trial_id, fmt, out_path, rate_hz=rate_hz)


# ---------------------------------------------------------------------- files and streams


@contextmanager
def _atomic(paths: Sequence[Path]) -> Iterator[list[IO[bytes]]]:
    """Open temporary files beside ``paths``; on success fsync and rename them, on any exception delete them."""
    temps: list[Path] = []
    files: list[IO[bytes]] = []
    try:
        for p in paths:
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
            temps.append(Path(name))
            os.fchmod(fd, 0o644)
            files.append(os.fdopen(fd, "wb"))
        yield files
        for f in files:
            f.flush()
            os.fsync(f.fileno())
            f.close()
        for temp, p in zip(temps, paths, strict=True):
            os.replace(temp, p)
        for d in {p.parent for p in paths}:
            fd = os.open(d, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
    except BaseException:
        for f in files:
            f.close()
        for temp in temps:
            temp.unlink(missing_ok=True)
        raise


class _Sink:
    """A write-only, non-seekable byte stream whose bytes are taken out by the streaming generator."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0

    def write(self, data: bytes) -> int:
        self._buf += data
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def seekable(self) -> bool:
        return False

    @property
    def closed(self) -> bool:
        return False

    def writable(self) -> bool:
        return True

    @property
    def pending(self) -> int:
        """Bytes written and not yet taken (no ``__len__``: an empty sink must stay truthy for zipfile)."""
        return len(self._buf)

    def take(self) -> bytes:
        out = bytes(self._buf)
        self._buf.clear()
        return out


class _McapSink(_Sink):
    """The MCAP download's sink: the writer never seeks, yet asks where it is by seeking."""

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if (whence == os.SEEK_CUR and offset == 0) or (whence == os.SEEK_SET and offset == self._pos):
            return self._pos
        raise OSError("a download stream cannot seek")


class _Counted:
    """A zip member opened for writing, with the ``tell`` that pyarrow needs."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self._pos = 0

    def write(self, data: bytes) -> int:
        self._f.write(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    @property
    def closed(self) -> bool:
        return False


def _mcap_stream(
    srcs: list[Source], rate_hz: float | None, prefixed: bool, chunk_bytes: int
) -> Generator[bytes, None, None]:
    sink = _McapSink()
    for _ in write_mcap(srcs, cast(IO[bytes], sink), rate_hz=rate_hz, trial_topics=prefixed):
        if sink.pending >= chunk_bytes:
            yield sink.take()
    yield sink.take()


def _zip_stream(srcs: list[Source], fmt: Format, chunk_bytes: int, row_group_rows: int) -> Generator[bytes, None, None]:
    """A zip of the three tables (uncompressed members): the ticks as produced, then the spooled events and trials."""
    sink = _Sink()
    with tempfile.TemporaryDirectory(prefix="teleop-export-") as tmp:
        with (
            zipfile.ZipFile(cast(IO[bytes], sink), "w", zipfile.ZIP_STORED) as zf,
            open(Path(tmp) / "events", "w+b") as events,
            open(Path(tmp) / "trials", "w+b") as trials,
        ):
            with zf.open(f"ticks.{fmt}", "w", force_zip64=True) as member:
                outs = {"ticks": cast(IO[bytes], _Counted(member)), "events": events, "trials": trials}
                for _ in write_tables(srcs, fmt, outs, row_group_rows=row_group_rows):
                    if sink.pending >= chunk_bytes:
                        yield sink.take()
            for name, f in (("events", events), ("trials", trials)):
                f.seek(0)
                with zf.open(f"{name}.{fmt}", "w", force_zip64=True) as member:
                    while data := f.read(chunk_bytes):
                        member.write(data)
                        if sink.pending >= chunk_bytes:
                            yield sink.take()
        yield sink.take()


# ---------------------------------------------------------------------- the tables (Parquet, CSV)


def tick_columns(srcs: Sequence[Source]) -> list[str]:
    """The union of the record columns of every segment of ``srcs``, in order of first appearance."""
    seen: dict[str, None] = {}
    for src in srcs:
        with open(src.path, "rb") as f:
            for block in bf.iter_blocks(f):
                if block.kind == Kind.SEGMENT:
                    for c in bf.decode_json(block.raw)["columns"]:
                        seen.setdefault(str(c), None)
    clash = sorted(set(seen) & set(TICK_KEYS))
    if clash:
        raise RecordCorrupt(f"record columns {clash} clash with the ticks table's own columns {list(TICK_KEYS)}")
    return list(seen)


def tick_schema(columns: Sequence[str]) -> pa.Schema:
    keys = [("trial_id", pa.string()), ("segment", pa.int32()), ("mode", pa.string())]
    keys += [("tick", pa.int64()), ("t", pa.float64())]
    return pa.schema(keys + [(c, pa.float32()) for c in columns], metadata={"conventions": CONVENTIONS})


class _TableWriter:
    """Batches written to Parquet (a row group per ``row_group_rows`` rows) or CSV (as they come)."""

    def __init__(self, fmt: Format, out: IO[bytes], schema: pa.Schema, row_group_rows: int) -> None:
        self.schema = schema
        self.rows = row_group_rows
        self._batches: list[pa.RecordBatch] = []
        self._n = 0
        self._pq: pq.ParquetWriter | None = None
        self._csv: pacsv.CSVWriter | None = None
        if fmt == "parquet":  # floats byte-split (as the records shuffle them): half the size, faster
            floats = [f.name for f in schema if pa.types.is_floating(f.type)]
            texts = [f.name for f in schema if pa.types.is_string(f.type)]
            self._pq = pq.ParquetWriter(
                out, schema, compression="zstd", use_dictionary=texts, use_byte_stream_split=floats
            )
        else:
            self._csv = pacsv.CSVWriter(out, schema, write_options=pacsv.WriteOptions(quoting_style="needed"))

    def write(self, batch: pa.RecordBatch) -> None:
        if self._csv is not None:
            self._csv.write_batch(batch)
            return
        self._batches.append(batch)
        self._n += batch.num_rows
        if self._n >= self.rows:
            self._flush()

    def _flush(self) -> None:
        if self._pq is not None and self._n:
            self._pq.write_table(pa.Table.from_batches(self._batches, self.schema), row_group_size=self.rows)
        self._batches, self._n = [], 0

    def close(self) -> None:
        self._flush()
        if self._pq is not None:
            self._pq.close()
        if self._csv is not None:
            self._csv.close()

    def abort(self) -> None:
        """Close after a failure (the output is discarded): without it pyarrow closes at collection."""
        for w in (self._pq, self._csv):
            if w is not None:
                with contextlib.suppress(Exception):
                    w.close()


def _column_map(union: dict[str, int], seg: Segment) -> list[int]:
    """For each union column, its index in ``seg``'s columns or -1."""
    own = {c: i for i, c in enumerate(seg.columns)}
    return [own.get(c, -1) for c in union]


class _TickBatches:
    """Rows blocks of one trial's segment gathered up to ``rows`` ticks, then written as one Arrow batch.

    A realtime record has a block per 50 ms (50 rows): converting each to Arrow on its own costs
    more than the conversion of its values.
    """

    def __init__(self, out: _TableWriter, rows: int) -> None:
        self.out = out
        self.rows = rows
        self._parts: list[RowsItem] = []
        self._n = 0
        self._key: tuple[str, int] = ("", -1)
        self._cmap: list[int] = []

    def add(self, trial_id: str, rows: RowsItem, cmap: list[int]) -> None:
        key = (trial_id, rows.segment.index)
        if key != self._key:
            self.flush()
            self._key, self._cmap = key, cmap
        self._parts.append(rows)
        self._n += len(rows.ticks)
        if self._n >= self.rows:
            self.flush()

    def flush(self) -> None:
        if not self._parts:
            return
        parts, n = self._parts, self._n
        self._parts, self._n = [], 0
        seg = parts[0].segment
        cols = np.concatenate([p.values for p in parts]).T.copy()  # (ncols, n), each column contiguous
        arrays: list[pa.Array] = [
            pa.repeat(pa.scalar(self._key[0], pa.string()), n),
            pa.repeat(pa.scalar(seg.index, pa.int32()), n),
            pa.repeat(pa.scalar(seg.mode, pa.string()), n),
            pa.array(np.concatenate([p.ticks for p in parts]), pa.int64()),
            pa.array(np.concatenate([p.t for p in parts]), pa.float64()),
        ]
        arrays += [pa.nulls(n, pa.float32()) if j < 0 else pa.array(cols[j], pa.float32()) for j in self._cmap]
        self.out.write(pa.RecordBatch.from_arrays(arrays, schema=self.out.schema))


def write_tables(
    srcs: Sequence[Source], fmt: Format, outs: dict[str, IO[bytes]], *, row_group_rows: int = ROW_GROUP_ROWS
) -> Iterator[None]:
    """Write the ticks, events and trials tables of ``srcs`` to ``outs`` (keyed by :data:`TABLES`).

    A generator: it yields after each record block, so that a stream can hand on what was written.
    The trials table is written first, the events as they come, the ticks a row group at a time.
    """
    union = {c: i for i, c in enumerate(tick_columns(srcs))}
    schema = tick_schema(list(union))
    trials = trials_table(srcs, fmt)
    tw = _TableWriter(fmt, outs["trials"], trials.schema, row_group_rows)
    for batch in trials.to_batches():
        tw.write(batch)
    tw.close()
    ticks = _TableWriter(fmt, outs["ticks"], schema, row_group_rows)
    events = _TableWriter(fmt, outs["events"], EVENTS_SCHEMA, row_group_rows)
    try:
        yield from _write_ticks_and_events(srcs, union, _TickBatches(ticks, row_group_rows), events)
    except BaseException:
        ticks.abort()
        events.abort()
        raise
    ticks.close()
    events.close()


def _write_ticks_and_events(
    srcs: Sequence[Source], union: dict[str, int], ticks: _TickBatches, events: _TableWriter
) -> Iterator[None]:
    for src in srcs:
        cmaps: dict[int, list[int]] = {}
        dt_s, ref = 0.001, (0, 0.0)  # the last rows block's first tick and its time
        for item in iter_record(src.path):
            if item.kind == Kind.META:
                dt_s = float(item.data.get("dt", dt_s))
            elif item.kind == Kind.SEGMENT:
                cmaps[item.data.index] = _column_map(union, item.data)
            elif item.kind == Kind.ROWS:
                rows: RowsItem = item.data
                ticks.add(src.id, rows, cmaps[rows.segment.index])
                ref = (int(rows.ticks[0]), float(rows.t[0])) if len(rows.ticks) else ref
            elif item.kind == Kind.EVENTS and item.data:
                evs = item.data
                cols = {
                    "trial_id": [src.id] * len(evs),
                    "tick": [int(e[0]) for e in evs],
                    "t": [ref[1] + (int(e[0]) - ref[0]) * dt_s for e in evs],
                    "kind": [str(e[1]) for e in evs],
                    "data": [_json(e[2]) for e in evs],
                }
                events.write(pa.RecordBatch.from_pydict(cols, schema=EVENTS_SCHEMA))
            yield None
    ticks.flush()


_TRIAL_TEXT = ("id", "session", "operator", "operator_id", "scene")
_TRIAL_FIELDS: list[tuple[str, pa.DataType]] = [
    *((k, pa.string()) for k in _TRIAL_TEXT),
    ("seed", pa.int64()),
    ("layout", pa.string()),
    ("mode", pa.string()),
    ("clock", pa.string()),
    ("tuning", pa.string()),
    ("assistance", pa.string()),
    ("grasp_set_id", pa.string()),
    ("task", pa.string()),
    ("exercise", pa.string()),
    ("started", pa.timestamp("us", tz="UTC")),
    ("ended", pa.timestamp("us", tz="UTC")),
    ("status", pa.string()),
    ("end_reason", pa.string()),
    ("record_bytes", pa.int64()),
    ("tags", pa.list_(pa.string())),
    ("summary", pa.string()),
]
_JSON_FIELDS = ("layout", "tuning", "assistance", "summary")


def summary_metrics(summaries: Sequence[dict[str, Any] | None]) -> dict[str, tuple[pa.DataType, list[Any]]]:
    """The flat numeric metrics of the summaries: name → (type, one value or None per summary)."""
    reserved = {k for k, _ in _TRIAL_FIELDS}
    keys: dict[str, None] = {}
    for s in summaries:
        for k, v in (s or {}).items():
            if k not in reserved and isinstance(v, (int, float)):
                keys.setdefault(k, None)
    out: dict[str, tuple[pa.DataType, list[Any]]] = {}
    for k in keys:
        vals = [(s or {}).get(k) for s in summaries]
        if any(v is not None and not isinstance(v, (int, float)) for v in vals):
            continue  # a number in one summary, text or a list in another: not a metric
        present = [v for v in vals if v is not None]
        if all(isinstance(v, bool) for v in present):
            out[k] = (pa.bool_(), vals)
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in present):
            out[k] = (pa.int64(), vals)
        else:
            out[k] = (pa.float64(), [None if v is None else float(v) for v in vals])
    return out


def trials_table(srcs: Sequence[Source], fmt: Format) -> pa.Table:
    """The trials table of ``srcs`` (module docstring); for CSV, times as ISO text and tags as JSON text."""
    trials = [s.trial for s in srcs]
    data: dict[str, list[Any]] = {}
    fields: list[tuple[str, pa.DataType]] = []
    for k, typ in _TRIAL_FIELDS:
        vals = [t.get(k) for t in trials]
        if k in _JSON_FIELDS:
            vals = [None if v is None else _json(v) for v in vals]
        elif k in ("started", "ended") and fmt == "parquet":  # as µs: datetimes would import pandas
            vals = [None if v is None else round(dt.datetime.fromisoformat(v).timestamp() * 1e6) for v in vals]
        elif k in ("started", "ended"):
            typ = pa.string()
        elif k == "tags" and fmt == "csv":
            vals, typ = [json.dumps(v) for v in vals], pa.string()
        data[k] = vals
        fields.append((k, typ))
    for k, (typ, vals) in summary_metrics([t.get("summary") for t in trials]).items():
        data[k] = vals
        fields.append((k, typ))
    return pa.Table.from_pydict(data, schema=pa.schema(fields))


def _json(obj: Any) -> str:
    """JSON text; a non-finite float (not JSON) becomes null."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(finite(obj), separators=(",", ":"))


# ---------------------------------------------------------------------- MCAP


class _McapFile:
    """foxglove-sdk's MCAP writer (Rust: a few µs a message, where the ``mcap`` package's Python
    writer took about 19) with its schemas and channels, registered when first needed.

    One :class:`foxglove.Context` per file: its channels reach this file's writer only. The
    channels are made with the context's own ``_create_channel``: ``foxglove.Channel`` keeps every
    channel in a module-level registry for the life of the process, one per channel of every
    export. The writer never seeks (``disable_seeking``): the file export and the download
    stream write the same bytes. Message ``sequence`` numbers are the writer's, per channel; the
    tick is in each message.
    """

    def __init__(self, out: IO[bytes]) -> None:
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(profile="", disable_seeking=True, compression_threads=0)
        self.w = foxglove.open_mcap(cast(Any, out), context=self._ctx, writer_options=opts)
        self._schemas: dict[str, foxglove.Schema] = {}
        self._channels: dict[str, Any] = {}  # topic -> the channel's log(bytes, log_time, sink_id)

    def channel(self, topic: str, schema: str) -> Any:
        log = self._channels.get(topic)
        if log is None:
            sch = self._schemas.get(schema)
            if sch is None:
                data = json.dumps(SCHEMAS[schema]).encode()
                sch = self._schemas[schema] = foxglove.Schema(name=schema, encoding="jsonschema", data=data)
            ch = self._ctx._create_channel(topic, message_encoding="json", schema=sch)
            log = self._channels[topic] = ch.log
        return log

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.w.write_metadata(name, data)

    def finish(self) -> None:
        self.w.close()


def _trial_metadata(src: Source, prefix: str) -> dict[str, str]:
    out = {k: v if isinstance(v, str) else _json(v) for k, v in src.trial.items() if k != "record_path"}
    out["topic_prefix"] = prefix
    return out


def write_mcap(
    srcs: Sequence[Source], out: IO[bytes], *, rate_hz: float | None = None, trial_topics: bool = False
) -> Iterator[None]:
    """Write ``srcs`` as one MCAP file to ``out`` (module docstring); yields after each record block."""
    mf = _McapFile(out)
    for src in srcs:
        prefix = f"/trial/{src.id}" if trial_topics else ""
        mf.metadata("trial", _trial_metadata(src, prefix))
        layouts: dict[int, list[tuple[Any, Layout]]] = {}
        started_ns, dt_s, step = 0, 0.001, 1
        ref = (0, 0.0)
        for item in iter_record(src.path):
            if item.kind == Kind.META:
                started_ns = round(float(item.data.get("started", 0.0)) * 1e9)
                dt_s = float(item.data.get("dt", dt_s))
                step = 1 if rate_hz is None else max(1, round(1.0 / (rate_hz * dt_s)))
            elif item.kind == Kind.SEGMENT:
                seg: Segment = item.data
                layouts[seg.index] = [
                    (mf.channel(lay.topic, lay.schema), lay) for lay in message_layouts(seg.columns, prefix)
                ]
            elif item.kind == Kind.ROWS:
                rows: RowsItem = item.data
                if len(rows.ticks):
                    ref = (int(rows.ticks[0]), float(rows.t[0]))
                keep = rows.ticks % step == 0
                if keep.any():
                    _write_rows(layouts[rows.segment.index], rows, keep, started_ns)
            elif item.kind == Kind.EVENTS and item.data:
                log_event = mf.channel(f"{prefix}/events", "teleop.Event")
                for tick, kind, data in item.data:
                    log = started_ns + round((ref[1] + (int(tick) - ref[0]) * dt_s) * 1e9)
                    msg = {
                        "timestamp": {"sec": log // 1_000_000_000, "nsec": log % 1_000_000_000},
                        "tick": int(tick),
                        "kind": str(kind),
                        "data": data,
                    }
                    log_event(_json(msg).encode(), log, None)
            yield None
    mf.finish()


def _write_rows(layouts: list[tuple[Any, Layout]], rows: RowsItem, keep: NDArray[np.bool_], started_ns: int) -> None:
    log = started_ns + np.round(rows.t[keep] * 1e9).astype(np.int64)
    sec, nsec = (log // 1_000_000_000).tolist(), (log % 1_000_000_000).tolist()
    logs, ticks = log.tolist(), rows.ticks[keep].tolist()
    values = rows.values[keep]
    for channel_log, lay in layouts:
        for lt, data in zip(logs, lay.messages(values, sec, nsec, ticks), strict=True):
            channel_log(data, lt, None)
