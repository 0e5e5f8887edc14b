"""``marlspec experiment action-age``: the Fig. 2 experiment from the command line.

Registered through ``marlspec.cli.COMMAND_MODULES``. Importing this module imports neither torch,
rclpy nor matplotlib: they load in the handler. Bad arguments are usage errors (exit 2, one
line); the exit code is 0 when every run completed without a violation, 1 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from marlspec.errors import LoadError
from marlspec.outputs import write_output, write_stdout

from .action_age import (
    MODES,
    ExperimentConfig,
    RunResult,
    _partial_path,
    rate_label,
    rate_problem,
)

__all__ = ["FIGURE_NAME", "SUMMARY_NAME", "register", "render_table", "summary_json"]

FIGURE_NAME = "action_age.png"
"""The figure's file name under ``--out``."""
SUMMARY_NAME = "summary.json"
"""The JSON summary's file name under ``--out`` (the same object ``--json`` writes)."""


def _rates(text: str) -> tuple[float, ...]:
    rates = []
    for item in text.split(","):
        try:
            rate = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a rate in Hz: {item.strip()!r}") from None
        if (problem := rate_problem(rate)) is not None:
            raise argparse.ArgumentTypeError(problem)
        rates.append(rate)
    return tuple(rates)


def _modes(text: str) -> tuple[str, ...]:
    modes = tuple(m.strip() for m in text.split(","))
    for mode in modes:
        if mode not in MODES:
            raise argparse.ArgumentTypeError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    return modes


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _out_dir(text: str) -> Path:
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
    return path


def _unique(values: Sequence[Any]) -> tuple[Any, ...]:
    return tuple(dict.fromkeys(values))


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``marlspec experiment action-age`` to the ``marlspec`` command line."""
    experiment = subparsers.add_parser("experiment", help="run one of the paper's experiments")
    kinds = experiment.add_subparsers(
        dest="experiment", required=True, parser_class=type(experiment)
    )
    parser = kinds.add_parser(
        "action-age",
        help="QMIX on the embedded ROS 2 sim: action_age per rate x learner mode (Fig. 2)",
        description="For every rate x mode: start the built-in sim at that rate (real rclpy), "
        "train QMIX with that learner placement on it, write a CSV per run, one PNG in the "
        "layout of the paper's Fig. 2 and a summary table, all under --out.",
    )
    parser.add_argument(
        "--rates",
        type=_rates,
        action="append",
        metavar="HZ[,HZ...]",
        help="control rates in Hz, comma-separated, repeatable (default 10,20)",
    )
    parser.add_argument(
        "--modes",
        type=_modes,
        default=("async", "sequential"),
        metavar="MODE[,MODE...]",
        help=f"learner placements: {', '.join(MODES)} (default async,sequential)",
    )
    parser.add_argument("--robots", type=_at_least_one, default=3, help="robots (default 3)")
    parser.add_argument(
        "--episodes", type=_at_least_one, default=3, help="episodes per run (default 3)"
    )
    parser.add_argument(
        "--steps", type=_at_least_one, default=100, help="steps per episode (default 100)"
    )
    parser.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    parser.add_argument(
        "--batch-size",
        type=_at_least_one,
        default=32,
        help="episodes per QMIX update (default 32)",
    )
    parser.add_argument("--hidden", type=_at_least_one, default=64, help="GRU width (default 64)")
    parser.add_argument(
        "--update-every",
        type=_at_least_one,
        default=4,
        help="transitions between updates (default 4)",
    )
    parser.add_argument("--out", type=_out_dir, default=Path("action-age"), help="output directory")
    parser.add_argument("--json", metavar="PATH", help="write the summary as JSON ('-': stdout)")
    parser.set_defaults(handler=_action_age)


def summary_json(results: Sequence[RunResult], config: ExperimentConfig) -> dict[str, Any]:
    """The JSON summary: the settings and one row per run (``runs``)."""
    from marlspec.version import __version__

    return {
        "experiment": "action-age",
        "marlspec": __version__,
        "settings": {
            "rates": list(config.rates),
            "modes": list(config.modes),
            "robots": config.robots,
            "episodes": config.episodes,
            "steps": config.steps,
            "seed": config.seed,
            "batch_size": config.batch_size,
            "hidden": config.hidden,
            "update_every": config.update_every,
        },
        "figure": str(config.out / FIGURE_NAME),
        "runs": [r.to_json() for r in results],
    }


def render_table(results: Sequence[RunResult], console: Any) -> None:
    """The summary table, one row per run (and a line per run that did not complete)."""
    from rich import box
    from rich.table import Table

    table = Table(
        title="action-age: QMIX on the built-in ROS 2 sim (stability counts are steps)",
        title_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        collapse_padding=True,
    )
    for column in ("mode", "Hz", "steps", "age", "p95", "upd age", "-1", "0", "1", "2", "trunc"):
        table.add_column(column, justify="left" if column == "mode" else "right", no_wrap=True)
    table.add_column("upd", justify="right")
    table.add_column("upd ms", justify="right")
    for r in results:
        s = r.stability
        table.add_row(
            r.mode,
            rate_label(r.rate),
            str(r.steps),
            _fmt(r.mean_action_age, 3),
            _fmt(r.p95_action_age, 1),
            _fmt(r.mean_action_age_updating, 2),
            *(str(s.get(level, 0)) for level in (-1, 0, 1, 2)),
            f"{r.truncated_episodes}/{r.episodes}",
            str(r.updates),
            _fmt(r.mean_update_ms, 0),
        )
    console.print(table)
    console.print(
        "age, p95: action_age over agent-steps, in commits; upd age: its mean over the steps "
        "whose action overlapped an update; -1/0/1/2: steps per stability "
        "level; trunc: episodes ended by action_age > 8; upd: updates done; upd ms: mean "
        "update wall time"
    )
    for r in results:
        if r.status != "completed" or r.violations:
            console.print(
                f"{r.mode} at {rate_label(r.rate)} Hz: {r.status}, {r.violations} violation(s)"
            )


def _fmt(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


@contextlib.contextmanager
def _progress(
    console: Any, *, enabled: bool
) -> Iterator[Callable[[str, int], Callable[[], None]] | None]:
    if not enabled:
        yield None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    with Progress(
        "{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        current: list[Any] = []

        def start(label: str, total: int) -> Callable[[], None]:
            if current:  # the previous run is over (a truncated episode ends early)
                bar.update(current[0], completed=bar.tasks[current[0]].total)
            task = bar.add_task(label, total=total)
            current[:] = [task]
            return lambda: bar.advance(task)

        yield start
        if current:
            bar.update(current[0], completed=bar.tasks[current[0]].total)


def _outputs(config: ExperimentConfig) -> list[Path]:
    """Every file the experiment writes under ``--out``: a CSV per run, the figure, the summary."""
    csvs = [config.csv_path(mode, rate) for rate in config.rates for mode in config.modes]
    return [*csvs, config.out / FIGURE_NAME, config.out / SUMMARY_NAME]


def _check_out(config: ExperimentConfig) -> None:
    """``--out`` exists (made if need be) and takes every file the experiment writes, before
    any run starts (a folder that refuses files, ``summary.json`` a directory: exit 2 now, not
    after the runs).

    Raises:
        LoadError: naming the folder or the file, and why.
    """
    out = config.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".marlspec-write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise LoadError(f"cannot write in {out}: {err.strerror or err}") from None
    for path in _outputs(config):
        for each in (path, _partial_path(path)):
            if each.exists() and not each.is_file():
                raise LoadError(f"cannot write {each}: it exists and is not a file")


def _clear_reports(config: ExperimentConfig) -> None:
    """No summary or figure of an earlier experiment stays next to this one's CSVs: removed
    before the first run, written again (the summary last) once every run is over. An
    interrupted or failed experiment leaves no file that says it completed."""
    for path in (config.out / SUMMARY_NAME, config.out / FIGURE_NAME):
        try:
            if path.is_symlink() or path.is_file():
                path.unlink()
        except OSError as err:
            raise LoadError(f"cannot remove the earlier {path}: {err.strerror or err}") from None


def _replace(path: Path, write: Callable[[Path], object]) -> None:
    """``write`` the file at a temporary path, then rename it to ``path`` (one line and exit 2
    when either fails: no half-written file at ``path``)."""
    partial = _partial_path(path)
    try:
        write(partial)
        os.replace(partial, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)
        raise LoadError(f"cannot write {path}: {err.strerror or err}") from None


def _action_age(args: argparse.Namespace) -> int:
    from marlspec.conformance.render import stderr_console

    from .action_age import run_experiment
    from .plot import plot_action_age

    rates = _unique([rate for group in args.rates or [(10.0, 20.0)] for rate in group])
    config = ExperimentConfig(
        rates=rates,
        modes=_unique(args.modes),
        robots=args.robots,
        episodes=args.episodes,
        steps=args.steps,
        seed=args.seed,
        batch_size=args.batch_size,
        hidden=args.hidden,
        update_every=args.update_every,
        out=args.out,
    )
    quiet = args.json == "-"
    console = stderr_console()
    _check_out(config)
    _clear_reports(config)
    with _progress(console, enabled=not quiet and console.is_terminal) as progress:
        results = run_experiment(config, progress)
    _replace(
        config.out / FIGURE_NAME,
        lambda path: plot_action_age(results, config.rates, config.modes, path),
    )
    text = json.dumps(summary_json(results, config), indent=2) + "\n"
    _replace(config.out / SUMMARY_NAME, lambda path: path.write_text(text, encoding="utf-8"))
    if quiet:
        write_stdout(text, "the JSON summary")
    else:
        if args.json is not None:  # its folder was checked before the runs (marlspec.cli.main)
            write_output(args.json, text)
        render_table(results, console)
        from rich.markup import escape

        console.print(f"CSV per run, {FIGURE_NAME} and {SUMMARY_NAME} in {escape(str(config.out))}")
    ok = all(r.status == "completed" and not r.violations for r in results)
    return 0 if ok else 1
