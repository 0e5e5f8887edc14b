"""``marlspec replay BAG [--mapping FILE] [--agent TARGET] [--dump FILE] [--json PATH|-]``.

Registered through ``marlspec.cli.COMMAND_MODULES``; rosbags is imported only when the command
runs, so ``marlspec --help`` works without it.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from marlspec.outputs import HUMAN_STDERR, ExitCode, say, write_output, write_stdout

__all__ = ["add_type_options", "register", "type_choice"]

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
        help="evaluation mode: the agent (module:attr or file.py:attr: an agent class or a "
        "zero-argument factory, or an object with get_action) acts, in a child process, and its "
        "actions are compared with the logged ones",
    )
    parser.add_argument(
        "--timeout",
        type=_positive,
        default=10.0,
        help="bound in seconds for importing the agent target and building the agent (default 10)",
    )
    parser.add_argument(
        "--json", metavar="PATH", help="write the JSON report to PATH ('-': stdout)"
    )
    parser.add_argument(
        "--dump",
        metavar="FILE",
        help="write every replayed transition to FILE: JSON Lines, or NumPy arrays for .npz",
    )
    add_type_options(parser)
    parser.set_defaults(handler=_replay)


def add_type_options(parser: Any) -> None:
    """``--types FILE_OR_DIR`` (repeatable) and ``--prefer-typestore`` (BAG-11)."""
    parser.add_argument(
        "--types",
        metavar="FILE_OR_DIR",
        action="append",
        default=[],
        help="message definitions that override the bag's: a pkg/msg/Name.msg file, or a "
        "directory tree of them (repeatable)",
    )
    parser.add_argument(
        "--prefer-typestore",
        action="store_true",
        help="the typestore's definitions (ROS 2 Jazzy by default) override the bag's",
    )


def type_choice(args: argparse.Namespace) -> Any:
    """The TypeChoice of ``--types`` and ``--prefer-typestore``."""
    from .typedefs import TypeChoice

    return TypeChoice(tuple(Path(p) for p in args.types), bool(args.prefer_typestore))


def _positive(text: str) -> float:
    """A timeout in seconds: a finite positive number, at most a day."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value <= _RUN_S:
        raise argparse.ArgumentTypeError(f"must be a number of seconds in (0, 86400], got {text}")
    return value


_STARTUP_S = 60.0
"""Bound for the child interpreter to start (before the agent target is imported)."""
_RUN_S = 24 * 3600.0
"""The replay itself is not bounded per call; this only keeps the wait finite."""


def _in_child(
    bag: str,
    mapping: str | None,
    agent: str,
    timeout: float,
    dump: str | None = None,
    types: Any = None,
) -> Any:
    """The replay with ``agent`` (``""``: logged actions), run in a supervised child: the agent
    target and the mapping's reward functions are imported there (each bounded by ``timeout``,
    the agent with its factory), never in this process.

    Raises:
        LoadError: the agent target cannot be loaded (one line: it raised, exited, killed the
            child or did not finish within ``timeout``), or the ``dump`` file could not be
            written.
        ReplayError: the bag or mapping is unusable.
    """
    from marlspec.checks.findings import Finding
    from marlspec.conformance.child import Child, ChildDied, ChildTimeout
    from marlspec.conformance.loading import receive_loaded
    from marlspec.errors import LoadError

    from .digest import StepDataDigest
    from .errors import ReplayError
    from .run import ReplayMode, ReplayResult

    files = os.pathsep.join(str(p) for p in types.files) if types is not None else ""
    prefer = "1" if types is not None and types.prefer_typestore else ""
    child = Child(
        "marlspec.replay.child",
        [bag, mapping or "", agent, dump or "", files, prefer],
        prefix="marlspec-replay-",
    )
    child.start()
    try:
        try:
            message = receive_loaded(child, _STARTUP_S, timeout, then=_RUN_S)
        except ChildDied as err:  # after loading: it died while the agent acted
            tail = child.output_tail.strip().splitlines()[-1:] or [""]
            who = "the agent acted" if agent else "the mapping's reward function ran"
            finding = Finding(
                "EXC-2" if agent else "EXC-1",
                f"the replay's process died ({err.how}) while {who}"
                + (f"; last output: {tail[0][:200]}" if tail[0] else ""),
            )
            mode = ReplayMode.EVALUATION if agent else ReplayMode.LOGGED
            return ReplayResult(
                bag, "", "", mode, 0, 0, StepDataDigest().hexdigest, (finding,), status="crashed"
            )
        except ChildTimeout:
            name = agent or mapping or "the replay"
            raise LoadError(f"{name}: the replay's child did not answer in time") from None
    finally:
        child.close()
    kind = message[0]
    if kind == "load-error":
        raise LoadError(message[1])
    if kind == "replay-error":
        raise ReplayError(message[1])
    if kind == "dump-error":
        raise LoadError(message[1])
    if kind == "internal":
        raise RuntimeError(message[1])
    return message[1]


def _listeners(note: Callable[[str], None] | None, dump: Any) -> tuple[Any, ...]:
    """The replay's callbacks: the progress line's (only when it is drawn: no work a step
    otherwise) and the dump's."""
    from .progress import ReplayProgress

    return (*(() if note is None else (ReplayProgress(note),)), *(() if dump is None else (dump,)))


_LOG_WIDTH = 160
"""Columns of the human report when stderr is no terminal and ``COLUMNS`` is unset (a CI log):
wide enough that a verdict line is not broken at 80."""


def _console(default: Callable[..., Any]) -> Any:
    """The terminal's console (rich follows its width, or ``COLUMNS``), else a wide one."""
    if HUMAN_STDERR.isatty() or os.environ.get("COLUMNS", "").isdigit():
        return default()
    return default(width=_LOG_WIDTH)


def _replay(args: argparse.Namespace) -> int:
    """The command; its output paths (``--json``, ``--dump``) were checked before it runs
    (:func:`marlspec.cli.main`: a folder that exists, no input of the replay, no other output)."""
    from marlspec.conformance.render import escape, render_report, status_line, stderr_console
    from marlspec.errors import LoadError

    from .dump import TransitionDump
    from .errors import ReplayError
    from .mapping import mapping_code
    from .run import replay_bag

    dump = None if args.dump is None else TransitionDump(Path(args.dump))
    types = type_choice(args)
    shown = _console(stderr_console) if args.json != "-" else None  # a status line, on a terminal
    try:
        code = mapping_code(args.mapping)  # a reward function is user code, as an agent is
        if args.agent is None and not code:  # no user code: the bag and the mapping are data
            with status_line(shown, "marlspec replay", "reading the bag") as note:
                result = replay_bag(
                    args.bag,
                    None if args.mapping is None else Path(args.mapping),
                    callbacks=_listeners(note, dump),
                    types=types,
                )
        else:  # the child writes the dump: the transitions are there
            first = "in a child process, with " + (args.agent or "the mapping's reward code")
            with status_line(shown, "marlspec replay", first):
                result = _in_child(
                    args.bag,
                    args.mapping,
                    args.agent or "",
                    args.timeout,
                    args.dump if dump else None,
                    types,
                )
    except ReplayError as err:
        say(f"marlspec replay: {err}")
        return ExitCode.USAGE
    if dump is not None and dump.error is not None:  # the child's raised as a LoadError
        raise LoadError(dump.error)  # not the bag's fault: exit 2, no report
    report = result.report()
    if args.json == "-":
        write_stdout(report.dumps() + "\n")
    else:
        if args.json is not None:
            write_output(args.json, report.dumps() + "\n")
        console = _console(stderr_console)
        render_report(report, console)
        if result.status == "not run":  # nothing replayed: no counts, no digest of nothing
            return ExitCode.OK if report.passed else ExitCode.VIOLATIONS
        console.print(  # the storage and the agents' names are the bag's and the mapping's
            f"{result.transitions} transition(s) in {result.episodes} episode(s), "
            f"{result.mode.value} mode, {escape(result.storage)} storage"
        )
        console.print(f"StepData digest: {result.digest}", soft_wrap=True)
        for agent_id, agreement in result.agreement.items():
            error = agreement.mean_abs_error
            extra = "" if error is None else f", mean |error| {error:.6g}"
            console.print(
                f"agreement {escape(agent_id)}: {agreement.agreed}/{agreement.steps} steps "
                f"({agreement.rate:.1%}){extra}"
            )
    return ExitCode.OK if report.passed else ExitCode.VIOLATIONS
