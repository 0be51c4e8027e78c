"""Virtual user studies of seed 001 §4 (Experiments #1 and #2) over the console's websocket API.

- :mod:`server.study.operator_model`: a human-like virtual operator (minimum-jerk reaches,
  monoscopic depth errors, visual corrections, a compliant hand, clutching, grasp retries);
- :mod:`server.study.runner`: trials (one fresh lockstep session each), the seeded and
  randomised plan, parallel workers or Ray tasks, results files;
- :mod:`server.study.stats`: Shapiro-Wilk, repeated-measures ANOVA with Mauchly and
  Greenhouse-Geisser, Bonferroni post hoc, Friedman, paired t / Wilcoxon, markdown tables;
- :mod:`server.study.plots`: bar plots of mean and 95 % CI (seed 001 Fig. 11, 13);
- ``python -m server.study``: the command line.

Seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``.
"""

from server.study.operator_model import (
    OperatorParams,
    OperatorReport,
    SceneView,
    VirtualOperator,
    draw_subject,
    subjects,
)
from server.study.runner import (
    CONDITION_MODES,
    EXPERIMENTS,
    ModeUnavailable,
    StudyConfig,
    StudyError,
    TrialSpec,
    load_results,
    plan_trials,
    run_study,
    run_trial,
)
from server.study.stats import analyze, markdown_table

__all__ = [
    "CONDITION_MODES",
    "EXPERIMENTS",
    "ModeUnavailable",
    "OperatorParams",
    "OperatorReport",
    "SceneView",
    "StudyConfig",
    "StudyError",
    "TrialSpec",
    "VirtualOperator",
    "analyze",
    "draw_subject",
    "load_results",
    "markdown_table",
    "plan_trials",
    "run_study",
    "run_trial",
    "subjects",
]
