"""Score cards (server.scoring) on hand-built metric sets: the linear mapping, colours, weights,
pass and proficiency rules, and cards without a reference."""

from __future__ import annotations

import math

import pytest

from server.errors import ConfigError
from server.scoring import (
    MetricSpec,
    Reference,
    colour,
    metric_score,
    pass_streak,
    proficient,
    reference_of,
    score_card,
)

REF = Reference(mean=10.0, sd=2.0, n=5)


@pytest.mark.parametrize(
    ("x", "score", "col"),
    [
        (8.0, 100.0, "green"),  # better than the mean
        (10.0, 100.0, "green"),
        (12.0, 100.0 * (1 - 1 / 3), "green"),  # μ + σ: still green
        (13.0, 50.0, "yellow"),  # μ + 1.5σ
        (14.0, 100.0 / 3, "yellow"),  # μ + 2σ
        (15.0, 100.0 / 6, "red"),
        (16.0, 0.0, "red"),  # μ + 3σ
        (40.0, 0.0, "red"),
    ],
)
def test_lower_is_better_mapping_and_colours(x: float, score: float, col: str) -> None:
    assert metric_score(x, REF) == pytest.approx(score)
    assert colour(x, REF) == col


def test_higher_is_better_is_the_mirror_and_zero_sd_is_all_or_nothing() -> None:
    assert metric_score(7.0, REF, higher_is_better=True) == pytest.approx(50.0)
    assert colour(7.0, REF, higher_is_better=True) == "yellow"
    assert metric_score(13.0, REF, higher_is_better=True) == 100.0
    flat = Reference(mean=1.0, sd=0.0, n=3)
    assert metric_score(1.0, flat) == 100.0 and colour(1.0, flat) == "green"
    assert metric_score(1.0001, flat) == 0.0 and colour(1.0001, flat) == "red"


def test_reference_of_values() -> None:
    ref = reference_of([8.0, 10.0, 12.0])
    assert (ref.mean, ref.sd, ref.n) == (10.0, 2.0, 3)
    assert reference_of([4.0]).sd == 0.0
    with pytest.raises(ConfigError):
        reference_of([math.nan])


PROFILE = (
    MetricSpec("completion_time_s", weight=2.0),
    MetricSpec("linear_path_m", weight=1.0),
    MetricSpec("collisions", weight=1.0, safety=True),
    MetricSpec("sparc", weight=1.0, higher_is_better=True),
)
REFS = {
    "completion_time_s": Reference(20.0, 4.0, 5),
    "linear_path_m": Reference(1.0, 0.2, 5),
    "collisions": Reference(0.0, 0.5, 5),
}


def test_weighted_overall_pass_and_a_safety_metric_in_the_red_fails() -> None:
    values = {"completion_time_s": 26.0, "linear_path_m": 1.0, "collisions": 0.0, "sparc": -1.6}
    card = score_card(values, PROFILE, REFS, pass_level=70.0)
    by = {m.name: m for m in card.metrics}
    assert by["completion_time_s"].score == pytest.approx(50.0) and by["completion_time_s"].colour == "yellow"
    assert by["sparc"].score is None and card.reference_missing == ("sparc",)
    # (2·50 + 1·100 + 1·100) / 4, sparc unscored and out of the mean
    assert card.overall == pytest.approx(75.0) and card.passed is True
    values["collisions"] = 2.0  # 4σ: red, a safety metric
    card = score_card(values, PROFILE, REFS, pass_level=70.0)
    assert card.overall == pytest.approx(50.0) and card.passed is False
    values["collisions"] = 0.0
    assert score_card(values, PROFILE, REFS, pass_level=80.0).passed is False  # below the pass level


def test_no_reference_at_all_shows_raw_values_and_no_pass() -> None:
    values = {"completion_time_s": 26.0, "linear_path_m": 1.0, "collisions": 0.0, "sparc": -1.6}
    card = score_card(values, PROFILE, {}, pass_level=70.0)
    assert card.overall is None and card.passed is None
    assert card.reference_missing == tuple(m.name for m in PROFILE)
    assert [m.value for m in card.metrics] == [26.0, 1.0, 0.0, -1.6]


def test_bad_input_is_refused() -> None:
    with pytest.raises(ConfigError, match="sparc"):
        score_card({"completion_time_s": 1.0, "linear_path_m": 1.0, "collisions": 0.0}, PROFILE, REFS, 70.0)
    with pytest.raises(ConfigError):
        MetricSpec("x", weight=-1.0)
    with pytest.raises(ConfigError):
        Reference(1.0, -0.1, 3)


def test_proficiency_is_the_latest_streak_of_passes() -> None:
    passes = [True, True, False, True, True, True]
    assert pass_streak(passes) == 3
    assert proficient(passes, 3) and not proficient(passes, 4)
    assert pass_streak([True, None]) == 0  # an unscored trial breaks the streak
    assert pass_streak([]) == 0
    with pytest.raises(ConfigError):
        proficient(passes, 0)
