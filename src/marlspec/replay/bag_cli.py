"""``marlspec bag info BAG [--json PATH|-]`` and ``marlspec bag mapping BAG [-o FILE]``.

Registered through ``marlspec.cli.COMMAND_MODULES``; rosbags is imported only when a command
runs. Both print what they found on stdout (it is the command's result, not a report); errors
are one line on stderr.
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from marlspec.outputs import ExitCode, say, write_output, write_stdout

from .cli import add_type_options, type_choice

if TYPE_CHECKING:
    from .baginfo import BagSummary, TopicSummary

__all__ = ["register"]

_EPILOG = (
    "exit codes: 0 done, 1 the bag cannot be read (BAG-1), 2 usage or load error (missing "
    "file, not a bag, rosbags missing, nothing to map)"
)


def register(subparsers: Any) -> None:
    """Add the ``bag`` subcommand (``info``, ``mapping``) to the ``marlspec`` parser."""
    parser = subparsers.add_parser(
        "bag",
        help="see what is in a rosbag2 bag, and write a starting replay mapping for it",
        description="Inspect a rosbag2 bag (mcap or sqlite3) before replaying it.",
        epilog=_EPILOG,
    )
    sub = parser.add_subparsers(dest="bag_command", metavar="COMMAND", required=True)
    info = sub.add_parser(
        "info",
        help="topics, types, counts, rates, QoS, duration, storage",
        description="Print each topic of the bag: type, messages (metadata and storage), rate, "
        "QoS, whether its type has a fixed CDR layout and a header; the storage and duration.",
        epilog=_EPILOG,
    )
    info.add_argument("bag", help="the bag: a rosbag2 directory, or a .mcap or .db3 file")
    info.add_argument("--json", metavar="PATH", help="write the JSON summary to PATH ('-': stdout)")
    info.add_argument("--typestore", default="ros2_jazzy", help="for types the bag lacks")
    add_type_options(info)
    info.set_defaults(handler=_info)
    mapping = sub.add_parser(
        "mapping",
        help="write a starting mapping file (every numeric field listed, the step topic guessed)",
        description="Write a TOML replay mapping for the bag: the guessed step topic with one "
        "observation field (it replays as written), every other numeric field commented out.",
        epilog=_EPILOG,
    )
    mapping.add_argument("bag", help="the bag: a rosbag2 directory, or a .mcap or .db3 file")
    mapping.add_argument(
        "-o", "--output", metavar="FILE", help="write it to FILE (default, or '-': stdout)"
    )
    mapping.add_argument("--agent-name", default="robot", help="the agent's name (default robot)")
    mapping.add_argument("--typestore", default="ros2_jazzy", help="for types the bag lacks")
    add_type_options(mapping)
    mapping.set_defaults(handler=_mapping)


def _summary(args: argparse.Namespace, command: str) -> BagSummary | int:
    """The bag's summary, or the exit code after printing one line."""
    from marlspec.errors import ContractViolation

    from .baginfo import bag_summary
    from .bagopen import open_bag
    from .errors import ReplayError

    try:
        with open_bag(args.bag, args.typestore, type_choice(args)) as bag:
            return bag_summary(bag)
    except ReplayError as err:
        say(f"marlspec bag {command}: {err}")
        return ExitCode.USAGE
    except ContractViolation as err:
        for finding in err.findings:
            say(f"marlspec bag {command}: {finding.clause}: {finding.message}")
        return ExitCode.VIOLATIONS


def _qos_text(topic: TopicSummary) -> str:
    seen: list[str] = []
    for q in topic.qos:
        text = f"{q['reliability']}/{q['durability']}/{q['history']}({q['depth']})"
        if text not in seen:
            seen.append(text)
    return "; ".join(seen) or "-"


def render_info(summary: BagSummary) -> str:
    """The human form of ``bag info``."""
    span = "no messages"
    if summary.start_ns is not None:
        span = f"{summary.duration_s:.3f} s from log time {summary.start_ns} ns"
    lines = [
        f"bag:      {summary.path}",
        f"storage:  {summary.storage}",
        f"duration: {span}",
        f"messages: {summary.messages} on {len(summary.topics)} topic(s)",
        "",
    ]
    header = ("topic", "type", "count", "rate", "layout", "header", "qos")
    rows = [header]
    for t in summary.topics:
        count = str(t.read) if t.read == t.count else f"{t.read} (metadata: {t.count})"
        rate = "-" if t.rate_hz is None else f"{t.rate_hz:.4g} Hz"
        layout = "fixed" if t.fixed_layout else "variable" if t.defined else "undefined"
        rows.append(
            (t.name, t.msgtype, count, rate, layout, "yes" if t.header else "no", _qos_text(t))
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(header) - 1)]
    for row in rows:
        lines.append(
            "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=False)) + "  " + row[-1]
        )
    lines += [f"warning: {w}" for w in summary.warnings]
    return "\n".join(line.rstrip() for line in lines)


def _info(args: argparse.Namespace) -> int:

    summary = _summary(args, "info")
    if isinstance(summary, int):
        return summary
    text = json.dumps(summary.to_json(), indent=2)
    if args.json == "-":
        write_stdout(text + "\n", "the JSON summary")
        return ExitCode.OK
    if args.json is not None:
        write_output(args.json, text + "\n")
    write_stdout(render_info(summary) + "\n", "the summary")
    return ExitCode.OK


def _mapping(args: argparse.Namespace) -> int:

    from .baginfo import starting_mapping

    summary = _summary(args, "mapping")
    if isinstance(summary, int):
        return summary
    try:
        text = starting_mapping(summary, args.agent_name)
    except ValueError as err:
        say(f"marlspec bag mapping: {args.bag}: {err}")
        return ExitCode.USAGE
    if args.output is not None and args.output != "-":
        write_output(args.output, text, "--output")
        say(f"wrote {args.output}")
    else:
        write_stdout(text, "the mapping")
    return ExitCode.OK
