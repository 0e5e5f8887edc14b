"""``Ros2ParallelEnv``: a PettingZoo ``ParallelEnv`` over a ROS 2 graph, stepped by commits.

``step(actions)`` publishes every robot's command stamped with the step's **target commit** (one
more than the newest commit seen) and blocks until every active agent has an observation with
commit ``>= target`` (the commit milestone), at most ``step_timeout`` seconds; past it,
:class:`~marlspec.ros.errors.CommitTimeout` (a ``StepTimeout``: the trainer reports it and
rebuilds the env from its factory). ``reset`` sends the seed, calls the reset service and waits,
bounded, for an observation of every robot from the reset's commit on.

Each reset and step offers two typed payloads through ``marlspec_extras()``:
:class:`~marlspec.ros.commit.CommitMilestone` and :class:`~marlspec.ros.commit.ActionAge`.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from marlspec._clock import Clock
from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId

from .board import BoardStats, CommitBoard
from .commit import ActionAge, CommitMilestone, Stability
from .config import ConnectorConfig
from .errors import CommitTimeout, RosGraphError, SimExited
from .process import ChildProcess, DomainLease
from .task import Sample
from .tasks import BuiltinTask, TaskStep, resolve_task

if TYPE_CHECKING:
    from marlspec.replay.recorder import RawTopicSink

    from .injection import FaultProbe

__all__ = ["Ros2ParallelEnv"]

_STOP = (0.0, 0.0)
_StepResult = tuple[
    dict[AgentId, np.ndarray],
    dict[AgentId, float],
    dict[AgentId, bool],
    dict[AgentId, bool],
    dict[AgentId, dict[str, Any]],
]
"""What ``step`` returns: observations, rewards, terminations, truncations, infos."""


class Ros2ParallelEnv(ParallelEnv[str, np.ndarray, int]):  # type: ignore[misc]
    """Robots of a ROS 2 graph as PettingZoo agents, one agent per robot.

    Args:
        config: topics, types, fields, services and bounds (default: the built-in sim's).
        sim: a started :class:`~marlspec.ros.process.SimProcess` (or a fault relay, any
            :class:`~marlspec.ros.process.ChildProcess`) the env owns: it is watched
            while waiting (its death raises :class:`~marlspec.ros.errors.SimExited` at once)
            and stopped by :meth:`close`.
        domain: a :class:`~marlspec.ros.process.DomainLease` the env owns (released by
            :meth:`close`, after the sim is stopped).
        raw_sink: where every observation message received and every command sent is
            recorded, serialized, as ``ros2 bag record`` sees them (a
            :class:`~marlspec.replay.BagRecorder`; ``docs/replay.md``).
        task: a :class:`~marlspec.ros.tasks.RosTask` whose observations, rewards and
            terminations the env returns (default: ``config.task_target`` if set, else the
            built-in goal-reaching task); its outputs are checked (``tasks.py``).

    Raises:
        RosGraphError: when the graph does not offer what ``config`` names within
            ``config.connect_timeout`` (ROS-4); the env is closed before raising.
        RosUnavailable: without rclpy ("install marlspec[ros]").
        TaskError: when the task cannot be loaded or built.
    """

    metadata = {"name": "marlspec_ros2_v0", "render_modes": []}  # noqa: RUF012
    _board_class: ClassVar[type[CommitBoard]] = CommitBoard
    """The board's class (a hook for :mod:`marlspec.ros.mutants`)."""

    def __init__(
        self,
        config: ConnectorConfig | None = None,
        *,
        sim: ChildProcess | None = None,
        domain: DomainLease | None = None,
        raw_sink: RawTopicSink | None = None,
        task: Any = None,
    ) -> None:
        self.config = config if config is not None else ConnectorConfig()
        self.possible_agents: list[AgentId] = list(self.config.robots)
        self.agents: list[AgentId] = []
        self.sim = sim
        self._domain = domain
        self._board = self._board_class(self.possible_agents)
        self._lock = threading.Lock()
        self._closed = False
        self._observed: dict[AgentId, int] = {}
        self._steps = 0
        self._was_reset = False
        self._sent = -1
        """The highest target commit this env has commanded (``-1``: none yet)."""
        self._milestone = CommitMilestone(-1)
        self._age = ActionAge()
        self._bridge: Any = None
        self._injection: Any = None
        self._probe: FaultProbe | None = None
        try:  # the task first: a user task that cannot load still closes the sim
            agents = tuple(self.possible_agents)
            scales = tuple(t.scale for t in self.config.joined_topics for _ in range(t.size))
            self._task = resolve_task(
                task,
                self.config.task_target,
                agents,
                lambda: BuiltinTask(self.config.task, agents, scales),
            )
            self._insert_relay()
            from .bridge import Bridge

            self._bridge = Bridge(self.config, self._board, raw_sink)
            self._await_first_observations(self._bridge)
        except BaseException:
            self.close()
            raise

    def _insert_relay(self) -> None:
        """Under ``marlspec check --faults``: attach through a fault relay (ros/injection.py)."""
        from .injection import Injection, active_plan

        plan = active_plan()
        if plan is not None:
            self._injection = Injection(self.config, plan)
            self.config = self._injection.config

    def _await_first_observations(self, bridge: Any) -> None:
        """The graph check, then (``await_observations``) a first message of every robot, both
        within ``connect_timeout``: a publisher that is visible is not yet one that delivers."""
        bound = self.config.connect_timeout
        started = Clock.now()
        poll = self._sim_alive("build")
        bridge.await_graph(bound, poll=poll)
        if not self.config.await_observations:
            return
        left = max(0.0, bound - (Clock.now() - started))
        missing = self._board.wait_seen(self.possible_agents, left, poll)
        if missing and bridge.joins is not None:
            raise RosGraphError(
                [
                    Finding(
                        "ROS-4",
                        f"no joined set of {', '.join(bridge.joins.topics(a))} for {a!r} within "
                        f"connect_timeout ({bound:g} s): does each topic publish, with stamps "
                        f"within join.slop ({self.config.join.slop:g} s) of the others?",
                        agent=a,
                    )
                    for a in missing
                ]
            )
        if missing:
            raise RosGraphError(
                [
                    Finding(
                        "ROS-4",
                        f"{bridge.observation_topics[a]} has a matching publisher, but no "
                        f"message of {a!r} arrived within connect_timeout ({bound:g} s); a graph "
                        "that publishes only when commanded needs await_observations = false",
                        agent=a,
                    )
                    for a in missing
                ]
            )

    # -- spaces --------------------------------------------------------------------------

    def observation_space(self, agent: AgentId) -> spaces.Space[Any]:
        return self._task.observation_spaces[agent]

    def action_space(self, agent: AgentId) -> spaces.Space[Any]:
        return self._task.action_spaces[agent]

    # -- extras --------------------------------------------------------------------------

    def marlspec_extras(
        self,
    ) -> tuple[CommitMilestone, ActionAge] | tuple[CommitMilestone, ActionAge, FaultProbe]:
        """The commit milestone and action_age of the last reset or step (and, under
        ``marlspec check --faults``, the fault probe of the last reset)."""
        if self._probe is not None:
            return self._milestone, self._age, self._probe
        return self._milestone, self._age

    @property
    def newest_commit(self) -> int:
        """The newest commit seen on any observation topic since the last reset (``-1``: none)."""
        return self._board.newest

    def wait_for_commit(self, commit: int, timeout: float) -> bool:
        """Block until the graph has published commit ``commit`` (at most ``timeout`` s).

        Returns:
            Whether it did. Useful to let a timer-driven sim run on between steps.
        """
        return self._board.wait_newest(commit, timeout)

    def pause(self) -> None:
        """Call the configured ``pause`` service (bounded by ``reset_timeout``).

        Raises:
            ValueError: when no pause service is configured.
        """
        self._open_bridge().call("pause", self.config.reset_timeout)

    def unpause(self) -> None:
        """Call the configured ``unpause`` service (bounded by ``reset_timeout``)."""
        self._open_bridge().call("unpause", self.config.reset_timeout)

    @property
    def stats(self) -> BoardStats:
        """Message counters (received, stale, dropped before a reset, resends)."""
        return self._board.stats

    # -- reset / step --------------------------------------------------------------------

    def _sim_alive(self, call: str) -> Any:
        timeout = self.config.step_timeout if call == "step" else self.config.reset_timeout

        def poll() -> None:
            sim = self.sim
            if sim is not None:
                code = sim.poll()
                if code is not None:
                    raise SimExited(call, timeout, sim.pid, code, sim.tail())

        return poll

    def _open_bridge(self) -> Any:
        if self._closed or self._bridge is None:
            raise RuntimeError("the env is closed")
        return self._bridge

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentId, np.ndarray], dict[AgentId, dict[str, Any]]]:
        bridge = self._open_bridge()
        if self._injection is not None:
            self._probe = self._injection.before_reset(seed)
            if self._injection.swapped:  # a new relay: its topics match one by one
                self._board.epoch(None)
                self._board.wait_seen(
                    self.possible_agents, self.config.reset_timeout, self._sim_alive("reset")
                )
        timeout = self.config.reset_timeout
        started = Clock.now()
        self._sim_alive("reset")()
        commit = self._reset_graph(bridge, seed, timeout)
        left = max(0.0, timeout - (Clock.now() - started))
        samples = self._board.wait(self.possible_agents, left, poll=self._sim_alive("reset"))
        if samples is None:
            note = self._board.restart_note()
            raise CommitTimeout(
                "reset",
                timeout,
                commit,
                self._board.missing(self.possible_agents),
                note or bridge.describe(),
            )
        self.agents = list(self.possible_agents)
        self._was_reset = True
        self._steps = 0
        self._observed = {a: samples[a].commit for a in self.agents}
        self._milestone = CommitMilestone(-1 if commit is None else commit, self._observed)
        self._age = ActionAge.waiting(tuple(self.agents))
        observations = self._task.reset(seed, samples)
        return observations, {a: {} for a in self.agents}

    def _reset_graph(self, bridge: Any, seed: int | None, timeout: float) -> int | None:
        """Reset the graph and start the board's episode by the reset protocol; the reset's
        commit (``None``: not known)."""
        config, board = self.config, self._board
        if config.reset_protocol == "stamps_back":
            board.epoch_restart()  # before the request: the baseline is what came before it
            bridge.reset(seed, timeout)
            return None
        if bridge.arrivals is not None:  # counts restart at the request: nothing is known
            bridge.arrivals.restart()
            board.epoch(None)
            bridge.reset(seed, timeout)
            return None
        commit: int | None = bridge.reset(seed, timeout)
        if config.reset_protocol == "reply" and commit is not None:
            board.epoch(commit)
            return commit
        return board.epoch_fresh(config.reset_settle)

    def step(self, actions: Mapping[AgentId, Any]) -> _StepResult:
        if self._injection is None:
            return self._step(actions)
        try:
            return self._step(actions)
        finally:
            self._injection.stepped()

    def _step(self, actions: Mapping[AgentId, Any]) -> _StepResult:
        bridge = self._open_bridge()
        if not self._was_reset:
            raise RuntimeError("call reset() before step(): no episode has begun")
        active = tuple(self.agents)
        if not active:
            return {}, {}, {}, {}, {}
        missing = [a for a in active if a not in actions]
        if missing:
            raise ValueError(f"step() needs an action for every live agent; missing {missing}")
        commands = dict.fromkeys(self.possible_agents, _STOP)
        for agent in active:
            commands[agent] = self._task.command(agent, actions[agent])
        target = self._board.arm_next()
        self._sent = max(self._sent, target)
        bridge.publish(commands, target)
        samples = self._board.wait(
            active,
            self.config.step_timeout,
            poll=self._sim_alive("step"),
            idle=self.config.resend_interval,
            on_idle=lambda: bridge.publish(commands, target),
        )
        if samples is None:
            raise CommitTimeout(
                "step",
                self.config.step_timeout,
                target,
                self._board.missing(active),
                bridge.describe(),
            )
        basis = {a: self._observed[a] for a in active}
        self._age = ActionAge.measure(basis, dict.fromkeys(active, target))
        snapshot: dict[AgentId, Sample] = {**self._board.latest(), **samples}
        self._milestone = CommitMilestone(target, {a: samples[a].commit for a in active})
        outcome = self._task.step(
            TaskStep(
                active, snapshot, {a: commands[a] for a in active}, self._milestone, self._steps
            )
        )
        self._steps += 1
        cut = self._steps >= self.config.task.max_steps or any(
            s is Stability.TRUNCATION for s in self._age.stability.values()
        )
        terminations = dict(outcome.terminations)
        truncations = {a: (cut or outcome.truncations[a]) and not terminations[a] for a in active}
        for agent in active:
            self._observed[agent] = samples[agent].commit
        self.agents = [a for a in active if not (terminations[a] or truncations[a])]
        if not self.agents:  # the episode is over: stop every robot
            self._sent = max(self._sent, self._board.arm_next())
            bridge.publish(dict.fromkeys(self.possible_agents, _STOP), self._sent)
        return (
            dict(outcome.observations),
            dict(outcome.rewards),
            terminations,
            truncations,
            {a: {} for a in active},
        )

    # -- shutdown ------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the robots, destroy the node and its thread, stop an owned sim (idempotent).

        Safe from any thread and after any failure; a second call does nothing.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        bridge, self._bridge = self._bridge, None
        sim, self.sim = self.sim, None
        self.agents = []
        self._board.fail(RuntimeError("the env was closed while waiting for a commit"))
        try:
            if bridge is not None:
                # Stop the robots this env commanded, stamped no lower than its last command
                # (after a reset that saw no commit the newest is -1 again), so a recording
                # of the run never goes back in commits (BAG-5). An env that never commanded
                # anything (one that could not even connect, say) has nothing to stop.
                if self._sent >= 0:
                    with contextlib.suppress(Exception):  # the graph is gone: nothing to stop
                        stop_at = max(self._board.arm_next(), self._sent)
                        bridge.publish(dict.fromkeys(self.possible_agents, _STOP), stop_at)
                bridge.close()
        finally:
            try:
                if self._injection is not None:
                    with contextlib.suppress(Exception):  # the sim and the lease still go
                        self._injection.close()
                if sim is not None:
                    sim.close()
            finally:
                if self._domain is not None:
                    self._domain.release()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` ran."""
        return self._closed

    def __enter__(self) -> Ros2ParallelEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
