"""Run the two experiments of seed 001 §4 with virtual subjects, over the websocket API.

One trial is one fresh session on a seeded object layout, created through the REST API
(``clock="lockstep"``: reproducible; or ``"fast"``), its mode set by a ``mode`` message,
``trial_start`` with the experiment's task, and a :class:`~study.operator_model.VirtualOperator`
that works until the server's ``trial`` summary arrives (success) or the trial times out (then
``trial_stop`` and the summary of the stopped trial). The metrics are the server's
(``server/metrics.py``: completion time, linear path, angular motion), the counts (retries,
corrections, clutches) the operator's.

Design (seed 001 §4.3.1, §4.4.1):

- **Experiment #1** (``exp1``): the wooden cube alone on the table (``objects=["wooden_cube"]``),
  task ``cube``, conditions T (``teleop``), SF (``fixed``), SH (``guided``).
- **Experiment #2** (``exp2``): the four objects, task ``all``, conditions T and SH.
- ``subjects`` virtual subjects (15 in the paper), ``reps`` repetitions per condition (2), the
  order of a subject's trials shuffled (seeded, per subject). The same subject ``i`` takes part
  in both experiments.
- The object layout of repetition ``r`` of subject ``i`` is the same in every condition (the
  conditions are compared on the same scenes, like a blocked design); layouts differ between
  subjects and repetitions.

Seeds: from the study seed ``S`` only, through ``numpy.random.default_rng`` entropy lists —
subject parameters ``[S, 1, i]``, trial order ``[S, 2, e, i]``, layout ``[S, 3, e, i, r]``,
operator noise ``[S, 4, e, i, c, r]`` (``e`` experiment, ``c`` condition index). A lockstep study
is therefore the same whatever the number of workers or their scheduling.

Parallelism: ``workers`` processes (``concurrent.futures.ProcessPoolExecutor``, spawn), each of
which starts its **own** console as a child process on first use
(:class:`~study.console.ConsoleProcess`: ``python -m server.cli serve --headless``), so trials
do not share one console's processes; with ``url`` all workers use that console instead. The
harness is a client: it talks to the console only through ``server.client`` (the bin and the
master workspace come in the ``hello``'s ``regions``). Before the trials the conditions' modes
are checked on the console the first trials use. With ``ray_address`` the same trial function
runs as Ray tasks (``pip install -e .[ray]``; Ray is imported only then), each Ray worker process
with its own console. Results go to ``results.jsonl`` as trials finish (a rerun with the same
configuration resumes from it), then ``results.csv`` and ``results.json``.
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import contextlib
import csv
import json
import multiprocessing
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from server.client import ClientError, ConsoleClient
from study.console import ConsoleProcess
from study.errors import ModeUnavailable, StudyError
from study.operator_model import SceneView, VirtualOperator, draw_subject

__all__ = [
    "CONDITION_MODES",
    "EXPERIMENTS",
    "Experiment",
    "ModeUnavailable",
    "StudyConfig",
    "StudyError",
    "TrialSpec",
    "check_modes",
    "load_results",
    "plan_trials",
    "run_study",
    "run_trial",
    "write_results",
]

#: Condition label (seed 001 §4.3.1) → server mode.
CONDITION_MODES: dict[str, str] = {"T": "teleop", "SF": "fixed", "SH": "guided"}

RESULT_FIELDS = (
    "experiment",
    "subject",
    "condition",
    "mode",
    "rep",
    "order",
    "layout_seed",
    "success",
    "reason",
    "completion_time_s",
    "linear_path_m",
    "angular_motion_rad",
    "mean_operator_force_N",
    "peak_operator_force_N",
    "clutched_s",
    "in_bin",
    "retries",
    "grasp_attempts",
    "corrections",
    "looks",
    "clutches",
    "stiffenings",
    "picks",
    "sim_time_s",
    "wall_s",
    "scan_wall_s",
    "n_candidates",
    "objects_on_table",
    "errors",
    "session",
)


@dataclass(frozen=True)
class Experiment:
    """One experiment of seed 001 §4: task, objects on the table, conditions, trial timeout (s)."""

    name: str
    task: str
    objects: tuple[str, ...] | None
    conditions: tuple[str, ...]
    timeout_s: float
    description: str


EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment(
        "exp1", "cube", ("wooden_cube",), ("T", "SF", "SH"), 90.0, "seed 001 §4.3: pick one object (cube) into the bin"
    ),
    "exp2": Experiment("exp2", "all", None, ("T", "SH"), 240.0, "seed 001 §4.4: pick four objects into the bin"),
}
_EXP_INDEX = {"exp1": 1, "exp2": 2}


@dataclass(frozen=True)
class TrialSpec:
    """Everything one trial needs (picklable; reproducible from its fields)."""

    experiment: str
    subject: int
    condition: str
    rep: int
    order: int
    study_seed: int
    layout_seed: int
    task: str
    objects: tuple[str, ...] | None
    timeout_s: float
    clock: str = "lockstep"
    scene: str = "romans_cell"

    @property
    def mode(self) -> str:
        return CONDITION_MODES[self.condition]

    @property
    def key(self) -> str:
        return f"{self.experiment}/s{self.subject:02d}/{self.condition}/r{self.rep}"

    def operator_entropy(self) -> list[int]:
        e = _EXP_INDEX[self.experiment]
        c = list(CONDITION_MODES).index(self.condition)
        return [self.study_seed, 4, e, self.subject, c, self.rep]


@dataclass(frozen=True)
class StudyConfig:
    """A study: which experiment, how many subjects and repetitions, the seed and the clock."""

    experiment: str
    subjects: int = 15
    reps: int = 2
    seed: int = 0
    clock: str = "lockstep"
    scene: str = "romans_cell"
    timeout_s: float | None = None  # None: the experiment's default
    conditions: tuple[str, ...] | None = None  # None: the experiment's conditions

    def __post_init__(self) -> None:
        if self.experiment not in EXPERIMENTS:
            raise StudyError(f"unknown experiment {self.experiment!r}; experiments: {', '.join(EXPERIMENTS)}")
        if self.subjects < 1 or self.reps < 1:
            raise StudyError(f"subjects and reps must be >= 1, got {self.subjects} and {self.reps}")
        if self.seed < 0:
            raise StudyError(f"seed must be >= 0, got {self.seed}")
        if self.clock not in ("lockstep", "fast"):
            raise StudyError(f"clock must be 'lockstep' (reproducible) or 'fast', got {self.clock!r}")
        bad = [c for c in (self.conditions or ()) if c not in CONDITION_MODES]
        if bad:
            raise StudyError(f"unknown condition(s) {bad}; conditions: {', '.join(CONDITION_MODES)}")

    @property
    def exp(self) -> Experiment:
        return EXPERIMENTS[self.experiment]

    @property
    def condition_list(self) -> tuple[str, ...]:
        return self.conditions or self.exp.conditions


def plan_trials(config: StudyConfig) -> list[TrialSpec]:
    """All trials of a study, subject by subject in each subject's (seeded, shuffled) order."""
    exp = config.exp
    e = _EXP_INDEX[exp.name]
    timeout = config.timeout_s if config.timeout_s is not None else exp.timeout_s
    specs: list[TrialSpec] = []
    for i in range(config.subjects):
        cells = [(c, r) for c in config.condition_list for r in range(config.reps)]
        order = np.random.default_rng([config.seed, 2, e, i]).permutation(len(cells))
        for pos, idx in enumerate(order):
            c, r = cells[int(idx)]
            layout = int(np.random.default_rng([config.seed, 3, e, i, r]).integers(1, 2**31 - 1))
            specs.append(
                TrialSpec(
                    experiment=exp.name,
                    subject=i,
                    condition=c,
                    rep=r,
                    order=pos,
                    study_seed=config.seed,
                    layout_seed=layout,
                    task=exp.task,
                    objects=exp.objects,
                    timeout_s=float(timeout),
                    clock=config.clock,
                    scene=config.scene,
                )
            )
    return specs


# ----------------------------------------------------------------------------------------
# one trial
# ----------------------------------------------------------------------------------------


def _create_session(client: ConsoleClient, spec: TrialSpec) -> tuple[str, bool]:
    """Create the trial's session; returns (id, objects applied). Falls back for servers without ``objects``."""
    try:
        return client.create_session(
            scene=spec.scene, clock=spec.clock, seed=spec.layout_seed, objects=spec.objects
        ), True
    except ClientError as e:
        if spec.objects is None or e.code != "bad_message" or "objects" not in e.message:
            raise
    return client.create_session(scene=spec.scene, clock=spec.clock, seed=spec.layout_seed), False


def _set_mode(conn: Any, mode: str) -> None:
    try:
        conn.mode(mode)
    except ClientError as e:
        if e.code == "unknown_mode":
            raise ModeUnavailable(
                f"this server has no mode {mode!r} ({e.message}); the conditions need "
                f"{', '.join(f'{k}={v}' for k, v in CONDITION_MODES.items())}"
            ) from None
        raise


def _wait_perception(conn: Any, timeout_s: float = 900.0) -> dict[str, Any]:
    """Wait until the scan and the grasp candidates are ready (modes fixed and guided need them).

    Lockstep: the tick that applies the ``mode`` runs the scan synchronously, so step one tick
    at a time until the ``grasps`` message with status ``ready`` (or ``failed``) has arrived.
    A session whose perception stays ``none`` is asked to ``scan``.
    """
    deadline = time.monotonic() + timeout_s
    asked = False
    conn.subscribe(30)
    while True:
        g = conn.grasps
        if g is not None and g.get("status") in ("ready", "failed"):
            return dict(g)
        st = conn.step(1, timeout=timeout_s) if conn.clock == "lockstep" else conn.request_state()
        status = (st.get("perception") or {}).get("status")
        if status == "none" and not asked:
            conn.scan()
            asked = True
        if time.monotonic() > deadline:
            raise StudyError(f"no grasp candidates within {timeout_s:.0f} s (perception status {status!r})")
        if conn.clock != "lockstep":
            time.sleep(0.05)


def run_trial(spec: TrialSpec, url: str, *, token: str | None = None) -> dict[str, Any]:
    """Run one trial on the server at ``url``; returns its result record (``RESULT_FIELDS`` + ``record``).

    Raises:
        ModeUnavailable: the server lacks the condition's mode.
    """
    t0 = time.perf_counter()
    client = ConsoleClient(url, token, timeout=600.0)
    sid, objects_applied = _create_session(client, spec)
    scan_wall = 0.0
    n_cands: int | None = None
    try:
        with client.connect(sid) as conn:
            conn.take_control()
            if spec.mode != "teleop":
                _set_mode(conn, spec.mode)
                if spec.mode in ("guided", "fixed"):
                    ts = time.perf_counter()
                    grasps = _wait_perception(conn)
                    scan_wall = time.perf_counter() - ts
                    n_cands = len(grasps.get("candidates", []))
                if spec.mode == "fixed" and spec.objects and len(spec.objects) == 1:
                    conn.select_object(spec.objects[0])
            view = SceneView.from_scene(spec.scene, conn.regions)
            params = draw_subject(np.random.default_rng([spec.study_seed, 1, spec.subject]))
            rng = np.random.default_rng(spec.operator_entropy())
            task_objects = spec.objects if spec.objects is not None else None
            if spec.task == "cube":
                task_objects = ("wooden_cube",)
            op = VirtualOperator(
                conn, params, rng, view, mode=spec.mode, task_objects=task_objects, timeout_s=spec.timeout_s
            )
            conn.trial_start(spec.task)
            op.start()
            report = op.run()
            summary = report.summary
            if summary is None:
                conn.trial_stop()
                (conn.step(1) if conn.clock == "lockstep" else conn.request_state())
                summary = conn.trials[-1] if conn.trials else {}
            objects_on_table = sorted(op.state["objects"])
    finally:
        with contextlib.suppress(ClientError):
            client.delete_session(sid)
    reason = "timeout" if report.timed_out else str(summary.get("reason"))
    rec: dict[str, Any] = {
        "experiment": spec.experiment,
        "subject": spec.subject,
        "condition": spec.condition,
        "mode": summary.get("mode", spec.mode),
        "rep": spec.rep,
        "order": spec.order,
        "layout_seed": spec.layout_seed,
        "success": bool(summary.get("success", False)) and not report.timed_out,
        "reason": reason,
        "completion_time_s": summary.get("completion_time_s"),
        "linear_path_m": summary.get("linear_path_m"),
        "angular_motion_rad": summary.get("angular_motion_rad"),
        "mean_operator_force_N": summary.get("mean_operator_force_N"),
        "peak_operator_force_N": summary.get("peak_operator_force_N"),
        "clutched_s": summary.get("clutched_s"),
        "in_bin": ";".join(summary.get("in_bin", []) or []),
        "retries": report.retries,
        "grasp_attempts": report.grasp_attempts,
        "corrections": report.corrections,
        "looks": report.looks,
        "clutches": report.clutches,
        "stiffenings": report.stiffenings,
        "picks": report.picks,
        "sim_time_s": report.sim_time_s,
        "wall_s": time.perf_counter() - t0,
        "scan_wall_s": scan_wall,
        "n_candidates": n_cands,
        "objects_on_table": ";".join(objects_on_table) + ("" if objects_applied else " (objects not supported)"),
        "errors": ";".join(report.errors),
        "session": sid,
        "record": summary.get("record"),
    }
    return rec


# ----------------------------------------------------------------------------------------
# workers
# ----------------------------------------------------------------------------------------

_WORKER: dict[str, ConsoleProcess] = {}


def _local_console() -> ConsoleProcess:
    """This process's own console (started on first use, stopped at exit or by :func:`stop_local_console`)."""
    console = _WORKER.get("console")
    if console is not None and not console.alive():  # it died: reap it, start another
        stop_local_console()
        console = None
    if console is None:
        atexit.unregister(stop_local_console)  # registered once, however often the console restarts
        atexit.register(stop_local_console)
        console = ConsoleProcess(clock="lockstep")
        console.start()
        _WORKER["console"] = console
    return console


def stop_local_console() -> None:
    """Stop this process's own console, if it runs (idempotent)."""
    console = _WORKER.pop("console", None)
    if console is not None:
        console.stop()


def worker_trial(spec: TrialSpec, url: str | None = None, keep_series: str | None = None) -> dict[str, Any]:
    """Run one trial in a worker (process pool or Ray task).

    ``url`` None: on this process's own console (:func:`_local_console`), whose per-tick series
    are then deleted (or their record files moved under ``keep_series``). Errors come back as a record with
    ``reason = "error: ..."`` so one bad trial does not stop a study — except
    :class:`ModeUnavailable`, which is raised.
    """
    own = url is None
    if own:
        console = _local_console()
        u, data = console.url, console.data_dir
    else:
        u, data = str(url), None
    try:
        rec = run_trial(spec, u)
    except ModeUnavailable:
        raise
    except Exception as e:  # noqa: BLE001 - recorded, the study goes on
        rec = {k: None for k in RESULT_FIELDS}
        rec.update(
            experiment=spec.experiment,
            subject=spec.subject,
            condition=spec.condition,
            mode=spec.mode,
            rep=spec.rep,
            order=spec.order,
            layout_seed=spec.layout_seed,
            success=False,
            reason=f"error: {type(e).__name__}: {e}",
        )
        return rec
    record = rec.pop("record", None)
    if own and record and data is not None and Path(record).resolve().is_relative_to(data.resolve()):
        path = Path(record)
        if keep_series:  # the trial's record file (records.blockfile; read it with records.reader)
            dest = Path(keep_series) / (spec.key.replace("/", "_") + path.suffix)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(path), str(dest))
        else:
            path.unlink(missing_ok=True)
    return rec


def check_modes(conditions: Iterable[str], url: str | None = None) -> None:
    """Fail early, with the list of modes, when a condition's mode is missing.

    A throw-away session of the console at ``url`` (None: this process's own console, which its
    trials then reuse) is asked: a ``mode`` message is validated before any tick runs.
    """
    needed = [CONDITION_MODES[c] for c in conditions]
    if url is None:
        url = _local_console().url
    client = ConsoleClient(url, timeout=30.0)
    sid = client.create_session(clock="lockstep", seed=0)
    try:
        with client.connect(sid) as conn:
            conn.take_control()
            for m in needed:
                if m != "teleop":
                    _set_mode(conn, m)
    finally:
        with contextlib.suppress(ClientError):
            client.delete_session(sid)


def _config_id(config: StudyConfig) -> str:
    return json.dumps(asdict(config), sort_keys=True)


def load_results(path: Path) -> list[dict[str, Any]]:
    """Records from ``results.jsonl`` / ``results.json`` / ``results.csv``."""
    path = Path(path)
    if path.is_dir():
        for name in ("results.json", "results.jsonl", "results.csv"):
            if (path / name).exists():
                return load_results(path / name)
        raise StudyError(f"no results.json, results.jsonl or results.csv in {path}")
    if path.suffix == ".jsonl":
        out = []
        for line in path.read_text().splitlines():
            if line.strip():
                d = json.loads(line)
                if "record" in d:
                    out.append(d["record"])
        return out
    if path.suffix == ".json":
        data = json.loads(path.read_text())
        return list(data["records"] if isinstance(data, dict) else data)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in list(r.items()):
            if v in ("", "None"):
                r[k] = None
            elif v in ("True", "False"):
                r[k] = v == "True"
            else:
                with contextlib.suppress(ValueError):
                    r[k] = float(v) if any(ch in v for ch in ".eE") else int(v)
    return rows


def write_results(out_dir: Path, config: StudyConfig, records: Sequence[dict[str, Any]]) -> tuple[Path, Path]:
    """``results.csv`` and ``results.json`` (config + records) under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out_dir / "results.csv", out_dir / "results.json"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(RESULT_FIELDS), extrasaction="ignore")
        w.writeheader()
        for r in records:
            w.writerow(r)
    json_path.write_text(json.dumps({"config": asdict(config), "records": list(records)}, indent=1, default=str))
    return csv_path, json_path


@dataclass
class _Progress:
    total: int
    done: int = 0
    t0: float = field(default_factory=time.perf_counter)


def _line(p: _Progress, r: dict[str, Any]) -> str:
    def f(x: Any, fmt: str) -> str:
        return format(x, fmt) if isinstance(x, (int, float)) else "—"

    return (
        f"[{p.done:>3}/{p.total}] s{int(r['subject']):02d} {r['condition']:<2} rep {r['rep']} "
        f"{'ok  ' if r.get('success') else 'FAIL'} {str(r.get('reason')):<9} "
        f"t {f(r.get('completion_time_s'), '6.2f')} s  path {f(r.get('linear_path_m'), '5.2f')} m  "
        f"ang {f(r.get('angular_motion_rad'), '5.2f')} rad  retries {r.get('retries')}  "
        f"wall {f(r.get('wall_s'), '5.1f')} s  (elapsed {time.perf_counter() - p.t0:6.0f} s)"
    )


def run_study(
    config: StudyConfig,
    out_dir: Path,
    *,
    workers: int | None = None,
    url: str | None = None,
    ray_address: str | None = None,
    keep_series: bool = False,
    progress: Callable[[str], None] | None = print,
) -> list[dict[str, Any]]:
    """Run (or resume) a study; returns its records sorted by subject, condition and repetition.

    ``workers`` processes (default: one per core) on their own consoles, or sharing ``url``; with
    ``ray_address`` (e.g. ``"auto"`` or ``"ray://host:10001"``) Ray tasks instead.

    Raises:
        ModeUnavailable: a condition's mode is missing (checked before the trials, except under
            Ray without ``url``, where the first trial of that condition raises it).
    """
    say = progress or (lambda _s: None)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    specs = plan_trials(config)
    if url is not None:
        check_modes(config.condition_list, url)
    jsonl = out_dir / "results.jsonl"
    cid = _config_id(config)
    done: dict[str, dict[str, Any]] = {}
    if jsonl.exists():
        for line in jsonl.read_text().splitlines():
            with contextlib.suppress(ValueError, KeyError):
                d = json.loads(line)
                if d["config"] == cid and not str(d["record"].get("reason", "")).startswith("error"):
                    done[d["key"]] = d["record"]
    todo = [s for s in specs if s.key not in done]
    if done:
        say(f"resuming: {len(done)} of {len(specs)} trials already in {jsonl}")
    series = str(out_dir / "series") if keep_series else None
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    prog = _Progress(total=len(todo))
    say(
        f"{config.experiment}: {config.subjects} subjects × {len(config.condition_list)} conditions "
        f"({', '.join(config.condition_list)}) × {config.reps} reps = {len(specs)} trials; "
        f"{'ray ' + ray_address if ray_address else f'{n_workers} worker(s)'}"
        f"{' on ' + url if url else ''}, clock {config.clock}, seed {config.seed}"
    )
    by_key = {s.key: s for s in specs}

    def on_result(rec: dict[str, Any]) -> None:
        spec = by_key[f"{rec['experiment']}/s{int(rec['subject']):02d}/{rec['condition']}/r{int(rec['rep'])}"]
        done[spec.key] = rec
        prog.done += 1
        with jsonl.open("a") as f:
            f.write(json.dumps({"config": cid, "key": spec.key, "record": rec}, default=str) + "\n")
        say(_line(prog, rec))

    if ray_address:
        _run_ray(todo, url, ray_address, series, on_result)
    elif n_workers <= 1 or len(todo) <= 1:
        started_here = url is None and "console" not in _WORKER
        try:
            if url is None and todo:  # on this process's console, which the trials reuse
                check_modes(config.condition_list)
            for s in todo:
                on_result(worker_trial(s, url, series))
        finally:
            if started_here:
                stop_local_console()
    else:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx) as pool:
            try:
                if url is None:  # on the first worker's console, which its trials reuse
                    pool.submit(check_modes, config.condition_list).result()
                futs = [pool.submit(worker_trial, s, url, series) for s in todo]
                for fut in cf.as_completed(futs):
                    on_result(fut.result())
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)  # the running trials finish, no new ones
                raise
    records = [done[s.key] for s in sorted(specs, key=lambda s: (s.subject, s.condition, s.rep)) if s.key in done]
    write_results(out_dir, config, records)
    return records


def _run_ray(
    specs: Sequence[TrialSpec],
    url: str | None,
    address: str,
    keep_series: str | None,
    on_result: Callable[[dict[str, Any]], None],
) -> None:
    """Fan the trials out as Ray tasks (one CPU each); each Ray worker process runs its own console."""
    try:
        import ray
    except ImportError:
        raise StudyError(
            "--ray-address needs Ray, which is not installed: pip install -e '.[ray]' (or run without --ray-address)"
        ) from None
    ray.init(address=address, ignore_reinit_error=True)
    task = ray.remote(num_cpus=1)(worker_trial)
    pending = {task.remote(s, url, keep_series): s for s in specs}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            pending.pop(ref)
            on_result(ray.get(ref))
