"""Processes of the console: how cells and their workers are started and how they end.

- :func:`context`: the ``multiprocessing`` context for cells and workers. ``forkserver``: each
  child is forked from a small single-threaded server process started once, with the heavy
  imports (MuJoCo, Pinocchio, the cell) already done (``PRELOAD``), so a cell starts in a fraction
  of a second and shares those pages with its siblings; unlike plain ``fork`` it never copies the
  console's threads (uvicorn, viser) or their locks into a child.
- :func:`die_with_parent`: a child asks the kernel for SIGKILL when the process that forked it
  dies (``PR_SET_PDEATHSIG``); the fork server itself exits when the console dies, so kill -9 of
  the console leaves no cell or worker behind. Cells also exit on their command pipe's EOF.
- :func:`raise_thread_priority` / :func:`helper_thread_priority` / :func:`drop_thread_priority`:
  the tick thread runs in the real-time class (``SCHED_RR``, priority ``REALTIME_PRIORITY``).
  The few threads of a realtime cell that take the GIL beside it (its event sender, its command
  and job-result receivers, a trial record's writer) each set the real-time class one priority
  below (``HELPER_PRIORITY``): they block on I/O and hold the GIL for microseconds at a time,
  but in the normal class another process (the browser) could preempt one while it held the GIL,
  and the tick then waited for it for milliseconds (priority inversion through the GIL:
  ``bench/bench_loop.py --only realtime --realtime-modes integral --soak-s 30``, 120-434 ticks
  late by more than 2 ms with the helpers in the normal class, 0 one below the tick). The tick
  preempts them. Nothing inherits a class: each thread sets its own; the worker process and
  every other thread stay in the normal class.
"""

from __future__ import annotations

import atexit
import ctypes
import multiprocessing as mp
import multiprocessing.util  # noqa: F401 - registers its atexit hook first, so ours runs before it
import os
import signal
import threading
from multiprocessing.context import BaseContext

#: the kernels: compiled/loaded once, shared by every cell
PRELOAD = [
    "server.cell_host",
    "control.kernels",
    "control.dmp_kernel",
    "control.coaching_kernel",
    "control.integral_kernel",
]
REALTIME_PRIORITY = 5
HELPER_PRIORITY = REALTIME_PRIORITY - 1  # a realtime cell's GIL-taking helper threads (module docstring)
REALTIME_NICE = -10
_PR_SET_PDEATHSIG = 1
_ctx: BaseContext | None = None
_ctx_lock = threading.Lock()


_exiting = False


def _mark_exiting() -> None:
    global _exiting
    _exiting = True


atexit.register(_mark_exiting)


def exiting() -> bool:
    """True once the interpreter exits (multiprocessing then terminates daemonic children)."""
    return _exiting


def context() -> BaseContext:
    """The forkserver context (Linux), preloading the cell's modules; spawn elsewhere."""
    global _ctx
    with _ctx_lock:
        if _ctx is None:
            if "forkserver" in mp.get_all_start_methods():
                fs = mp.get_context("forkserver")
                fs.set_forkserver_preload(PRELOAD)
                _ctx = fs
            else:  # pragma: no cover - not Linux
                _ctx = mp.get_context("spawn")
        return _ctx


def warm_up() -> None:
    """Start the fork server now (it imports the cell's modules once, a few seconds), so that the
    first session created through the API does not pay for it inside a request."""
    ctx = context()
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux); False elsewhere."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if ok and os.getppid() == 1:  # the parent died before prctl: nobody will signal us
        os.kill(os.getpid(), sig)
    return ok


def raise_thread_priority() -> str:
    """Give the calling thread the real-time class (``SCHED_RR``), else nice −10; returns which.

    On a 2-core machine a browser page in software WebGL keeps a core busy; without this the
    tick thread is preempted by the renderer. The tick thread sleeps between ticks, and Linux's
    real-time throttling caps it at 95 % of a core even if it were to spin.
    """
    tid = threading.get_native_id()
    try:
        os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(REALTIME_PRIORITY))
        return "SCHED_RR"
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, tid, REALTIME_NICE)
        return "nice"
    except (OSError, AttributeError):
        return "normal"


def helper_thread_priority(realtime: bool) -> str:
    """A helper thread of a cell (module docstring): ``SCHED_RR`` at ``HELPER_PRIORITY`` in a
    realtime cell where allowed, else the normal class; returns which."""
    if realtime:
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_RR, os.sched_param(HELPER_PRIORITY))
            return "SCHED_RR"
        except (OSError, AttributeError):
            pass
    drop_thread_priority()
    return "normal"


def drop_thread_priority() -> None:
    """Put the calling thread back in the normal class (threads inherit their creator's)."""
    tid = threading.get_native_id()
    try:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def thread_policy(native_id: int) -> int:
    """The scheduling policy of a thread of this process (``os.SCHED_*``)."""
    return os.sched_getscheduler(native_id)
