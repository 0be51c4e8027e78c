"""Scores and progress: trials against their exercise's expert reference (the training issue, items 3-4).

- :func:`exercise_of`: an exercise by name, built in (``server.exercises.BUILTIN``) or stored;
- :func:`trial_values`: a trial's metric values, its summary's (``server.metrics``) and the
  training metrics of its record (``server.training_metrics``), computed once and kept in the store;
- :func:`references`: each metric's mean and SD over the trials tagged ``reference`` for the
  exercise (``server.scoring.reference_of``);
- :func:`score_trial`: a trial's score card (``server.scoring.score_card``) as JSON: each metric's
  value, score, weight, colour, direction, safety, unit and explanation, the overall score,
  pass, and the metrics without a reference;
- :func:`live_score`: a running trial's score so far, from its live metrics (the instructor's list);
- :func:`progress`: one operator's trials of an exercise, oldest first (the learning curves of
  the overall score and of each metric), their sittings, best and last, the pass streak and
  proficiency; :func:`progress_csv` and :func:`progress_png` write it as a table and a plot.

A sitting is a stretch of one operator's training: trials (of any exercise) whose starts are
less than :data:`SITTING_GAP_S` apart. Each trial of the progress carries its sitting's index,
and each sitting its start, end (the start of its last trial), its trials of the exercise, the
exercises done in it and the mean overall score: the learning curve over sittings.

Reference trials are scored against the reference like any other (an expert's own card), and
left out of an operator's progress unless they are that operator's. Only trials that completed
their task (the summary's ``success``) pass or count in a reference: a trial stopped after a
second has small times and paths and would otherwise score well.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from records.errors import BadQuery, RecordCorrupt, UnknownExercise
from records.reader import read_record
from records.store import Store, TrialQuery
from server import exercises as ex_mod
from server import scoring
from server.training_metrics import record_metrics

logger = logging.getLogger(__name__)
REFERENCE_TAG = "reference"
REFS_TTL_S = 10.0  # the instructor's list reads an exercise's references again after this long
SITTING_GAP_S = 1800.0  # a pause longer than this (between two trials' starts) begins a new sitting


def exercise_of(store: Store, name: str) -> ex_mod.Exercise:
    """The exercise ``name``: built in, else stored (:class:`UnknownExercise` if neither)."""
    builtin = ex_mod.BUILTIN.get(name)
    if builtin is not None:
        return builtin
    return ex_mod.parse_exercise(store.exercise(name))


def all_exercises(store: Store) -> list[ex_mod.Exercise]:
    """The built-in exercises, then the stored ones (one that no longer reads, e.g. after a
    tunable was renamed, is left out and logged; ``GET /exercises/{name}`` shows why)."""
    out = list(ex_mod.BUILTIN.values())
    for spec in store.exercises():
        try:
            out.append(ex_mod.parse_exercise(spec))
        except ex_mod.ExerciseInvalid as exc:
            logger.warning("stored exercise %r no longer reads: %s", spec.get("name"), exc)
    return out


def trial_values(store: Store, row: dict[str, Any]) -> dict[str, float]:
    """The metric values of one trial (a row of :meth:`Store.scoring_rows`), finite ones only.

    The training metrics come from the record, read once (then kept: ``Store.set_trial_metrics``);
    a trial still recording, or whose record cannot be read, has its summary's metrics only."""
    out: dict[str, float] = {}
    for k, v in (row.get("summary") or {}).items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out[k] = float(v)
    metrics = row.get("metrics")
    if metrics is None and row.get("status") in ("complete", "interrupted", "incomplete"):
        try:
            rec = read_record(Path(row["record_path"]))
            metrics = record_metrics(rec)
        except (OSError, RecordCorrupt) as exc:
            logger.warning("trial %s: no training metrics (%s)", row["id"], exc)
        else:
            # kept only from a whole record: a realtime trial's writer may still be finishing
            # it (its END block not yet written) when the trial is first scored
            if rec.summary is not None or row.get("status") != "complete":
                store.set_trial_metrics(row["id"], metrics)
                row["metrics"] = metrics
    for k, v in (metrics or {}).items():
        if isinstance(v, (int, float)) and math.isfinite(v):
            out[k] = float(v)
    return out


def references(store: Store, exercise: ex_mod.Exercise) -> dict[str, scoring.Reference]:
    """Each profile metric's reference over the exercise's trials tagged ``reference`` (none: absent)."""
    rows = store.scoring_rows(TrialQuery(exercise=exercise.name, tag=(REFERENCE_TAG,)))
    values = [trial_values(store, r) for r in rows if _completed(r)]
    out: dict[str, scoring.Reference] = {}
    for m in exercise.metrics:
        xs = [v[m.name] for v in values if m.name in v]
        if xs:
            out[m.name] = scoring.reference_of(xs)
    return out


def _completed(row: dict[str, Any]) -> bool:
    """The trial did its task (its summary's ``success``): only such trials pass or set a reference."""
    return bool((row.get("summary") or {}).get("success"))


def _card(
    values: dict[str, float], exercise: ex_mod.Exercise, refs: dict[str, scoring.Reference], completed: bool
) -> dict[str, Any]:
    profile = [m for m in exercise.metrics if m.name in values]
    missing = [m.name for m in exercise.metrics if m.name not in values]
    card = scoring.score_card(values, profile, refs, exercise.pass_level)
    specs = {m.name: m for m in exercise.metrics}
    passed = card.passed if completed or card.passed is None else False
    if card.overall is None:
        note = "no reference trials for this exercise yet: the raw metrics, unscored"
    elif not completed:
        note = "not passed: the trial did not complete its task (stopped, timed out or abandoned)"
    elif card.reference_missing:
        note = f"unscored, no reference: {', '.join(card.reference_missing)}"
    else:
        note = ""
    return {
        "exercise": exercise.name,
        "overall": card.overall,
        "passed": passed,
        "completed": completed,
        "pass_level": card.pass_level,
        "reference_missing": list(card.reference_missing),
        "no_value": missing,
        "note": note,
        "metrics": [
            {
                "name": s.name,
                "value": s.value,
                "score": s.score,
                "colour": s.colour,
                "weight": s.weight,
                "safety": s.safety,
                "higher_is_better": specs[s.name].higher_is_better,
                "unit": specs[s.name].unit,
                "explanation": specs[s.name].explanation,
                "reference": None
                if s.reference is None
                else {"mean": s.reference.mean, "sd": s.reference.sd, "n": s.reference.n},
            }
            for s in card.metrics
        ],
    }


def _exercise_of_trial(store: Store, trial: dict[str, Any]) -> ex_mod.Exercise:
    name = trial.get("exercise")
    if not name:
        raise BadQuery([{"field": "trial_id", "message": f"trial {trial['id']} was not an exercise: nothing to score"}])
    try:
        return exercise_of(store, name)
    except UnknownExercise:
        raise UnknownExercise(f"trial {trial['id']}: its exercise {name!r} no longer exists") from None


def score_trial(store: Store, trial_id: str) -> dict[str, Any]:
    """The score card of one trial (module docstring); 404 for an unknown trial, 422 for a trial
    that was not an exercise."""
    trial = store.get_trial(trial_id)
    exercise = _exercise_of_trial(store, trial)
    row = store.scoring_row(trial_id)
    card = _card(trial_values(store, row), exercise, references(store, exercise), _completed(row))
    return {"trial_id": trial_id, **card}


def progress(store: Store, operator: str, exercise_name: str) -> dict[str, Any]:
    """One operator's progress on one exercise (module docstring)."""
    op = store.operator(operator)
    exercise = exercise_of(store, exercise_name)
    refs = references(store, exercise)
    every = store.scoring_rows(TrialQuery(operator=op["id"]))  # every exercise's: the sittings need them
    trials = []
    for r in every:
        if r["exercise"] != exercise.name or r["status"] == "recording":
            continue
        card = _card(trial_values(store, r), exercise, refs, _completed(r))
        trials.append(
            {
                "trial_id": r["id"],
                "started": r["started"],
                "overall": card["overall"],
                "passed": card["passed"],
                "reference": REFERENCE_TAG in r["tags"],
                "metrics": {m["name"]: {"value": m["value"], "score": m["score"]} for m in card["metrics"]},
            }
        )
    sittings = _sittings(every, trials)
    passes = [t["passed"] for t in trials]
    scored = [t for t in trials if t["overall"] is not None]
    best = max(scored, key=lambda t: t["overall"]) if scored else None
    return {
        "operator": {"id": op["id"], "name": op["name"]},
        "exercise": exercise.name,
        "profile": exercise.profile_json(),
        "pass_level": exercise.pass_level,
        "proficiency_n": exercise.proficiency_n,
        "references": {k: {"mean": v.mean, "sd": v.sd, "n": v.n} for k, v in refs.items()},
        "trials": trials,
        "sittings": sittings,
        "best": None if best is None else {"trial_id": best["trial_id"], "overall": best["overall"]},
        "last": None if not trials else {"trial_id": trials[-1]["trial_id"], "overall": trials[-1]["overall"]},
        "pass_streak": scoring.pass_streak(passes),
        "proficient": bool(passes) and scoring.proficient(passes, exercise.proficiency_n),
    }


def _sittings(every: list[dict[str, Any]], trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Split the operator's trials ``every`` (all exercises, oldest first) into sittings; mark
    ``trials`` (the progress's) with theirs."""
    out: list[dict[str, Any]] = []
    index_of: dict[str, int] = {}
    last = -math.inf
    for r in every:
        if r["started"] - last > SITTING_GAP_S:
            out.append({"index": len(out), "start": r["started"], "end": r["started"], "exercises": []})
        cur = out[-1]
        cur["end"] = last = r["started"]
        if r["exercise"] and r["exercise"] not in cur["exercises"]:
            cur["exercises"].append(r["exercise"])
        index_of[r["id"]] = cur["index"]
    for t in trials:
        t["sitting"] = index_of.get(t["trial_id"])
    for s in out:
        mine = [t for t in trials if t["sitting"] == s["index"]]
        scored = [t["overall"] for t in mine if t["overall"] is not None]
        s["trials"] = len(mine)
        s["overall_mean"] = sum(scored) / len(scored) if scored else None
    return out


def progress_csv(prog: dict[str, Any]) -> str:
    """The progress as CSV: one row per trial (index, trial id, start, sitting, overall, passed,
    then each profile metric's value and score)."""
    import csv
    import io

    names = [m["name"] for m in prog["profile"]]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "n",
            "trial_id",
            "started_unix_s",
            "sitting",
            "overall",
            "passed",
            *(f"{n}{x}" for n in names for x in ("", "_score")),
        ]
    )
    for i, t in enumerate(prog["trials"], 1):
        cells = []
        for n in names:
            m = t["metrics"].get(n, {})
            cells += [m.get("value", ""), "" if m.get("score") is None else m["score"]]
        overall = "" if t["overall"] is None else t["overall"]
        passed = "" if t["passed"] is None else int(t["passed"])
        w.writerow([i, t["trial_id"], t["started"], t["sitting"], overall, passed, *cells])
    return buf.getvalue()


def progress_png(prog: dict[str, Any], path: Path) -> None:
    """The learning curves as a PNG: the overall score per trial (passes filled) with the pass
    level, the mean per sitting, and each scored metric's score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = prog["trials"]
    x = list(range(1, len(trials) + 1))
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    ov = [t["overall"] if t["overall"] is not None else float("nan") for t in trials]
    ax.plot(x, ov, "-", color="#4c72b0", lw=1, label="overall")
    ax.scatter(
        [i for i, t in zip(x, trials, strict=True) if t["passed"]],
        [o for o, t in zip(ov, trials, strict=True) if t["passed"]],
        color="#2ca02c",
        zorder=3,
        s=14,
        label="passed",
    )
    ax.axhline(prog["pass_level"], color="#999", ls="--", lw=1, label=f"pass level {prog['pass_level']:g}")
    for s in prog["sittings"]:
        mine = [i for i, t in zip(x, trials, strict=True) if t["sitting"] == s["index"]]
        if mine and s["overall_mean"] is not None:
            label = "sitting mean" if s["index"] == 0 else None
            ax.hlines(s["overall_mean"], min(mine) - 0.4, max(mine) + 0.4, color="#dd8452", lw=2, label=label)
    ax.set_ylim(-5, 105)
    ax.set_ylabel("score")
    ax.set_title(
        f"{prog['operator']['name']} · {prog['exercise']}: "
        f"streak {prog['pass_streak']}, proficient {prog['proficient']}"
    )
    ax.legend(loc="lower right", fontsize=8)
    window = max(1, len(trials) // 20)  # a moving mean over a twentieth of the trials: the trend
    for m in prog["profile"]:
        ys = [t["metrics"].get(m["name"], {}).get("score") for t in trials]
        if any(y is not None for y in ys):
            bx.plot(
                x, _moving_mean([float("nan") if y is None else float(y) for y in ys], window), lw=1, label=m["name"]
            )
    bx.set_ylim(-5, 105)
    bx.set_xlabel("trial")
    bx.set_ylabel("metric score" if window == 1 else f"metric score (mean of {window})")
    bx.legend(loc="lower right", fontsize=7, ncol=2)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _moving_mean(ys: list[float], window: int) -> list[float]:
    """The trailing mean of the last ``window`` finite values at each point (NaN before any)."""
    out: list[float] = []
    for i in range(len(ys)):
        vals = [y for y in ys[max(0, i - window + 1) : i + 1] if math.isfinite(y)]
        out.append(sum(vals) / len(vals) if vals else float("nan"))
    return out


#: the live metrics of a running trial (``state.trial``, the session summary's ``trial``) by the
#: metric each is so far: all grow during a trial and are lower-is-better, so a score from them is
#: the best the trial can still get on them
LIVE_METRICS: dict[str, str] = {
    "completion_time_s": "elapsed_s",
    "linear_path_m": "path_m",
    "collisions": "collisions",
    "peak_operator_force_N": "peak_force_N",
}


def live_score(
    exercise: ex_mod.Exercise, refs: dict[str, scoring.Reference], live: dict[str, Any]
) -> dict[str, Any] | None:
    """The running trial's score so far: each of its exercise's metrics that is live
    (:data:`LIVE_METRICS`) scored against the reference, and their weighted overall (an upper
    bound of the final score on them: they only grow). None without a reference for any of them."""
    values = {m: float(live[k]) for m, k in LIVE_METRICS.items() if isinstance(live.get(k), (int, float))}
    profile = [m for m in exercise.metrics if m.name in values and math.isfinite(values[m.name])]
    if not any(m.name in refs for m in profile):
        return None
    card = scoring.score_card(values, profile, refs, exercise.pass_level)
    return {
        "overall": card.overall,
        "pass_level": card.pass_level,
        "metrics": {s.name: {"value": s.value, "score": s.score, "colour": s.colour} for s in card.metrics},
    }


class Desk:
    """Training as the pages read it (``webui.training_tab.TrainingDesk``,
    ``webui.replay_page.ReplayDesk``), over one store.

    Every call may block on the store or on a record (scoring a trial the first time reads its
    record): the pages call them off their update threads.
    """

    def __init__(self, store: Store, sessions: Callable[[], list[dict[str, Any]]] | None = None) -> None:
        self.store = store
        self._sessions = sessions  # the session manager's list (the instructor's view), if any
        self._refs: dict[str, tuple[float, ex_mod.Exercise, dict[str, scoring.Reference]]] = {}

    def _references(self, name: str) -> tuple[ex_mod.Exercise, dict[str, scoring.Reference]]:
        """An exercise and its references, read again at most every REFS_TTL_S (the list is once a second)."""
        now = time.monotonic()
        got = self._refs.get(name)
        if got is None or now - got[0] > REFS_TTL_S:
            exercise = exercise_of(self.store, name)
            got = self._refs[name] = (now, exercise, references(self.store, exercise))
        return got[1], got[2]

    def live_sessions(self) -> list[dict[str, Any]]:
        """Every live session's summary (``GET /sessions``), each with its owner's name (``owner_name``)
        and, for a running exercise trial, its score so far (``trial.live_score``, :func:`live_score`)."""
        if self._sessions is None:
            return []
        names = {o["id"]: o["name"] for o in self.store.operators()}
        out = []
        for s in self._sessions():
            s = {**s, "owner_name": names.get(s.get("owner") or "")}
            tr = s.get("trial")
            if tr and tr.get("exercise"):
                try:
                    exercise, refs = self._references(str(tr["exercise"]))
                    s["trial"] = {**tr, "live_score": live_score(exercise, refs, tr)}
                except (UnknownExercise, BadQuery):
                    pass
            out.append(s)
        return out

    def annotate(self, trial_id: str, t: float, text: str) -> dict[str, Any]:
        """The instructor's note on a trial at ``t`` s (``POST /trials/{id}/annotations``)."""
        return self.store.annotate(trial_id, t, text, "instructor")

    def trials(self, operator_id: str | None = None, limit: int = 50) -> list[dict[str, Any]]:
        """The newest ended trials (an operator's, or everyone's), each as ``GET /trials`` lists it."""
        q = TrialQuery(operator=operator_id) if operator_id is not None else TrialQuery()
        rows = self.store.list_trials(q, limit=limit)["trials"]
        return [r for r in rows if r["status"] != "recording"]

    def references(self, exercise: str) -> list[dict[str, Any]]:
        """The exercise's completed reference trials (the ghost a trainee may replay beside theirs)."""
        rows = self.store.list_trials(TrialQuery(exercise=exercise, tag=(REFERENCE_TAG,)), limit=50)["trials"]
        return [r for r in rows if r["status"] != "recording" and (r.get("summary") or {}).get("success")]

    def record_path(self, trial_id: str) -> Path:
        return Path(self.store.get_trial(trial_id)["record_path"])

    def annotations(self, trial_id: str) -> list[dict[str, Any]]:
        return self.store.annotations(trial_id)

    def exercises(self) -> list[dict[str, Any]]:
        """Each exercise's JSON (``server.exercises.Exercise.to_json``), built-in ones first."""
        return [e.to_json() for e in all_exercises(self.store)]

    def sign_in(self, token: str) -> dict[str, Any] | None:
        """The operator (``id``, ``name``) a live trainee token signs in, else ``None``."""
        op_id = self.store.token_operator(token)
        return None if op_id is None else self.store.operator(op_id)

    def scored(self, trial_id: str) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """The trial's score card and its operator's progress on the exercise (``None``: no operator)."""
        card = score_trial(self.store, trial_id)
        op = self.store.get_trial(trial_id)["operator_id"]
        return card, None if op is None else progress(self.store, op, card["exercise"])

    def ended(self, trial_id: str) -> bool:
        """Whether the store has the trial's end (its record whole or given up on)."""
        return bool(self.store.get_trial(trial_id)["status"] != "recording")
