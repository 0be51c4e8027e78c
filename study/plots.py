"""Bar plots of the study metrics: mean and 95 % confidence interval per condition (seed 001 Fig. 11, 13).

One figure per experiment, one panel per metric (completion time, linear path, angular motion);
bars are the means of the per-subject means, error bars the t-based 95 % CI, dots the subjects,
and the omnibus test's p above each panel. matplotlib with the non-interactive Agg backend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from study.stats import MetricAnalysis  # noqa: E402

__all__ = ["COLORS", "plot_metrics"]

#: Bar colour per condition.
COLORS: dict[str, str] = {"T": "#8c8c8c", "SF": "#4c72b0", "SH": "#dd8452"}


def _p_text(p: float) -> str:
    if not math.isfinite(p):
        return ""
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


def plot_metrics(analyses: Sequence[MetricAnalysis], path: Path, title: str = "", dpi: int = 120) -> Path:
    """Write one PNG with a bar panel per metric of ``analyses``; returns ``path``.

    Each panel: bar = mean, error bar = 95 % CI, grey dots = per-subject means (jittered),
    panel title = metric, unit and the omnibus test's p.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = max(1, len(analyses))
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.6), squeeze=False)
    rng = np.random.default_rng(0)  # jitter only
    for ax, a in zip(axes[0], analyses, strict=False):
        conds = list(a.conditions)
        x = np.arange(len(conds))
        means = [d.mean for d in a.descriptives] or [math.nan] * len(conds)
        lo = [d.mean - d.ci_low if math.isfinite(d.ci_low) else 0.0 for d in a.descriptives] or [0.0] * len(conds)
        hi = [d.ci_high - d.mean if math.isfinite(d.ci_high) else 0.0 for d in a.descriptives] or [0.0] * len(conds)
        ax.bar(x, means, color=[COLORS.get(c, "#55a868") for c in conds], width=0.6, edgecolor="black", linewidth=0.6)
        ax.errorbar(x, means, yerr=[lo, hi], fmt="none", ecolor="black", capsize=5, linewidth=1.2)
        if a.n:
            for j in range(len(conds)):
                jx = x[j] + rng.uniform(-0.12, 0.12, size=a.n)
                ax.scatter(jx, a.Y[:, j], s=9, color="black", alpha=0.35, zorder=3, linewidths=0)
        ax.set_xticks(x, conds)
        ax.set_ylabel(f"{a.label} ({a.unit})" if a.unit else a.label)
        sub = _p_text(a.omnibus.p) if a.omnibus is not None else ""
        ax.set_title(f"{a.label}\n{a.omnibus.name + ', ' if a.omnibus else ''}{sub}", fontsize=9)
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[0][len(analyses) :]:
        ax.axis("off")
    n_sub = analyses[0].n if analyses else 0
    fig.suptitle(f"{title} (n = {n_sub}; mean and 95 % CI)" if title else f"n = {n_sub}; mean and 95 % CI", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
