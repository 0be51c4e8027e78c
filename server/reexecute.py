"""Re-execution of a recorded trial: its start state and its recorded inputs, run again in a lockstep cell.

A trial's record holds every input the tick consumed (``docs/records.md``): each applied command
at its tick, each slow-work result the tick applied, at its tick. With the cell's whole state at
the trial's start (the ``cell_state`` blob, :func:`capture`), those inputs give the trial's states
again, tick for tick, whatever clock recorded it:

- **the start state.** :func:`capture` pickles the cell's own state (the master, the hand, the
  mode with its filters and plans, the camera arm's tracker, the perception's grasp set, the
  trial's metrics so far, the flags, the tuning) with the things that are not state by reference
  (the scene and its models, the job runner, the meter, the recording), plus MuJoCo's integration
  state (``mj_getState``) and the few derived arrays a tick reads before its first step;
- **the inputs.** :func:`reexecute` restores that state into a fresh lockstep cell, queues each
  recorded command before the tick it was applied in, and gives the cell a :class:`ReplayJobs`
  runner: slow work is not run again; each recorded result is applied where the recording applied
  it: in the ``submit`` that asked for it (``fast``, ``lockstep``: synchronous jobs) or at the
  start of its tick (``realtime``: results from the worker, at most one in flight per kind, so
  a job due while one is in flight is skipped, as it was);
- **the states.** The re-executed cell records its trial as the original cell did (the same
  row builder); :class:`Report` compares the two records' rows, segment by segment, bit for bit.

Scan progress reports are not recorded (a trial never starts while a scan runs); they are not
replayed.
"""

from __future__ import annotations

import io
import logging
import pickle
import tempfile
import threading
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

import scenes
from records.reader import Record, read_blobs, read_record
from server import protocol as P
from server.demonstrations import DemonstrationSet
from server.errors import ServerFault
from server.jobs import Job, JobRunner

if TYPE_CHECKING:
    from server.cell import Cell

logger = logging.getLogger(__name__)

CELL_STATE = "cell_state"  # the blob's kind
STATE_VERSION = 1
#: the cell's attributes that are not its state (its host's, its outputs', or rebuilt by the cell)
NOT_STATE = frozenset(
    {
        "spec",
        "id",
        "clock",
        "data_dir",
        "owner_pid",
        "recording",
        "records_trials",
        "_recording_status",
        "_failure_reported",
        "jobs",
        "_inbox",
        "meter",
        "events",
        "trial_summaries",
        "_trial_summary",
        "_trial_seq",
        "_packer",
        "_unpacker",
        "_packs",
        "_snap_cached",
        "_plan_sent",
        "_perception_seq",
        "_plan_key",
        "_plan_msg",
    }
)
#: MuJoCo's derived arrays a tick may read before it steps (the rest comes from ``mj_setState``)
DERIVED = ("xpos", "xquat", "xmat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat")
INTEGRATION = int(mujoco.mjtState.mjSTATE_INTEGRATION)


class ReexecutionFailed(ServerFault):
    """A record cannot be re-executed (no start state, or it diverged from its inputs)."""


# ====================================================================== capture


def _references(cell: Cell) -> dict[int, tuple[str, ...]]:
    """What the state refers to but does not own: pickled by name (``persistent_id``)."""
    scene = cell.scene
    refs: dict[int, tuple[str, ...]] = {
        id(scene): ("scene",),
        id(scene.mj_model): ("mj_model",),
        id(cell.sim.data): ("mj_data",),
        id(cell.sim.pin_data): ("pin_data",),
        id(cell.jobs): ("jobs",),
        id(cell.meter): ("meter",),
    }
    for name in ("gripper_arm", "camera_arm"):
        arm = getattr(scene, name)
        refs[id(arm)] = ("arm", name)
        refs[id(arm.model)] = ("pin_model", name)
    for i, o in enumerate(scene.objects):
        refs[id(o)] = ("object", str(i))
    if cell.recording is not None:
        refs[id(cell.recording)] = ("recording",)
    return refs


class _Capturer(pickle.Pickler):
    """Pickles the references by name. ``reducer_override`` rather than ``persistent_id``: the
    pickler does not call it for ints, floats, strings and plain containers (``persistent_id`` is
    called for every object: half the capture's time, on the tick)."""

    def __init__(self, file: io.BytesIO, refs: dict[int, tuple[str, ...]]) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._refs = refs

    def reducer_override(self, obj: Any) -> Any:
        ref = self._refs.get(id(obj))
        return NotImplemented if ref is None else (_reference, ref)


_RESTORING = threading.local()  # the cell a restore() in this thread is filling


def _reference(*ref: str) -> Any:
    """A reference of a captured state, resolved against the cell being restored (:func:`restore`)."""
    cell = getattr(_RESTORING, "cell", None)
    if cell is None:
        raise pickle.UnpicklingError("a cell state refers to its cell's scene and runner: read it with restore()")
    return _resolve(cell, ref)


def capture(cell: Cell) -> bytes:
    """The cell's whole state now, pickled (the ``cell_state`` blob of a trial's start)."""
    d = cell.sim.data
    phys = np.empty(mujoco.mj_stateSize(cell.sim.model, INTEGRATION))
    mujoco.mj_getState(cell.sim.model, d, phys, INTEGRATION)
    payload = {
        "version": STATE_VERSION,
        "state": {k: v for k, v in cell.__dict__.items() if k not in NOT_STATE},
        "in_flight": cell.jobs.in_flight(),
        "mj_state": phys,
        "derived": {name: np.array(getattr(d, name)) for name in DERIVED},
    }
    buf = io.BytesIO()
    _Capturer(buf, _references(cell)).dump(payload)
    return buf.getvalue()


def _resolve(cell: Cell, pid: tuple[str, ...]) -> Any:
    """The object a captured reference names, in ``cell`` (a fresh cell of the same scene)."""
    scene = cell.scene
    kind = pid[0]
    if kind == "scene":
        return scene
    if kind == "mj_model":
        return scene.mj_model
    if kind == "mj_data":
        return cell.sim.data
    if kind == "pin_data":
        return cell.sim.pin_data
    if kind == "jobs":
        return cell.jobs
    if kind == "meter":
        return cell.meter
    if kind == "arm":
        return getattr(scene, pid[1])
    if kind == "pin_model":
        return getattr(scene, pid[1]).model
    if kind == "object":
        return scene.objects[int(pid[1])]
    if kind == "recording":
        return None  # the re-execution opens its own
    raise pickle.UnpicklingError(f"unknown reference {pid!r} in a cell state")


def restore(cell: Cell, data: bytes) -> dict[str, Any]:
    """Put a :func:`capture` into ``cell`` (a fresh cell of the same scene); returns the jobs in flight."""
    _RESTORING.cell = cell
    try:
        payload = pickle.loads(data)
    finally:
        _RESTORING.cell = None
    if payload.get("version") != STATE_VERSION:
        raise ReexecutionFailed(f"cell state version {payload.get('version')!r}; this console reads {STATE_VERSION}")
    sim = cell.sim
    mujoco.mj_setState(sim.model, sim.data, np.asarray(payload["mj_state"], dtype=np.float64), INTEGRATION)
    for name, a in payload["derived"].items():
        getattr(sim.data, name)[...] = a
    cell.__dict__.update(payload["state"])
    in_flight: dict[str, Any] = payload["in_flight"]
    return in_flight


# ====================================================================== the recorded slow work


class ReplayJobs(JobRunner):
    """A job runner that runs nothing: it applies the recorded results where they were applied.

    ``results[(tick, kind)]``: the results of ``kind`` applied at ``tick``, in order. ``sync``:
    the recording's jobs were synchronous (``fast``, ``lockstep``), so a result is applied inside
    the ``submit`` that asked for it; otherwise (``realtime``) at the start of its tick, by
    :meth:`poll`, to the job in flight of its kind.
    """

    def __init__(
        self,
        results: dict[tuple[int, str], deque[tuple[Any, bytes]]],
        *,
        sync: bool,
        tick: Callable[[], int],
        recording: Callable[[], bool] = lambda: True,
    ) -> None:
        super().__init__(None)
        self._results = results
        self._sync = sync
        self._tick = tick
        self._recording = recording  # False once the trial ended (the rest of its last tick asks for no result)

    def _next(self, kind: str) -> tuple[Any, bytes] | None:
        q = self._results.get((self._tick(), kind))
        return q.popleft() if q else None

    def _apply(self, kind: str, got: tuple[Any, bytes], on_result: Callable[[Any], None]) -> None:
        result, data = got
        self.applied += 1
        if self.on_applied is not None:
            self.on_applied(kind, result, data)
        on_result(result)

    def submit(
        self,
        job: Job,
        on_result: Callable[[Any], None],
        on_progress: Callable[[Any], None] | None = None,
    ) -> bool:
        self.submitted += 1
        if not self._recording():
            return False
        if self._sync:
            got = self._next(job.kind)
            if got is None:
                raise ReexecutionFailed(f"tick {self._tick()}: a {job.kind!r} job the recording has no result for")
            self._apply(job.kind, got, on_result)
            return True
        if not self.track(job.kind, on_result, on_progress):
            self.skipped += 1
            return False
        return True

    def poll(self) -> None:
        if self._sync:
            return
        tick = self._tick()
        for (t, kind), q in self._results.items():
            while t == tick and q:
                on_result = self.settle(kind)
                if on_result is None:
                    raise ReexecutionFailed(f"tick {tick}: a recorded {kind!r} result with no job in flight")
                self._apply(kind, q.popleft(), on_result)

    def left(self) -> int:
        return sum(len(q) for q in self._results.values())


# ====================================================================== re-execution


@dataclass(frozen=True)
class Report:
    """How a re-execution compares with its record (``POST /trials/{id}/reexecute``, ``cli reexecute``)."""

    trial_id: str
    clock: str  # the clock the trial was recorded in
    ticks: int  # rows compared
    segments: int
    identical: bool  # every row of every segment equal, bit for bit, and the same end
    max_abs_diff: float  # over every compared number (0 when identical)
    first_divergence: dict[str, Any] | None  # {"tick", "column"} of the first unequal number
    end_reason: str | None  # the original's
    reexecuted_end_reason: str | None
    commands: int  # recorded commands applied again
    job_results: int  # recorded slow-work results applied again

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _command(d: dict[str, Any]) -> Any:
    from server import cell as cell_mod

    t = d.get("type")
    if t == "SetControlled":
        return cell_mod.SetControlled(bool(d["controlled"]))
    if t == "SetWatchdog":
        return cell_mod.SetWatchdog(bool(d["hold"]))
    if t == "SetTuning":
        return cell_mod.SetTuning(dict(d["tuning"]))
    if t == "SetDemonstrations":
        d = d["demos"]
        demos = DemonstrationSet(
            S=np.asarray(d["S"], dtype=float),
            X=np.asarray(d["X"], dtype=float),
            durations_s=np.asarray(d["durations_s"], dtype=float),
            trial_ids=tuple(d["trial_ids"]),
            version=str(d["version"]),
            dataset=d.get("dataset"),
        )
        return cell_mod.SetDemonstrations(demos)
    if t == "StartExercise":
        start = P.recorded_message(d["start"])
        if not isinstance(start, P.TrialStart):
            raise ReexecutionFailed(f"a recorded exercise start holds a {type(start).__name__}")
        return cell_mod.StartExercise(start, str(d["exercise"]), float(d["time_limit_s"]))
    return P.recorded_message(d)


def _end_reason(rec: Record) -> str | None:
    for _tick, kind, data in reversed(rec.events):
        if kind == "trial_end":
            return str(data.get("reason"))
    return None


def _compare(a: Record, b: Record) -> tuple[int, float, dict[str, Any] | None]:
    n, worst = 0, 0.0
    first: dict[str, Any] | None = None
    if len(a.segments) != len(b.segments):
        first = {"tick": None, "column": f"{len(a.segments)} segments recorded, {len(b.segments)} re-executed"}
    for sa, sb in zip(a.segments, b.segments, strict=False):
        if sa.columns != sb.columns or sa.mode != sb.mode:
            first = first or {"tick": int(sa.tick0), "column": f"segment {sa.index}: other columns or mode"}
            continue
        m = min(len(sa.ticks), len(sb.ticks))
        if len(sa.ticks) != len(sb.ticks):
            rows = f"segment {sa.index}: {len(sa.ticks)} rows recorded, {len(sb.ticks)} re-executed"
            first = first or {"tick": int(sa.tick0) + m, "column": rows}
        if m == 0:
            continue
        if not np.array_equal(sa.ticks[:m], sb.ticks[:m]):
            first = first or {"tick": int(sa.ticks[0]), "column": "tick"}
        va, vb = sa.values[:m].astype(np.float64), sb.values[:m].astype(np.float64)
        same = (va == vb) | (np.isnan(va) & np.isnan(vb))
        n += m
        if not same.all():
            r, c = np.argwhere(~same)[0]
            first = first or {"tick": int(sa.ticks[r]), "column": sa.columns[c]}
            diff = np.abs(va - vb)[~same]
            worst = max(worst, float(np.nanmax(diff)) if np.isfinite(diff).any() else float("inf"))
    return n, worst, first


def reexecute(path: Path, scene: scenes.Scene | None = None, *, work_dir: Path | None = None) -> Report:
    """Re-execute the trial recorded at ``path`` in a lockstep cell and compare the states (module docstring)."""
    from server.cell import Cell, CellSpec
    from server.recording import TrialRecording

    path = Path(path)
    original = read_record(path)
    meta = original.meta
    blobs = read_blobs(path)
    starts = [data for head, data in blobs if head["kind"] == CELL_STATE]
    if not starts:
        raise ReexecutionFailed(f"trial {meta.get('id')!r}: its record has no start state (an older console's)")
    tick0 = int(meta["tick0"])
    results: dict[tuple[int, str], deque[tuple[Any, bytes]]] = defaultdict(deque)
    n_results = 0
    for head, data in blobs:
        if head["kind"] == "job":
            results[(int(head["tick"]), str(head["info"]["job"]))].append((pickle.loads(data), data))
            n_results += 1
    from server.cell import KEPT_BLOB, SetKept

    kept: dict[int, deque[tuple[str, bytes]]] = defaultdict(deque)  # SetKept's bytes, by tick
    for head, data in blobs:
        if head["kind"] == KEPT_BLOB:
            kept[int(head["tick"])].append((str(head["info"]["mode"]), data))
    commands: dict[int, list[Any]] = defaultdict(list)
    n_commands = 0
    for tick, kind, data in original.events:
        if kind == "command":
            if data.get("type") == "SetKept":
                if not kept[int(tick)]:
                    raise ReexecutionFailed(f"the record's SetKept at tick {tick} has no bytes beside it")
                commands[int(tick)].append(SetKept(*kept[int(tick)].popleft()))
            else:
                commands[int(tick)].append(_command(data))
            n_commands += 1
    scene = scene if scene is not None else scenes.load(str(meta["scene"]))
    own_dir = tempfile.TemporaryDirectory(prefix="reexecute-") if work_dir is None else None
    out_dir = Path(own_dir.name) if own_dir is not None else Path(work_dir)  # type: ignore[arg-type]
    try:
        cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", session_id="reexecute", data_dir=out_dir))
        box: list[Any] = [None]  # the re-execution's recording, once opened
        jobs = ReplayJobs(
            results,
            sync=str(meta.get("clock")) != "realtime",
            tick=lambda: cell.tick_count,
            recording=lambda: box[0] is None or cell.recording is box[0],
        )
        jobs.on_applied = cell.on_job_applied
        cell.jobs = jobs  # before the restore: the state's references to the runner become this one
        jobs.restore_in_flight(restore(cell, starts[0]))
        if cell.tick_count != tick0 or cell.trial is None:
            raise ReexecutionFailed(f"the start state is at tick {cell.tick_count}, the record starts at {tick0}")
        rec_path = out_dir / f"{meta['id']}-reexecuted.tcr"
        again = {**meta, "id": f"{meta['id']}-reexecuted", "record": str(rec_path), "reexecutes": meta["id"]}
        recording = TrialRecording(cell, str(again["id"]), rec_path, again, cell.mode_output)
        cell.recording = box[0] = recording
        last = max((int(s.ticks[-1]) for s in original.segments if len(s.ticks)), default=tick0)
        end_tick = max([last, *commands.keys()]) + 1
        while cell.recording is recording and cell.tick_count <= end_tick:
            for cmd in commands.pop(cell.tick_count, ()):
                cell.submit(cmd)
            cell.tick()
        if cell.recording is recording:  # the record ended without its end (interrupted): end it here
            cell.close("interrupted")
        recording.recorder.wait_closed()
        again_rec = read_record(rec_path)
        n, worst, first = _compare(original, again_rec)
        end_a, end_b = _end_reason(original), _end_reason(again_rec)
        identical = first is None and end_a == end_b
        if end_a != end_b and first is None:
            first = {"tick": None, "column": f"end reason {end_a!r} recorded, {end_b!r} re-executed"}
        return Report(
            trial_id=str(meta["id"]),
            clock=str(meta.get("clock")),
            ticks=n,
            segments=len(original.segments),
            identical=identical,
            max_abs_diff=worst,
            first_divergence=first,
            end_reason=end_a,
            reexecuted_end_reason=end_b,
            commands=n_commands,
            job_results=n_results,
        )
    finally:
        if own_dir is not None:
            own_dir.cleanup()


def main(argv: list[str] | None = None) -> int:
    """``python -m server.reexecute RECORD``: the report as one JSON line (the API runs this in a process
    of its own: a 60 s trial is about 60,000 ticks of compute). Exit 0 identical, 1 different, 2 refused."""
    import json
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m server.reexecute RECORD.tcr", file=sys.stderr)
        return 2
    # the module by its name, not as __main__: a captured state refers to server.reexecute's functions
    from server import reexecute as module

    try:
        rep = module.reexecute(Path(args[0]))
    except (module.ReexecutionFailed, OSError) as e:
        print(json.dumps({"error": str(e)}))
        return 2
    print(json.dumps(rep.to_json()))
    return 0 if rep.identical else 1


__all__ = ["CELL_STATE", "ReexecutionFailed", "ReplayJobs", "Report", "capture", "main", "reexecute", "restore"]


if __name__ == "__main__":
    raise SystemExit(main())
