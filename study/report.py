"""The study report: statistics table (markdown), success table and bar plots, written beside the results."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from study import stats
from study.plots import plot_metrics
from study.runner import EXPERIMENTS

__all__ = ["write_report"]

TITLES = {"exp1": "Experiment #1 (one object)", "exp2": "Experiment #2 (four objects)"}


def write_report(
    out_dir: Path, records: Sequence[Mapping[str, Any]], experiment: str, *, include_failed: bool = False
) -> str:
    """Analyse ``records`` (seed 001 §4), write ``table.md`` and ``<experiment>_metrics.png``; return the markdown.

    ``include_failed``: per-subject means over all trials (failed ones with their recorded
    metrics) instead of the successful ones only.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    present = {str(r.get("condition")) for r in records}
    conds = [c for c in EXPERIMENTS[experiment].conditions if c in present] if experiment in EXPERIMENTS else None
    analyses = stats.analyze(records, conds, successful_only=not include_failed)
    title = TITLES.get(experiment, experiment)
    n_subjects = len({r.get("subject") for r in records})
    md = stats.markdown_table(analyses, title=f"{title}: {n_subjects} subjects, {len(records)} trials")
    md += "\n" + stats.success_table(records, analyses[0].conditions if analyses else sorted(present))
    (out_dir / "table.md").write_text(md)
    plot_metrics(analyses, out_dir / f"{experiment}_metrics.png", title=title)
    return md
