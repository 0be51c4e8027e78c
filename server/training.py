"""Scores and progress: trials against their exercise's expert reference (the training issue, items 3-4).

- :func:`exercise_of`: an exercise by name, built in (``server.exercises.BUILTIN``) or stored;
- :func:`trial_values`: a trial's metric values, its summary's (``server.metrics``) and the
  training metrics of its record (``server.training_metrics``), computed once and kept in the store;
- :func:`references`: each metric's mean and SD over the trials tagged ``reference`` for the
  exercise (``server.scoring.reference_of``);
- :func:`score_trial`: a trial's score card (``server.scoring.score_card``) as JSON: each metric's
  value, score, weight, colour, direction, safety, unit and explanation, the overall score,
  pass, and the metrics without a reference;
- :func:`progress`: one operator's trials of an exercise, oldest first (the learning curves of
  the overall score and of each metric), best and last, the pass streak and proficiency.

Reference trials are scored against the reference like any other (an expert's own card), and
left out of an operator's progress unless they are that operator's.
"""

from __future__ import annotations

import logging
import math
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


def exercise_of(store: Store, name: str) -> ex_mod.Exercise:
    """The exercise ``name``: built in, else stored (:class:`UnknownExercise` if neither)."""
    builtin = ex_mod.BUILTIN.get(name)
    if builtin is not None:
        return builtin
    return ex_mod.parse_exercise(store.exercise(name))


def all_exercises(store: Store) -> list[ex_mod.Exercise]:
    """The built-in exercises, then the stored ones."""
    return [*ex_mod.BUILTIN.values(), *(ex_mod.parse_exercise(s) for s in store.exercises())]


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
            metrics = record_metrics(read_record(Path(row["record_path"])))
        except (OSError, RecordCorrupt) as exc:
            logger.warning("trial %s: no training metrics (%s)", row["id"], exc)
        else:
            store.set_trial_metrics(row["id"], metrics)
            row["metrics"] = metrics
    for k, v in (metrics or {}).items():
        if isinstance(v, (int, float)) and math.isfinite(v):
            out[k] = float(v)
    return out


def references(store: Store, exercise: ex_mod.Exercise) -> dict[str, scoring.Reference]:
    """Each profile metric's reference over the exercise's trials tagged ``reference`` (none: absent)."""
    rows = store.scoring_rows(TrialQuery(exercise=exercise.name, tag=(REFERENCE_TAG,)))
    values = [trial_values(store, r) for r in rows]
    out: dict[str, scoring.Reference] = {}
    for m in exercise.metrics:
        xs = [v[m.name] for v in values if m.name in v]
        if xs:
            out[m.name] = scoring.reference_of(xs)
    return out


def _card(values: dict[str, float], exercise: ex_mod.Exercise, refs: dict[str, scoring.Reference]) -> dict[str, Any]:
    profile = [m for m in exercise.metrics if m.name in values]
    missing = [m.name for m in exercise.metrics if m.name not in values]
    card = scoring.score_card(values, profile, refs, exercise.pass_level)
    specs = {m.name: m for m in exercise.metrics}
    return {
        "exercise": exercise.name,
        "overall": card.overall,
        "passed": card.passed,
        "pass_level": card.pass_level,
        "reference_missing": list(card.reference_missing),
        "no_value": missing,
        "note": (
            "no reference trials for this exercise yet: the raw metrics, unscored"
            if card.overall is None
            else (f"unscored, no reference: {', '.join(card.reference_missing)}" if card.reference_missing else "")
        ),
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
    card = _card(trial_values(store, store.scoring_row(trial_id)), exercise, references(store, exercise))
    return {"trial_id": trial_id, **card}


def progress(store: Store, operator: str, exercise_name: str) -> dict[str, Any]:
    """One operator's progress on one exercise (module docstring)."""
    op = store.operator(operator)
    exercise = exercise_of(store, exercise_name)
    refs = references(store, exercise)
    rows = store.scoring_rows(TrialQuery(operator=op["id"], exercise=exercise.name))
    trials = []
    for r in rows:
        if r["status"] == "recording":
            continue
        card = _card(trial_values(store, r), exercise, refs)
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
        "best": None if best is None else {"trial_id": best["trial_id"], "overall": best["overall"]},
        "last": None if not trials else {"trial_id": trials[-1]["trial_id"], "overall": trials[-1]["overall"]},
        "pass_streak": scoring.pass_streak(passes),
        "proficient": bool(passes) and scoring.proficient(passes, exercise.proficiency_n),
    }
