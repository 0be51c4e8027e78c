"""Training exercises: a task, a mode and its settings, a time limit and a scoring profile (the
training issue, item 1).

An :class:`Exercise` names

- ``task``: ``cube`` (the wooden cube into the bin) or ``all`` (every object);
- ``mode`` (``server.modes.MODE_NAMES``) and ``tuning``: tunables set for the exercise, the
  others at their defaults (``server.tuning``: the assistance switch ``assist_*``, guidance
  gains, the vibration mode …), each checked like a ``tune`` message;
- ``seed``: the cell's layout seed, or None for the session's;
- ``dataset``: for a mode that runs on recorded trials (learned, coaching), the store dataset
  whose trials it learns from (``mode {dataset}``; its latest version when the exercise starts),
  or None for every tagged trial of the scene (or the dataset the session last chose for the mode);
- ``time_limit_s``: the trial ends ``time_limit`` when it runs this long;
- the scoring profile (``server.scoring``): ``metrics`` (a :class:`~server.scoring.MetricSpec`
  per scored metric: weight, direction, safety), ``pass_level`` (overall score 0–100) and
  ``proficiency_n`` (consecutive passes that make the operator proficient).

:data:`BUILTIN` holds the seeds' conditions (seed 001 §4.3–4.4: T, SF, SH on the cube and SH on
every object; seed 000: the integral mode) and a beginner-to-advanced course, assistance first
and then without. Trainers add their own (``records.store`` keeps them; REST ``/exercises``).
:func:`parse_exercise` checks a JSON body and reports every bad field at once
(:class:`ExerciseInvalid`, a 422 over REST).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from server import tuning as tuning_mod
from server.errors import BadMessage, OutOfRange
from server.modes import MODE_NAMES, MODES
from server.scoring import MetricSpec

Task = Literal["cube", "all"]
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")
MAX_TIME_LIMIT_S = 3600.0

#: every metric a profile may score: (lower or higher is better, safety, unit, explanation)
METRICS: dict[str, tuple[bool, bool, str, str]] = {
    "completion_time_s": (False, False, "s", "time from the trial's start to its end"),
    "linear_path_m": (False, False, "m", "length of the gripper's path (economy of motion)"),
    "angular_motion_rad": (False, False, "rad", "the gripper's total rotation (economy of motion)"),
    "mean_operator_force_N": (False, False, "N", "mean of the operator's hand force"),
    "peak_operator_force_N": (False, False, "N", "peak of the operator's hand force"),
    "clutched_s": (False, False, "s", "time with the clutch engaged"),
    "collisions": (False, True, "", "contacts of the arm or gripper with the cell or a non-task object"),
    "force_over_s": (False, True, "s", "time with the operator's force above its threshold (excessive force)"),
    "h_warning_s": (False, True, "s", "time near a joint limit or a singularity (H above its warning level)"),
    "drops": (False, True, "", "objects released outside the bin"),
    "clutch_count": (False, False, "", "clutch engagements"),
    "workspace_range": (False, False, "", "fraction of the master's workspace used"),
    "out_of_view_s": (False, False, "s", "time the target was out of the camera arm's view"),
    "sparc": (True, False, "", "smoothness of the gripper's speed (spectral arc length; closer to 0 is smoother)"),
}


def metric(name: str, weight: float = 1.0) -> MetricSpec:
    """The :class:`MetricSpec` of a known metric (its direction, safety, unit, explanation)."""
    higher, safety, unit, text = METRICS[name]
    return MetricSpec(name, weight, higher_is_better=higher, safety=safety, unit=unit, explanation=text)


DEFAULT_PROFILE: tuple[MetricSpec, ...] = (
    metric("completion_time_s", 2.0),
    metric("linear_path_m"),
    metric("angular_motion_rad", 0.5),
    metric("peak_operator_force_N", 0.5),
    metric("collisions", 2.0),
    metric("force_over_s"),
    metric("h_warning_s"),
    metric("drops", 2.0),
    metric("clutch_count", 0.5),
    metric("sparc"),
)


class ExerciseInvalid(BadMessage):
    """An exercise with bad fields; ``fields`` lists every one (``{"field", "message"}``)."""

    def __init__(self, fields: list[dict[str, str]]) -> None:
        super().__init__("; ".join(f"{f['field']}: {f['message']}" for f in fields))
        self.fields = fields


@dataclass(frozen=True)
class Exercise:
    """One exercise (module docstring)."""

    name: str
    title: str
    task: Task
    mode: str
    tuning: Mapping[str, Any] = field(default_factory=dict)
    seed: int | None = None
    time_limit_s: float = 180.0
    metrics: tuple[MetricSpec, ...] = DEFAULT_PROFILE
    dataset: str | None = None
    pass_level: float = 70.0
    proficiency_n: int = 3
    description: str = ""
    builtin: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "title": self.title,
            "task": self.task,
            "mode": self.mode,
            "tuning": dict(self.tuning),
            "seed": self.seed,
            "dataset": self.dataset,
            "time_limit_s": self.time_limit_s,
            "metrics": [{"name": m.name, "weight": m.weight} for m in self.metrics],
            "pass_level": self.pass_level,
            "proficiency_n": self.proficiency_n,
            "description": self.description,
            "builtin": self.builtin,
        }

    def profile_json(self) -> list[dict[str, Any]]:
        """The scoring profile as the card shows it: each metric's weight, direction, safety, unit, text."""
        return [
            {
                "name": m.name,
                "weight": m.weight,
                "higher_is_better": m.higher_is_better,
                "safety": m.safety,
                "unit": m.unit,
                "explanation": m.explanation,
            }
            for m in self.metrics
        ]


def _number(obj: Mapping[str, Any], key: str, bad: list[dict[str, str]], lo: float, hi: float) -> float | None:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        bad.append({"field": key, "message": f"a number in [{lo:g}, {hi:g}], got {v!r}"})
        return None
    return float(v)


_FIELDS_ALL = (
    "name",
    "title",
    "task",
    "mode",
    "tuning",
    "seed",
    "dataset",
    "time_limit_s",
    "metrics",
    "pass_level",
    "proficiency_n",
    "description",
)


def parse_exercise(obj: Any) -> Exercise:
    """An :class:`Exercise` from its JSON (``to_json`` without ``builtin``); raises
    :class:`ExerciseInvalid` listing every bad field."""
    if not isinstance(obj, Mapping):
        raise ExerciseInvalid([{"field": "body", "message": "a JSON object"}])
    bad: list[dict[str, str]] = []
    unknown = sorted(set(obj) - set(_FIELDS_ALL) - {"builtin"})
    for k in unknown:
        bad.append({"field": str(k), "message": f"unknown field; fields: {', '.join(_FIELDS_ALL)}"})
    for k in ("name", "task", "mode"):
        if k not in obj:
            bad.append({"field": k, "message": "required"})
    name = obj.get("name")
    if "name" in obj and not (isinstance(name, str) and NAME_RE.match(name)):
        bad.append({"field": "name", "message": "1 to 64 of a-z, 0-9, '_', '.', '-', starting with a letter or digit"})
    title = obj.get("title", name if isinstance(name, str) else "")
    if not (isinstance(title, str) and len(title) <= 200 and title.isprintable()):
        bad.append({"field": "title", "message": "up to 200 printable characters"})
    description = obj.get("description", "")
    if not (isinstance(description, str) and len(description) <= 2000):
        bad.append({"field": "description", "message": "up to 2000 characters"})
    task = obj.get("task")
    if "task" in obj and task not in get_args(Task):
        bad.append({"field": "task", "message": f"one of {', '.join(get_args(Task))}, got {task!r}"})
    mode = obj.get("mode")
    if "mode" in obj and mode not in MODE_NAMES:
        bad.append({"field": "mode", "message": f"one of {', '.join(MODE_NAMES)}, got {mode!r}"})
    tuning = obj.get("tuning", {})
    if not isinstance(tuning, Mapping):
        bad.append({"field": "tuning", "message": "an object of tunable names to values"})
        tuning = {}
    else:
        base = tuning_mod.defaults()
        for k, v in tuning.items():
            try:
                tuning_mod.validate(base, {k: v})
            except (BadMessage, OutOfRange) as exc:
                bad.append({"field": f"tuning.{k}", "message": str(exc)})
        if not any(b["field"].startswith("tuning.") for b in bad):
            try:
                tuning_mod.validate(base, dict(tuning))
            except (BadMessage, OutOfRange) as exc:
                bad.append({"field": "tuning", "message": str(exc)})
    seed = obj.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31):
        bad.append({"field": "seed", "message": f"null or an integer in [0, 2^31), got {seed!r}"})
    dataset = obj.get("dataset")
    if dataset is not None and not (isinstance(dataset, str) and 0 < len(dataset) <= 200 and dataset.isprintable()):
        bad.append({"field": "dataset", "message": f"null or a dataset name (1-200 printable chars), got {dataset!r}"})
    elif dataset is not None and isinstance(mode, str) and mode in MODE_NAMES and not MODES[mode].needs_demonstrations:
        bad.append({"field": "dataset", "message": f"mode {mode!r} runs on no dataset (leave dataset out or null)"})
    time_limit = _number(obj, "time_limit_s", bad, 1.0, MAX_TIME_LIMIT_S) if "time_limit_s" in obj else 180.0
    pass_level = _number(obj, "pass_level", bad, 0.0, 100.0) if "pass_level" in obj else 70.0
    prof = obj.get("proficiency_n", 3)
    if isinstance(prof, bool) or not isinstance(prof, int) or not 1 <= prof <= 100:
        bad.append({"field": "proficiency_n", "message": f"an integer in [1, 100], got {prof!r}"})
    specs = _parse_metrics(obj.get("metrics"), bad) if "metrics" in obj else DEFAULT_PROFILE
    if bad:
        raise ExerciseInvalid(bad)
    assert isinstance(name, str) and isinstance(mode, str) and time_limit is not None and pass_level is not None
    return Exercise(
        name=name,
        title=str(title) or name,
        task=task,  # type: ignore[arg-type]
        mode=mode,
        tuning=dict(tuning),
        seed=seed,
        dataset=dataset,
        time_limit_s=time_limit,
        metrics=specs,
        pass_level=pass_level,
        proficiency_n=int(prof),
        description=str(description),
    )


def _parse_metrics(raw: Any, bad: list[dict[str, str]]) -> tuple[MetricSpec, ...]:
    if not isinstance(raw, Sequence) or isinstance(raw, str) or not raw:
        bad.append({"field": "metrics", "message": "a non-empty list of {name, weight}"})
        return ()
    out: list[MetricSpec] = []
    seen: set[str] = set()
    for i, m in enumerate(raw):
        where = f"metrics[{i}]"
        if isinstance(m, str):
            m = {"name": m}
        if not isinstance(m, Mapping) or set(m) - {"name", "weight"}:
            bad.append({"field": where, "message": "{name, weight}"})
            continue
        n = m.get("name")
        if not isinstance(n, str) or n not in METRICS:
            bad.append({"field": f"{where}.name", "message": f"one of {', '.join(METRICS)}, got {n!r}"})
            continue
        if n in seen:
            bad.append({"field": f"{where}.name", "message": f"{n} given twice"})
            continue
        seen.add(n)
        w = m.get("weight", 1.0)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or not 0 <= w <= 100:
            bad.append({"field": f"{where}.weight", "message": f"a number in [0, 100], got {w!r}"})
            continue
        out.append(metric(str(n), float(w)))
    if out and not any(m.weight > 0 for m in out):
        bad.append({"field": "metrics", "message": "at least one metric needs a weight > 0"})
    return tuple(out)


def _builtin(name: str, title: str, task: Task, mode: str, time_limit_s: float, text: str, **kw: Any) -> Exercise:
    return Exercise(name, title, task, mode, time_limit_s=time_limit_s, description=text, builtin=True, **kw)


_NO_ASSIST = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}

BUILTIN: dict[str, Exercise] = {
    e.name: e
    for e in (
        # the seeds' conditions (study.runner: exp1 on the cube, exp2 on every object)
        _builtin("seed-t-cube", "T: teleoperation, cube", "cube", "teleop", 90.0, "seed 001 §4.3, condition T"),
        _builtin("seed-sf-cube", "SF: shared, fixed guidance, cube", "cube", "fixed", 90.0, "seed 001 §4.3, SF"),
        _builtin("seed-sh-cube", "SH: shared, haptic guidance, cube", "cube", "guided", 90.0, "seed 001 §4.3, SH"),
        _builtin("seed-t-all", "T: teleoperation, every object", "all", "teleop", 240.0, "seed 001 §4.4, T"),
        _builtin("seed-sh-all", "SH: haptic guidance, every object", "all", "guided", 240.0, "seed 001 §4.4, SH"),
        _builtin("seed-integral-cube", "Integral assistance, cube", "cube", "integral", 120.0, "seed 000"),
        _builtin(
            "seed-learned-cube",
            "Learned assistance, cube",
            "cube",
            "learned",
            120.0,
            "seed 003: the handle drawn along the demonstrations' approach (needs demonstrations of the scene)",
        ),
        # a course: guided first, then the cues off, then every object without help
        _builtin(
            "course-1-guided-cube",
            "Course 1: the cube with full guidance",
            "cube",
            "guided",
            180.0,
            "Beginner: every cue on; learn the handle, the clutch and the bin.",
            pass_level=60.0,
        ),
        _builtin(
            "course-2-teleop-cube",
            "Course 2: the cube, constraint cues only",
            "cube",
            "teleop",
            150.0,
            "Intermediate: no guidance; the joint-limit and singularity cues still push back.",
            pass_level=65.0,
        ),
        _builtin(
            "course-3-guided-all",
            "Course 3: every object with guidance",
            "all",
            "guided",
            300.0,
            "Intermediate: sort every object, guidance on.",
            pass_level=70.0,
        ),
        _builtin(
            "course-4-unassisted-all",
            "Course 4: every object, no assistance",
            "all",
            "teleop",
            300.0,
            "Advanced: every cue off (the master fully compliant); sort every object.",
            tuning=_NO_ASSIST,
            pass_level=75.0,
        ),
    )
}
