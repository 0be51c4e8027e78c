"""The cell-side writer of one trial's record (``records.blockfile``): the tick appends, a thread writes.

The tick calls :meth:`Recorder.row` (one float row into a preallocated float32 buffer, under a
lock nobody else holds for more than a buffer swap), :meth:`Recorder.event` and
:meth:`Recorder.blob`. A writer thread wakes every ``flush_s`` (50 ms), swaps the buffer for a
fresh one, compresses the rows and events and appends them as blocks, then ``fsync``\\ s: a
record is whole up to its last block at most ``flush_s`` plus one write behind the tick. The
tick never waits on the disk; zstd and the file writes release the GIL.

A mode switch mid-trial starts a segment (:meth:`Recorder.segment`) with its own columns; the
rows buffered before it are handed over first.

Failures (disk full, an unwritable directory) never reach the tick: the writer stops writing,
:attr:`Recorder.failed` says why, and the rows that follow are dropped. The trial then ends
``incomplete`` (``records.store``).
"""

from __future__ import annotations

import logging
import os
import threading
import time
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
BUFFER_ROWS = 1024  # rows per buffer (a full buffer is handed over at once; encoded ones are reused)


class _Segment:
    __slots__ = ("cols", "index", "tick0")

    def __init__(self, index: int, cols: int, tick0: int) -> None:
        self.index, self.cols, self.tick0 = index, cols, tick0


class Recorder:
    """Writes one trial's record file; see the module docstring.

    ``meta`` is the trial's metadata (JSON-able, the META block). ``write`` replaces the file's
    write for tests (an injected disk-full error); ``thread_init`` runs first on the writer thread
    (the cell drops the real-time class there).
    """

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        *,
        dt: float,
        flush_s: float = FLUSH_S,
        thread_init: Callable[[], None] | None = None,
        write: Callable[[bytes], Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self.dt = float(dt)
        self.flush_s = float(flush_s)
        self.failed: str | None = None
        self.bytes_written = 0
        self.rows_written = 0
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._segments: list[_Segment] = []
        self._buf: NDArray[np.float32] = np.empty((0, 0), np.float32)
        self._cap = 0
        self._free: list[NDArray[np.float32]] = []  # encoded buffers, for the tick to reuse
        self._n = 0
        self._tick0 = 0
        self._t0 = 0.0
        self._next_tick = 0
        self._seg: _Segment | None = None
        self._pending: list[tuple[Any, ...]] = []  # rows, segment headers, events, blobs, in order
        self._events: list[list[Any]] = []
        self._fd: int | None = None
        self._write = write
        self._meta = meta
        self._opened = threading.Event()
        # the file is created, and its META block written and synced, by the writer thread: the
        # tick never waits on the disk, not even at the trial's start
        self._thread = threading.Thread(
            target=self._run, args=(thread_init,), name=f"record-{self.path.stem}", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------------ the tick's side
    def segment(self, columns: Sequence[str], mode: str, tick: int) -> None:
        """Start a segment: the rows from ``tick`` on have ``columns``."""
        with self._lock:
            self._hand_over()
            seg = _Segment(len(self._segments), len(columns), tick)
            self._segments.append(seg)
            self._seg = seg
            self._buf = np.empty((BUFFER_ROWS, len(columns)), np.float32)
            self._cap = BUFFER_ROWS
            self._n = 0
            self._pending.append(
                ("segment", {"index": seg.index, "mode": mode, "columns": list(columns), "tick0": tick})
            )

    def row(self, tick: int, t: float, values: NDArray[np.float64]) -> None:
        """Append the row of ``tick`` (consecutive ticks; a gap starts a new block)."""
        with self._lock:
            n = self._n
            if n == 0:
                self._tick0, self._t0 = tick, t
            elif tick != self._next_tick:
                self._hand_over()
                n = 0
                self._tick0, self._t0 = tick, t
            self._buf[n] = values
            self._n = n = n + 1
            self._next_tick = tick + 1
            if n == self._cap:
                self._hand_over()

    def event(self, tick: int, kind: str, data: Any) -> None:
        """Record an event (JSON-able ``data``) at ``tick``."""
        with self._lock:
            self._events.append([tick, kind, data])

    def blob(self, tick: int, kind: str, info: dict[str, Any], obj: Any) -> None:
        """Record a slow-work result the tick applied (pickled by the writer thread)."""
        with self._lock:
            self._flush_events()
            self._pending.append(("blob", tick, kind, info, obj))

    def close(self, summary: dict[str, Any] | None, *, wait: bool = True, timeout_s: float = 10.0) -> None:
        """Write what is buffered and the END block (``summary``; None: no END block), then close.

        ``wait=False`` returns at once (the realtime tick): the writer finishes within ``flush_s``.
        """
        with self._lock:
            self._hand_over()
            if summary is not None:
                self._pending.append(("end", summary))
            self._closing = True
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

    # ------------------------------------------------------------------ under the lock
    def _flush_events(self) -> None:
        if self._events:
            self._pending.append(("events", self._events))
            self._events = []

    def _hand_over(self) -> None:
        if self._n and self._seg is not None:
            buf = self._buf
            self._pending.append(("rows", self._seg.index, self._tick0, self._t0, buf[: self._n], buf))
            new = self._free.pop() if self._free else None  # (list.pop is atomic: the writer appends)
            self._buf = new if new is not None and new.shape == buf.shape else np.empty_like(buf)
            self._n = 0
        self._flush_events()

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

    def _run(self, thread_init: Callable[[], None] | None) -> None:
        if thread_init is not None:
            thread_init()
        self._open()
        while True:
            self._wake.wait(self.flush_s)
            self._wake.clear()
            with self._lock:
                self._hand_over()
                work, self._pending = self._pending, []
                closing = self._closing
            if work and self.failed is None:
                try:
                    self._out(b"".join(self._encode(item) for item in work))
                    self._sync()
                except OSError as exc:
                    self._fail(exc)
                except Exception as exc:  # noqa: BLE001 - a bad event must not kill the recording silently
                    logger.exception("record %s: encoding failed", self.path)
                    self._fail(exc)
            if closing:
                break
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def _encode(self, item: tuple[Any, ...]) -> bytes:
        what = item[0]
        if what == "rows":
            _, seg, tick0, t0, rows, buf = item
            self.rows_written += len(rows)
            data = bf.encode_rows(seg, tick0, t0, rows)
            self._free.append(buf)  # encoded: the tick may fill it again (no new pages every 50 ms)
            return data
        if what == "segment":
            return bf.encode_json(Kind.SEGMENT, item[1])
        if what == "events":
            return bf.encode_json(Kind.EVENTS, item[1])
        if what == "blob":
            _, tick, kind, info, obj = item
            return bf.encode_blob(tick, kind, info, fastpickle.dumps(obj))
        if what == "end":
            return bf.encode_json(Kind.END, item[1])
        raise bf.RecordCorrupt(f"unknown pending item {what!r}")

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
