"""The clause table: the machine-readable form of ``spec/marlspec-v1.md``.

This table is the single source the validators use for clause IDs, levels and titles. A test
compares it with the normative document, so the two cannot drift apart. Once released, a clause
ID never changes meaning; new clauses get new numbers.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

__all__ = ["CLAUSES", "Clause", "Family", "Level", "clause"]


class Family(enum.StrEnum):
    """Clause families (fixed by DESIGN.md)."""

    EV = "EV"
    """Event order."""
    TC = "TC"
    """Transition completeness and integrity."""
    API = "API"
    """Env and agent interface shape."""
    SP = "SP"
    """Spaces, dtypes, shapes, state."""
    DET = "DET"
    """Determinism and seeding."""
    TO = "TO"
    """Timeouts and liveness."""
    EXC = "EXC"
    """An exception raised by the component under test."""
    AG = "AG"
    """Agent behaviour."""
    ROS = "ROS"
    """Middleware connector."""
    BAG = "BAG"
    """Replay and recording."""


class Level(enum.StrEnum):
    """RFC 2119 requirement level of a clause."""

    MUST = "MUST"
    SHOULD = "SHOULD"


@dataclass(frozen=True, slots=True)
class Clause:
    """One normative clause.

    Attributes:
        id: stable identifier such as ``"TC-2"``.
        level: MUST clauses fail a run; SHOULD clauses are warnings.
        title: a short name, identical to the heading in the spec document.
        checked_by: where marlspec checks it (a module or command).
    """

    id: str
    level: Level
    title: str
    checked_by: str

    @property
    def family(self) -> Family:
        """The family, read off the ID prefix."""
        return Family(self.id.split("-", 1)[0])


_M, _S = Level.MUST, Level.SHOULD
_ORDER = "checks.order (EventOrderValidator, check-trace)"
_TRANS = "checks.transitions (TransitionValidator) and the trainer's StepData builder"
_BOUND = "envs boundary (adapters) with TransitionValidator"
_ADAPT = "envs adapters (return-shape parsing)"
_SPACE = "checks.spaces (SpaceValidator)"
_DET = "checks.determinism (check_determinism)"
_AGENT = "conformance.agent_check (check_agent, marlspec check-agent)"
_TRAIN = "trainer (on_exception: phase, source) and checks.exceptions (exception_findings)"

_TABLE: Final[tuple[Clause, ...]] = (
    Clause("EV-1", _M, "Known events", _ORDER),
    Clause("EV-2", _M, "Grammar order", _ORDER),
    Clause("EV-3", _M, "Complete run", _ORDER),
    Clause("EV-4", _M, "Episode indices", _ORDER),
    Clause("EV-5", _M, "Step indices", _ORDER),
    Clause("EV-6", _M, "Index scope", _ORDER),
    Clause("TC-1", _M, "Joint action covers the active agents", _TRANS),
    Clause("TC-2", _M, "Complete outcome for every active agent", _TRANS),
    Clause("TC-3", _M, "Done agents leave, others stay", _TRANS),
    Clause("TC-4", _M, "Observation continuity", _TRANS),
    Clause("TC-5", _M, "Finite rewards", _TRANS),
    Clause("TC-6", _M, "Joint action not mutated", _BOUND),
    Clause("TC-7", _M, "Returned observations not mutated", _BOUND),
    Clause("API-1", _M, "Return shapes", _ADAPT),
    Clause("API-2", _M, "Agents are possible and never revived", _ADAPT),
    Clause("API-3", _M, "Every live agent observed", _ADAPT),
    Clause("API-4", _M, "Infos are dicts", _ADAPT),
    Clause("API-5", _M, "Flags are booleans", _ADAPT),
    Clause("API-6", _S, "No entries for strangers", _ADAPT),
    Clause("API-7", _S, "Step before reset raises", "conformance.remote (check_env)"),
    Clause("API-8", _M, "No entries for departed agents", _ADAPT),
    Clause(
        "API-9",
        _S,
        "Action masks fit the action space",
        "conformance.actions (read_mask), by the agents of marlspec check",
    ),
    Clause("SP-1", _M, "Observations in space", _SPACE),
    Clause("SP-2", _M, "Stable spaces", _SPACE),
    Clause("SP-3", _M, "Stable state", _SPACE),
    Clause("SP-4", _M, "Actions in space", _SPACE),
    Clause("SP-5", _S, "Spaces are the same objects", _SPACE),
    Clause("DET-1", _M, "Same seed, same episode", _DET),
    Clause("DET-2", _M, "Re-seeding reproduces", _DET),
    Clause(
        "DET-3",
        _S,
        "Seeds matter",
        "checks.determinism (check_determinism, holds_random_generator)",
    ),
    Clause(
        "TO-1",
        _M,
        "Bounded env calls",
        "trainer.timeout (CallGuard, step_timeout) and checks.exceptions",
    ),
    Clause("TO-2", _M, "Bounded agent calls", _AGENT),
    Clause("EXC-1", _M, "Env does not raise", _TRAIN),
    Clause("EXC-2", _M, "Agents do not raise", _TRAIN),
    Clause("EXC-3", _M, "Callbacks do not raise", _TRAIN),
    Clause("AG-1", _M, "Masks honoured", _AGENT),
    Clause("AG-2", _M, "Inputs not mutated", _AGENT),
    Clause("AG-3", _M, "Action latency within budget", _AGENT),
    Clause("AG-4", _M, "Learning does not stall acting", _AGENT),
    Clause("AG-5", _M, "Flush is a barrier", _AGENT),
    Clause("AG-6", _M, "Nothing left running", _AGENT),
    Clause("AG-7", _M, "Declared determinism holds", _AGENT),
    Clause("AG-8", _M, "Reloaded state acts alike", _AGENT),
    Clause("BAG-1", _M, "Readable bag", "replay.bagopen (open_bag), marlspec replay"),
    Clause("BAG-2", _M, "Mapped topics and fields exist", "replay.sources, replay.recorded"),
    Clause("BAG-3", _M, "Known message types", "replay.bagopen (open_bag), marlspec replay"),
    Clause("BAG-4", _M, "At least one step", "replay.timeline, replay.recorded"),
    Clause("BAG-5", _M, "Commit indices increase", "replay.timeline (commit, target rules)"),
    Clause("BAG-6", _S, "No missed commits", "replay.timeline (commit rule)"),
    Clause("BAG-7", _M, "Recorded digests reproduce", "replay.run (replay_bag)"),
    Clause("BAG-8", _S, "Complete recording", "replay.recorded, replay.salvage"),
    Clause("BAG-9", _M, "Chronological order", "replay.order (Bag.read)"),
    Clause("BAG-10", _S, "Metadata describes the storage", "replay.bag, replay.storage_read"),
    Clause(
        "BAG-11", _S, "Bag definitions agree with the chosen ones", "replay.bag, replay.typedefs"
    ),
    Clause("ROS-1", _M, "Commit milestone", "ros.validate (RosValidator), ros.board"),
    Clause("ROS-2", _M, "Commits never go back", "ros.board (CommitBoard, the connector)"),
    Clause("ROS-3", _M, "action_age and stability", "ros.validate (RosValidator), ros.env"),
    Clause("ROS-4", _M, "Graph matches the configuration", "ros.graph (Ros2ParallelEnv start-up)"),
    Clause("ROS-5", _M, "Reset observations follow the reset", "ros.board (reset protocols)"),
    Clause("ROS-6", _M, "Nothing left running", "conformance.faults, ros.injection"),
    Clause("ROS-7", _M, "Recovers when the faults stop", "conformance.faults (check_faults)"),
)

CLAUSES: Final[MappingProxyType[str, Clause]] = MappingProxyType({c.id: c for c in _TABLE})
"""Every clause of spec v1, keyed by ID, in document order."""


def clause(clause_id: str) -> Clause:
    """Look up a clause by ID.

    Raises:
        KeyError: with the list of known IDs when ``clause_id`` is not in the spec.
    """
    try:
        return CLAUSES[clause_id]
    except KeyError:
        known = ", ".join(CLAUSES)
        raise KeyError(f"unknown clause {clause_id!r}; spec v1 has: {known}") from None
