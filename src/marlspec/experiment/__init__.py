"""The paper's experiments, runnable: ``marlspec experiment action-age`` (section V.B, Fig. 2).

- :class:`ExperimentConfig`, :func:`run_experiment` -- QMIX on the embedded ROS 2 sim for every
  control rate x learner placement; one :class:`RunResult` and one CSV (:data:`CSV_COLUMNS`)
  per run.
- :func:`plot_action_age` -- the figure in the layout of Fig. 2 (matplotlib, the ``plot`` extra).

Importing this package imports neither torch, rclpy nor matplotlib.
"""

from __future__ import annotations

from .action_age import (
    CSV_COLUMNS,
    MAX_RATE,
    MIN_RATE,
    MODES,
    ExperimentConfig,
    RunResult,
    StepLog,
    StepRecord,
    csv_columns,
    rate_label,
    rate_problem,
    run_experiment,
    run_one,
)
from .plot import FigureLayout, figure_layout, plot_action_age

__all__ = [
    "CSV_COLUMNS",
    "MAX_RATE",
    "MIN_RATE",
    "MODES",
    "ExperimentConfig",
    "FigureLayout",
    "RunResult",
    "StepLog",
    "StepRecord",
    "csv_columns",
    "figure_layout",
    "plot_action_age",
    "rate_label",
    "rate_problem",
    "run_experiment",
    "run_one",
]
