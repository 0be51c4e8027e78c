"""Virtual user studies of seed 001 §4 (Experiments #1 and #2): a client of the console.

The harness talks to a console only through its API (``server.client``; the bin and the master
workspace come over the wire as the ``hello``'s ``regions``), reads object shapes from
``scenes`` and uses the pure helpers of ``control`` (the minimum-jerk profile, rotations). It
starts its consoles as child processes (``python -m server.cli serve --headless``) or uses one
given by URL. ``tests/study/test_boundary.py`` enforces these imports.

- :mod:`study.operator_model`: a human-like virtual operator (minimum-jerk reaches,
  monoscopic depth errors, visual corrections, a compliant hand, clutching, grasp retries);
- :mod:`study.runner`: trials (one fresh lockstep session each), the seeded and
  randomised plan, parallel workers or Ray tasks, results files;
- :mod:`study.console`: a console as a child process (start, health wait, stop, no orphans);
- :mod:`study.stats`: Shapiro-Wilk, repeated-measures ANOVA with Mauchly and
  Greenhouse-Geisser, Bonferroni post hoc, Friedman, paired t / Wilcoxon, markdown tables;
- :mod:`study.plots`: bar plots of mean and 95 % CI (seed 001 Fig. 11, 13);
- :mod:`study.report`: the table and plots written beside the results;
- :mod:`study.scripted`: a scripted pick-and-place operator (``examples/pick_cube.py``, tests);
- :mod:`study.errors`: the errors, under :class:`~study.errors.StudyError`;
- ``python -m study``: the command line.

Seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``.
"""

from study.operator_model import (
    OperatorParams,
    OperatorReport,
    SceneView,
    VirtualOperator,
    draw_subject,
    subjects,
)
from study.runner import (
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
from study.stats import analyze, markdown_table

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
