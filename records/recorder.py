"""The cell-side writer of one trial's record (``records.blockfile``): the tick appends, a thread writes.

The tick's side is appends to one stream (a ``collections.deque``: no lock, no copy):
:meth:`Recorder.rows` (a block of rows the cell built, a few ticks at a time), :meth:`Recorder.row`
(one row of floats), :meth:`Recorder.event`, :meth:`Recorder.blob`. A writer thread wakes every
``flush_s`` (50 ms), drains the stream and appends the rows as ROWS blocks, then the flush's
events as one EVENTS block and its slow-work results as one BLOBS block (a blob's ``seq`` is the
number of events recorded before it: the two streams merge back in order), then ``fsync``\\ s: a
record is whole up to its last block at most ``flush_s`` plus one write behind the tick. The
tick never waits on the disk; zstd and the file writes release the GIL. A result that arrived
pickled (from the cell's worker process) is written as those bytes, not pickled again.

A mode switch mid-trial starts a segment (:meth:`Recorder.segment`) with its own columns.

Failures (disk full, an unwritable directory) never reach the tick: the writer stops writing,
:attr:`Recorder.failed` says why, and the rows that follow are dropped. The trial then ends
``incomplete`` (``records.store``).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from records import blockfile as bf
from records import fastpickle
from records.blockfile import Kind

logger = logging.getLogger(__name__)
FLUSH_S = 0.05  # blocks are written at least this often
BUFFER_ROWS = 1024  # rows per ROWS block at most


# the kinds of the items the tick appends to the stream (its first element)
_ROW, _ROWS, _EVENT, _BLOB, _SEGMENT, _END = range(6)


class Recorder:
    """Writes one trial's record file; see the module docstring.

    ``meta`` is the trial's metadata (JSON-able, the META block). ``write`` replaces the file's
    write for tests (an injected disk-full error). ``thread_setup`` is called first on the writer
    thread (the cell sets its scheduling class there: ``server.recording`` says why).

    The tick's side is one append to a stream (``collections.deque``: appends and pops are atomic,
    no lock): a block of rows (:meth:`rows`, the cell's way: it builds a few ticks' rows at once),
    a row (:meth:`row`), an event, a blob.
    """

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        *,
        dt: float,
        flush_s: float = FLUSH_S,
        write: Callable[[bytes], Any] | None = None,
        thread_setup: Callable[[], Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self._thread_setup = thread_setup
        self.dt = float(dt)
        self.flush_s = float(flush_s)
        self.failed: str | None = None
        self.bytes_written = 0
        self.rows_written = 0
        self._stream: deque[tuple[Any, ...]] = deque()
        self._append = self._stream.append
        self._wake = threading.Event()
        self._n_segments = 0  # declared by the tick
        self._seg: int | None = None  # the index of the segment the writer is in
        self._n_events = 0  # events encoded so far (a blob's seq)
        self._fd: int | None = None
        self._write = write
        self._meta = meta
        self._opened = threading.Event()
        # the file is created, and its META block written and synced, by the writer thread: the
        # tick never waits on the disk, not even at the trial's start
        self._thread = threading.Thread(target=self._run, name=f"record-{self.path.stem}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the tick's side
    def segment(self, columns: Sequence[str], mode: str, tick: int) -> None:
        """Start a segment: the rows from ``tick`` on have ``columns``."""
        index = self._n_segments
        self._n_segments += 1
        head = {"index": index, "mode": mode, "columns": list(columns), "tick0": tick}
        self._append((_SEGMENT, index, head))

    def rows(self, tick0: int, t0: float, values: NDArray[np.float32]) -> None:
        """Append the rows (n, columns) of ticks ``tick0 … tick0 + n − 1`` (``t0``: the first's time)."""
        self._append((_ROWS, tick0, t0, values))

    def row(self, tick: int, t: float, values: NDArray[np.float64] | Sequence[float]) -> None:
        """Append the row of ``tick`` at simulated time ``t``."""
        self._append((_ROW, tick, t, values))

    def event(self, tick: int, kind: str, data: Any) -> None:
        """Record an event (JSON-able ``data``) at ``tick``."""
        self._append((_EVENT, tick, kind, data))

    def blob(self, tick: int, kind: str, info: dict[str, Any], obj: Any, pickled: bytes | None = None) -> None:
        """Record a slow-work result the tick applied: ``pickled``, its pickle if it came as one,
        else ``obj`` is pickled by the writer thread (``records.fastpickle``)."""
        self._append((_BLOB, tick, kind, info, obj, pickled))

    def close(self, summary: dict[str, Any] | None, *, wait: bool = True, timeout_s: float = 10.0) -> None:
        """Write what is buffered and the END block (``summary``; None: no END block), then close.

        ``wait=False`` returns at once (the realtime tick): the writer finishes within ``flush_s``.
        """
        self._append((_END, summary))
        self._wake.set()
        if wait:
            self.wait_closed(timeout_s)

    def wait_closed(self, timeout_s: float = 10.0) -> bool:
        """Wait for the writer to finish after :meth:`close`; False (and failed) if it did not in time."""
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self._fail(OSError("the record writer did not finish in time"))
            return False
        return True

    # ------------------------------------------------------------------ the writer thread
    def _open(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            self._out(bf.MAGIC + bf.encode_json(Kind.META, self._meta))
            self._sync()
        except OSError as exc:
            self._fail(exc)
        finally:
            self._opened.set()

    def wait_opened(self, timeout_s: float = 10.0) -> bool:
        """Wait until the file exists with its META block (or creating it failed: :attr:`failed`)."""
        return self._opened.wait(timeout_s)

    def _drain(self) -> list[tuple[Any, ...]]:
        stream, pop = self._stream, self._stream.popleft
        return [pop() for _ in range(len(stream))]

    def _run(self) -> None:
        if self._thread_setup is not None:
            self._thread_setup()
        self._open()
        done = False
        while not done:
            self._wake.wait(self.flush_s)
            self._wake.clear()
            items = self._drain()
            done = any(item[0] == _END for item in items)  # (nothing follows it: the cell stops)
            if not items or self.failed is not None:
                continue
            try:
                self._out(self._encode(items))
                self._sync()
            except OSError as exc:
                self._fail(exc)
            except Exception as exc:  # noqa: BLE001 - a bad event must not kill the recording silently
                logger.exception("record %s: encoding failed", self.path)
                self._fail(exc)
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def _encode(self, items: list[tuple[Any, ...]]) -> bytes:
        """One flush: SEGMENT and ROWS blocks in order, then one EVENTS and one BLOBS block, then END."""
        out: list[bytes] = []
        events: list[list[Any]] = []
        blobs: list[tuple[Any, ...]] = []
        end: tuple[Any, ...] | None = None
        run: list[NDArray[np.float32]] = []  # the current run of consecutive rows of one segment, as (k, ncols) parts
        seg = self._seg
        tick0, t0, next_tick = 0, 0.0, -1

        def put(tick0: int, t0: float, rows: NDArray[np.float32]) -> None:
            if seg is None:
                raise bf.RecordCorrupt("rows before the first segment")
            self.rows_written += len(rows)
            for at in range(0, len(rows), BUFFER_ROWS):
                out.append(bf.encode_rows(seg, tick0 + at, t0 + at * self.dt, rows[at : at + BUFFER_ROWS]))

        def flush_run() -> None:
            if run:
                put(tick0, t0, run[0] if len(run) == 1 else np.concatenate(run))
            run.clear()

        for item in items:
            what = item[0]
            if what == _ROW or what == _ROWS:  # consecutive ticks of a flush make one ROWS block
                tick = item[1]
                part = np.asarray(item[3], dtype=np.float32)
                if part.ndim == 1:
                    part = part[None, :]
                if tick != next_tick:
                    flush_run()
                    tick0, t0 = tick, item[2]
                run.append(part)
                next_tick = tick + len(part)
            elif what == _EVENT:
                events.append([item[1], item[2], item[3]])
            elif what == _BLOB:
                blobs.append((*item[1:], self._n_events + len(events)))
            elif what == _SEGMENT:
                flush_run()
                seg = self._seg = item[1]
                next_tick = -1
                out.append(bf.encode_json(Kind.SEGMENT, item[2]))
            elif what == _END:
                end = item
        flush_run()
        self._n_events += len(events)
        if events:
            out.append(bf.encode_json(Kind.EVENTS, events))
        if blobs:
            out.append(self._encode_blobs(blobs))
        if end is not None and end[1] is not None:
            out.append(bf.encode_json(Kind.END, end[1]))
        return b"".join(out)

    @staticmethod
    def _encode_blobs(blobs: list[tuple[Any, ...]]) -> bytes:
        todo = [obj for _, _, _, obj, pickled, _ in blobs if pickled is None]
        fresh = iter(fastpickle.dumps_many(todo))
        heads, datas = [], []
        for tick, kind, info, _obj, pickled, seq in blobs:
            heads.append({"tick": tick, "kind": kind, "info": info, "seq": seq})
            datas.append(pickled if pickled is not None else next(fresh))
        return bf.encode_blobs(heads, datas)

    def _out(self, data: bytes) -> None:
        if self._write is not None:
            self._write(data)
        elif self._fd is None:
            raise OSError("the record file is not open")
        else:
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        self.bytes_written += len(data)

    def _sync(self) -> None:
        if self._fd is not None and self._write is None:
            os.fsync(self._fd)

    def _fail(self, exc: BaseException) -> None:
        if self.failed is None:
            self.failed = f"{type(exc).__name__}: {exc}"
            logger.error("record %s: recording failed: %s", self.path, self.failed)


def wait_written(rec: Recorder, rows: int, timeout_s: float = 5.0) -> bool:
    """Wait until ``rows`` rows are on disk (tests and tools)."""
    deadline = time.monotonic() + timeout_s
    while rec.rows_written < rows and time.monotonic() < deadline:
        rec._wake.set()
        time.sleep(0.005)
    return rec.rows_written >= rows
