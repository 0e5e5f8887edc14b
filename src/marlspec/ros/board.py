"""The commit board: where observations land and where ``reset``/``step`` wait (no ROS).

The executor thread calls :meth:`CommitBoard.offer` for every observation message; the thread
that runs ``reset`` or ``step`` arms a target commit and waits on a condition, bounded by the
steady clock, until every waited-for agent has a **response**: the first observation with commit
``>= target`` received for it. An observation of an older commit is never a response. A commit
lower than one already seen for the same agent in the same epoch (between two resets) is a ROS-2
violation; the waiting call raises it.

A robot with several topics (``joined_topics``) offers each message with
:meth:`CommitBoard.offer_part` as a *stream* of its own: the reset protocol's filters (the
floor, the restart baselines) and the ROS-2 check apply to each stream, and only the sets its
join makes of admitted messages are offered as the robot's samples (``joined.py``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

from marlspec._clock import Clock
from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation

from .join import JoinRefused
from .task import Sample

__all__ = ["BoardStats", "CommitBoard"]

_SLICE = 0.05
"""Longest single condition wait: the waiting call polls its sim and resends this often."""


@dataclass(frozen=True, slots=True)
class BoardStats:
    """Counters since the board was made.

    Attributes:
        received: observation messages offered.
        stale: messages of a commit below the armed target (never taken as a response).
        before_reset: messages of a commit below the last reset's commit (dropped).
        resends: times a step published its commands again after no progress.
    """

    received: int
    stale: int
    before_reset: int
    resends: int


class CommitBoard:
    """Latest observation per agent, responses to the armed target, and the violation if any."""

    def __init__(self, agents: Iterable[AgentId]) -> None:
        self.agents = tuple(agents)
        self._cond = threading.Condition()
        self._latest: dict[AgentId, Sample] = {}
        self._response: dict[AgentId, Sample] = {}
        self._target: int | None = None
        self._floor: int | None = None
        self._newest = -1
        self._violation: Finding | None = None
        self._failure: BaseException | None = None
        self._progress = Clock.now()
        self._received = self._stale = self._before_reset = self._resends = 0
        self._restart: dict[str, int] | None = None
        self._above_restart = 0
        self._seen: dict[str, int] = {}
        """The newest commit of each stream (a topic of a joined robot) in this epoch."""
        self._joined: set[AgentId] = set()
        self._epoch_hooks: list[Callable[[], None]] = []

    # -- executor thread -----------------------------------------------------------------

    def offer(self, agent: AgentId, sample: Sample) -> None:
        """Record one observation message of ``agent``."""
        with self._cond:
            self._received += 1
            if self._floor is not None and sample.commit < self._floor:
                self._before_reset += 1
                return
            restart = None if agent in self._joined else self._restart  # gated per stream
            if restart is not None and agent in restart:
                baseline = restart[agent]
                # below the baseline (or at it, for a baseline of 0): the clock went back
                if sample.commit >= baseline and not sample.commit == baseline == 0:
                    self._before_reset += 1
                    self._above_restart += 1
                    return
                del restart[agent]  # from here on, every message is after the reset
            last = self._latest.get(agent)
            if last is not None and sample.commit < last.commit:
                if self._violation is None:
                    self._violation = Finding(
                        "ROS-2",
                        f"the commits of {agent!r} went backwards: commit {sample.commit} arrived "
                        f"after commit {last.commit} within one episode; a sim must publish its "
                        "commits in increasing order (a second sim in the same ROS domain does "
                        "this too: give each its own ROS_DOMAIN_ID)",
                        agent=agent,
                    )
                self._cond.notify_all()
                return
            self._latest[agent] = sample
            if sample.commit > self._newest or last is None:  # wakes wait_newest, wait_seen
                self._newest = max(self._newest, sample.commit)
                self._cond.notify_all()
            target = self._target
            if target is not None:
                if sample.commit >= target:
                    if agent not in self._response:
                        self._response[agent] = sample
                        self._progress = Clock.now()
                        self._cond.notify_all()
                else:
                    self._stale += 1

    def offer_part(
        self, agent: AgentId, stream: str, commit: int, join: Callable[[], Sequence[Sample]]
    ) -> None:
        """One message of ``agent``'s topic ``stream``, of commit ``commit``, for its join.

        The message passes the reset protocol's filters and the ROS-2 check as a stream of its
        own; if it is admitted, ``join`` is called (under the lock, so no episode starts in
        between) and each sample it returns is offered as ``agent``'s.
        """
        with self._cond:
            self._joined.add(agent)
            if not self._admit(agent, stream, commit):
                return
            try:
                samples = join()
            except JoinRefused as err:
                self._backwards(agent, f"the stamps of {stream} went back ({err})")
                return
            for sample in samples:
                self.offer(agent, sample)

    def _admit(self, agent: AgentId, stream: str, commit: int) -> bool:
        """The floor, restart and ROS-2 rules of :meth:`offer`, for one stream (lock held)."""
        if self._floor is not None and commit < self._floor:
            self._before_reset += 1
            return False
        restart = self._restart
        if restart is not None and stream in restart:
            baseline = restart[stream]
            if commit >= baseline and not commit == baseline == 0:
                self._before_reset += 1
                self._above_restart += 1
                return False
            del restart[stream]
        last = self._seen.get(stream)
        if last is not None and commit < last:
            self._backwards(
                agent, f"the commits of {stream} went back: commit {commit} arrived after {last}"
            )
            return False
        self._seen[stream] = commit
        return True

    def _backwards(self, agent: AgentId, what: str) -> None:
        if self._violation is None:
            self._violation = Finding(
                "ROS-2",
                f"{what} within one episode; a sim must publish each topic in increasing "
                "order (a second sim in the same ROS domain does this too: give each its own "
                "ROS_DOMAIN_ID)",
                agent=agent,
            )
        self._cond.notify_all()

    def on_epoch(self, hook: Callable[[], None]) -> None:
        """Call ``hook`` (under the lock) whenever an episode starts (the joins clear)."""
        with self._cond:
            self._epoch_hooks.append(hook)

    def _new_epoch(self) -> None:
        for hook in self._epoch_hooks:
            hook()

    def fail(self, error: BaseException) -> None:
        """The executor thread died: every wait raises ``error`` from now on."""
        with self._cond:
            if self._failure is None:
                self._failure = error
            self._cond.notify_all()

    # -- the calling thread --------------------------------------------------------------

    def epoch(self, floor: int | None) -> None:
        """Start an episode: forget older commits (and the violation, if any).

        Args:
            floor: the commit the reset produced: observations below it are dropped and the
                reset's target is ``floor``. ``None`` when the reset does not say: then only
                observations received from now on count.
        """
        with self._cond:
            self._violation = None
            self._restart = None
            self._floor = floor
            self._new_epoch()
            if floor is None:
                self._latest = {}
                self._seen = {}
                self._newest = -1
                target = -1
            else:
                self._seen = {k: c for k, c in self._seen.items() if c >= floor}
                self._latest = {a: s for a, s in self._latest.items() if s.commit >= floor}
                self._newest = max((s.commit for s in self._latest.values()), default=-1)
                target = floor
            self._arm(target)

    def epoch_fresh(self, settle: int) -> int:
        """Start an episode at ``settle`` commits past the newest one seen; return that floor.

        For a reset whose commit nobody says and whose clock runs on (``reset_protocol =
        "fresh"``): called when the reset service answered.
        """
        with self._cond:
            floor = self._newest + settle
        self.epoch(floor)
        return floor

    def epoch_restart(self) -> None:
        """Start an episode whose clock restarts (``reset_protocol = "stamps_back"``).

        Call it before the reset request is sent. Each agent's messages arrive in order, and a
        late one from before the reset has a commit at or above the newest one received now
        (the baseline; several messages may share a commit); the sim's restarted clock stamps
        its messages from 0. So messages at or above the baseline are dropped until the first
        one below it, and from then on everything is of the new episode. A baseline of 0 (a
        reset within the first commit of an episode) cannot tell the two apart: a message of
        commit 0 is then taken.

        Raises:
            RuntimeError: for an agent with no message yet (the connector waits for one of
                every robot when it is built).
        """
        with self._cond:
            unseen = [a for a in self.agents if a not in self._latest]
            if unseen:
                raise RuntimeError(
                    f"a stamps_back reset needs a message of every robot first; none yet from "
                    f"{', '.join(unseen)}"
                )
            self._violation = None
            self._floor = None
            self._new_epoch()
            self._restart = {
                **{a: s.commit for a, s in self._latest.items() if a not in self._joined},
                **self._seen,
            }
            self._above_restart = 0
            self._seen = {}
            self._latest = {}
            self._newest = -1
            self._arm(-1)

    def restart_note(self) -> str:
        """Why a ``stamps_back`` reset is still waiting (``""``: it is not)."""
        with self._cond:
            if not self._restart or not self._above_restart:
                return ""
            waiting = ", ".join(f"{a} (below {c})" for a, c in sorted(self._restart.items()))
            return (
                f"{self._above_restart} messages after the reset request were stamped at or above "
                f"each robot's newest commit before it and dropped; still waiting for the "
                f"clock to go back for {waiting}: if this graph's reset keeps its clock "
                'running, use reset_protocol = "fresh"'
            )

    def wait_seen(
        self, agents: Iterable[AgentId], timeout: float, poll: Callable[[], None] | None = None
    ) -> list[AgentId]:
        """Wait until every agent has a message in this epoch; the ones still without one."""
        wanted = tuple(agents)
        deadline = Clock.now() + timeout
        while True:
            with self._cond:
                missing = [a for a in wanted if a not in self._latest]
                now = Clock.now()
                if self._failure is not None:
                    raise self._failure
                if not missing or now >= deadline:
                    return missing
                self._cond.wait(min(_SLICE, deadline - now))
            if poll is not None:
                poll()

    def arm_next(self) -> int:
        """Arm the next step's target: one more than the newest commit seen; return it."""
        with self._cond:
            target = self._newest + 1
            self._arm(target)
            return target

    def _arm(self, target: int) -> None:
        self._target = target
        self._response = {a: s for a, s in self._latest.items() if s.commit >= target}
        self._progress = Clock.now()

    def count_resend(self) -> None:
        with self._cond:
            self._resends += 1
            self._progress = Clock.now()

    def wait(
        self,
        agents: Iterable[AgentId],
        timeout: float,
        *,
        poll: Callable[[], None] | None = None,
        idle: float | None = None,
        on_idle: Callable[[], None] | None = None,
    ) -> dict[AgentId, Sample] | None:
        """Wait until every agent in ``agents`` has a response; at most ``timeout`` seconds.

        Args:
            poll: called between waits (outside the lock); it may raise (a dead sim).
            idle: after this long without a new response, ``on_idle`` is called (resend).

        Returns:
            The responses, or ``None`` when the bound expired.

        Raises:
            ContractViolation: with the ROS-2 finding when a commit went backwards.
            Exception: the executor thread's failure.
        """
        wanted = tuple(agents)
        deadline = Clock.now() + timeout
        while True:
            with self._cond:
                while True:
                    if self._violation is not None:
                        raise ContractViolation([self._violation])
                    if self._failure is not None:
                        raise self._failure
                    if all(a in self._response for a in wanted):
                        return {a: self._response[a] for a in wanted}
                    now = Clock.now()
                    if now >= deadline:
                        return None
                    if idle is not None and now - self._progress >= idle:
                        break
                    if not self._cond.wait(min(_SLICE, deadline - now)):
                        break  # a slice passed: poll outside the lock
            if poll is not None:
                poll()
            if idle is not None and on_idle is not None:
                with self._cond:
                    stalled = Clock.now() - self._progress >= idle
                if stalled:
                    on_idle()
                    self.count_resend()

    def wait_newest(self, commit: int, timeout: float) -> bool:
        """Wait until some observation of commit ``commit`` or later arrived (bounded)."""
        with self._cond:
            return (
                self._cond.wait_for(
                    lambda: self._newest >= commit or self._failure is not None, timeout
                )
                and self._newest >= commit
            )

    @property
    def newest(self) -> int:
        """The newest commit seen in this epoch (``-1``: none)."""
        return self._newest

    def latest(self) -> dict[AgentId, Sample]:
        """The newest observation of every agent seen in this epoch."""
        with self._cond:
            return dict(self._latest)

    def newest_of(self, agents: Iterable[AgentId]) -> dict[AgentId, int | None]:
        """The newest commit seen for each agent (``None``: nothing in this epoch)."""
        with self._cond:
            return {a: (self._latest[a].commit if a in self._latest else None) for a in agents}

    @property
    def target(self) -> int | None:
        """The armed target commit."""
        return self._target

    @property
    def stats(self) -> BoardStats:
        """The counters (see :class:`BoardStats`)."""
        with self._cond:
            return BoardStats(self._received, self._stale, self._before_reset, self._resends)

    def missing(self, agents: Iterable[AgentId]) -> Mapping[AgentId, int | None]:
        """The agents without a response, each with its newest commit (``None``: nothing)."""
        with self._cond:
            return {
                a: (self._latest[a].commit if a in self._latest else None)
                for a in agents
                if a not in self._response
            }
