"""Statistics of the user studies, as in seed 001 §4.3.3 and §4.4.3 (scipy and statsmodels).

Data: ``Y`` (n, k), one row per subject, one column per condition, each cell the subject's mean
over its successful repetitions of that condition (seed 001: two repetitions per condition).
Subjects without a successful trial in some condition are left out of that metric (listwise).

Procedure (α = 0.05):

- **Normality**: Shapiro-Wilk per condition (seed 001: "all data passed the Shapiro-Wilk
  normality test"); with two conditions, on the paired differences (the assumption of the
  paired t-test).
- **k ≥ 3 (Experiment #1)**, normal data: one-way repeated-measures ANOVA
  (``statsmodels.stats.anova.AnovaRM``) with Mauchly's test of sphericity (:func:`mauchly`);
  when sphericity is rejected, the Greenhouse-Geisser correction (:func:`gg_epsilon`: dfs and
  p scaled by ε). Post hoc: paired t-tests, Bonferroni-adjusted. Non-normal data: Friedman's
  test, post hoc Wilcoxon signed-rank tests, Bonferroni-adjusted.
- **k = 2 (Experiment #2)**: paired t-test, or the Wilcoxon signed-rank test when the
  differences are not normal.

Formulas (``S`` the k×k sample covariance of ``Y``, ``C`` (k−1)×k orthonormal contrasts, here
normalised Helmert; ``p = k − 1``; ``S_c = C S Cᵀ``):

- Mauchly (1940): ``W = det(S_c) / (tr(S_c)/p)^p``; ``χ² = −(n − 1 − (2p² + p + 2)/(6p)) ln W``
  with ``p(p + 1)/2 − 1`` degrees of freedom.
- Greenhouse-Geisser (1959) / Box (1954): ``ε = tr(S_c)² / (p tr(S_c²))`` in ``[1/p, 1]``;
  corrected dfs ``ε(k − 1)`` and ``ε(k − 1)(n − 1)``.
- Huynh-Feldt (1976): ``ε_HF = min(1, (n p ε − 2) / (p (n − 1 − p ε)))`` (reported only).
- 95 % confidence interval of a mean: ``x̄ ± t₀.₉₇₅,ₙ₋₁ s/√n`` (seed 001 Fig. 11 and 13).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats as sps

FloatArray = NDArray[np.float64]

__all__ = [
    "ALPHA",
    "METRICS",
    "Descriptive",
    "MauchlyResult",
    "MetricAnalysis",
    "Pairwise",
    "RMAnova",
    "TestResult",
    "analyze",
    "analyze_metric",
    "bonferroni_pairwise",
    "descriptive",
    "friedman",
    "gg_epsilon",
    "helmert_contrasts",
    "markdown_table",
    "mauchly",
    "mean_ci",
    "paired_test",
    "rm_anova",
    "shapiro",
    "subject_means",
    "success_table",
]

ALPHA = 0.05

#: Metrics of seed 001 §4.3.3: record field → (label, unit).
METRICS: dict[str, tuple[str, str]] = {
    "completion_time_s": ("Completion time", "s"),
    "linear_path_m": ("Linear path", "m"),
    "angular_motion_rad": ("Angular motion", "rad"),
}


# ----------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------


def subject_means(
    records: Iterable[Mapping[str, Any]],
    metric: str,
    conditions: Sequence[str],
    *,
    successful_only: bool = True,
) -> tuple[list[int], FloatArray]:
    """(subjects, Y (n, k)): per-subject means of ``metric`` over repetitions, complete subjects only."""
    cells: dict[int, dict[str, list[float]]] = {}
    for r in records:
        if successful_only and not _truthy(r.get("success")):
            continue
        v = r.get(metric)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            continue
        c = str(r.get("condition"))
        if c not in conditions:
            continue
        cells.setdefault(int(r["subject"]), {}).setdefault(c, []).append(float(v))
    subs = sorted(s for s, d in cells.items() if all(d.get(c) for c in conditions))
    Y = np.array([[float(np.mean(cells[s][c])) for c in conditions] for s in subs], dtype=float)
    return subs, Y.reshape(len(subs), len(conditions))


def _truthy(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


# ----------------------------------------------------------------------------------------
# descriptive
# ----------------------------------------------------------------------------------------


def mean_ci(x: Sequence[float] | FloatArray, conf: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): t-based confidence interval of the mean of ``x`` (n,)."""
    a = np.asarray(x, dtype=float)
    n = len(a)
    m = float(np.mean(a)) if n else math.nan
    if n < 2:
        return m, math.nan, math.nan
    half = float(sps.t.ppf(0.5 + conf / 2, n - 1) * np.std(a, ddof=1) / math.sqrt(n))
    return m, m - half, m + half


@dataclass(frozen=True)
class Descriptive:
    condition: str
    n: int
    mean: float
    sd: float
    ci_low: float
    ci_high: float


def descriptive(Y: FloatArray, conditions: Sequence[str]) -> list[Descriptive]:
    """Mean, SD and 95 % CI per column of ``Y`` (n, k)."""
    out = []
    for j, c in enumerate(conditions):
        col = Y[:, j]
        m, lo, hi = mean_ci(col)
        sd = float(np.std(col, ddof=1)) if len(col) > 1 else math.nan
        out.append(Descriptive(c, len(col), m, sd, lo, hi))
    return out


# ----------------------------------------------------------------------------------------
# assumptions
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NormalityResult:
    W: float
    p: float
    normal: bool  # p ≥ α (or not testable: n < 3 or constant data)
    tested: bool


def shapiro(x: Sequence[float] | FloatArray, alpha: float = ALPHA) -> NormalityResult:
    """Shapiro-Wilk test of ``x`` (n,); n < 3 or constant data are "not testable" (treated as normal)."""
    a = np.asarray(x, dtype=float)
    if len(a) < 3 or float(np.ptp(a)) == 0.0:
        return NormalityResult(math.nan, math.nan, True, False)
    res = sps.shapiro(a)
    return NormalityResult(float(res.statistic), float(res.pvalue), bool(res.pvalue >= alpha), True)


def helmert_contrasts(k: int) -> FloatArray:
    """(k−1, k) orthonormal contrasts (normalised Helmert): rows ⟂ 1 and to each other, unit norm."""
    if k < 2:
        raise ValueError(f"helmert_contrasts needs k >= 2 conditions, got {k}")
    C = np.zeros((k - 1, k))
    for i in range(1, k):
        C[i - 1, :i] = 1.0
        C[i - 1, i] = -float(i)
        C[i - 1] /= math.sqrt(i * (i + 1))
    return C


@dataclass(frozen=True)
class MauchlyResult:
    W: float
    chi2: float
    df: int
    p: float
    sphericity: bool  # p ≥ α


def _contrast_cov(Y: FloatArray) -> FloatArray:
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[0] < 2 or Y.shape[1] < 2:
        raise ValueError(f"Y must be (n >= 2, k >= 2), got shape {Y.shape}")
    C = helmert_contrasts(Y.shape[1])
    S = np.cov(Y, rowvar=False)
    return np.asarray(C @ S @ C.T, dtype=float)


def mauchly(Y: FloatArray, alpha: float = ALPHA) -> MauchlyResult:
    """Mauchly's test of sphericity of ``Y`` (n subjects, k conditions) (Mauchly 1940).

    ``W = det(S_c)/(tr(S_c)/p)^p``, ``χ² = −(n − 1 − (2p² + p + 2)/(6p)) ln W``,
    ``df = p(p+1)/2 − 1``, ``p = k − 1``. With k = 2, W = 1 and sphericity holds trivially.
    """
    Sc = _contrast_cov(Y)
    n = Y.shape[0]
    p = Sc.shape[0]
    df = p * (p + 1) // 2 - 1
    if p == 1:
        return MauchlyResult(1.0, 0.0, 0, 1.0, True)
    tr = float(np.trace(Sc))
    if tr <= 0.0:
        return MauchlyResult(1.0, 0.0, df, 1.0, True)
    W = float(np.linalg.det(Sc) / (tr / p) ** p)
    W = min(max(W, 0.0), 1.0)
    factor = n - 1 - (2 * p * p + p + 2) / (6 * p)
    chi2 = math.inf if W == 0.0 else float(-factor * math.log(W))
    pval = float(sps.chi2.sf(chi2, df))
    return MauchlyResult(W, chi2, df, pval, bool(pval >= alpha))


def gg_epsilon(Y: FloatArray) -> float:
    """Greenhouse-Geisser ε = tr(S_c)² / (p tr(S_c²)) of ``Y`` (n, k), in [1/(k−1), 1]."""
    Sc = _contrast_cov(Y)
    p = Sc.shape[0]
    den = p * float(np.trace(Sc @ Sc))
    if den <= 0.0:
        return 1.0
    return float(np.trace(Sc) ** 2 / den)


def hf_epsilon(Y: FloatArray) -> float:
    """Huynh-Feldt ε (capped at 1)."""
    n, k = Y.shape
    p = k - 1
    e = gg_epsilon(Y)
    den = p * (n - 1 - p * e)
    if den <= 0.0:
        return 1.0
    return float(min(1.0, (n * p * e - 2) / den))


# ----------------------------------------------------------------------------------------
# tests
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TestResult:
    """An omnibus or paired test: ``name``, statistic, its dfs (may be empty), p, and a printed form."""

    name: str
    statistic: float
    df: tuple[float, ...]
    p: float
    text: str
    extra: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RMAnova:
    """One-way repeated-measures ANOVA with sphericity check and GG correction."""

    F: float
    df1: float
    df2: float
    p: float
    mauchly: MauchlyResult
    eps_gg: float
    eps_hf: float
    p_gg: float
    corrected: bool  # GG applied (sphericity rejected)
    partial_eta2: float

    @property
    def p_used(self) -> float:
        return self.p_gg if self.corrected else self.p

    def as_test(self) -> TestResult:
        if self.corrected:
            d1, d2 = self.eps_gg * self.df1, self.eps_gg * self.df2
            text = f"F({d1:.3f}, {d2:.3f}) = {self.F:.3f}"
            return TestResult(
                "RM ANOVA, Greenhouse-Geisser", self.F, (d1, d2), self.p_gg, text, {"eps_gg": self.eps_gg}
            )
        text = f"F({self.df1:g}, {self.df2:g}) = {self.F:.3f}"
        return TestResult("RM ANOVA", self.F, (self.df1, self.df2), self.p, text, {"eps_gg": self.eps_gg})


def rm_anova(Y: FloatArray, conditions: Sequence[str] | None = None, alpha: float = ALPHA) -> RMAnova:
    """One-way repeated-measures ANOVA of ``Y`` (n, k) with statsmodels ``AnovaRM``.

    ``F = MS_cond / MS_error`` with ``df1 = k − 1``, ``df2 = (k − 1)(n − 1)``; Mauchly's test
    decides whether the Greenhouse-Geisser-corrected p is the one to use.
    """
    import pandas as pd
    from statsmodels.stats.anova import AnovaRM

    Y = np.asarray(Y, dtype=float)
    n, k = Y.shape
    names = list(conditions) if conditions is not None else [f"c{j}" for j in range(k)]
    df = pd.DataFrame(
        {
            "subject": np.repeat(np.arange(n), k),
            "condition": np.tile(names, n),
            "y": Y.reshape(-1),
        }
    )
    res = AnovaRM(df, depvar="y", subject="subject", within=["condition"]).fit()
    row = res.anova_table.iloc[0]
    F, df1, df2, p = float(row["F Value"]), float(row["Num DF"]), float(row["Den DF"]), float(row["Pr > F"])
    m = mauchly(Y, alpha)
    eps = gg_epsilon(Y)
    p_gg = float(sps.f.sf(F, eps * df1, eps * df2)) if math.isfinite(F) else p
    eta = F * df1 / (F * df1 + df2) if math.isfinite(F) else math.nan
    return RMAnova(F, df1, df2, p, m, eps, hf_epsilon(Y), p_gg, not m.sphericity, eta)


def friedman(Y: FloatArray) -> TestResult:
    """Friedman's test of ``Y`` (n, k ≥ 3): χ²(k − 1)."""
    k = Y.shape[1]
    res = sps.friedmanchisquare(*[Y[:, j] for j in range(k)])
    return TestResult(
        "Friedman", float(res.statistic), (float(k - 1),), float(res.pvalue), f"χ²({k - 1}) = {res.statistic:.3f}"
    )


def _wilcoxon(a: FloatArray, b: FloatArray) -> TestResult:
    d = np.asarray(a) - np.asarray(b)
    n = int(np.count_nonzero(d))
    if n == 0:
        return TestResult("Wilcoxon", 0.0, (), 1.0, "W = 0 (no differences)", {"Z": 0.0})
    res = sps.wilcoxon(a, b)
    W = float(res.statistic)
    mu, sd = n * (n + 1) / 4, math.sqrt(n * (n + 1) * (2 * n + 1) / 24)
    z = (W - mu) / sd if sd > 0 else 0.0
    return TestResult(
        "Wilcoxon", W, (), float(res.pvalue), f"W = {W:.1f}, Z = {abs(z):.3f}", {"Z": abs(z), "n": float(n)}
    )


def _paired_t(a: FloatArray, b: FloatArray) -> TestResult:
    n = len(a)
    if n < 2 or float(np.ptp(np.asarray(a) - np.asarray(b))) == 0.0:
        return TestResult("paired t", math.nan, (float(n - 1),), math.nan, "t undefined (constant differences)")
    res = sps.ttest_rel(a, b)
    return TestResult(
        "paired t", float(res.statistic), (float(n - 1),), float(res.pvalue), f"t({n - 1}) = {res.statistic:.3f}"
    )


def paired_test(
    a: Sequence[float] | FloatArray, b: Sequence[float] | FloatArray, alpha: float = ALPHA
) -> tuple[TestResult, NormalityResult]:
    """Paired comparison of ``a`` and ``b`` (n,).

    The paired t-test when the differences pass Shapiro-Wilk, else the Wilcoxon signed-rank test.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired_test needs two (n,) arrays of the same length, got {x.shape} and {y.shape}")
    norm = shapiro(x - y, alpha)
    return (_paired_t(x, y) if norm.normal else _wilcoxon(x, y)), norm


@dataclass(frozen=True)
class Pairwise:
    a: str
    b: str
    test: str
    statistic: float
    p: float
    p_bonferroni: float


def bonferroni_pairwise(Y: FloatArray, conditions: Sequence[str], parametric: bool = True) -> list[Pairwise]:
    """All pairs of columns of ``Y`` (n, k): paired t (or Wilcoxon), p × number of pairs (capped at 1)."""
    pairs = list(combinations(range(Y.shape[1]), 2))
    out = []
    for i, j in pairs:
        r = _paired_t(Y[:, i], Y[:, j]) if parametric else _wilcoxon(Y[:, i], Y[:, j])
        p = r.p
        out.append(
            Pairwise(
                conditions[i],
                conditions[j],
                r.name,
                r.statistic,
                p,
                min(1.0, p * len(pairs)) if math.isfinite(p) else p,
            )
        )
    return out


# ----------------------------------------------------------------------------------------
# one metric, all of a study
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MetricAnalysis:
    metric: str
    label: str
    unit: str
    conditions: tuple[str, ...]
    subjects: tuple[int, ...]
    Y: FloatArray  # (n, k) per-subject means
    descriptives: tuple[Descriptive, ...]
    normality: dict[str, NormalityResult]  # per condition, and "difference" when k = 2
    omnibus: TestResult | None
    anova: RMAnova | None
    posthoc: tuple[Pairwise, ...]
    improvement_pct: dict[str, float]  # (mean_T − mean_c)/mean_T · 100 for c ≠ T: > 0 = c better (lower)
    n_total: int = 0  # subjects in the records (those without a usable trial in some condition are left out)
    successful_only: bool = True

    @property
    def n(self) -> int:
        return len(self.subjects)


def analyze_metric(
    records: Iterable[Mapping[str, Any]],
    metric: str,
    conditions: Sequence[str],
    alpha: float = ALPHA,
    label: str | None = None,
    unit: str | None = None,
    successful_only: bool = True,
) -> MetricAnalysis:
    """The seed 001 §4 analysis of one metric (see the module docstring for the procedure).

    ``successful_only=False`` keeps failed trials too (their metrics as recorded, e.g. the
    completion time of a timed-out trial is the timeout): no subject is then dropped.
    """
    lab, un = METRICS.get(metric, (metric, ""))
    records = list(records)
    n_total = len({r.get("subject") for r in records if r.get("condition") in conditions})
    subs, Y = subject_means(records, metric, conditions, successful_only=successful_only)
    conds = tuple(conditions)
    desc = tuple(descriptive(Y, conds)) if len(subs) else ()
    normality = {c: shapiro(Y[:, j], alpha) for j, c in enumerate(conds)} if len(subs) else {}
    omnibus: TestResult | None = None
    anova: RMAnova | None = None
    posthoc: tuple[Pairwise, ...] = ()
    n, k = Y.shape
    if k == 2 and n >= 2:
        omnibus, nd = paired_test(Y[:, 0], Y[:, 1], alpha)
        normality["difference"] = nd
    elif k >= 3 and n >= 2:
        if all(r.normal for r in normality.values()):
            anova = rm_anova(Y, conds, alpha)
            omnibus = anova.as_test()
            posthoc = tuple(bonferroni_pairwise(Y, conds, parametric=True))
        else:
            omnibus = friedman(Y)
            posthoc = tuple(bonferroni_pairwise(Y, conds, parametric=False))
    improvement: dict[str, float] = {}
    if "T" in conds and n:
        mT = float(np.mean(Y[:, conds.index("T")]))
        for j, c in enumerate(conds):
            if c != "T" and mT != 0.0:
                improvement[c] = (mT - float(np.mean(Y[:, j]))) / mT * 100.0
    return MetricAnalysis(
        metric,
        label or lab,
        unit or un,
        conds,
        tuple(subs),
        Y,
        desc,
        normality,
        omnibus,
        anova,
        posthoc,
        improvement,
        n_total,
        successful_only,
    )


def analyze(
    records: Sequence[Mapping[str, Any]],
    conditions: Sequence[str] | None = None,
    metrics: Mapping[str, tuple[str, str]] = METRICS,
    alpha: float = ALPHA,
    successful_only: bool = True,
) -> list[MetricAnalysis]:
    """:func:`analyze_metric` for every metric; ``conditions`` default: those in ``records`` (T, SF, SH order)."""
    if conditions is None:
        present = {str(r.get("condition")) for r in records}
        conditions = [c for c in ("T", "SF", "SH") if c in present] + sorted(present - {"T", "SF", "SH"})
    return [
        analyze_metric(records, m, conditions, alpha, lab, unit, successful_only) for m, (lab, unit) in metrics.items()
    ]


# ----------------------------------------------------------------------------------------
# tables
# ----------------------------------------------------------------------------------------


def _fmt_p(p: float) -> str:
    if not math.isfinite(p):
        return "—"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _p_eq(p: float) -> str:
    """``p = 0.123`` or ``p < 0.001``."""
    f = _fmt_p(p)
    return f"p {f}" if f.startswith("<") else f"p = {f}"


def _g(x: float) -> str:
    """About three significant digits, never scientific notation."""
    if not math.isfinite(x):
        return "—"
    if abs(x) >= 100:
        return f"{x:.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    return f"{x:.2f}"


def markdown_table(analyses: Sequence[MetricAnalysis], title: str | None = None) -> str:
    """Markdown: per metric, mean ± SD [95 % CI] per condition, the test, its statistic and p,
    the Bonferroni post hoc, the relative change of each condition vs T; then the assumption checks."""
    if not analyses:
        return ""
    conds = analyses[0].conditions
    others = [c for c in conds if c != "T"]
    head = ["metric", "n", *conds, "test", "statistic", "p", "post hoc (Bonferroni)", *[f"{c} vs T" for c in others]]
    lines = []
    if title:
        lines += [f"### {title}", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    notes = []
    for a in analyses:
        cells = [f"{a.label} ({a.unit})" if a.unit else a.label, str(a.n)]
        for d in a.descriptives:
            cells.append(f"{_g(d.mean)} ± {_g(d.sd)} [{_g(d.ci_low)}, {_g(d.ci_high)}]")
        if not a.descriptives:
            cells += ["—"] * len(conds)
        if a.omnibus is not None:
            cells += [a.omnibus.name, a.omnibus.text, _fmt_p(a.omnibus.p)]
        else:
            cells += ["—", "—", "—"]
        cells.append("; ".join(f"{p.a}–{p.b} {_p_eq(p.p_bonferroni)}" for p in a.posthoc) or "—")
        for c in others:
            v = a.improvement_pct.get(c, math.nan)
            cells.append("—" if not math.isfinite(v) else f"{v:+.1f} %")
        lines.append("| " + " | ".join(cells) + " |")
        sw = ", ".join(f"{c}: W = {r.W:.3f}, {_p_eq(r.p)}" if r.tested else f"{c}: n/a" for c, r in a.normality.items())
        note = f"- {a.label}: Shapiro-Wilk {sw or 'n/a'}"
        if a.anova is not None:
            m = a.anova.mauchly
            note += (
                f"; Mauchly W = {m.W:.3f}, χ²({m.df}) = {m.chi2:.3f}, {_p_eq(m.p)}"
                f" ({'sphericity holds' if m.sphericity else 'violated: Greenhouse-Geisser'}), "
                f"ε_GG = {a.anova.eps_gg:.3f}, ε_HF = {a.anova.eps_hf:.3f}, partial η² = {a.anova.partial_eta2:.3f}"
            )
        notes.append(note)
    lines += ["", "Cells: mean ± SD [95 % CI] of the per-subject means; 'vs T': (T − c)/T, positive = lower than T."]
    a0 = analyses[0]
    which = "successful trials only" if a0.successful_only else "all trials, failed ones included"
    lines.append(f"Per-subject means over {which}.")
    dropped = a0.n_total - a0.n
    if dropped > 0 and a0.successful_only:
        lines.append(
            f"**{dropped} of {a0.n_total} subjects left out**: no successful trial in some condition "
            "(see the success table; `report --include-failed` keeps failed trials)."
        )
    lines.append("")
    lines += notes
    return "\n".join(lines) + "\n"


def success_table(records: Sequence[Mapping[str, Any]], conditions: Sequence[str]) -> str:
    """Markdown: trials, successes, mean retries, corrections and clutches per condition."""
    lines = [
        "| condition | trials | success | retries / trial | corrections / trial | clutches / trial | timeouts |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in conditions:
        rs = [r for r in records if r.get("condition") == c]
        if not rs:
            continue
        ok = sum(_truthy(r.get("success")) for r in rs)

        def mean_of(key: str, rs: list[Mapping[str, Any]] = rs) -> float:
            v = [float(r[key]) for r in rs if r.get(key) is not None]
            return float(np.mean(v)) if v else math.nan

        to = sum(str(r.get("reason")) == "timeout" for r in rs)
        lines.append(
            f"| {c} | {len(rs)} | {ok} ({100 * ok / len(rs):.0f} %) | {mean_of('retries'):.2f} | "
            f"{mean_of('corrections'):.2f} | {mean_of('clutches'):.2f} | {to} |"
        )
    return "\n".join(lines) + "\n"
