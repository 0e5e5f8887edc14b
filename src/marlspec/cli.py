"""The ``marlspec`` command line. ``main(argv) -> int``; exit codes are fixed by DESIGN.md.

0 conformant, 1 violations found, 2 usage or load error (one clear line), 3 internal error.
"""

from __future__ import annotations

import _thread
import argparse
import contextlib
import dataclasses
import importlib
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from marlspec.conformance.child import adopt_orphans, stop_all
from marlspec.conformance.options import MAX_SECONDS
from marlspec.conformance.render import escape, render_report, status_line, stderr_console
from marlspec.conformance.report import Report
from marlspec.conformance.traces import check_trace
from marlspec.errors import LoadError, TraceFormatError
from marlspec.outputs import (
    ExitCode,
    inputs_of,
    no_stale_reports,
    refused_outputs,
    say,
    scan_outputs,
    write_output,
    write_stdout,
)
from marlspec.version import __version__

__all__ = ["COMMAND_MODULES", "ExitCode", "main", "write_output", "write_stdout"]

COMMAND_MODULES: tuple[str, ...] = (
    "marlspec.replay.cli",
    "marlspec.replay.bag_cli",
    "marlspec.ros.cli",
    "marlspec.experiment.cli",
)
"""Modules that add subcommands: each has ``register(subparsers)``, which adds its parser with
``set_defaults(handler=fn)`` where ``fn(args) -> int``. They must import optional dependencies
(rclpy, rosbags, torch) only inside the handler, so ``marlspec --help`` works without them."""


class _ArgvError(SystemExit):
    """What argparse found wrong with the command line: exit 2, the line printed by :func:`main`
    once no stale report is left."""

    def __init__(self, message: str) -> None:
        super().__init__(ExitCode.USAGE)
        self.message = message


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise _ArgvError(message)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="marlspec", description="Verifiable multi-agent RL training.")
    parser.add_argument("--version", action="version", version=f"marlspec {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    check = sub.add_parser("check", help="certify an environment against the spec")
    check.add_argument("target", help="module:attr, file.py:attr, or a PettingZoo module name")
    _report_options(check)
    check.add_argument(
        "--profile",
        choices=("quick", "full"),
        default="quick",
        help="quick (default, seconds) or full (more examples, longer episodes)",
    )
    check.add_argument("--seed", type=_seed, default=0, help="makes the check reproducible")
    check.add_argument(
        "--episodes",
        type=_at_least(1),
        metavar="N",
        help="episodes per run, instead of the profile's (more episodes reach more behaviour)",
    )
    check.add_argument(
        "--max-steps",
        type=_at_least(1),
        metavar="N",
        help="step limit per episode, instead of the profile's: raise it for an env whose "
        "episodes end (termination, truncation, departures) later than the profile looks",
    )
    check.add_argument(
        "--timeout",
        type=_seconds,
        default=10.0,
        help="bound in seconds for every env call (default 10)",
    )
    check.add_argument(
        "--build-timeout",
        type=_seconds,
        metavar="S",
        help="bound in seconds for building the env (its factory): default --timeout, at "
        "least 30 (a ROS target starts a sim and waits for its graph)",
    )
    check.add_argument("--strict", action="store_true", help="SHOULD clauses fail the run too")
    check.add_argument("--save-repro", metavar="PATH", help="save the failures' reproducers")
    check.add_argument(
        "--replay-repro",
        metavar="PATH",
        help="replay saved reproducers against TARGET instead of searching",
    )
    check.add_argument(
        "--faults",
        metavar="PROFILE",
        help="certify a ROS 2 connector env through the fault relay: quick, full, search "
        "(Hypothesis draws schedules and shrinks a failing one) or a schedule file "
        "(--save-repro writes the failing schedule; replay it with --faults FILE)",
    )
    check.set_defaults(handler=_check)

    agent = sub.add_parser("check-agent", help="certify an agent against the spec")
    agent.add_argument("agent", help="module:attr or file.py:attr: a factory taking the EnvSpec")
    agent.add_argument("--env", help="an env target (default: the bundled reference envs)")
    _report_options(agent)
    agent.add_argument("--seed", type=_seed, default=0, help="makes the check reproducible")
    agent.add_argument("--episodes", type=_at_least(2), default=3, help="episodes per env (>= 2)")
    agent.add_argument(
        "--action-budget-ms",
        type=_positive,
        default=50.0,
        help="p99 budget for get_action and for the learning hooks (default 50)",
    )
    agent.add_argument(
        "--timeout",
        type=_seconds,
        default=10.0,
        help="bound in seconds for every agent and env call (default 10)",
    )
    agent.add_argument("--strict", action="store_true", help="SHOULD clauses fail the run too")
    agent.set_defaults(handler=_check_agent)

    trace = sub.add_parser("check-trace", help="check a JSON Lines event trace (EV clauses)")
    trace.add_argument("file", help="the trace file")
    _report_options(trace)

    trace.set_defaults(handler=_check_trace)

    demo = sub.add_parser("demo", help="run random agents on the bundled env with every validator")
    demo.add_argument("--episodes", type=_at_least(1), default=5)
    demo.add_argument("--seed", type=_seed, default=0)
    demo.add_argument("--trace", default="demo-trace.jsonl", help="where to write the trace")
    demo.add_argument("--json", metavar="PATH", help="write the trace report as JSON ('-': stdout)")
    demo.set_defaults(handler=_demo)

    ros_demo = sub.add_parser(
        "demo-ros", help="certify the embedded ROS 2 env, then train random agents on it"
    )
    ros_demo.add_argument("--episodes", type=_at_least(1), default=3)
    ros_demo.add_argument("--seed", type=_seed, default=0)
    ros_demo.add_argument("--csv", default="demo-action-age.csv", help="action_age per step")
    ros_demo.add_argument("--json", metavar="PATH", help="'-': the report and summary as JSON")
    ros_demo.set_defaults(handler=_ros_demo)

    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(sub)
    return parser


_MAX_SECONDS = MAX_SECONDS
"""The longest bound a ``--timeout`` may give (about 11 days): waits take finite numbers."""


def _positive(text: str) -> float:
    """A finite number > 0 (``inf`` and ``nan`` are refused: no wait or budget is endless)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def _seconds(text: str) -> float:
    value = _positive(text)
    if value > _MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"must be at most {_MAX_SECONDS:g} s, got {text}")
    return value


def _profile(args: argparse.Namespace) -> Any:
    """The named profile, with ``--episodes`` and ``--max-steps`` in place of its own."""
    from marlspec.conformance.session import PROFILES

    profile = PROFILES[args.profile]
    changes = {k: v for k, v in (("episodes", args.episodes), ("max_steps", args.max_steps)) if v}
    return dataclasses.replace(profile, **changes) if changes else args.profile


def _at_least(low: int) -> Callable[[str], int]:
    """An int >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text}")
        return value

    parse.__name__ = f"int >= {low}"  # argparse names the type in its messages
    return parse


_seed = _at_least(0)
"""Seeds are non-negative (numpy's generators, and most envs, refuse negative ones)."""


def _report_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", metavar="PATH", help="write the JSON report to PATH ('-': stdout)"
    )
    parser.add_argument("--junit", metavar="PATH", help="write a JUnit XML report to PATH")


def _emit(report: Report, json_target: str | None, junit: str | None = None) -> int:
    if junit:
        from marlspec.conformance.junit import to_junit

        write_output(junit, to_junit(report), "--junit")
    if json_target == "-":
        write_stdout(report.dumps() + "\n")
    else:
        if json_target:
            write_output(json_target, report.dumps() + "\n")
        render_report(report, stderr_console())
    return ExitCode.OK if report.passed else ExitCode.VIOLATIONS


def _check(args: argparse.Namespace) -> int:
    from marlspec.conformance.check import check_env, replay_reproducers
    from marlspec.conformance.render import render_check_details
    from marlspec.conformance.script import Reproducer, load_reproducers, save_reproducers

    quiet = args.json == "-"
    console = stderr_console()
    if args.faults is not None:
        return _check_faults(args, console, quiet=quiet)
    if args.replay_repro:  # against TARGET: the env after a fix, or the one the file names
        repros = [
            dataclasses.replace(r, target=args.target) for r in load_reproducers(args.replay_repro)
        ]
        report = replay_reproducers(
            repros,
            timeout=args.timeout,
            strict=args.strict or None,
            build_timeout=args.build_timeout,
        )
        return _emit(report, args.json, args.junit)
    with status_line(console, "marlspec check", "starting the env", enabled=not quiet) as note:
        report = check_env(
            args.target,
            profile=_profile(args),
            seed=args.seed,
            timeout=args.timeout,
            strict=args.strict,
            progress=note,
            build_timeout=args.build_timeout,
        )
    code = _emit(report, args.json, args.junit)  # the report first: a side file may fail
    saved = args.save_repro
    if saved and report.reproducers:
        try:
            Path(saved).parent.mkdir(parents=True, exist_ok=True)
            save_reproducers(
                saved, [r for r in report.reproducers.values() if isinstance(r, Reproducer)]
            )
        except OSError as err:
            say(
                f"marlspec check: cannot write {saved}: {err.strerror or err} (the report "
                "was written; the reproducers are in it)"
            )
            return ExitCode.USAGE
    if not quiet:
        render_check_details(report, console, saved=saved)
    return code


def _check_faults(args: argparse.Namespace, console: Any, *, quiet: bool) -> int:
    from marlspec.conformance.fault_matrix import FaultReproducer, schedule_toml
    from marlspec.conformance.faults import check_faults
    from marlspec.conformance.render import render_fault_matrix

    if args.replay_repro:
        raise LoadError("--faults and --replay-repro do not go together (replay: --faults FILE)")
    with status_line(console, "marlspec check", "starting the env", enabled=not quiet) as note:
        report = check_faults(args.target, args.faults, seed=args.seed, progress=note)
    code = _emit(report, args.json, args.junit)
    failing = [r for r in report.reproducers.values() if isinstance(r, FaultReproducer)]
    if args.save_repro and failing:
        first = failing[0]
        try:
            Path(args.save_repro).parent.mkdir(parents=True, exist_ok=True)
            Path(args.save_repro).write_text(
                schedule_toml(first.schedule, f"{first.clause} under {first.label}"),
                encoding="utf-8",
            )
        except OSError as err:
            say(
                f"marlspec check: cannot write {args.save_repro}: {err.strerror or err} (the "
                "report was written; the schedule is in it)"
            )
            return ExitCode.USAGE
    if not quiet:
        render_fault_matrix(report, console)
        for label in dict.fromkeys(r.label for r in failing):
            repro = next(r for r in failing if r.label == label)
            clauses = ", ".join(r.clause for r in failing if r.label == label)
            console.print(f"\nschedule that fails {clauses} ({label}):", markup=False)
            console.print(schedule_toml(repro.schedule).rstrip(), markup=False)
        if failing:
            saved = args.save_repro or "FILE (save it with --save-repro FILE)"
            console.print(f"replay: marlspec check {args.target} --faults {saved}", markup=False)
    return code


def _check_agent(args: argparse.Namespace) -> int:
    from marlspec.conformance.agent_check import check_agent
    from marlspec.conformance.render import render_check_details

    report = check_agent(
        args.agent,
        env=args.env,
        seed=args.seed,
        episodes=args.episodes,
        action_budget_ms=args.action_budget_ms,
        timeout=args.timeout,
        strict=args.strict,
    )
    code = _emit(report, args.json, args.junit)
    if args.json != "-":
        console = stderr_console()
        for env, stats in report.meta.get("latency_ms", {}).items():
            console.print(  # the env is the user's target: a path with [/x] in it is no markup
                f"{escape(env)}: get_action p50 {stats['get_action_p50']} ms, p99 "
                f"{stats['get_action_p99']} ms; hooks p99 {stats['hooks_p99']} ms"
            )
        render_check_details(report, console, saved=None, replay=False)
    return code


def _check_trace(args: argparse.Namespace) -> int:
    try:
        report = check_trace(args.file)
    except TraceFormatError as err:
        raise LoadError(f"{args.file}: {err}") from err
    except OSError as err:
        raise LoadError(f"cannot read {args.file}: {err.strerror or err}") from err
    return _emit(report, args.json, args.junit)


def _demo(args: argparse.Namespace) -> int:
    from marlspec.demo import run_demo

    return run_demo(
        episodes=args.episodes, seed=args.seed, trace=Path(args.trace), json_target=args.json
    )


def _ros_demo(args: argparse.Namespace) -> int:
    from marlspec.demo import run_ros_demo

    return run_ros_demo(
        episodes=args.episodes, seed=args.seed, csv=Path(args.csv), json_target=args.json
    )


_STOP_GRACE_S = 10.0
"""How long the checker may take to unwind after SIGINT or SIGTERM before it exits anyway."""

_REDELIVER_S = 0.01
"""How soon an interrupt that Python dropped (raised in a ``gc`` callback) is delivered again."""


class _Stop:
    """SIGINT and SIGTERM while a command runs: every child's process tree is killed at once,
    the command unwinds (``KeyboardInterrupt``), and :func:`main` exits ``128 + signal`` with
    one line. Should unwinding take longer than ``_STOP_GRACE_S``, the process exits anyway.

    A handler runs wherever the main thread is, a ``gc`` callback or a ``__del__`` included,
    where Python prints the ``KeyboardInterrupt`` as an "Exception ignored in" traceback and
    drops it (seen with Hypothesis's gc timing callback): ``sys.unraisablehook`` keeps that
    silent and has the interrupt delivered again, outside the callback (a second signal that
    lands in a callback too is dropped and delivered again the same way)."""

    def __init__(self, command: str, *, final: bool = False) -> None:
        self.command = command
        self.final = final
        """This process exits when the command ends (the CLI's own, not ``main(argv)``)."""
        self.signum: int | None = None
        self._announced = threading.Lock()
        self._timer: threading.Timer | None = None
        self._previous: dict[int, Any] = {}
        self._previous_hook: Callable[[Any], object] | None = None
        self._dropped = False  # the KeyboardInterrupt raised went where Python drops it

    def __enter__(self) -> _Stop:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
            self._previous_hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        return self

    def __exit__(self, *exc: object) -> None:
        if self._timer is not None:
            self._timer.cancel()
        for signum, handler in self._previous.items():
            # the CLI's own process is about to exit with what its reports say (the verdict,
            # or 128 + N): a signal now (a second Ctrl-C while unwinding, one just after the
            # verdict) is ignored, not allowed to end it with an exit code they do not say
            signal.signal(signum, signal.SIG_IGN if self.final else handler)
        if self._previous_hook is not None:
            sys.unraisablehook = self._previous_hook

    def _handle(self, signum: int, _frame: object) -> None:
        stop_all()
        if self.signum is not None:
            if self._dropped:  # the first one was dropped in a callback: raise it here
                self._dropped = False
                raise KeyboardInterrupt
            return  # a second signal while unwinding: the children are dead again, go on
        self.signum = signum
        self._timer = threading.Timer(_STOP_GRACE_S, self._force_exit)
        self._timer.daemon = True
        self._timer.start()
        raise KeyboardInterrupt

    def _unraisable(self, unraisable: Any) -> None:
        if self.signum is not None and isinstance(unraisable.exc_value, KeyboardInterrupt):
            self._dropped = True
            # from another thread, a moment later: the handler then runs at the main thread's
            # next step after this hook (run from here, it would raise inside the hook)
            again = threading.Timer(_REDELIVER_S, _thread.interrupt_main)
            again.daemon = True
            again.start()
            return
        if self._previous_hook is not None:
            self._previous_hook(unraisable)

    def _force_exit(self) -> None:
        stop_all()
        os._exit(self.announce())

    def announce(self) -> int:
        """Print the one line (once); return the exit code."""
        signum = self.signum or signal.SIGINT
        if self._announced.acquire(blocking=False):
            word = (
                "interrupted"
                if signum == signal.SIGINT
                else f"terminated ({signal.Signals(signum).name})"
            )
            say(f"marlspec {self.command}: {word}")
        return 128 + signum


_SUPERVISING = frozenset({"check", "check-agent", "replay"})
"""The commands whose only children are supervised ones (:class:`~.conformance.child.Child`):
the CLI process adopts what those leave behind, to kill it."""


def _keep_hypothesis_out_of_the_cwd() -> None:
    """Hypothesis keeps its files (a cache of each module's constants) in ``./.hypothesis``;
    the checks' searches would leave that in the user's project. The CLI's own process and its
    children keep them in the user's cache instead (unless ``HYPOTHESIS_STORAGE_DIRECTORY``
    says where)."""
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    os.environ.setdefault(
        "HYPOTHESIS_STORAGE_DIRECTORY", os.path.join(cache, "marlspec", "hypothesis")
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit code (``128 + N`` after signal N: 130 for Ctrl-C)."""
    args: argparse.Namespace | None = None
    try:  # Ctrl-C before the command's handler is in place: one line, no traceback
        parser = _parser()
        words = list(sys.argv[1:] if argv is None else argv)
        try:
            args = parser.parse_args(words)
        except _ArgvError as err:  # exit 2 as well: no report of an earlier run stays
            with contextlib.suppress(Exception):  # whatever fails here: exit 2, one line
                named, others = scan_outputs(parser, words)
                no_stale_reports(named, err.message, inputs=inputs_of(others))
            say(f"marlspec: error: {err.message} (see marlspec --help)")
            raise
        if refused_outputs(parser, words, args):  # before anything is written: exit 2
            return ExitCode.USAGE
        if argv is None:  # this process is the CLI's own
            _keep_hypothesis_out_of_the_cwd()
            if args.command in _SUPERVISING:
                adopt_orphans()
    except KeyboardInterrupt as err:  # SIGTERM too, raised by the entry's handler
        signum = int(getattr(err, "signum", signal.SIGINT))
        if argv is None:  # exiting: a second signal changes nothing
            for each in (signal.SIGINT, signal.SIGTERM):
                signal.signal(each, signal.SIG_IGN)
        if args is not None:  # its reports say so, as after a later signal
            with contextlib.suppress(BaseException):
                no_stale_reports(args, f"interrupted by signal {signum}", "Interrupted", "run")
        say(f"marlspec: {'terminated (SIGTERM)' if signum == signal.SIGTERM else 'interrupted'}")
        return 128 + signum
    with _Stop(args.command, final=argv is None) as stop:
        try:
            # until the command writes its verdict, its report files say it did not finish
            no_stale_reports(args, _UNFINISHED, "Unfinished", "run")
            code = int(args.handler(args))
        except KeyboardInterrupt:
            return _interrupted(stop, args)
        except SystemExit as err:  # never the command's own: its exit code is no verdict
            if stop.signum is not None:
                return _interrupted(stop, args)
            message = f"internal error: SystemExit({err.code!r}) raised in the command"
            no_stale_reports(args, message, "InternalError", "run")
            say(f"marlspec {args.command}: {message}")
            return ExitCode.INTERNAL
        except LoadError as err:
            if stop.signum is not None:
                return _interrupted(stop, args)
            no_stale_reports(args, str(err))
            say(f"marlspec {args.command}: {err}")
            return ExitCode.USAGE
        except Exception as err:
            if stop.signum is not None:  # the interrupt, swallowed on the way, broke something
                return _interrupted(stop, args)
            message = f"internal error: {type(err).__name__}: {err}"
            no_stale_reports(args, message, "InternalError", "run")
            say(f"marlspec {args.command}: {message} (a bug in marlspec; please report it)")
            return ExitCode.INTERNAL
        return _interrupted(stop, args) if stop.signum is not None else code


_UNFINISHED = "the run did not finish (it was killed, or is still running)"


def _interrupted(stop: _Stop, args: argparse.Namespace) -> int:
    """Exit ``128 + N`` after signal N, with report files that say so (whatever the run wrote
    before the signal came: the exit code is not its verdict)."""
    signum = stop.signum or signal.SIGINT
    no_stale_reports(args, f"interrupted by signal {signum}", "Interrupted", "run")
    return stop.announce()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
