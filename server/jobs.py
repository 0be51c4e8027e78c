"""Slow work as jobs: ``job(inputs) -> result`` off the tick, ``apply(result)`` on it.

A :class:`Job` names a module-level function and its picklable arguments. The cell's
:class:`JobRunner` runs it

- synchronously, in ``fast`` and ``lockstep``: the result is applied in the tick that asked for
  it, so a seed and a command sequence give the same states (seed-determinism across the
  process boundary);
- in the cell's worker process, in ``realtime``: the tick only sends the job; the result is
  applied at the first tick after it arrives. At most one job of a kind is in flight: a job due
  while its predecessor still runs is skipped (the next one carries fresher inputs). Whoever
  applies a result checks its own token (a plan id, a perception generation) and drops stale ones.

A job function gets its scene by name through :func:`scene` (loaded once per process; the cell
registers its own with :func:`register_scene`, so the synchronous path loads nothing twice). A
job that reports progress sets ``progress=True`` and is called with a ``progress(payload)``
keyword argument; payloads reach the job's ``on_progress`` callback on the tick, in order, before
its result.

The worker (:func:`worker_main`) runs each kind on its own thread, so a 4 s scan does not hold up
the 100 Hz corrector; it exits when its pipe closes (its cell ended or died).

What crosses the pipe again unchanged is not pickled again (each job is pickled in the cell, 100
times a second for the corrector, whose inputs were 19 KB and 190 µs of pickling): an argument
that *is* (by identity) the one at the same place of the previous job of its kind and is a frozen
dataclass (parameters, kinematics) goes as :class:`_Same`; an argument that *is* the last result of
its kind the cell received (a warm start), or one of that result's fields holding a tuple or a
frozen dataclass (the camera tracker's state), goes as :class:`_LastResult` with that result's
number (and the field's name). The cell treats a result as a value: it never changes one in place.
The worker keeps the last arguments and the last ``KEPT_RESULTS`` results of each kind and puts
them back. A result it no longer has fails the job (``JobFailed``), and the cell then sends the
next job of that kind whole.
"""

from __future__ import annotations

import logging
import os
import pickle
import queue
import socket
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import scenes

logger = logging.getLogger(__name__)

_SCENES: dict[str, scenes.Scene] = {}
_SCENES_LOCK = threading.Lock()


def register_scene(scene: scenes.Scene) -> None:
    """Make ``scene`` the one :func:`scene` returns for its name in this process."""
    with _SCENES_LOCK:
        _SCENES[scene.name] = scene


def scene(name: str) -> scenes.Scene:
    """The scene ``name`` of this process (loaded on first use)."""
    with _SCENES_LOCK:
        sc = _SCENES.get(name)
        if sc is None:
            sc = _SCENES[name] = scenes.load(name)
        return sc


@dataclass(frozen=True)
class JobFailed:
    """The result of a job that raised: its kind and the exception text."""

    kind: str
    message: str


@dataclass(frozen=True)
class Job:
    """One slow task: ``fn(*args)`` (``fn`` module-level, ``args`` picklable)."""

    kind: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    progress: bool = False


KEPT_RESULTS = 4  # results of each kind the worker keeps for _LastResult
_MEMO_MISS = "the worker no longer holds an input this job refers to"


@dataclass(frozen=True)
class _Same:
    """In a job sent to the worker: the argument at index ``i`` of the previous job of its kind."""

    i: int


@dataclass(frozen=True)
class _LastResult:
    """In a job sent to the worker: the worker's result number ``seq`` of this job's kind (or its
    field ``field``)."""

    seq: int
    field: str | None = None


def _value_fields(result: Any) -> dict[int, str]:
    """``id(value) -> name`` of the fields of a result (a NamedTuple or a dataclass) that hold a
    tuple or a frozen dataclass: what a later job may take from it by reference."""
    pairs: Iterable[tuple[str, Any]]
    if isinstance(result, tuple) and hasattr(result, "_fields"):
        pairs = zip(result._fields, result, strict=True)
    elif hasattr(type(result), "__dataclass_fields__"):
        pairs = [(f, getattr(result, f)) for f in type(result).__dataclass_fields__]
    else:
        return {}
    return {id(v): name for name, v in pairs if isinstance(v, tuple) or _unchanging(v)}


def _unchanging(a: Any) -> bool:
    """A frozen dataclass instance (parameters, kinematics): the same object is the same value."""
    params = getattr(type(a), "__dataclass_params__", None)
    return params is not None and bool(params.frozen)


@dataclass
class _Pending:
    on_result: Callable[[Any], None]
    on_progress: Callable[[Any], None] | None = None
    n: int = field(default=0)


class JobRunner:
    """Runs jobs for one cell: synchronously (``conn is None``) or through a worker process."""

    def __init__(self, conn: Connection | None = None) -> None:
        self._conn = conn
        #: with a worker (realtime): the tick only queues a job (:meth:`submit`) and takes results
        #: off a queue (:meth:`poll`); the cell's sender thread pickles and writes a job after the
        #: tick (:meth:`take_outgoing`, :meth:`send_outgoing`), and a receiver thread, started
        #: here, reads the worker's pipe and unpickles the results. On this 2-core VM a
        #: write that wakes the worker costs the writer 80-250 µs, pickling the camera job 30 µs
        #: warm and up to 200 µs in a tick that runs it cold once every 33, and a ``poll`` of the
        #: pipe 7-25 µs a tick: all were on the tick. A job's arguments are not changed after
        #: :meth:`submit` (they are pickled later).
        self._outgoing: list[tuple[Any, ...]] = []
        self._send_failed = False
        self._received: queue.SimpleQueue[tuple[str, bool, Any, int, Any] | None] = queue.SimpleQueue()
        self._sent: dict[str, tuple[Any, ...]] = {}  # the last args sent, by kind (module docstring)
        #: by kind: (its number, the last result received, :func:`_value_fields` of it)
        self._last_result: dict[str, tuple[int, Any, dict[int, str]]] = {}
        self._pending: dict[str, _Pending] = {}
        self.submitted = 0
        self.skipped = 0
        self.applied = 0
        self.worker_lost = False  # the worker process died: slow work stops, the tick goes on
        #: called with (kind, result, its pickle or None) just before each result is applied (the
        #: cell records it: a result that came from the worker is recorded as the bytes it came in)
        self.on_applied: Callable[[str, Any, bytes | None], None] | None = None
        if conn is not None:
            threading.Thread(target=self._receive, args=(conn,), name="jobs-in", daemon=True).start()

    @property
    def synchronous(self) -> bool:
        return self._conn is None

    def busy(self, kind: str) -> bool:
        return kind in self._pending

    def submit(
        self,
        job: Job,
        on_result: Callable[[Any], None],
        on_progress: Callable[[Any], None] | None = None,
    ) -> bool:
        """Run ``job``; False if one of its kind is still in flight (realtime: skipped)."""
        if self._conn is None:
            self.submitted += 1
            kwargs: dict[str, Any] = {"progress": on_progress or (lambda _p: None)} if job.progress else {}
            try:
                result: Any = job.fn(*job.args, **kwargs)
            except Exception as e:  # a failing job must not kill the tick: its applier sees JobFailed
                logger.exception("job %s failed", job.kind)
                result = JobFailed(job.kind, f"{type(e).__name__}: {e}")
            self.applied += 1
            if self.on_applied is not None:
                self.on_applied(job.kind, result, None)
            on_result(result)
            return True
        if job.kind in self._pending or self.worker_lost:
            self.skipped += 1
            return False
        # pickled and written by the sender thread, after the tick (send_outgoing)
        self._outgoing.append((job.kind, job.fn, self._compact(job.kind, job.args), job.progress))
        self._sent[job.kind] = job.args
        self._pending[job.kind] = _Pending(on_result, on_progress)
        self.submitted += 1
        return True

    def _compact(self, kind: str, args: tuple[Any, ...]) -> tuple[Any, ...]:
        """``args`` with what the worker already holds replaced by references (module docstring)."""
        prev = self._sent.get(kind, ())
        last = self._last_result.get(kind)
        out: list[Any] = []
        for i, a in enumerate(args):
            if last is not None and a is last[1]:
                out.append(_LastResult(last[0]))
            elif last is not None and id(a) in last[2] and getattr(last[1], last[2][id(a)]) is a:
                out.append(_LastResult(last[0], last[2][id(a)]))
            elif i < len(prev) and a is prev[i] and _unchanging(a):
                out.append(_Same(i))
            else:
                out.append(a)
        return tuple(out)

    def take_outgoing(self) -> list[tuple[Any, ...]]:
        """The jobs submitted since the last call, for :meth:`send_outgoing`."""
        out, self._outgoing = self._outgoing, []
        return out

    def send_outgoing(self, msgs: list[tuple[Any, ...]]) -> None:
        """Pickle and write jobs to the worker (the sender thread; a failure is handled on the next poll)."""
        conn = self._conn
        if conn is None:
            return
        for msg in msgs:
            try:  # plain pickle: a job holds no connection or descriptor (ForkingPickler's extras)
                conn.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))
            except (OSError, ValueError):
                self._send_failed = True
                return

    def _receive(self, conn: Connection) -> None:
        """The receiver thread: results off the worker's pipe, unpickled, onto the queue :meth:`poll` reads."""
        from server.procs import helper_thread_priority

        helper_thread_priority(True)  # a worker: a realtime cell
        while True:
            try:
                kind, is_progress, payload, seq = conn.recv()
            except (EOFError, OSError):
                self._received.put(None)  # the worker is gone
                return
            # a result is unpickled here, not on the tick (the corrector's, 9 KB, 100 times a
            # second; the camera's, 30): this thread's class keeps it from being preempted
            # while it holds the GIL (server.procs)
            result = None if is_progress else pickle.loads(payload)
            self._received.put((kind, is_progress, payload, seq, result))

    def close(self) -> None:
        """Close the worker's pipe, so that the worker ends. The socket is shut down first: the
        receiver thread blocked reading it holds it open, and the worker would not see the end."""
        conn = self._conn
        if conn is None:
            return
        try:
            with socket.socket(fileno=os.dup(conn.fileno())) as sock:
                sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass  # closed already
        conn.close()

    def _lose_worker(self) -> None:
        if not self.worker_lost:
            logger.error("the slow-work worker process is gone: slow work stops, the tick goes on")
        self.worker_lost = True
        pending, self._pending = self._pending, {}
        for kind, p in pending.items():
            p.on_result(JobFailed(kind, "the worker process died"))

    def poll(self) -> None:
        """Apply every result (and progress report) that has arrived; called once per tick."""
        conn = self._conn
        if conn is None or self.worker_lost:
            return
        if self._send_failed:
            self._lose_worker()
            return
        received = self._received
        while True:
            if received.empty():
                return
            item = received.get_nowait()
            if item is None:
                self._lose_worker()
                return
            kind, is_progress, payload, seq, result = item
            p = self._pending.get(kind)
            if p is None:
                continue
            if is_progress:
                if p.on_progress is not None:
                    p.on_progress(payload)
                continue
            del self._pending[kind]
            self.applied += 1
            self._last_result[kind] = (seq, result, _value_fields(result))
            if isinstance(result, JobFailed) and result.message == _MEMO_MISS:
                self._sent.pop(kind, None)  # the next job of this kind goes whole
                self._last_result.pop(kind, None)
            if self.on_applied is not None:
                self.on_applied(kind, result, payload)  # (its pickle from worker_main, recorded as it came)
            p.on_result(result)

    def in_flight(self) -> dict[str, Any]:
        """The jobs in flight, by kind, with their appliers (a cell's state at a trial's start:
        ``server.reexecute`` pickles it with the cell, so a result that arrives later applies again)."""
        return dict(self._pending)

    def restore_in_flight(self, pending: dict[str, Any]) -> None:
        self._pending.update(pending)

    def track(self, kind: str, on_result: Callable[[Any], None], on_progress: Callable[[Any], None] | None) -> bool:
        """Mark ``kind`` in flight with its appliers; False if one already is."""
        if kind in self._pending:
            return False
        self._pending[kind] = _Pending(on_result, on_progress)
        return True

    def settle(self, kind: str) -> Callable[[Any], None] | None:
        """End the job in flight of ``kind``: its result's applier, or None if none is in flight."""
        p = self._pending.pop(kind, None)
        return None if p is None else p.on_result

    def forget(self, kind: str) -> None:
        """Drop the in-flight job of ``kind``: its result will be ignored (a reset made it stale)."""
        self._pending.pop(kind, None)


class Later:
    """An event's payload built when it is sent (the realtime host's sender thread, off the tick):
    ``fn()``, a dict, updated with ``extra``."""

    __slots__ = ("fn", "extra")

    def __init__(self, fn: Callable[[], dict[str, Any] | None], extra: dict[str, Any]) -> None:
        self.fn, self.extra = fn, extra

    def __call__(self) -> dict[str, Any] | None:
        msg = self.fn()
        if msg is not None:
            msg.update(self.extra)
        return msg


def worker_main(conn: Connection) -> None:
    """The worker process: run each received job on its kind's thread, send back the result."""
    from server.procs import die_with_parent

    die_with_parent()
    send_lock = threading.Lock()
    pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="job")
    lanes: dict[str, threading.Lock] = {}
    last_args: dict[str, tuple[Any, ...]] = {}  # by kind: the previous job's arguments (_Same)
    kept: dict[str, dict[int, Any]] = {}  # by kind: the last KEPT_RESULTS results by number (_LastResult)
    numbers: dict[str, int] = {}

    def send(msg: tuple[str, bool, Any, int]) -> None:
        with send_lock:
            try:
                conn.send(msg)
            except (OSError, ValueError):  # the cell went away
                pass

    def resolve(kind: str, args: tuple[Any, ...]) -> tuple[Any, ...] | None:
        prev, results = last_args.get(kind, ()), kept.get(kind, {})
        out = []
        for a in args:
            if isinstance(a, _Same):
                if a.i >= len(prev):
                    return None
                a = prev[a.i]
            elif isinstance(a, _LastResult):
                if a.seq not in results:
                    return None
                a = results[a.seq] if a.field is None else getattr(results[a.seq], a.field)
            out.append(a)
        return tuple(out)

    def run(kind: str, fn: Callable[..., Any], args: tuple[Any, ...] | None, progress: bool) -> None:
        with lanes.setdefault(kind, threading.Lock()):
            kwargs: dict[str, Any] = {"progress": lambda p: send((kind, True, p, 0))} if progress else {}
            if args is None:
                result: Any = JobFailed(kind, _MEMO_MISS)
            else:
                try:
                    result = fn(*args, **kwargs)
                except Exception as e:  # reported to the cell as JobFailed
                    logger.exception("job %s failed", kind)
                    result = JobFailed(kind, f"{type(e).__name__}: {e}")
            seq = numbers[kind] = numbers.get(kind, 0) + 1
            results = kept.setdefault(kind, {})
            results[seq] = result
            results.pop(seq - KEPT_RESULTS, None)
            # pickled here, in the worker: the cell records these bytes as they are (no second
            # pickling on the cell's side of the GIL)
            send((kind, False, pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL), seq))

    try:
        while True:
            try:
                kind, fn, args, progress = conn.recv()
            except (EOFError, OSError):
                return
            resolved = resolve(kind, args)  # in order of arrival: jobs of a kind run one at a time
            if resolved is not None:
                last_args[kind] = resolved
            pool.submit(run, kind, fn, resolved, progress)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
