"""The action-age figure in the layout of the paper's Fig. 2 (matplotlib, Agg, imported lazily).

One column per learner mode, one row per rate; each cell has an upper panel with the mean
action_age over the agents per step and a lower panel with the stability signal per step
(orange bars: -1 waiting for the first action after a reset, 0 normal, 1 warning; red: 2,
truncation). Every step of the run is one x position (resets included), episodes are separated
by dotted lines, and all cells share one x and one y scale, so a run cut short by truncations
looks shorter and the cells compare at a glance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .action_age import RunResult, rate_label

__all__ = ["DPI", "FigureLayout", "figure_layout", "plot_action_age"]

DPI = 100
"""Pixels per inch of the PNG."""
_CELL_WIDTH = 6.0
_CELL_HEIGHT = 3.0
_MARGIN = 1.0

ORANGE = "#f28e2b"
RED = "#d62728"


@dataclass(frozen=True, slots=True)
class FigureLayout:
    """The figure's grid, its number of panels (axes) and its size in pixels."""

    rows: int
    columns: int
    panels: int
    width_px: int
    height_px: int


def figure_layout(rates: int, modes: int) -> FigureLayout:
    """The layout of a figure with ``rates`` rows and ``modes`` columns: an upper and a lower
    panel per cell."""
    width = _CELL_WIDTH * modes
    height = _CELL_HEIGHT * rates + _MARGIN
    return FigureLayout(rates, modes, 2 * rates * modes, round(width * DPI), round(height * DPI))


def plot_action_age(
    results: Sequence[RunResult],
    rates: Sequence[float],
    modes: Sequence[str],
    path: Path,
) -> FigureLayout:
    """Draw every run of ``results`` in its (rate, mode) cell and save the PNG at ``path``.

    Returns:
        The figure's layout as drawn (``panels`` counts the axes the figure has).
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    layout = figure_layout(len(rates), len(modes))
    by_cell = {(r.rate, r.mode): r for r in results}
    ceiling = max(
        [2.0] + [r.mean_age for result in results for r in result.records if r.mean_age is not None]
    )
    longest = max([1] + [len(result.records) for result in results])
    fig = plt.figure(figsize=(layout.width_px / DPI, layout.height_px / DPI), dpi=DPI)
    try:
        outer = fig.add_gridspec(len(rates), len(modes), hspace=0.42, wspace=0.16)
        for row, rate in enumerate(rates):
            for col, mode in enumerate(modes):
                cell = outer[row, col].subgridspec(2, 1, height_ratios=(2, 1), hspace=0.08)
                upper = fig.add_subplot(cell[0])
                lower = fig.add_subplot(cell[1], sharex=upper)
                result = by_cell.get((rate, mode))
                if result is not None:
                    _draw(upper, lower, result, ceiling)
                lower.set_xlim(-0.5, longest - 0.5)
                upper.set_title(f"{mode}, {rate_label(rate)} Hz", fontsize=10, loc="left")
                if col == 0:
                    upper.set_ylabel("mean action_age")
                    lower.set_ylabel("stability")
                if row == len(rates) - 1:
                    lower.set_xlabel("step of the run (resets included)")
        fig.suptitle(
            "QMIX on the built-in ROS 2 sim: action_age (commits) and the stability signal",
            fontsize=11,
        )
        inches = layout.height_px / DPI
        fig.subplots_adjust(left=0.06, right=0.99, top=1 - 0.6 / inches, bottom=0.5 / inches)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI, format="png")
        drawn = len(fig.axes)
    finally:
        plt.close(fig)
    return replace(layout, panels=drawn)


def _draw(upper: Any, lower: Any, result: RunResult, ceiling: float) -> None:
    """One cell: the run's mean action_age line and its stability bars."""
    xs = range(len(result.records))
    means = [float("nan") if r.mean_age is None else r.mean_age for r in result.records]
    upper.plot(xs, means, color="#1f77b4", linewidth=0.9)
    upper.axhline(1.0, color="grey", linewidth=0.6, linestyle="--")
    upper.set_ylim(0, ceiling * 1.08 + 0.2)
    upper.tick_params(labelbottom=False)
    mean = "n/a" if result.mean_action_age is None else f"{result.mean_action_age:.2f}"
    upper.text(
        0.99,
        0.95,
        f"mean {mean}, {result.truncated_episodes} truncated, {result.updates} updates",
        transform=upper.transAxes,
        ha="right",
        va="top",
        fontsize=8,
    )
    levels = [r.stability for r in result.records]
    colours = [RED if level == 2 else ORANGE for level in levels]
    lower.bar(xs, levels, width=1.0, color=colours, linewidth=0)
    lower.set_ylim(-1.3, 2.3)
    lower.set_yticks([-1, 0, 1, 2])
    lower.axhline(0.0, color="grey", linewidth=0.5)
    for k, record in enumerate(result.records):
        if record.step is None and k:
            for axis in (upper, lower):
                axis.axvline(k - 0.5, color="grey", linewidth=0.5, linestyle=":")
