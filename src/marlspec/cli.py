"""The ``marlspec`` command line. ``main(argv) -> int``; exit codes are fixed by DESIGN.md.

0 conformant, 1 violations found, 2 usage or load error (one clear line), 3 internal error.
"""

from __future__ import annotations

import argparse
import enum
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

from marlspec.conformance.render import render_report, stderr_console
from marlspec.conformance.report import Report
from marlspec.conformance.traces import check_trace
from marlspec.errors import LoadError, TraceFormatError
from marlspec.version import __version__

__all__ = ["COMMAND_MODULES", "ExitCode", "main"]

COMMAND_MODULES: tuple[str, ...] = ()
"""Modules that add subcommands: each has ``register(subparsers)``, which adds its parser with
``set_defaults(handler=fn)`` where ``fn(args) -> int``. They must import optional dependencies
(rclpy, rosbags, torch) only inside the handler, so ``marlspec --help`` works without them."""


class ExitCode(enum.IntEnum):
    """Process exit codes of every marlspec command."""

    OK = 0
    VIOLATIONS = 1
    USAGE = 2
    INTERNAL = 3


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(ExitCode.USAGE, f"marlspec: error: {message} (see marlspec --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="marlspec", description="Verifiable multi-agent RL training.")
    parser.add_argument("--version", action="version", version=f"marlspec {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    trace = sub.add_parser("check-trace", help="check a JSON Lines event trace (EV clauses)")
    trace.add_argument("file", help="the trace file")
    trace.add_argument("--json", metavar="PATH", help="write the JSON report to PATH ('-': stdout)")

    trace.set_defaults(handler=_check_trace)

    demo = sub.add_parser("demo", help="run random agents on the bundled env with every validator")
    demo.add_argument("--episodes", type=int, default=5)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--trace", default="demo-trace.jsonl", help="where to write the trace")
    demo.add_argument("--json", metavar="PATH", help="write the trace report as JSON ('-': stdout)")
    demo.set_defaults(handler=_demo)

    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(sub)
    return parser


def _emit(report: Report, json_target: str | None) -> int:
    if json_target == "-":
        sys.stdout.write(report.dumps() + "\n")
    else:
        if json_target:
            Path(json_target).write_text(report.dumps() + "\n", encoding="utf-8")
        render_report(report, stderr_console())
    return ExitCode.OK if report.passed else ExitCode.VIOLATIONS


def _check_trace(args: argparse.Namespace) -> int:
    try:
        report = check_trace(args.file)
    except TraceFormatError as err:
        print(f"marlspec check-trace: {args.file}: {err}", file=sys.stderr)
        return ExitCode.USAGE
    except OSError as err:
        print(
            f"marlspec check-trace: cannot read {args.file}: {err.strerror or err}", file=sys.stderr
        )
        return ExitCode.USAGE
    return _emit(report, args.json)


def _demo(args: argparse.Namespace) -> int:
    from marlspec.demo import run_demo

    return run_demo(
        episodes=args.episodes, seed=args.seed, trace=Path(args.trace), json_target=args.json
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit code."""
    args = _parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except LoadError as err:
        print(f"marlspec {args.command}: {err}", file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        print("marlspec: interrupted", file=sys.stderr)
        return ExitCode.INTERNAL
    except Exception as err:
        print(
            f"marlspec {args.command}: internal error: {type(err).__name__}: {err} "
            "(a bug in marlspec; please report it)",
            file=sys.stderr,
        )
        return ExitCode.INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
