"""Fault injection as a component of its own: the relay process and ``marlspec faults``.

No ROS imports here (the node itself is :mod:`marlspec.ros.relay`).

- :class:`FaultRelay` -- the relay node (:mod:`marlspec.ros.relay`) as a child process, started,
  watched and stopped like the sim's :class:`~marlspec.ros.process.SimProcess`.
- :func:`start_relay` -- the relay for a connector configuration: it carries the observation
  topics (and ``/clock`` when commits come from it) forward and the command topics back, and
  returns the started relay with the connector configuration that attaches through it.
- :func:`through_relay` -- that remapped connector configuration alone.

Services and parameters (reset, pause, seed) are not relayed: the connector calls the sim's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from .config import ConnectorConfig
from .process import ChildProcess
from .schedule import FaultSchedule, RelayConfig, load_schedule

__all__ = [
    "FaultRelay",
    "add_faults_arguments",
    "register",
    "relay_arguments",
    "relay_config_for",
    "start_relay",
    "through_relay",
]


STATS_PREFIX = "marlspec-faults stats "
"""A stderr line of the running relay: its per-topic counts so far, as JSON. Said as it becomes
ready, at once at its first fault (before the faulted message leaves it), then within 0.2 s of
each change."""
FINAL_PREFIX = "marlspec-faults final "
"""The relay's stderr line once it stopped carrying messages (a clean stop, or its executor
failed): its final per-topic counts, as JSON, said before its node is closed."""
CRASH_NOTE = "fault: crashing at message"
"""What the relay prints when a ``crash_at`` rule ends it."""
_SAID_TAIL = 1 << 16
"""How much of the end of its output :meth:`FaultRelay.said` reads (many stats lines)."""
FAULT_COUNTS = ("dropped", "duplicated", "held", "partitioned", "delayed", "backdated", "stalled")
"""The counts of messages a fault touched (the others: ``in``, ``out``)."""


class FaultRelay(ChildProcess):
    """The fault relay running as a child process.

    Args:
        config: which topics it carries, under which names.
        schedule: the faults it applies.
        domain_id: its ROS domain.
        ready_timeout: bound of the wait for its ready line (it waits for its topics first), s.
    """

    _ready_line = b"marlspec-faults ready"
    _what = "the fault relay"

    def __init__(
        self,
        config: RelayConfig,
        schedule: FaultSchedule | None = None,
        *,
        domain_id: int,
        ready_timeout: float | None = None,
        localhost: bool = True,
    ) -> None:
        super().__init__(
            domain_id=domain_id,
            ready_timeout=config.ready_timeout + 20.0 if ready_timeout is None else ready_timeout,
            localhost=localhost,
        )
        self.config = config
        self.schedule = schedule if schedule is not None else FaultSchedule()

    applied: int | None = None
    """After :meth:`close`: how many messages its faults touched (a crash counts one). When
    :attr:`applied_final`, the relay's own final count; otherwise it was killed before it said
    that, and this is what it last said (a lower bound: the count of at most 0.2 s before, or
    of its first fault) or ``None`` when it said nothing (it never started)."""
    applied_final: bool = False
    """After :meth:`close`: whether :attr:`applied` is the relay's final count (it stopped and
    said it, or crashed). A count that is not final may be lower than what the faults did: 0
    then does not say that none fired."""

    def close(self) -> None:
        """Stop the relay and read what its faults did (:attr:`applied`) before its output goes."""
        self.stop()
        self.applied, self.applied_final = self._counted()
        super().close()

    def said(self) -> int | None:
        """While it runs: how many messages its faults touched as it last said (a crash counts
        one); ``None`` when there is nothing to read (it says 0 before it is ready). The count
        may be 0.2 s old, but not its first fault: 0 means that none had fired."""
        return self._counted(tail=_SAID_TAIL)[0]

    def _counted(self, tail: int | None = None) -> tuple[int | None, bool]:
        """The count on the relay's last complete counts line, and whether the line is final."""
        text = self._stderr_text(tail)
        if text is None:
            return None, False
        lines = text.splitlines()
        if lines and not text.endswith("\n"):
            lines.pop()  # a line still being written
        if any(CRASH_NOTE in line for line in lines):
            return 1, True
        for line in reversed(lines):
            for prefix, final in ((FINAL_PREFIX, True), (STATS_PREFIX, False)):
                if line.startswith(prefix):
                    count = _fault_total(line[len(prefix) :])
                    if count is not None:
                        return count, final
        return None, False

    def _command(self) -> list[str]:
        return [
            sys.executable,
            "-m",
            "marlspec.ros.relay",
            f"--relay-json={json.dumps(dataclasses.asdict(self.config))}",
            f"--schedule-json={json.dumps(dataclasses.asdict(self.schedule))}",
        ]


def _fault_total(text: str) -> int | None:
    """The messages the faults touched, from a counts line's JSON (``None``: not such JSON)."""
    try:
        stats = json.loads(text)
        return sum(int(r.get(k, 0)) for r in stats.values() for k in FAULT_COUNTS)
    except (ValueError, AttributeError, TypeError):
        return None


def relay_config_for(connector: ConnectorConfig, prefix: str = "/relay") -> RelayConfig:
    """The relay that sits between ``connector`` and its graph (observations and the joined
    topics forward, commands back, ``/clock`` forward when it is the commit source)."""
    robots = connector.robots
    forward = [connector.topic(connector.observation_topic, r) for r in robots]
    forward += [connector.topic(j.topic, r) for j in connector.joined_topics for r in robots]
    if connector.commit_source == "clock":
        forward.append(connector.clock_topic)
    backward = [connector.topic(connector.command_topic, r) for r in connector.robots]
    return RelayConfig(prefix=prefix, forward=tuple(forward), backward=tuple(backward))


def through_relay(connector: ConnectorConfig, prefix: str = "/relay") -> ConnectorConfig:
    """``connector`` attached to the relay's names instead of the graph's."""
    changes: dict[str, Any] = {
        "observation_topic": prefix + connector.observation_topic,
        "command_topic": prefix + connector.command_topic,
        "joined_topics": tuple(
            dataclasses.replace(j, topic=prefix + j.topic) for j in connector.joined_topics
        ),
    }
    if connector.commit_source == "clock":
        changes["clock_topic"] = prefix + connector.clock_topic
    return connector.replace(**changes)


def start_relay(
    connector: ConnectorConfig,
    schedule: FaultSchedule | None = None,
    *,
    domain_id: int,
    prefix: str = "/relay",
) -> tuple[FaultRelay, ConnectorConfig]:
    """Start the relay for ``connector`` (the graph must be up); the connector config to use.

    Raises:
        SimStartError: when the relay exits or does not get ready in time (a topic missing).
    """
    relay = FaultRelay(relay_config_for(connector, prefix), schedule, domain_id=domain_id)
    relay.start()
    return relay, through_relay(connector, prefix)


# -- command line ----------------------------------------------------------------------------


def add_faults_arguments(parser: argparse.ArgumentParser) -> None:
    """The relay's options (shared by ``marlspec faults`` and ``python -m marlspec.ros.relay``)."""
    parser.add_argument(
        "--schedule", metavar="FILE", help="fault schedule (TOML: seed, [[rule]]); none: no faults"
    )
    parser.add_argument("--prefix", default="/relay", help="connector-side namespace (/relay)")
    parser.add_argument(
        "--forward", action="append", default=[], metavar="TOPIC", help="sim topic to carry out"
    )
    parser.add_argument(
        "--backward", action="append", default=[], metavar="TOPIC", help="sim topic to feed"
    )
    parser.add_argument(
        "--discover", default="", metavar="PREFIX", help="carry every topic under PREFIX too"
    )
    parser.add_argument("--ready-timeout", type=float, default=10.0, help="topic wait bound, s")
    parser.add_argument("--node-name", default="marlspec_faults", help="the relay node's name")
    parser.add_argument("--relay-json", help=argparse.SUPPRESS)
    parser.add_argument("--schedule-json", help=argparse.SUPPRESS)
    parser.add_argument("--announce", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--watch-stdin", action="store_true", help=argparse.SUPPRESS)


def relay_arguments(args: argparse.Namespace) -> tuple[RelayConfig, FaultSchedule]:
    """The relay configuration and schedule the parsed options describe.

    Raises:
        ValueError: for out-of-range values or a bad schedule file, naming them.
        OSError: when the schedule file cannot be read.
    """
    import tomllib

    from .relay import decode_arguments

    if args.relay_json is not None:
        return decode_arguments(args.relay_json, args.schedule_json or "{}")
    config = RelayConfig(
        prefix=args.prefix,
        forward=tuple(args.forward),
        backward=tuple(args.backward),
        discover=args.discover,
        ready_timeout=args.ready_timeout,
        node_name=args.node_name,
    )
    if args.schedule is None:
        return config, FaultSchedule()
    try:
        return config, load_schedule(args.schedule)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{args.schedule}: not TOML ({err})") from None
    except ValueError as err:
        raise ValueError(f"{args.schedule}: {err}") from None


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``marlspec faults`` to the ``marlspec`` command line."""
    parser = subparsers.add_parser(
        "faults",
        help="run the fault relay between a ROS 2 graph and a connector (Ctrl-C stops it)",
        description="Subscribes each --forward topic T (any type, raw bytes) and republishes it "
        "as PREFIX+T; subscribes PREFIX+T for each --backward topic T and publishes T; applies "
        "the schedule's seeded faults per topic (delay, drop, bursts, duplicates, reordering, "
        "stalls, a crash), each decided by (seed, topic, message number) alone.",
    )
    add_faults_arguments(parser)
    parser.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    try:
        config, schedule = relay_arguments(args)
    except (ValueError, OSError) as err:
        print(f"marlspec faults: {err}", file=sys.stderr)
        return 2
    from .relay import serve

    return serve(config, schedule, announce=args.announce, watch_stdin=args.watch_stdin)
