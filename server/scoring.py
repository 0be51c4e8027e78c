"""Score cards: a trial's metrics against an expert reference (the training issue, item 3).

For a metric with a reference (mean ``μ`` and standard deviation ``σ`` of the trials tagged
``reference`` for the exercise), a value ``x`` scores, when lower is better,

    100                        for x ≤ μ,
    100 · (1 − (x − μ)/(3σ))   for μ < x < μ + 3σ,
    0                          for x ≥ μ + 3σ,

and the mirror image (``μ − x`` for ``x − μ``) when higher is better. Its colour is green within
``μ + σ`` (at or better than ``μ`` included), yellow within ``μ + 2σ``, red beyond. A reference
with ``σ = 0`` (every reference trial alike) makes any worse value red and 0.

The overall score is the weighted mean of the scored metrics' scores (each weight shown on the
card). A trial passes when its overall score reaches the exercise's pass level and no safety
metric is red. Proficiency is ``N`` consecutive passes, the latest ones. Without a reference for a
metric, the card shows its raw value unscored; with none at all there is no overall score and no
pass, and the card says so (``reference_missing``).

Pure functions and frozen dataclasses; the store and the exercises feed them.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from server.errors import ConfigError

Colour = Literal["green", "yellow", "red"]
BANDS_SD = 3.0  # the score falls to 0 at μ + 3σ


@dataclass(frozen=True)
class MetricSpec:
    """How one metric counts in an exercise's scoring profile."""

    name: str
    weight: float = 1.0
    higher_is_better: bool = False
    safety: bool = False  # a red safety metric fails the trial whatever its overall score
    unit: str = ""
    explanation: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ConfigError(f"metric {self.name!r}: weight must be finite and >= 0, got {self.weight}")


@dataclass(frozen=True)
class Reference:
    """A metric's expert reference: mean, standard deviation, the number of trials behind them."""

    mean: float
    sd: float
    n: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mean) and math.isfinite(self.sd) and self.sd >= 0 and self.n >= 1):
            raise ConfigError(f"bad reference: mean {self.mean}, sd {self.sd}, n {self.n}")


@dataclass(frozen=True)
class MetricScore:
    name: str
    value: float
    weight: float
    safety: bool
    reference: Reference | None
    score: float | None  # None: no reference
    colour: Colour | None


@dataclass(frozen=True)
class ScoreCard:
    metrics: tuple[MetricScore, ...]
    overall: float | None  # None: no metric has a reference
    passed: bool | None
    pass_level: float
    reference_missing: tuple[str, ...]  # the metrics shown raw


def reference_of(values: Sequence[float]) -> Reference:
    """The reference of a metric from the reference trials' values (sample SD; 0 for one trial)."""
    vals = [float(v) for v in values if math.isfinite(v)]
    if not vals:
        raise ConfigError("a reference needs at least one finite value")
    sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
    return Reference(mean=statistics.fmean(vals), sd=sd, n=len(vals))


def excess_sd(value: float, ref: Reference, higher_is_better: bool) -> float:
    """How far ``value`` is on the worse side of the mean, in SDs (0 at or better than the mean;
    ``inf`` for any worse value when σ = 0)."""
    worse = (ref.mean - value) if higher_is_better else (value - ref.mean)
    if worse <= 0:
        return 0.0
    return worse / ref.sd if ref.sd > 0 else math.inf


def metric_score(value: float, ref: Reference, higher_is_better: bool = False) -> float:
    """100 at or better than the mean, falling linearly to 0 at 3 SDs worse (module docstring)."""
    k = excess_sd(value, ref, higher_is_better)
    return max(0.0, 100.0 * (1.0 - k / BANDS_SD))


def colour(value: float, ref: Reference, higher_is_better: bool = False) -> Colour:
    """Green within 1 SD worse than the mean, yellow within 2, red beyond."""
    k = excess_sd(value, ref, higher_is_better)
    return "green" if k <= 1.0 else "yellow" if k <= 2.0 else "red"


def score_card(
    values: Mapping[str, float],
    profile: Sequence[MetricSpec],
    references: Mapping[str, Reference],
    pass_level: float,
) -> ScoreCard:
    """The card of one trial: each metric of ``profile`` with its value (``values``), score and
    colour where ``references`` has it, the weighted overall score and pass (module docstring).
    Raises :class:`ConfigError` if a metric of the profile has no value or a non-finite one."""
    missing = [m.name for m in profile if m.name not in values or not math.isfinite(values[m.name])]
    if missing:
        raise ConfigError(f"no finite value for the metrics {missing}")
    scored: list[MetricScore] = []
    for m in profile:
        x = float(values[m.name])
        ref = references.get(m.name)
        if ref is None:
            scored.append(MetricScore(m.name, x, m.weight, m.safety, None, None, None))
        else:
            s, c = metric_score(x, ref, m.higher_is_better), colour(x, ref, m.higher_is_better)
            scored.append(MetricScore(m.name, x, m.weight, m.safety, ref, s, c))
    with_ref = [s for s in scored if s.score is not None]
    total_w = sum(s.weight for s in with_ref)
    overall: float | None = None
    passed: bool | None = None
    if with_ref:
        if total_w > 0:
            overall = sum(s.weight * (s.score or 0.0) for s in with_ref) / total_w
        else:
            overall = sum(s.score or 0.0 for s in with_ref) / len(with_ref)
        safety_red = any(s.safety and s.colour == "red" for s in with_ref)
        passed = overall >= pass_level and not safety_red
    return ScoreCard(
        metrics=tuple(scored),
        overall=overall,
        passed=passed,
        pass_level=pass_level,
        reference_missing=tuple(s.name for s in scored if s.score is None),
    )


def pass_streak(passes: Sequence[bool | None]) -> int:
    """The number of consecutive passes ending with the latest trial (an unscored trial breaks it)."""
    n = 0
    for p in reversed(passes):
        if p is not True:
            break
        n += 1
    return n


def proficient(passes: Sequence[bool | None], n_required: int) -> bool:
    """Proficiency: the latest ``n_required`` trials all passed."""
    if n_required < 1:
        raise ConfigError(f"proficiency needs n_required >= 1, got {n_required}")
    return pass_streak(passes) >= n_required
