"""Exercises: the built-ins are valid, a custom one round-trips, a bad one lists every bad field."""

from __future__ import annotations

import pytest

from server import exercises as ex
from server.modes import MODE_NAMES


def test_builtins_are_valid_and_round_trip() -> None:
    assert {"seed-t-cube", "seed-sf-cube", "seed-sh-cube", "seed-integral-cube"} <= set(ex.BUILTIN)
    course = [n for n in ex.BUILTIN if n.startswith("course-")]
    assert len(course) == 4 and course == sorted(course)
    for e in ex.BUILTIN.values():
        assert e.builtin and e.mode in MODE_NAMES
        back = ex.parse_exercise(e.to_json())
        assert back.to_json() == {**e.to_json(), "builtin": False}
    assert ex.BUILTIN["course-4-unassisted-all"].tuning == {
        "assist_constraints": False,
        "assist_guidance": False,
        "assist_mode_cue": False,
    }


def test_a_custom_exercise_takes_its_defaults() -> None:
    e = ex.parse_exercise({"name": "my-cube", "task": "cube", "mode": "guided", "metrics": ["drops", "sparc"]})
    assert (e.title, e.time_limit_s, e.pass_level, e.proficiency_n, e.seed) == ("my-cube", 180.0, 70.0, 3, None)
    assert [(m.name, m.weight, m.safety, m.higher_is_better) for m in e.metrics] == [
        ("drops", 1.0, True, False),
        ("sparc", 1.0, False, True),
    ]
    assert [m.name for m in ex.parse_exercise({"name": "x", "task": "all", "mode": "teleop"}).metrics] == [
        m.name for m in ex.DEFAULT_PROFILE
    ]


def test_an_exercise_in_mode_learned_may_name_its_dataset() -> None:
    e = ex.parse_exercise({"name": "expert-led", "task": "cube", "mode": "learned", "dataset": "experts"})
    assert e.dataset == "experts" and ex.parse_exercise(e.to_json()).dataset == "experts"
    assert ex.parse_exercise({"name": "x", "task": "cube", "mode": "learned"}).dataset is None


def test_a_bad_exercise_lists_every_bad_field() -> None:
    with pytest.raises(ex.ExerciseInvalid) as info:
        ex.parse_exercise(
            {
                "name": "Bad Name",
                "task": "juggle",
                "mode": "autopilot",
                "tuning": {"assist_guidance": "yes", "no_such_tunable": 1},
                "seed": -1,
                "time_limit_s": 0,
                "pass_level": 120,
                "proficiency_n": 0,
                "metrics": [{"name": "drops", "weight": -1}, {"name": "luck"}, "drops", "drops"],
                "colour": "blue",
            }
        )
    fields = [f["field"] for f in info.value.fields]
    assert fields == [
        "colour",
        "name",
        "task",
        "mode",
        "tuning.assist_guidance",
        "tuning.no_such_tunable",
        "seed",
        "time_limit_s",
        "pass_level",
        "proficiency_n",
        "metrics[0].weight",
        "metrics[1].name",
        "metrics[2].name",
        "metrics[3].name",
    ]
    assert info.value.code == "bad_message" and "juggle" in str(info.value)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({}, "name"),
        ([], "body"),
        ({"name": "a", "task": "cube", "mode": "teleop", "metrics": []}, "metrics"),
        ({"name": "a", "task": "cube", "mode": "teleop", "metrics": [{"name": "drops", "weight": 0}]}, "metrics"),
        ({"name": "a", "task": "cube", "mode": "teleop", "tuning": []}, "tuning"),
        ({"name": "a", "task": "cube", "mode": "teleop", "metrics": [{"name": ["drops"]}]}, "metrics[0].name"),
        ({"name": "a", "task": "cube", "mode": "teleop", "dataset": "experts"}, "dataset"),  # a mode without one
        ({"name": "a", "task": "cube", "mode": "learned", "dataset": ""}, "dataset"),
        ({"name": "a", "task": "cube", "mode": "learned", "dataset": 3}, "dataset"),
    ],
)
def test_more_bad_exercises(body: object, field: str) -> None:
    with pytest.raises(ex.ExerciseInvalid) as info:
        ex.parse_exercise(body)
    assert field in [f["field"] for f in info.value.fields]
