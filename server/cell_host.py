"""The cell in its own process: the tick thread, its clock, commands in, snapshots out.

:class:`CellProcess` (the session's side) starts a cell process (and, in ``realtime``, its
slow-work worker process, ``server.jobs``) from the fork server (``server.procs``):

- **commands in**: one socket (``multiprocessing.Pipe``); in ``realtime`` and ``fast`` a reader
  thread receives and unpickles them and the tick thread drains its queue at the start of every
  tick; in ``lockstep`` the tick thread blocks on the socket;
- **snapshots out**: the shared :class:`server.shm.SnapshotBuffer` (a seqlock double buffer, never
  torn, never blocking the tick), a packed frame (``server.snapshot_frame``) written every
  ``PUBLISH_EVERY_TICKS`` ticks (realtime) or ``PUBLISH_EVERY_S`` of wall time (fast) and after
  every ``step`` (lockstep);
- **events out**: the same socket back: a new perception state or plan message (too large for
  every snapshot), finished trials, ``step`` replies, and ``crashed`` with the traceback when a
  tick raises. The tick thread only puts events on a queue; a sender thread pickles and writes
  them after the tick (in lockstep the tick thread sends them itself, replies after the events
  they follow).

The tick thread is the only busy thread of the cell process and the only one in the real-time
class at ``procs.REALTIME_PRIORITY`` (``SCHED_RR`` where allowed). In ``realtime`` the threads
that take the GIL beside it (the event sender, the command reader, the job-result reader, a
record writer) run one priority below (``procs.helper_thread_priority``, which says why): the
sender pickles and writes events and jobs after the tick, the readers read and unpickle
commands and job results for the tick to take. The cell exits on its
command socket's EOF (the session or the whole console died) and with its parent (``PDEATHSIG``).

Parent → cell messages: ``("cmd", command)`` (queued for the next tick), ``("step", n, token)``
(lockstep), ``("now", command, token)`` (apply at once and publish, e.g. a scan in lockstep),
``("run", bool)`` (run or pause the clock), ``("stop", reason)``. Cell → parent:
``("ready", info)``, ``("stepped" | "synced", token)``, ``("perception" | "plan" | "trial", payload)``,
``("crashed", text)``, ``("stopped", None)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import inspect
import itertools
import logging
import os
import pickle
import queue
import sys
import threading
import time
import traceback
import weakref
from collections.abc import Callable, Iterator
from multiprocessing import reduction
from multiprocessing.connection import Connection
from typing import Any

from server import procs
from server.cell import Cell, CellSpec
from server.errors import CellGone
from server.jobs import JobRunner, Later, worker_main
from server.jobs import scene as job_scene
from server.loop import DT, MAX_LAG_TICKS
from server.shm import DEFAULT_SLOT_BYTES, SnapshotBuffer
from server.snapshot import Snapshot
from server.snapshot_frame import Unpacker

logger = logging.getLogger(__name__)
PUBLISH_EVERY_TICKS = 4  # realtime: 250 snapshots/s
GIL_SWITCH_S = 2e-4  # the cell process's GIL switch interval (sys.setswitchinterval)
PUBLISH_EVERY_S = 0.004  # fast: at most 250 snapshots/s of wall time
START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 10.0
_JOBS = "__jobs__"  # a sender-queue item: jobs for the worker (JobRunner.send_outgoing), not an event


# ====================================================================== the cell's process


class _Host:
    """Runs one :class:`Cell` on its clock inside the cell process."""

    def __init__(self, cell: Cell, conn: Connection, buf: SnapshotBuffer) -> None:
        self.cell = cell
        self.conn = conn
        self.buf = buf
        self.clock = cell.clock
        self.running = False
        self.stopping: str | None = None
        self._out: queue.SimpleQueue[tuple[str, Any] | None] = queue.SimpleQueue()  # events, or jobs
        self._send_lock = threading.Lock()
        self._sender = threading.Thread(target=self._send_loop, name="cell-events", daemon=True)
        # realtime and fast: the command socket is read by a helper thread (a ``poll`` of it cost
        # the tick 7-25 µs every tick); lockstep blocks on it on the tick thread
        self._in: queue.SimpleQueue[Any] | None = None if self.clock == "lockstep" else queue.SimpleQueue()
        self._resync = True

    # ---------------------------------------------------------------- events
    def _send_loop(self) -> None:
        procs.helper_thread_priority(self.clock == "realtime")
        while True:
            msg = self._out.get()
            if msg is None:
                return
            if msg[0] == _JOBS:
                self.cell.jobs.send_outgoing(msg[1])
                continue
            if isinstance(msg[1], Later):  # (a plan message: built here, off the tick)
                msg = (msg[0], msg[1]())
            try:
                data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
                with self._send_lock:
                    self.conn.send_bytes(data)
            except (OSError, ValueError):
                return  # the session went away: the tick thread notices on its next read

    def _receive_loop(self) -> None:
        procs.helper_thread_priority(self.clock == "realtime")
        inbox = self._in
        assert inbox is not None
        while True:
            try:
                # unpickled here, not on the tick (a hand pose, 50-60 a second, is a pydantic
                # message); this thread's class keeps it from being preempted holding the GIL
                inbox.put(self.conn.recv())
            except (EOFError, OSError):
                inbox.put(None)  # the session went away
                return

    def emit(self, kind: str, payload: Any) -> None:
        if self.clock == "lockstep":  # no deadline to keep: sent at once, in order (one thread hop less a step)
            try:
                with self._send_lock:
                    self.conn.send((kind, payload))
            except (OSError, ValueError):
                pass  # the session went away: the next read ends the cell
            return
        # pickled by the sender thread, after the tick (it runs one real-time priority below the
        # tick: nothing else preempts it while it holds the GIL, server.procs)
        self._out.put((kind, payload))

    def publish(self) -> None:
        self.buf.write_parts(self.cell.pack().parts())
        for kind, payload in self.cell.take_events():
            self.emit(kind, payload)
        self.hand_off_jobs()

    def hand_off_jobs(self) -> None:
        """Realtime: the jobs the tick submitted go to the sender thread, which writes them after the tick."""
        out = self.cell.jobs.take_outgoing()
        if out:
            self._out.put((_JOBS, out))

    # ---------------------------------------------------------------- commands
    def _handle(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        if kind == "cmd":
            self.cell.submit(msg[1])
        elif kind == "step":
            _, n, token = msg
            meter = self.cell.meter
            for _ in range(n):
                t0 = time.perf_counter()
                self.cell.tick()
                meter.record(time.perf_counter() - t0)
            self.publish()
            self.emit("stepped", token)
        elif kind == "now":
            _, cmd, token = msg
            self.cell.submit(cmd)
            while self.cell._inbox:
                self.cell._apply(self.cell._inbox.popleft())
            self.publish()
            self.emit("synced", token)
        elif kind == "run":
            if bool(msg[1]) != self.running:
                self.running = bool(msg[1])
                self._resync = True
        elif kind == "stop":
            self.stopping = str(msg[1])
        else:
            logger.error("cell %s: unknown host message %r", self.cell.id, kind)

    def _drain(self, block_s: float | None = 0.0) -> None:
        """Handle the commands that arrived (waiting up to ``block_s`` for the first; None: forever)."""
        inbox = self._in
        if inbox is None:  # lockstep: the socket itself
            conn = self.conn
            if not conn.poll(block_s):
                return
            while True:
                self._handle(conn.recv())
                if self.stopping is not None or not conn.poll():
                    return
        if inbox.empty():
            if not block_s:
                return
            try:
                data = inbox.get(timeout=block_s)
            except queue.Empty:
                return
        else:
            data = inbox.get_nowait()
        while True:
            if data is None:
                raise EOFError("the session's socket closed")
            self._handle(data)
            if self.stopping is not None or inbox.empty():
                return
            data = inbox.get_nowait()

    # ---------------------------------------------------------------- clocks
    def run(self) -> None:
        self._sender.start()
        if self._in is not None:
            threading.Thread(target=self._receive_loop, name="cell-commands", daemon=True).start()
        self.publish()
        policy = procs.raise_thread_priority() if self.clock == "realtime" else "normal"
        self.emit("ready", {"pid": os.getpid(), "policy": policy})
        gc.freeze()  # the scene and the models: never scanned again by the collector
        try:
            if self.clock == "lockstep":
                while self.stopping is None:
                    self._drain(block_s=None)
            elif self.clock == "fast":
                self._run_fast()
            else:
                self._run_realtime()
        except (EOFError, OSError):
            os._exit(0)  # the session is gone: nobody to report to
        except BaseException:
            self._crash()
            raise
        self.cell.close(self.stopping or "session_closed")
        self.publish()
        self.emit("stopped", None)
        self._out.put(None)
        self._sender.join(2.0)

    def _paused(self) -> bool:
        """While paused: publish, wait up to 0.1 s for a command, and say so (the loop skips its tick)."""
        if self.running:
            return False
        self.publish()
        self._drain(block_s=0.1)
        return True

    def _run_fast(self) -> None:
        cell, meter = self.cell, self.cell.meter
        last_pub = 0.0
        while self.stopping is None:
            if self._paused():
                continue
            if self._resync:
                meter.reset_window(cell.sim.t)
                self._resync = False
            self._drain()
            t0 = time.perf_counter()
            cell.tick()
            if t0 - last_pub >= PUBLISH_EVERY_S:
                self.publish()
                meter.window(cell.sim.t)
                last_pub = t0
            meter.record(time.perf_counter() - t0)

    def _run_realtime(self) -> None:
        cell, meter = self.cell, self.cell.meter
        perf, sleep = time.perf_counter, time.sleep
        t0, k = perf(), 0
        while self.stopping is None:
            if self._paused():
                continue
            if self._resync:
                t0, k = perf(), 0
                meter.reset_window(cell.sim.t)
                self._resync = False
            due = t0 + k * DT
            delay = due - perf()
            if delay > 0.0:
                sleep(delay)
            start = perf()
            late = start - due
            if late > MAX_LAG_TICKS * DT:  # far behind (a stop of the machine): re-synchronise
                meter.overruns += 1
                t0, k, late = start, 0, 0.0
            self._drain()
            cell.tick()
            k += 1
            if cell.tick_count % PUBLISH_EVERY_TICKS == 0:
                self.publish()
                meter.window(cell.sim.t)
            self.hand_off_jobs()
            meter.record(perf() - start, late)

    def _crash(self) -> None:
        text = traceback.format_exc()
        logger.error("cell %s crashed:\n%s", self.cell.id, text)
        try:
            self.cell.close("interrupted")
            for kind, payload in self.cell.take_events():
                self.emit(kind, payload)
        except Exception:  # noqa: BLE001 - crashing already; keep what was recorded
            logger.exception("cell %s: closing the trial after the crash failed", self.cell.id)
        self.emit("crashed", text)
        self._out.put(None)
        self._sender.join(2.0)


def cell_main(conn: Connection, spec: CellSpec, job_conn: Connection | None, slot_bytes: int) -> None:
    """Entry point of a cell process."""
    procs.die_with_parent()
    # The tick thread shares the GIL with the sender and the record writer: when one of them
    # holds it, the tick waits up to the switch interval (5 ms by default) for it.
    sys.setswitchinterval(GIL_SWITCH_S)
    logging.basicConfig(level=logging.WARNING, format=f"cell {spec.session_id}: %(levelname)s %(name)s: %(message)s")
    fd = reduction.recv_handle(conn)
    buf = SnapshotBuffer(fd, slot_bytes)
    try:
        cell = Cell(job_scene(spec.scene), spec, JobRunner(job_conn))
    except BaseException:
        conn.send(("crashed", traceback.format_exc()))
        raise
    _Host(cell, conn, buf).run()
    sys.exit(0)


# ====================================================================== the session's side


@contextlib.contextmanager
def _main_module_hidden() -> Iterator[None]:
    """Hide a ``__main__`` that is not a file (``python -``, ``python -c``) from multiprocessing.

    A child re-imports the parent's main script by path before running its target (to unpickle
    objects defined there); a cell needs nothing from it, and a pseudo-path such as ``<stdin>``
    would make the child fail before it starts.
    """
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or path is None or os.path.exists(path):
        yield
        return
    with _hide_lock:
        del main.__file__
        try:
            yield
        finally:
            main.__file__ = path


_hide_lock = threading.Lock()


class CellProcess:
    """A running cell process as the session sees it: send commands, read snapshots, get events.

    ``on_event(kind, payload)`` is called on the reader thread, in order, for ``perception``,
    ``plan``, ``trial`` and, once, ``crashed`` (payload: the traceback, or how the process ended).
    """

    def __init__(
        self,
        spec: CellSpec,
        on_event: Callable[[str, Any], None],
        *,
        slot_bytes: int = DEFAULT_SLOT_BYTES,
    ) -> None:
        ctx = procs.context()
        self.spec = spec
        # a bound method is held weakly: a session that nobody references can be collected (and stop us)
        self._on_event_ref: Callable[[], Callable[[str, Any], None] | None] = (
            weakref.WeakMethod(on_event) if inspect.ismethod(on_event) else (lambda: on_event)  # type: ignore[arg-type]
        )
        self.buf = SnapshotBuffer.create(slot_bytes)
        self._conn, child = ctx.Pipe(duplex=True)
        self._send_lock = threading.Lock()
        self._tokens = itertools.count(1)
        self._waiters: dict[int, Callable[[], None]] = {}  # request token -> its wake-up
        self._ready = threading.Event()
        self._stopped = threading.Event()
        self._stopping = False
        self.alive = False
        self.info: dict[str, Any] = {}
        self.crash_text: str | None = None
        job_cell: Connection | None = None
        self.worker: Any = None
        if spec.clock == "realtime":
            job_cell, job_worker = ctx.Pipe(duplex=True)
            self.worker = ctx.Process(  # type: ignore[attr-defined]
                target=worker_main, args=(job_worker,), daemon=True, name=f"jobs-{spec.session_id}"
            )
        self.proc = ctx.Process(  # type: ignore[attr-defined]
            target=cell_main, args=(child, spec, job_cell, slot_bytes), daemon=True, name=f"cell-{spec.session_id}"
        )
        with _main_module_hidden():
            self.proc.start()
        child.close()
        if self.worker is not None:
            with _main_module_hidden():
                self.worker.start()
            job_worker.close()
            assert job_cell is not None
            job_cell.close()
        self.alive = True
        reduction.send_handle(self._conn, self.buf.fd, self.proc.pid)
        self._cache: tuple[int, Snapshot] | None = None
        self._unpacker = Unpacker()
        self._reader = threading.Thread(target=self._read, name=f"cell-reader-{spec.session_id}", daemon=True)
        self._reader.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self._ready.wait(0.1):
            if not self.proc.is_alive() or time.monotonic() > deadline:
                break
        if not self._ready.is_set() or not self.alive:
            why = self.crash_text or (
                f"exit code {self.proc.exitcode}" if self.proc.exitcode is not None else "timed out"
            )
            self.stop("start_failed")
            raise CellGone(f"cell {spec.session_id} did not start: {why}")

    @property
    def pid(self) -> int:
        return int(self.proc.pid)

    @property
    def worker_pid(self) -> int | None:
        return int(self.worker.pid) if self.worker is not None else None

    # ---------------------------------------------------------------- sending
    def send(self, msg: tuple[Any, ...]) -> None:
        if not self.alive:
            raise CellGone(f"cell {self.spec.session_id} is not running")
        try:
            with self._send_lock:
                self._conn.send(msg)
        except (OSError, ValueError) as e:
            raise CellGone(f"cell {self.spec.session_id} is not running ({type(e).__name__})") from None

    def _request(self, msg_head: tuple[Any, ...]) -> None:
        token = next(self._tokens)
        ev = threading.Event()
        self._waiters[token] = ev.set
        try:
            self.send((*msg_head, token))
            while not ev.wait(0.5):
                if not self.alive:
                    break
        finally:
            self._waiters.pop(token, None)
        if not self.alive and not ev.is_set():
            raise CellGone(f"cell {self.spec.session_id} ended during the request")

    def step(self, n: int) -> None:
        """Lockstep: advance ``n`` ticks; returns once the snapshot after the last is published."""
        self._request(("step", int(n)))

    async def step_async(self, n: int) -> None:
        """:meth:`step` for an event loop: the reply wakes the loop itself (no worker thread between)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()

        def done() -> None:
            if not fut.done():
                fut.set_result(None)

        def wake() -> None:
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile: nobody waits
                loop.call_soon_threadsafe(done)

        token = next(self._tokens)
        self._waiters[token] = wake
        try:
            self.send(("step", int(n), token))
            while not fut.done():  # woken by the reply, or by the reader when the cell ends
                await asyncio.wait({fut}, timeout=0.5)
                if not self.alive:
                    break
        finally:
            self._waiters.pop(token, None)
        if not self.alive:
            raise CellGone(f"cell {self.spec.session_id} ended during the request")

    def now(self, cmd: Any) -> None:
        """Apply ``cmd`` at once (outside a tick) and wait until the cell has published."""
        self._request(("now", cmd))

    def set_running(self, running: bool) -> None:
        self.send(("run", bool(running)))

    # ---------------------------------------------------------------- reading
    def snapshot(self) -> Snapshot:
        """The cell's latest snapshot (cached until the cell publishes a new one)."""
        v = self.buf.version()
        cached = self._cache
        if cached is not None and cached[0] == v:
            return cached[1]
        got = self.buf.read_bytes()
        if got is None:
            raise CellGone(f"cell {self.spec.session_id} has not published yet")
        snap = self._unpacker.unpack(got[1])
        self._cache = (got[0], snap)
        return snap

    def _read(self) -> None:
        conn = self._conn
        while True:
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                break
            except Exception:  # an unpicklable event: a bug; keep reading
                logger.exception("cell %s: unreadable event", self.spec.session_id)
                continue
            if kind in ("stepped", "synced"):
                wake = self._waiters.get(payload)
                if wake is not None:
                    wake()
            elif kind == "ready":
                self.info = dict(payload)
                self._ready.set()
            elif kind == "stopped":
                self._stopped.set()
            elif kind == "crashed":
                self.crash_text = str(payload)
            else:
                self._emit(kind, payload)
        if not self._stopping and not procs.exiting():
            # listeners hear of the crash before ``alive`` (and so the session's status) says so
            self.proc.join(0.5)
            code = self.proc.exitcode
            self._emit("crashed", self.crash_text or f"the cell process ended (exit code {code})")
        self.alive = False
        self._ready.set()
        for wake in list(self._waiters.values()):
            wake()

    def _emit(self, kind: str, payload: Any) -> None:
        fn = self._on_event_ref()
        if fn is None:
            return
        try:
            fn(kind, payload)
        except Exception:  # noqa: BLE001 - the reader must survive its listeners
            logger.exception("cell %s: event %s handler failed", self.spec.session_id, kind)

    # ---------------------------------------------------------------- ending
    def stop(self, reason: str = "session_closed") -> None:
        """Stop the cell (its trial ends with ``reason``), its worker, and free the buffer."""
        self._stopping = True
        if self.alive:
            try:
                self.send(("stop", reason))
                self._stopped.wait(STOP_TIMEOUT_S)
            except CellGone:
                pass
        self.proc.join(STOP_TIMEOUT_S)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(STOP_TIMEOUT_S)
        try:
            self._conn.close()
        except OSError:
            pass
        if self.worker is not None:
            self.worker.join(STOP_TIMEOUT_S)
            if self.worker.is_alive():
                self.worker.kill()
                self.worker.join(STOP_TIMEOUT_S)
        self._reader.join(STOP_TIMEOUT_S)
        self.alive = False  # the buffer stays mapped: the last snapshot remains readable

    def kill(self) -> None:
        """SIGKILL the cell process (tests: a crash)."""
        self.proc.kill()
