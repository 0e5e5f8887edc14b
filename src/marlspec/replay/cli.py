"""``marlspec replay BAG [--mapping FILE] [--agent TARGET] [--dump FILE] [--json PATH|-]``.

Registered through ``marlspec.cli.COMMAND_MODULES``; rosbags is imported only when the command
runs, so ``marlspec --help`` works without it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]

_EPILOG = (
    "exit codes: 0 no violation, 1 violations (BAG findings or the validators'), 2 usage or "
    "load error (missing file, not a bag, invalid mapping, rosbags missing), 3 internal error"
)


def register(subparsers: Any) -> None:
    """Add the ``replay`` subcommand to the ``marlspec`` parser."""
    parser = subparsers.add_parser(
        "replay",
        help="replay a rosbag2 bag through the trainer with every validator (BAG clauses)",
        description="Replay a rosbag2 bag (mcap or sqlite3) through the trainer with every "
        "validator and print the transition count, the findings and the StepData digest.",
        epilog=_EPILOG,
    )
    parser.add_argument("bag", help="the bag: a rosbag2 directory, or a .mcap or .db3 file")
    parser.add_argument(
        "--mapping",
        metavar="FILE",
        help="the mapping file (TOML, or YAML with PyYAML); omit it for a marlspec recording",
    )
    parser.add_argument(
        "--agent",
        metavar="TARGET",
        help="evaluation mode: the agent (module:attr or file.py:attr; an object with get_action, "
        "or a zero-argument factory) acts, and its actions are compared with the logged ones",
    )
    parser.add_argument(
        "--json", metavar="PATH", help="write the JSON report to PATH ('-': stdout)"
    )
    parser.add_argument(
        "--dump",
        metavar="FILE",
        help="write every replayed transition to FILE: JSON Lines, or NumPy arrays for .npz",
    )
    parser.set_defaults(handler=_replay)


def _agent(target: str) -> Any:
    from marlspec.conformance.targets import load_target
    from marlspec.errors import LoadError

    obj = load_target(target)
    if not callable(getattr(obj, "get_action", None)) and callable(obj):
        try:
            obj = obj()
        except Exception as err:
            raise LoadError(f"{target}: calling it raised {type(err).__name__}: {err}") from err
    if not callable(getattr(obj, "get_action", None)):
        raise LoadError(f"{target}: {type(obj).__name__} has no get_action(request) method")
    return obj


_LOG_WIDTH = 160
"""Columns of the human report when stderr is no terminal and ``COLUMNS`` is unset (a CI log):
wide enough that a verdict line is not broken at 80."""


def _console(default: Any) -> Any:
    """The terminal's console (rich follows its width, or ``COLUMNS``), else a wide one."""
    if sys.stderr.isatty() or os.environ.get("COLUMNS", "").isdigit():
        return default()
    from rich.console import Console

    return Console(stderr=True, highlight=False, width=_LOG_WIDTH)


def _dump(path: str | None) -> Any:
    """The TransitionDump for ``--dump``, None, or what is wrong with the path."""
    if path is None:
        return None
    from .dump import TransitionDump

    target = Path(path)
    if target.is_dir():
        return f"--dump {path}: is a directory"
    if not target.parent.is_dir():
        return f"--dump {path}: no such directory {target.parent}"
    return TransitionDump(target)


def _replay(args: argparse.Namespace) -> int:
    from marlspec.cli import ExitCode
    from marlspec.conformance.render import render_report, stderr_console

    from .errors import ReplayError
    from .run import replay_bag

    dump = _dump(args.dump)
    if isinstance(dump, str):
        print(f"marlspec replay: {dump}", file=sys.stderr)
        return ExitCode.USAGE
    try:
        agent = None if args.agent is None else _agent(args.agent)
        result = replay_bag(
            args.bag,
            None if args.mapping is None else Path(args.mapping),
            agent=agent,
            callbacks=() if dump is None else (dump,),
        )
    except ReplayError as err:
        print(f"marlspec replay: {err}", file=sys.stderr)
        return ExitCode.USAGE
    report = result.report()
    if args.json == "-":
        sys.stdout.write(report.dumps() + "\n")
    else:
        if args.json:
            Path(args.json).write_text(report.dumps() + "\n", encoding="utf-8")
        console = _console(stderr_console)
        render_report(report, console)
        if result.status == "not run":  # nothing replayed: no counts, no digest of nothing
            return ExitCode.OK if report.passed else ExitCode.VIOLATIONS
        console.print(
            f"{result.transitions} transition(s) in {result.episodes} episode(s), "
            f"{result.mode.value} mode, {result.storage} storage"
        )
        console.print(f"StepData digest: {result.digest}", soft_wrap=True)
        for agent_id, agreement in result.agreement.items():
            error = agreement.mean_abs_error
            extra = "" if error is None else f", mean |error| {error:.6g}"
            console.print(
                f"agreement {agent_id}: {agreement.agreed}/{agreement.steps} steps "
                f"({agreement.rate:.1%}){extra}"
            )
    return ExitCode.OK if report.passed else ExitCode.VIOLATIONS
