"""Pluggable tasks: what the connector's observations, rewards and terminations come from.

The connector reads robot states off the graph (:class:`~marlspec.ros.task.Sample`, with the
joined topics' fields in ``extras``) and steps by commits; a **task** turns that into an RL
problem. The built-in goal-reaching task (:class:`~marlspec.ros.task.GoalTask`, TurtleBot
limits) is one implementation of :class:`RosTask`; a user's task is another, given to
:class:`~marlspec.ros.Ros2ParallelEnv` as an object (``task=``) or named in the configuration
(``task = "mypkg.tasks:MyTask"``, called with the tuple of agent names).

Every task is wrapped in a :class:`CheckedTask`, which checks what it returns against what it
declared, with the spec's clauses: an agent missing from an output (API-3 for observations,
API-1 for rewards and flags), an entry for an agent that did not act (API-6), flags that are
not booleans (API-5), an observation outside its declared space (SP-1, saying shape and dtype).
A task that raises is reported as :class:`TaskError`, naming the task and the call.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple, NoReturn, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation, MarlspecError

from .commit import CommitMilestone
from .config import TaskConfig
from .task import GoalTask, Sample

__all__ = [
    "BuiltinTask",
    "CheckedTask",
    "RosTask",
    "TaskError",
    "TaskResult",
    "TaskStep",
    "load_task",
    "resolve_task",
]


class TaskStep(NamedTuple):
    """What a task receives for one step.

    Attributes:
        active: the agents that acted (the env's live agents before the step).
        samples: every robot's newest observation as the connector built it (for the active
            ones, the response to this step's target commit).
        commands: the ``(linear, angular)`` command each active agent's action was mapped to.
        milestone: the step's commit milestone (target, and the commit of each observation).
        step_index: the step's index in the episode (0, 1, ...).
    """

    active: tuple[AgentId, ...]
    samples: Mapping[AgentId, Sample]
    commands: Mapping[AgentId, tuple[float, float]]
    milestone: CommitMilestone
    step_index: int


class TaskResult(NamedTuple):
    """What a task returns for one step: one entry per active agent in each mapping.

    The env truncates on top of it: after ``[task] max_steps`` steps, and when an agent's
    action_age passes the truncation bound (the ROS-3 stability signal).
    """

    observations: Mapping[AgentId, np.ndarray]
    rewards: Mapping[AgentId, float]
    terminations: Mapping[AgentId, bool]
    truncations: Mapping[AgentId, bool]


@runtime_checkable
class RosTask(Protocol):
    """An RL task over the connector's robot observations."""

    def observation_space(self, agent: AgentId) -> spaces.Space[Any]:
        """The agent's observation space (asked once per agent; must not change)."""
        ...

    def action_space(self, agent: AgentId) -> spaces.Space[Any]:
        """The agent's action space (asked once per agent; must not change)."""
        ...

    def command(self, agent: AgentId, action: Any) -> tuple[float, float]:
        """The ``(linear m/s, angular rad/s)`` command of an action (``ValueError``: invalid)."""
        ...

    def reset(
        self, seed: int | None, samples: Mapping[AgentId, Sample]
    ) -> Mapping[AgentId, np.ndarray]:
        """Start an episode from every robot's reset observation; the first observations."""
        ...

    def step(self, step: TaskStep) -> TaskResult:
        """Score one step (see :class:`TaskStep`, :class:`TaskResult`)."""
        ...


class TaskError(MarlspecError):
    """A task raised, or could not be loaded; the message names it and the call."""


class BuiltinTask:
    """The goal-reaching task (:class:`~marlspec.ros.task.GoalTask`) as a :class:`RosTask`."""

    def __init__(
        self, config: TaskConfig, agents: tuple[AgentId, ...], extra_scales: tuple[float, ...]
    ) -> None:
        self.goal = GoalTask(config, agents, extra_scales)

    def observation_space(self, agent: AgentId) -> spaces.Box:
        return self.goal.observation_space

    def action_space(self, agent: AgentId) -> spaces.Discrete:
        return self.goal.action_space

    def command(self, agent: AgentId, action: Any) -> tuple[float, float]:
        return self.goal.command(action)

    def reset(
        self, seed: int | None, samples: Mapping[AgentId, Sample]
    ) -> dict[AgentId, np.ndarray]:
        return self.goal.reset(seed, samples)

    def step(self, step: TaskStep) -> TaskResult:
        outcome = self.goal.step(step.active, step.samples)
        return TaskResult(
            outcome.observations,
            outcome.rewards,
            outcome.terminations,
            dict.fromkeys(step.active, False),
        )


def load_task(target: str, agents: tuple[AgentId, ...]) -> Any:
    """The task a target names: ``package.module:attr`` or ``path/to/file.py:attr``, called
    with the agent names (an attribute that is not callable is taken as the task itself).

    Raises:
        TaskError: when the module or attribute cannot be loaded, or the call raises.
    """
    module_name, _, attr = target.rpartition(":")
    if not module_name or not attr:
        raise TaskError(f"a task target looks like 'package.module:Attr', got {target!r}")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            spec = importlib.util.spec_from_file_location(f"marlspec_task_{path.stem}", path)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load {path}")
            module = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = module  # dataclasses and pickling look their module up
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
        factory = getattr(module, attr)
    except Exception as err:
        raise TaskError(f"cannot load the task {target}: {type(err).__name__}: {err}") from err
    if not callable(factory):
        return factory
    try:
        return factory(agents)
    except Exception as err:
        raise TaskError(f"the task {target} raised {type(err).__name__} when built: {err}") from err


def _name_of(task: object) -> str:
    kind = type(task)
    return f"{kind.__module__}:{kind.__qualname__}"


def _shape_note(value: object, space: spaces.Space[Any]) -> str:
    shape = getattr(value, "shape", None)
    dtype = getattr(value, "dtype", type(value).__name__)
    return f"got {type(value).__name__} shape {shape} dtype {dtype}, expected {space}"


class CheckedTask:
    """A task whose every output is checked against its declared spaces and agents.

    Args:
        task: the task (anything with :class:`RosTask`'s methods).
        agents: the env's possible agents.
        name: how errors name the task (default: its class).

    Raises:
        TaskError: when ``task`` lacks a method of :class:`RosTask` or declares a space that is
            not a gymnasium space.
    """

    def __init__(self, task: Any, agents: tuple[AgentId, ...], name: str = "") -> None:
        self.task = task
        self.name = name or _name_of(task)
        missing = [
            m
            for m in ("observation_space", "action_space", "command", "reset", "step")
            if not callable(getattr(task, m, None))
        ]
        if missing:
            raise TaskError(
                f"the task {self.name} lacks {', '.join(missing)} (marlspec.ros.RosTask)"
            )
        self.agents = agents
        self.observation_spaces = {a: self._space("observation_space", a) for a in agents}
        self.action_spaces = {a: self._space("action_space", a) for a in agents}

    def _call(self, method: str, *args: Any) -> Any:
        try:
            return getattr(self.task, method)(*args)
        except ValueError as err:
            if method == "command":  # an invalid action: the agent's fault, said as such
                raise
            raise TaskError(f"the task {self.name} raised in {method}(): {err!r}") from err
        except Exception as err:
            raise TaskError(f"the task {self.name} raised in {method}(): {err!r}") from err

    def _space(self, method: str, agent: AgentId) -> spaces.Space[Any]:
        space = self._call(method, agent)
        if not isinstance(space, spaces.Space):
            raise TaskError(
                f"the task {self.name}'s {method}({agent!r}) returned {type(space).__name__}, "
                "not a gymnasium space"
            )
        return space

    def _violation(self, clause: str, message: str, agent: AgentId | None = None) -> NoReturn:
        raise ContractViolation([Finding(clause, f"the task {self.name}: {message}", agent=agent)])

    def _keys(
        self, what: str, got: object, wanted: tuple[AgentId, ...], clause: str
    ) -> Mapping[Any, Any]:
        if not isinstance(got, Mapping):
            self._violation("API-1", f"{what} must be a dict by agent, got {type(got).__name__}")
        keys = set(got)
        absent = [a for a in wanted if a not in keys]
        if absent:
            self._violation(clause, f"{what} has no entry for {', '.join(absent)}", absent[0])
        strangers = sorted(str(k) for k in keys if k not in wanted)
        if strangers:
            self._violation(
                "API-6",
                f"{what} has entries for {', '.join(strangers)}, which did not act",
                strangers[0],
            )
        return got

    def _observations(self, got: object, wanted: tuple[AgentId, ...]) -> dict[AgentId, Any]:
        out: dict[AgentId, Any] = dict(self._keys("observations", got, wanted, "API-3"))
        for agent in wanted:
            space = self.observation_spaces[agent]
            value = out[agent]
            if not space.contains(value):
                self._violation(
                    "SP-1",
                    f"the observation of {agent} is not in its observation space: "
                    + _shape_note(value, space),
                    agent,
                )
        return out

    def command(self, agent: AgentId, action: Any) -> tuple[float, float]:
        got = self._call("command", agent, action)
        try:
            linear, angular = (float(v) for v in got)
        except (TypeError, ValueError):
            linear = angular = math.nan
        if not (math.isfinite(linear) and math.isfinite(angular)):
            raise TaskError(
                f"the task {self.name}'s command({agent!r}, {action!r}) must return two finite "
                f"numbers (linear, angular), got {got!r}"
            )
        return linear, angular

    def reset(self, seed: int | None, samples: Mapping[AgentId, Sample]) -> dict[AgentId, Any]:
        return self._observations(self._call("reset", seed, samples), self.agents)

    def step(self, step: TaskStep) -> TaskResult:
        result = self._call("step", step)
        if not (isinstance(result, tuple) and len(result) == 4):
            self._violation(
                "API-1",
                "step() must return TaskResult(observations, rewards, terminations, "
                f"truncations), got {type(result).__name__}",
            )
        observations, rewards, terminations, truncations = result
        active = step.active
        checked = self._observations(observations, active)
        self._keys("rewards", rewards, active, "API-1")
        for agent in active:
            reward = rewards[agent]
            if isinstance(reward, bool) or not isinstance(reward, int | float | np.number):
                self._violation(
                    "API-1", f"the reward of {agent} is {reward!r}, not a number", agent
                )
        flags: list[tuple[str, Any]] = [
            ("terminations", terminations),
            ("truncations", truncations),
        ]
        for what, mapping in flags:
            self._keys(what, mapping, active, "API-1")
            for agent in active:
                if not isinstance(mapping[agent], bool | np.bool_):
                    self._violation(
                        "API-5", f"{what}[{agent!r}] is {mapping[agent]!r}, not a bool", agent
                    )
        return TaskResult(
            checked,
            {a: float(rewards[a]) for a in active},
            {a: bool(terminations[a]) for a in active},
            {a: bool(truncations[a]) for a in active},
        )


def resolve_task(
    task: Any, target: str, agents: tuple[AgentId, ...], builtin: Callable[[], Any]
) -> CheckedTask:
    """The env's task: ``task`` if given, else ``target`` loaded, else ``builtin()``; checked."""
    if task is not None:
        return CheckedTask(task, agents)
    if target:
        return CheckedTask(load_task(target, agents), agents, target)
    return CheckedTask(builtin(), agents, "marlspec.ros:BuiltinTask")
