"""A session: the client-facing side of one simulated cell.

The session owns the clients, control ownership, validation, the watchdog bookkeeping and the
latest snapshot; its cell (``server/cell.py``: simulation, master, mode, camera arm, trials) runs
in its own process (``server/cell_host.py``) for every clock. The session never touches the
simulation: it validates each message against what it knows (the objects on the table, the mode,
the e-stop, the tuning as it will be once the queued tunes are applied), forwards the accepted
ones as commands, and reads snapshots back without blocking.

Contract used by the API (``server/app.py``) and the page (``webui/``):

- ``connect() -> client_id`` / ``disconnect(client_id)`` (a disconnect releases control; a ``fast``
  session with no client pauses, and resumes when one connects);
- ``handle(client_id, msg)`` with a parsed ``server.protocol`` model: control messages act at
  once, motion commands reach the cell's next tick; raises a ``ConsoleError`` subclass
  (``NotController``, ``ControlTaken``, ``UnknownMode``, ``WrongClock``, ``CellCrashed``...) and
  then changes nothing;
- ``step(client_id, n) -> Snapshot`` (lockstep only): the queued commands, then n ticks;
- ``snapshot() -> Snapshot``: the latest immutable snapshot, never blocks;
- ``status``: ``running``, ``paused``, ``crashed`` or ``closing``;
- ``add_listener(fn)``: ``fn(event, payload)`` on ``crashed``; ``start()`` / ``close(reason)``.

If the cell process dies, ``status`` is ``crashed``, a trial in progress ends as ``interrupted``
(what the cell had recorded stays on disk), listeners are told, and ``reset`` starts a fresh cell.

Thread safety: every public method may be called from any thread.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import os
import sqlite3
import threading
import time
import uuid
import weakref
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import scenes
from records.errors import RecordError, UnknownExercise
from records.store import Store, TrialQuery, open_store
from server import demonstrations as demos_mod
from server import protocol as P
from server import sim as sim_mod
from server import tuning as tuning_mod
from server.cell import (
    CellSpec,
    SetControlled,
    SetDemonstrations,
    SetKept,
    SetTuning,
    SetWatchdog,
    StartExercise,
    default_master_params,
    scene_regions,
)
from server.cell_host import CellProcess
from server.errors import (
    BadMessage,
    CellCrashed,
    CellGone,
    ControlTaken,
    EStopEngaged,
    ModeUnavailable,
    NotController,
    OutOfRange,
    SessionClosing,
    UnknownMode,
    UnknownObject,
    WrongClock,
)
from server.loop import CLOCKS
from server.modes import MODES
from server.perceive import PerceptionState
from server.snapshot import Snapshot

logger = logging.getLogger(__name__)
WATCHDOG_S = 0.2  # realtime: controller silence after which the slave holds
WATCHDOG_PERIOD_S = 0.01
TASKS = ("cube", "all")
Status = Literal["running", "paused", "crashed", "closing"]

MOTION = (
    P.HandPose,
    P.HandWrench,
    P.Clutch,
    P.Gripper,
    P.Mode,
    P.Reset,
    P.SelectObject,
    P.Tune,
    P.Scan,
    P.PlanReset,
    P.ModeSubstate,
    P.TrialStart,
    P.TrialStop,
)

__all__ = ["Session", "default_master_params", "WATCHDOG_S"]


class Session:
    """One session: clients and control here, its cell in a process of its own."""

    def __init__(
        self,
        scene: scenes.Scene,
        *,
        clock: str = "realtime",
        seed: int = 0,
        session_id: str | None = None,
        data_dir: Path | None = None,
        mode: str = "teleop",
        objects: tuple[str, ...] | None = None,
        scan: bool = False,
        store: Store | None = None,
        owner: str | None = None,
    ) -> None:
        if clock not in CLOCKS:
            raise BadMessage(f"unknown clock {clock!r}; clocks: {', '.join(CLOCKS)}")
        if mode not in MODES:
            raise UnknownMode(f"unknown mode {mode!r}; modes: {', '.join(MODES)}")
        self.id = session_id or uuid.uuid4().hex[:8]
        self.owner = owner  # the trainee operator id whose session this is (server.identity), else None
        self.scene = scene
        self.present = self._check_objects(objects) if objects is not None else tuple(o.name for o in scene.objects)
        self.clock = clock
        self.seed = int(seed)
        self.store = store if store is not None else open_store(data_dir)
        self.data_dir = self.store.data_dir
        self._recording_id: str | None = None  # the trial the cell is recording
        self._live_trial: dict[str, Any] | None = None  # its id, exercise and operator (the summary's "trial")
        self.regions = scene_regions(scene)  # bin and master workspace, for clients (hello, summary)
        self.bin_offset_m: tuple[float, float] = (0.0, 0.0)  # the bin's, as the last reset put it
        self._ctl_lock = threading.RLock()  # guards clients, control and the forwarded state
        self._clients: set[str] = set()
        self._client_ids = itertools.count(1)
        self._controller: str | None = None
        self._last_cmd_wall = time.monotonic()
        self._empty_since: float | None = time.monotonic()
        self.tuning: tuning_mod.Tuning = tuning_mod.defaults()
        self._mode_name = mode
        self._estop = False
        self._scan_wanted = bool(scan)
        self._perception = PerceptionState()
        self._plan: dict[str, Any] | None = None
        self.trial_summaries: list[dict[str, Any]] = []
        self._trial_seq = 0
        self._trial_summary: dict[str, Any] | None = None
        self._listeners: list[Callable[[str, Any], None]] = []
        self._started = False
        self._closing = False
        self._running_sent: bool | None = None
        self._hold_sent = False
        self._snap_cache: tuple[Any, Snapshot] | None = None
        self._last_snap: Snapshot | None = None
        self.crash_text: str | None = None
        #: the demonstrations the cell was last given, and what each tagged record gave (by id and T)
        self._demos: demos_mod.DemonstrationSet | None = None
        self._demo_cache: demos_mod.Cache = {}
        #: executions aggregated since the cell's dataset was loaded: reload at the next reset
        self._aggregated: set[str] = set()
        self._demo_count: dict[str, tuple[float, int]] = {}
        #: the store dataset (name, version or None for its latest) each mode was last entered with
        self._datasets: dict[str, tuple[str, int | None]] = {}
        self._dataset_names: tuple[float, list[str]] = (-1e9, [])
        if MODES[mode].needs_demonstrations:
            self._demos = self._demonstrations(mode)
        self._cell: CellProcess = self._spawn(scan=bool(scan))
        self._stop_threads = threading.Event()
        # a session dropped without close() (a script, a test) still stops its cell
        self._cells: list[CellProcess] = [self._cell]
        self._finalizer = weakref.finalize(self, _stop_cells, self._cells, self._stop_threads)
        self._watchdog: threading.Thread | None = None
        if clock == "realtime":
            self._watchdog = threading.Thread(
                target=_watch, args=(weakref.ref(self), self._stop_threads), name=f"watchdog-{self.id}", daemon=True
            )
            self._watchdog.start()

    # ------------------------------------------------------------------ the cell
    def _spawn(self, *, scan: bool) -> CellProcess:
        spec = CellSpec(
            scene=self.scene.name,
            clock=self.clock,
            seed=self.seed,
            session_id=self.id,
            data_dir=self.data_dir,
            mode=self._mode_name,
            objects=self.present,
            scan=scan,
            tuning=dict(self.tuning),
            estop=self._estop,
            first_trial_index=len(self.trial_summaries),
            owner_pid=os.getpid(),
        )
        self._interrupt_reported = False
        cell = CellProcess(spec, self._on_event)
        if self._controller is not None:
            cell.send(("cmd", SetControlled(True)))
        if self._demos is not None:
            cell.send(("cmd", SetDemonstrations(self._demos)))
            for cmd in self._kept_commands(self._demos):
                cell.send(("cmd", cmd))
        return cell

    def _demonstrations(
        self, mode: str, dataset: tuple[str, int | None] | None = None, tuning: Mapping[str, Any] | None = None
    ) -> demos_mod.DemonstrationSet:
        """The store's usable demonstrations for ``mode`` under ``tuning`` (default: the session's),
        of ``dataset`` if given (``server.demonstrations.for_mode``)."""
        m = MODES[mode]
        T = m.demonstration_steps(self.tuning if tuning is None else tuning)
        return demos_mod.for_mode(self.store, self.scene.name, m, T, self._demo_cache, dataset)

    def _kept_commands(self, demos: demos_mod.DemonstrationSet) -> list[SetKept]:
        """What the store kept of the modes running on ``demos``, for a cell to take over."""
        return [SetKept(m, blob) for m, blob in demos_mod.stored_kept(self.store, self.scene.name, demos, MODES)]

    def _on_event(self, kind: str, payload: Any) -> None:
        """Cell events, on the cell's reader thread."""
        if kind == "perception":
            self._perception = payload
        elif kind == "plan":
            self._plan = payload
        elif kind == "trial_begun":
            self._trial_begun(payload)
        elif kind == "trial":
            self._interrupt_reported = payload.get("reason") == "interrupted"
            self._trial_ended(payload)
            self._aggregate(payload)
            self._record_trial(payload)
        elif kind == "kept":  # (on the cell's reader thread)
            demos_mod.keep(self.store, self.scene.name, *payload)
        elif kind == "recording_failed":
            self._notify("recording_failed", payload)
        elif kind == "crashed":
            self._on_crash(str(payload))

    def dataset_names(self) -> list[str]:
        """The store's datasets by name (what ``mode {dataset}`` accepts), cached for a second."""
        now = time.monotonic()
        if now - self._dataset_names[0] >= 1.0:
            try:
                self._dataset_names = (now, [d["name"] for d in self.store.datasets()])
            except sqlite3.Error:
                pass
        return list(self._dataset_names[1])

    def demonstration_count(self, tag: str = demos_mod.TAG) -> int:
        """The trials of this scene tagged ``tag`` in the store (cached for a second)."""
        now = time.monotonic()
        cached = self._demo_count.get(tag)
        if cached is not None and now - cached[0] < 1.0:
            return cached[1]
        try:
            n = self.store.count_trials(TrialQuery(tag=(tag,)), scene=self.scene.name)
        except sqlite3.Error:
            n = cached[1] if cached is not None else 0
        self._demo_count[tag] = (now, n)
        return n

    def _aggregate(self, summary: dict[str, Any]) -> None:
        """Algorithm 1: an execution the mode marked for aggregation (``mode_info.aggregate``) is
        tagged ``demonstration``; the next ``reset`` or entry into the mode loads the grown dataset."""
        info = summary.get("mode_info") or {}
        tid = summary.get("id")
        if not info.get("aggregate") or tid is None or summary.get("status") != "complete":
            return
        try:
            self.store.tag(tid, add=[demos_mod.TAG])
            self._aggregated.add(tid)
        except (RecordError, sqlite3.Error) as exc:
            logger.error("session %s: could not aggregate trial %s: %s", self.id, tid, exc)

    def _trial_begun(self, meta: dict[str, Any]) -> None:
        """Index the trial the cell started recording (``records.store``)."""
        meta = dict(meta)
        operator = meta.pop("operator", None)
        try:
            if operator is not None:
                meta["operator_id"] = self.store.operator(operator, create=True)["id"]
            self.store.trial_started(meta)
            self._recording_id = meta["id"]
            self._live_trial = {
                "id": meta["id"],
                "exercise": meta.get("exercise"),
                "operator_id": meta.get("operator_id"),
                "operator": operator,
            }
        except (RecordError, sqlite3.Error) as exc:
            logger.error("session %s: the store could not index trial %s: %s", self.id, meta.get("id"), exc)
            self._notify("recording_failed", {"trial_id": meta.get("id"), "message": f"the store failed: {exc}"})

    def _trial_ended(self, summary: dict[str, Any]) -> None:
        tid = summary.get("id")
        if tid is None:
            return
        if tid == self._recording_id:
            self._recording_id = None
            self._live_trial = None
        try:
            self.store.trial_ended(tid, summary, summary.get("status", "complete"))
        except (RecordError, sqlite3.Error) as exc:
            logger.error("session %s: the store could not end trial %s: %s", self.id, tid, exc)

    def _notify(self, event: str, payload: Any) -> None:
        for fn in list(self._listeners):
            try:
                fn(event, payload)
            except Exception:  # noqa: BLE001 - one listener must not stop the others
                logger.exception("session %s: %s listener failed", self.id, event)

    def _record_trial(self, summary: dict[str, Any]) -> None:
        with self._ctl_lock:
            self.trial_summaries.append(summary)
            self._trial_summary = summary
            self._trial_seq += 1

    def _on_crash(self, text: str) -> None:
        if self._closing:
            return
        self.crash_text = text
        logger.error("session %s: the cell process died: %s", self.id, text.strip().splitlines()[-1] if text else "")
        recovered: dict[str, Any] = {}
        tid, self._recording_id, self._live_trial = self._recording_id, None, None
        if tid is not None:  # the record is whole up to its last block; the store says interrupted
            try:
                recovered = {"id": tid, "status": "interrupted", **self.store.recover_trial(tid)}
                recovered["record"] = self.store.get_trial(tid)["record_path"]
            except (RecordError, sqlite3.Error, OSError) as exc:
                logger.error("session %s: recovering trial %s failed: %s", self.id, tid, exc)
        last = self._last_snap
        if (
            last is not None
            and last.trial.active
            and not any(
                s.get("reason") == "interrupted" and s.get("index") == len(self.trial_summaries) + 1
                for s in self.trial_summaries[-1:]
            )
        ):
            self._record_trial(
                {
                    "index": len(self.trial_summaries) + 1,
                    "task": last.trial.task,
                    "reason": "interrupted",
                    "success": False,
                    "elapsed_s": last.trial.elapsed_s,
                    "session": self.id,
                    "mode": last.mode,
                    "seed": self.seed,
                    **{k: v for k, v in recovered.items() if k not in ("reason", "task")},
                }
            )
        self._notify("crashed", text)

    def _send(self, msg: tuple[Any, ...]) -> None:
        try:
            self._cell.send(msg)
        except CellGone:
            raise self._crashed() from None

    def _restart(self) -> None:
        """After a crash: a fresh cell with the session's mode, tuning, objects and e-stop."""
        old = self._cell
        old.stop("interrupted")
        self.crash_text = None
        self._perception = PerceptionState()
        self._plan = None
        self._running_sent = None
        self._hold_sent = False
        self._snap_cache = None
        self._cell = self._spawn(scan=self._scan_wanted)
        self._cells[:] = [self._cell]
        self._update_running()

    @property
    def cell_pid(self) -> int:
        return self._cell.pid

    @property
    def worker_pid(self) -> int | None:
        return self._cell.worker_pid

    @property
    def status(self) -> Status:
        if self._closing:
            return "closing"
        if not self._cell.alive:
            return "crashed"
        if self.clock != "lockstep" and not self._should_run():
            return "paused"
        return "running"

    def _should_run(self) -> bool:
        if not self._started or self.clock == "lockstep":
            return False
        return not (self.clock == "fast" and not self._clients)

    def _update_running(self) -> None:
        want = self._should_run()
        if want != self._running_sent and self._cell.alive:
            try:
                self._cell.set_running(want)
                self._running_sent = want
            except CellGone:
                pass

    def add_listener(self, fn: Callable[[str, Any], None]) -> None:
        self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[str, Any], None]) -> None:
        try:
            self._listeners.remove(fn)
        except ValueError:
            pass

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the clock (``realtime`` and ``fast``; a ``fast`` session waits for a client)."""
        with self._ctl_lock:
            self._started = True
            self._update_running()

    def close(self, reason: str = "session_closed") -> None:
        """Stop the cell (a trial in progress ends with ``reason``) and its threads."""
        with self._ctl_lock:
            if self._closing:
                return
            self._closing = True
        self._stop_threads.set()
        self._cell.stop(reason)
        self._finalizer.detach()
        if self._watchdog is not None:
            self._watchdog.join(2.0)

    def idle_s(self) -> float:
        """Seconds since the last client left (0 while a client is connected)."""
        since = self._empty_since
        return 0.0 if since is None else time.monotonic() - since

    def _check_watchdog(self) -> None:
        """Realtime: hold the slave when the controller has been silent for ``WATCHDOG_S``."""
        with self._ctl_lock:
            hold = self._controller is not None and time.monotonic() - self._last_cmd_wall > WATCHDOG_S
            if hold != self._hold_sent and self._cell.alive:
                try:
                    self._cell.send(("cmd", SetWatchdog(hold)))
                    self._hold_sent = hold
                except CellGone:
                    pass

    # ------------------------------------------------------------------ clients and control
    def connect(self) -> str:
        cid = f"c{next(self._client_ids)}"
        with self._ctl_lock:
            self._clients.add(cid)
            self._empty_since = None
            self._update_running()
        return cid

    def disconnect(self, client_id: str) -> None:
        with self._ctl_lock:
            self._clients.discard(client_id)
            if self._controller == client_id:
                self._set_controller(None)
            if not self._clients:
                self._empty_since = time.monotonic()
            self._update_running()

    @property
    def controller(self) -> str | None:
        return self._controller

    def _set_controller(self, cid: str | None) -> None:
        was = self._controller is not None
        self._controller = cid
        self._last_cmd_wall = time.monotonic()
        if (cid is not None) != was and self._cell.alive:
            try:
                self._cell.send(("cmd", SetControlled(cid is not None)))
            except CellGone:
                pass

    def handle(self, client_id: str, msg: P.ClientMessage) -> None:
        """Apply a control message at once or forward a motion command; raises ConsoleError."""
        with self._ctl_lock:
            if self._closing:
                raise SessionClosing(f"session {self.id!r} is closing")
            if client_id not in self._clients:
                raise NotController(f"client {client_id!r} is not connected to session {self.id!r}")
            if isinstance(msg, P.TakeControl):
                if self._controller not in (None, client_id) and not msg.override:
                    raise ControlTaken("another client holds control; it must release it (or disconnect) first")
                self._set_controller(client_id)
                return
            if isinstance(msg, P.ReleaseControl):
                if self._controller != client_id:
                    raise NotController("release_control from a client that does not hold control")
                self._set_controller(None)
                return
            if isinstance(msg, P.Ping):
                if self._controller == client_id:
                    self._last_cmd_wall = time.monotonic()
                return
            if isinstance(msg, P.EStop):
                # anyone may engage the emergency stop; only the controlling client may release it
                if not msg.engaged and self._controller != client_id:
                    raise NotController("only the controlling client may release the emergency stop")
                self._send(("cmd", msg))
                self._estop = bool(msg.engaged)
                if self._controller == client_id:
                    self._last_cmd_wall = time.monotonic()
                return
            if isinstance(msg, (P.Subscribe, P.Step)):
                if isinstance(msg, P.Step) and self.clock != "lockstep":
                    raise WrongClock(f"step is only allowed in a lockstep session; this one is {self.clock!r}")
                return  # transport-level messages: the API layer acts on them
            if not isinstance(msg, MOTION):
                raise BadMessage(f"unsupported message type {getattr(msg, 'type', type(msg).__name__)!r}")
            if self._controller != client_id:
                raise NotController(f"{msg.type}: this client does not hold control (send take_control first)")
            crashed = not self._cell.alive
            if crashed and not isinstance(msg, P.Reset):
                raise self._crashed()
            self._forward(msg, crashed)

    def _crashed(self) -> CellCrashed:
        text = (self.crash_text or "").strip()
        why = text.splitlines()[-1] if text else "it is not running"
        return CellCrashed(f"session {self.id!r}: the cell process crashed ({why}); send reset to start a fresh one")

    def _forward(self, msg: P.ClientMessage, crashed: bool) -> None:
        """Validate ``msg`` against the session's state, then send it to the cell (lock held)."""
        cmd: Any = msg
        if isinstance(msg, P.Mode) and msg.mode not in MODES:
            raise UnknownMode(f"unknown mode {msg.mode!r}; modes: {', '.join(MODES)}")
        demos = None
        dataset = None
        if isinstance(msg, P.Mode) and msg.dataset is not None:
            if not MODES[msg.mode].needs_demonstrations:
                raise BadMessage(f"mode {msg.mode!r} runs on no dataset (leave dataset out)")
            dataset = (msg.dataset, msg.dataset_version)
        if isinstance(msg, P.Mode) and MODES[msg.mode].needs_demonstrations:
            demos = self._demonstrations(msg.mode, dataset)  # each entry reloads: new demonstrations count
        elif isinstance(msg, P.Reset) and self._aggregated and MODES[self._mode_name].needs_demonstrations:
            try:  # the next execution runs on the dataset with the aggregated ones
                demos = self._demonstrations(self._mode_name, self._datasets.get(self._mode_name))
            except (ModeUnavailable, BadMessage):  # (the dataset deleted meanwhile: the old set stays)
                demos = None
        if isinstance(msg, P.Gripper) and self._estop:
            raise EStopEngaged("gripper command rejected: the emergency stop is engaged")
        if isinstance(msg, P.TrialStart) and msg.exercise is not None:
            self._start_exercise(msg, crashed)
            return
        if isinstance(msg, P.TrialStart) and msg.task not in TASKS:
            raise BadMessage(f"unknown task {msg.task!r}; tasks: {', '.join(TASKS)}")
        if isinstance(msg, P.TrialStart) and msg.task == "cube" and "wooden_cube" not in self.present:
            raise BadMessage("task 'cube' needs the wooden_cube on the table (reset with it in objects)")
        present = self.present
        if isinstance(msg, P.Reset) and msg.objects is not None:
            present = self._check_objects(msg.objects)
        if isinstance(msg, P.Reset) and msg.fixture is not None and "wooden_cube" not in present:
            raise BadMessage(f"fixture {msg.fixture!r} stands under the wooden_cube: reset with it in objects")
        bin_offset = self.bin_offset_m
        if isinstance(msg, P.Reset):
            bin_offset = (0.0, 0.0) if msg.bin_offset_m is None else msg.bin_offset_m
            if any(bin_offset):  # checked against the layout the reset will lay
                data = self.scene.make_data()
                sim_mod.lay_out(self.scene, data, self.seed if msg.seed is None else int(msg.seed))
                why = sim_mod.bin_offset_problem(self.scene, data, bin_offset, present)
                if why is not None:
                    raise OutOfRange(why)
        if isinstance(msg, P.SelectObject) and msg.object not in self.present:
            raise UnknownObject(f"unknown object {msg.object!r}; objects on the table: {', '.join(self.present)}")
        if isinstance(msg, P.ModeSubstate) and msg.substate not in MODES[self._mode_name].substates:
            subs = MODES[self._mode_name].substates
            have = f"its sub-states: {', '.join(subs)}" if subs else "it has none"
            raise BadMessage(f"mode {self._mode_name!r} has no sub-state {msg.substate!r}; {have}")
        if isinstance(msg, P.PlanReset) and not MODES[self._mode_name].has_plan:
            plan_modes = ", ".join(n for n, m in MODES.items() if m.has_plan)
            raise BadMessage(f"plan_reset needs a mode with a plan ({plan_modes}); the mode is {self._mode_name!r}")
        tuning = self.tuning
        if isinstance(msg, P.Tune):
            # against the tuning as it will be once the queued tunes are applied
            tuning = tuning_mod.validate(self.tuning, dict(msg.params))
            cmd = SetTuning(dict(tuning))
            m = MODES[self._mode_name]
            if m.needs_demonstrations and m.demonstration_steps(tuning) != m.demonstration_steps(self.tuning):
                # resampled to the new T (refused whole, as an entry into the mode, if none is usable)
                demos = self._demonstrations(self._mode_name, self._datasets.get(self._mode_name), tuning)
        if crashed:  # a reset after a crash: a fresh cell, then the reset itself
            self._restart()
        if demos is not None:
            self._send(("cmd", SetDemonstrations(demos)))
            for kept in self._kept_commands(demos):
                self._send(("cmd", kept))
            self._demos = demos
            self._aggregated -= set(demos.trial_ids)  # one still being written: again at the next reset
        self._send(("cmd", cmd))
        self._last_cmd_wall = time.monotonic()
        self.tuning = tuning
        self.present = present
        if isinstance(msg, P.Mode):
            self._mode_name = msg.mode
            if dataset is None:
                self._datasets.pop(msg.mode, None)
            else:
                self._datasets[msg.mode] = dataset
        if isinstance(msg, P.Scan):
            self._scan_wanted = True
        if isinstance(msg, P.Reset) and msg.seed is not None:
            self.seed = int(msg.seed)
        if bin_offset != self.bin_offset_m:
            self.bin_offset_m = bin_offset
            self.regions = scene_regions(self.scene, bin_offset)

    def _start_exercise(self, msg: P.TrialStart, crashed: bool) -> None:
        """``trial_start {exercise}``: the exercise's seed (a reset), mode and tuning (the defaults,
        then the exercise's), then its trial with a time limit (``server.exercises``). Checked
        whole before anything is sent; the settings stay after the trial."""
        from server import training

        assert msg.exercise is not None
        try:
            ex = training.exercise_of(self.store, msg.exercise)
        except UnknownExercise:
            raise BadMessage(
                f"unknown exercise {msg.exercise!r} (GET /exercises lists them)", code="unknown_exercise"
            ) from None
        if msg.task is not None and msg.task != ex.task:
            raise BadMessage(f"exercise {ex.name!r} is task {ex.task!r}, not {msg.task!r} (leave task out)")
        if ex.task == "cube" and "wooden_cube" not in self.present:
            raise BadMessage(f"exercise {ex.name!r} needs the wooden_cube on the table (reset with it in objects)")
        # the exercise is the whole condition: every tunable at its default, then the exercise's
        # (not on top of the session's: a previous exercise's switches must not carry over)
        tuning = tuning_mod.validate(tuning_mod.defaults(), dict(ex.tuning))
        cmds: list[Any] = []
        dataset = (ex.dataset, None) if ex.dataset is not None else self._datasets.get(ex.mode)
        demos = self._demonstrations(ex.mode, dataset, tuning) if MODES[ex.mode].needs_demonstrations else None
        if demos is not None:
            cmds.append(SetDemonstrations(demos))
            cmds += self._kept_commands(demos)
        if ex.seed is not None:  # its layout, fresh (objects a previous trial moved are put back)
            cmds.append(P.Reset(type="reset", seed=ex.seed))
        if ex.mode != self._mode_name:
            cmds.append(P.Mode(type="mode", mode=ex.mode))
        if tuning != self.tuning:
            cmds.append(SetTuning(dict(tuning)))
        start = msg.model_copy(update={"task": ex.task})
        cmds.append(StartExercise(start, exercise=ex.name, time_limit_s=ex.time_limit_s))
        if crashed:
            self._restart()
        for cmd in cmds:
            self._send(("cmd", cmd))
        self._last_cmd_wall = time.monotonic()
        self.tuning = tuning
        self._mode_name = ex.mode
        if demos is not None:
            self._demos = demos
            if dataset is not None:
                self._datasets[ex.mode] = dataset
        if ex.seed is not None:
            self.seed = int(ex.seed)
            if any(self.bin_offset_m):  # the exercise's reset puts the bin back
                self.bin_offset_m = (0.0, 0.0)
                self.regions = scene_regions(self.scene)

    # ------------------------------------------------------------------ stepping
    def step(self, client_id: str | None, n: int) -> Snapshot:
        """Lockstep: apply the queued commands, advance ``n`` ticks, return the last snapshot."""
        self._check_step(n)
        try:
            self._cell.step(n)
        except CellGone:
            raise self._crashed() from None
        return self.snapshot()

    def _check_step(self, n: int) -> None:
        if self.clock != "lockstep":
            raise WrongClock(f"step is only allowed in a lockstep session; this one is {self.clock!r}")
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 100_000:
            raise BadMessage("step n must be an integer in 1..100000")

    async def step_async(self, client_id: str | None, n: int) -> Snapshot:
        """:meth:`step` from an event loop (the websocket's ``step``): the cell's reply wakes the
        loop directly, with no worker thread in between."""
        self._check_step(n)
        try:
            await self._cell.step_async(n)
        except CellGone:
            raise self._crashed() from None
        return self.snapshot()

    def snapshot(self) -> Snapshot:
        """The latest snapshot, with the session's view (controller, perception, plan, trials)."""
        cell = self._cell
        try:
            v = cell.buf.version()
        except (ValueError, TypeError):  # the buffer was released: keep the last one
            v = -1
        key = (id(cell), v, self._controller, self._perception.seq, id(self._plan), self._trial_seq)
        cached = self._snap_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        try:
            base = cell.snapshot()
        except CellGone:
            if self._last_snap is not None:
                return self._last_snap
            raise CellCrashed(f"session {self.id!r}: the cell has no snapshot") from None
        snap = dataclasses.replace(
            base,
            controller=self._controller,
            perception=self._perception,
            plan=self._plan if _has_plan(base) else None,
            trial_seq=self._trial_seq,
            trial_summary=self._trial_summary,
        )
        self._snap_cache = (key, snap)
        self._last_snap = snap
        return snap

    # ------------------------------------------------------------------ perception
    @property
    def perception_state(self) -> PerceptionState:
        return self._perception

    def request_scan(self) -> None:
        """Scan now (realtime: in the cell's worker process; otherwise synchronously, returning when done)."""
        with self._ctl_lock:
            self._scan_wanted = True
            try:
                if self.clock == "realtime":
                    self._cell.send(("cmd", P.Scan(type="scan")))
                else:
                    self._cell.now(P.Scan(type="scan"))
            except CellGone:
                raise CellCrashed(f"session {self.id!r}: the cell process is not running") from None

    def _check_objects(self, names: tuple[str, ...]) -> tuple[str, ...]:
        known = [o.name for o in self.scene.objects]
        bad = [n for n in names if n not in known]
        if bad:
            raise UnknownObject(f"unknown object(s) {', '.join(map(repr, bad))}; objects: {', '.join(known)}")
        if len(set(names)) != len(names):
            raise BadMessage("objects lists a name twice")
        return tuple(n for n in known if n in names)  # scene order

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        snap = self.snapshot()
        return {
            "id": self.id,
            "scene": self.scene.name,
            "clock": self.clock,
            "seed": self.seed,
            "owner": self.owner,
            "mode": snap.mode,
            "status": self.status,
            "tick": snap.tick,
            "t": snap.t,
            "clients": len(self._clients),
            "controlled": self._controller is not None,
            "health": {**snap.health.to_wire(), "run": dict(snap.health.run)},
            "loop_alive": self._cell.alive if self.clock != "lockstep" else None,
            "trials": len(self.trial_summaries),
            "trial": {**snap.trial.to_wire(), **(self._live_trial or {}), "t": snap.t} if snap.trial.active else None,
            "objects": list(self.present),
            "regions": self.regions,
            "perception": self._perception.wire_status(),
            "processes": {"cell": self._cell.pid, "worker": self._cell.worker_pid, **self._cell.info},
            "idle_s": self.idle_s(),
        }


def _watch(ref: weakref.ref[Session], stop: threading.Event) -> None:
    while not stop.wait(WATCHDOG_PERIOD_S):
        s = ref()
        if s is None:
            return
        s._check_watchdog()
        del s


def _stop_cells(cells: list[CellProcess], stop: threading.Event) -> None:
    stop.set()
    for c in cells:
        c.stop("session_closed")


def _has_plan(snap: Snapshot) -> bool:
    return MODES[snap.mode].has_plan if snap.mode in MODES else False
