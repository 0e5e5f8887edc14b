"""The fault relay inserted into a connector env: the hook ``marlspec check --faults`` sets.

``marlspec check TARGET --faults PROFILE`` runs the target in its env child with
:data:`PLAN_VAR` set to a :class:`FaultPlan` (JSON). Every :class:`~marlspec.ros.Ros2ParallelEnv`
built in that process then starts a fault relay (:class:`~marlspec.ros.faults.FaultRelay`)
between its graph and its node and attaches through it (:func:`~marlspec.ros.faults.through_relay`):
the target's factory starts its sim as it always does, and the relay sits between that sim and
the connector, whatever the factory.

An env is built through a clean relay. The plan has a schedule per cell of the matrix: episode
``2k`` runs under cell ``k``'s schedule (at its reset a relay with the schedule replaces the
clean one, so the schedule's message numbers count from the episode's start) and episode
``2k + 1`` without faults (a clean relay again). So the episode after the faults is run by the
same connector that lived through them (or by the one the trainer rebuilt after a hang), and
one env process, one sim and one connector serve the whole matrix.

Each reset offers a :class:`FaultProbe` extras payload: whether the episode runs under the
faults, the reset's number in the process, and what is left running in the env's process beyond
what ran at its first reset (threads by name, child processes): ROS-6.

No ROS imports here (the relay is a child process).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marlspec._clock import Clock

from .config import ConnectorConfig
from .faults import FaultRelay, relay_config_for, through_relay
from .schedule import FaultSchedule, schedule_from_mapping

__all__ = ["PLAN_VAR", "FaultPlan", "FaultProbe", "Injection", "active_plan"]

PLAN_VAR = "MARLSPEC_FAULT_PLAN"
"""The environment variable that carries a :class:`FaultPlan` (JSON) into the env's process."""

_SETTLE_S = 2.0
"""How long a reset waits for threads and processes of closed envs to end before it counts
them as left running."""


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """What the relay does in an env process: episode after episode, faults, then none.

    Episode ``2k`` runs under ``schedules[k]`` and episode ``2k + 1`` without faults (the
    recovery episode of cell ``k``); past the schedules, no faults. An episode is known by its
    reset's seed (the trainer resets episode ``i`` with ``seed + i``), so the plan holds however
    often the env or its process is rebuilt.

    Attributes:
        schedules: the faults of each cell.
        seed: the run seed (episode ``i`` resets with ``seed + i``).
        step_timeout: the connector's ``step_timeout`` during the check (``None``: its own).
    """

    schedules: tuple[FaultSchedule, ...]
    seed: int = 0
    step_timeout: float | None = None

    def to_json(self) -> str:
        """The plan as :data:`PLAN_VAR` carries it."""
        return json.dumps(
            {
                "schedules": [dataclasses.asdict(s) for s in self.schedules],
                "seed": self.seed,
                "step_timeout": self.step_timeout,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> FaultPlan:
        """The plan :meth:`to_json` wrote.

        Raises:
            ValueError: for text that is not such a plan.
        """
        raw = json.loads(text)
        if not isinstance(raw, dict):
            raise ValueError(f"{PLAN_VAR} must hold a JSON object")
        step_timeout = raw.get("step_timeout")
        return cls(
            tuple(schedule_from_mapping(dict(s)) for s in raw.get("schedules", ())),
            seed=int(raw.get("seed", 0)),
            step_timeout=None if step_timeout is None else float(step_timeout),
        )

    def cell_of(self, episode: int) -> int | None:
        """The cell whose faults run in ``episode`` (``None``: a fault-free episode)."""
        cell, recovery = divmod(episode, 2)
        return cell if not recovery and 0 <= cell < len(self.schedules) else None


@dataclass(frozen=True, slots=True)
class FaultProbe:
    """Offered with each reset of an env the relay was inserted into.

    Attributes:
        faulty: the episode this reset begins runs under the plan's faults.
        reset: the reset's number in the env's process (from 1).
        episode: the episode, as the plan knows it from the reset's seed.
        leftovers: threads (by name) and child processes alive in the env's process beyond
            those of its first reset, after a bounded wait for closing ones to end.
        injected: see below.
    """

    faulty: bool
    reset: int
    episode: int
    leftovers: tuple[str, ...] = ()
    injected: int | None = None
    """When this reset ends a faulty episode: how many messages that episode's faults touched
    by its last step call (0: none fired, the episode ended before them); ``None`` otherwise or
    when unknown (:func:`_episode_count`)."""


class _Process:
    """What the env's process has seen: its resets and what ran at the first of them."""

    def __init__(self) -> None:
        self.resets = 0
        self.baseline: collections.Counter[str] | None = None


_STATE = _Process()
_PLAN: list[FaultPlan | None] = []


def active_plan() -> FaultPlan | None:
    """The plan :data:`PLAN_VAR` carries in this process (``None``: no faults check runs).

    Raises:
        ValueError: when the variable holds no valid plan.
    """
    if not _PLAN:
        text = os.environ.get(PLAN_VAR)
        _PLAN.append(None if not text else FaultPlan.from_json(text))
    return _PLAN[0]


def _running() -> collections.Counter[str]:
    """This process's threads by name and its live child processes (``process NAME``)."""
    names: collections.Counter[str] = collections.Counter(
        t.name for t in threading.enumerate() if t.is_alive()
    )
    me = str(os.getpid()).encode()
    try:
        entries = [e for e in os.listdir("/proc") if e.isdigit()]
    except OSError:
        return names
    for entry in entries:
        try:
            stat = Path(f"/proc/{entry}/stat").read_bytes()
        except OSError:
            continue
        close = stat.rfind(b")")
        fields = stat[close + 2 :].split()
        if len(fields) > 1 and fields[1] == me and fields[0] != b"Z":
            comm = stat[stat.find(b"(") + 1 : close].decode("utf-8", "replace")
            names[f"process {comm}"] += 1
    return names


def _leftovers() -> tuple[str, ...]:
    """What runs beyond the first reset's baseline (waits, bounded, for closing things)."""
    if _STATE.baseline is None:
        _STATE.baseline = _running()
        return ()
    deadline = Clock.now() + _SETTLE_S
    while True:
        extra = _running() - _STATE.baseline
        if not extra or Clock.now() >= deadline:
            return tuple(sorted(f"{name} (x{n})" if n > 1 else name for name, n in extra.items()))
        time.sleep(0.05)  # a closed env's threads and processes end on their own


class Injection:
    """The relay of one connector env (made by the env when :func:`active_plan` is set).

    Args:
        config: the connector's own configuration (the graph's names).
        plan: the faults.

    Raises:
        SimStartError: the relay did not start (a topic of ``config`` is missing).
    """

    def __init__(self, config: ConnectorConfig, plan: FaultPlan) -> None:
        if plan.step_timeout is not None:
            config = config.replace(step_timeout=plan.step_timeout)
        self.plan = plan
        self.source = config
        self.domain_id = (
            config.domain_id
            if config.domain_id is not None
            else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
        )
        self.cell: int | None = None
        """The cell whose faults the relay applies now (``None``: none)."""
        self.swapped = False
        """Whether the last :meth:`before_reset` replaced the relay (the connector then waits
        for a message of every robot through the new one before it resets the graph)."""
        self._said: int | None = None
        """What the faulty relay had said it did when the episode's last step call ended
        (``None``: no step call read it)."""
        self.relay: FaultRelay | None = self._start(None)
        self.config = through_relay(config)
        """The configuration the connector attaches with (the relay's names)."""

    def _start(self, schedule: FaultSchedule | None) -> FaultRelay:
        relay = FaultRelay(relay_config_for(self.source), schedule, domain_id=self.domain_id)
        relay.start()
        return relay

    def before_reset(self, seed: int | None) -> FaultProbe:
        """Start or stop the faults for the episode this reset begins; the probe to offer.

        The faults start at a reset (a relay with the cell's schedule replaces the clean one),
        so the schedule's message numbers count from the episode's start whatever building the
        env took; they stop at the next reset (a clean relay again).
        """
        _STATE.resets += 1
        episode = seed - self.plan.seed if seed is not None else _STATE.resets - 1
        cell = self.plan.cell_of(episode)
        self.swapped = cell != self.cell
        injected = None
        if self.swapped:
            old, self.relay = self.relay, None
            if old is not None:
                old.close()
                if self.cell is not None:  # the faulty episode ends: did its faults fire?
                    injected = _episode_count(self._said, old)
            self.cell = cell
            self.relay = self._start(None if cell is None else self.plan.schedules[cell])
        self._said = None
        return FaultProbe(cell is not None, _STATE.resets, episode, _leftovers(), injected)

    def stepped(self) -> None:
        """After each step call (returned or raised) of a faulty episode: note what its faults
        had done by then."""
        if self.cell is not None and self.relay is not None:
            said = self.relay.said()
            if said is not None:
                self._said = said

    def poll(self) -> Any:
        """The relay's exit status (``None`` while it runs)."""
        return None if self.relay is None else self.relay.poll()

    def close(self) -> None:
        """Stop the relay (idempotent)."""
        relay, self.relay = self.relay, None
        if relay is not None:
            relay.close()


def _episode_count(said: int | None, relay: FaultRelay) -> int | None:
    """How many messages a faulty episode's faults touched by its last step call, from what
    its relay had ``said`` by then (:meth:`FaultRelay.said`) or, when no step call read that,
    from what it counted until it was closed; ``None`` when that is unknown.

    A relay says its first fault at once (before the faulted message leaves it), so a ``said``
    0 means that no fault had fired when the last step call ended: faults on the messages that
    flow on after it, until the reset replaces the relay, met no step. The closed relay's count
    is final only when it said it (:attr:`FaultRelay.applied_final`); a relay killed before
    that leaves what it said last, a lower bound, which says that the faults fired when it is
    positive and nothing when it is 0 or missing (``None``, never "none fired").
    """
    if said is not None:
        return said
    if relay.applied_final or relay.applied:
        return relay.applied
    return None
