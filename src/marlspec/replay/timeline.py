"""Topic mappings: from the messages of an ordinary bag to episodes of transitions.

The rules (``docs/replay.md`` says the same for users):

- **Order.** Messages are replayed in :func:`~marlspec.replay.order.chronological` order (log
  time, header stamp, topic, bytes; BAG-9); "before" below means earlier in that order.
- **Boundaries.** ``driver`` and ``commit``: every message on the step topic is a boundary.
  ``period``: log times ``t0, t0 + P, t0 + 2P, ...`` up to the last message, ``t0`` being the
  first replayed message's log time; a message at exactly a boundary time belongs before it.
- **Sampling.** A source's value at a boundary is its latest message at or before the boundary
  (sample and hold). Observation ``t`` is sampled at boundary ``t``; the logged action of step
  ``t`` at boundary ``t + 1`` (what the robot did during the step); a reward field is summed over
  the messages after boundary ``t`` up to boundary ``t + 1`` (0.0 when none arrived).
- **Start.** The replay starts at the first boundary at which every observation source has a
  value and by whose next boundary every action source has one; it needs at least one step
  after it (BAG-4).
- **Target rule.** Every message of the step topic whose stamp commit (``floor(stamp /
  period)``) is above every earlier one is a boundary (an equal one is a resend; a lower one is
  BAG-5). Sources are matched by commit instead of log time: a source's value at a boundary of
  commit ``c`` is its first message with commit ``>= c`` (the connector's response); its
  messages whose commit is below an earlier one are skipped (BAG-5). Observation ``t`` and the
  logged action of step ``t`` are read at boundaries ``t`` and ``t + 1`` as above; a reward
  field sums the messages of commits after boundary ``t`` up to boundary ``t + 1``. The replay
  starts at the first boundary and ends at the last one every source has reached.
- **Episodes.** One for the bag, or ``[episode] steps = N`` per episode. The last step of every
  episode truncates every agent (the log goes on or ends; the MDP did not terminate).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from marlspec.checks.findings import Finding
from marlspec.contracts.frozen import EMPTY, ReadOnlyDict
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation, LoadError

from .bag import Bag, Message
from .errors import ReplayError
from .fields import FieldInfo, compile_getter
from .frames import Replay, ResetFrame, StepFrame
from .mapping import FieldSource, RewardFunction, StepRule, TopicMapping
from .sources import Decoded, Series, check_sources, series

__all__ = ["load_topic_replay"]

Floats = npt.NDArray[np.float64]
Ints = npt.NDArray[np.int64]
Indices = npt.NDArray[np.integer[Any]]
"""Commit indices, in the field's own integer type (a ``uint64`` index above 2**63 stays exact)."""

MAX_PERIOD_BOUNDARIES = 10_000_000
"""The most step boundaries the ``period`` rule makes (28 hours at 100 Hz; each boundary costs
what a message of a driver topic does): a bag whose log times span more than ``period *
MAX_PERIOD_BOUNDARIES`` (a message logged at 0, say, among wall-clock times) is refused before
anything is allocated."""


@dataclass(slots=True)
class _AgentFrames:
    observations: Floats  # (boundaries, dim), read-only
    actions: Floats | None  # (steps, adim), or None: Discrete(1) and the action 0
    rewards: Floats  # (steps,)


class _Shared:
    """What every episode of one topic replay reads (plain Python lists on the hot path)."""

    __slots__ = (
        "actions",
        "agents",
        "commits",
        "empty_infos",
        "falses",
        "observations",
        "rewards",
        "times",
        "trues",
    )

    def __init__(
        self,
        agents: tuple[AgentId, ...],
        frames: Mapping[AgentId, _AgentFrames],
        times: Ints,
        commits: Indices | None,
    ) -> None:
        self.agents = agents
        # lists of read-only row views: indexing a list is far cheaper than slicing an array
        self.observations = [(a, list(frames[a].observations)) for a in agents]
        self.actions = [(a, frames[a].actions) for a in agents]
        self.rewards = [(a, frames[a].rewards.tolist()) for a in agents]
        self.times: list[int] = times.tolist()
        self.commits: list[int] | None = None if commits is None else commits.tolist()
        # templates copied every step (dict.copy is several times cheaper than dict.fromkeys)
        self.falses = dict.fromkeys(agents, False)
        self.trues = dict.fromkeys(agents, True)
        self.empty_infos: dict[AgentId, Any] = dict.fromkeys(agents, EMPTY)


class _TopicEpisode:
    """Steps ``first .. first + steps - 1`` of the global step sequence."""

    __slots__ = ("_logged", "_shared", "first", "has_reset", "steps")

    cut = None

    def __init__(self, shared: _Shared, first: int, steps: int) -> None:
        self._shared = shared
        self.first = first
        self.steps = steps
        self.has_reset = True
        self._logged: tuple[int, ReadOnlyDict[AgentId, Any]] | None = None

    def _commit(self, boundary: int) -> int | None:
        commits = self._shared.commits
        return None if commits is None else commits[boundary]

    def reset_frame(self) -> ResetFrame:
        b = self.first
        shared = self._shared
        return ResetFrame(
            {a: rows[b] for a, rows in shared.observations},
            shared.empty_infos.copy(),
            shared.agents,
            None,
            shared.times[b],
            self._commit(b),
        )

    def logged_actions(self, step: int) -> ReadOnlyDict[AgentId, Any]:
        logged = self._logged
        if logged is not None and logged[0] == step:
            return logged[1]
        g = self.first + step
        actions = ReadOnlyDict(
            {a: 0 if rows is None else rows[g] for a, rows in self._shared.actions}
        )
        self._logged = (step, actions)
        return actions

    def step_frame(self, step: int) -> StepFrame:
        g = self.first + step
        b = g + 1
        last = step == self.steps - 1
        shared = self._shared
        agents = shared.agents
        if len(agents) == 1:  # one robot: no comprehensions
            agent = agents[0]
            observations = {agent: shared.observations[0][1][b]}
            rewards = {agent: shared.rewards[0][1][g]}
        else:
            observations = {a: rows[b] for a, rows in shared.observations}
            rewards = {a: values[g] for a, values in shared.rewards}
        return StepFrame(
            observations,
            rewards,
            shared.falses.copy(),
            (shared.trues if last else shared.falses).copy(),
            shared.empty_infos.copy(),
            () if last else agents,
            None,
            self.logged_actions(step),
            shared.times[b],
            self._commit(b),
        )


def _boundaries(
    mapping: TopicMapping,
    decoded: Decoded,
    messages: Sequence[Message],
    resolved: Mapping[tuple[str, str], FieldInfo],
) -> tuple[Ints, Ints, Indices | None, bool]:
    """``(keys, log times, commit indices or None, keyed by time)`` of every boundary.

    Raises:
        ReplayError: the ``period`` rule would make more than :data:`MAX_PERIOD_BOUNDARIES`.
    """
    step = mapping.step
    if step.rule is StepRule.PERIOD:
        period = step.period_ns or 1
        first, last = messages[0][0], messages[-1][0]
        count = (last - first) // period + 1
        if count > MAX_PERIOD_BOUNDARIES:
            raise ReplayError(
                f"the period rule ({period} ns) would make {count} step boundaries between the "
                f"log times {first} and {last} ns, more than {MAX_PERIOD_BOUNDARIES}: is a "
                "log time far from the others (a clock that was not set)? Use a longer period"
            )
        times = np.arange(first, last + 1, period, dtype=np.int64)
        return times, times, None, True
    topic = step.topic or ""
    keys = decoded.ranks(topic)
    times = decoded.times(topic)
    commits = None
    if step.rule is StepRule.COMMIT and step.field is not None:
        table = decoded.table(topic)
        column = (
            None
            if table is None
            else table[step.field]
            if step.field in (table.dtype.names or ())
            else None
        )
        if column is not None and column.dtype.kind in "iu":  # exact, whatever its width
            commits = np.asarray(column)
        elif column is not None:
            commits = np.asarray(column, dtype=np.int64)
        else:
            get = compile_getter([resolved[(topic, step.field)]])
            commits = _exact_ints([int(get(m)[0]) for m in decoded.objects(topic)])
    return keys, times, commits, False


def _exact_ints(values: list[int]) -> Indices:
    """``values`` as int64, or as uint64 when one is above int64's range (an unsigned field)."""
    if values and max(values) > np.iinfo(np.int64).max:
        return np.array(values, dtype=np.uint64)
    return np.array(values, dtype=np.int64)


def _stamp_commits(rows: Floats, period_ns: int) -> Ints:
    """``floor(stamp / period)`` of ``(sec, nanosec)`` rows, in exact integer arithmetic."""
    ns = rows[:, 0].astype(np.int64) * 1_000_000_000 + rows[:, 1].astype(np.int64)
    return np.asarray(ns // period_ns, dtype=np.int64)


def _stamp_paths(mapping: TopicMapping) -> tuple[str, str]:
    stamp = mapping.step.stamp or "header.stamp"
    return f"{stamp}.sec", f"{stamp}.nanosec"


def _commit_series(
    mapping: TopicMapping,
    decoded: Decoded,
    source: FieldSource,
    resolved: Mapping[tuple[str, str], FieldInfo],
    found: list[Finding],
) -> Series:
    """A source keyed by the commit of each message's stamp (target rule), messages whose
    commit is below an earlier one on the topic skipped (one BAG-5 finding per topic)."""
    raw = series(decoded, source, (*_stamp_paths(mapping), *source.fields), resolved, False)
    commits = _stamp_commits(raw.rows, mapping.step.period_ns or 1)
    if len(commits) == 0:
        return Series(commits, raw.rows[:, 2:])
    keep = commits >= np.maximum.accumulate(commits)
    if not keep.all():
        first = int(np.argmin(keep))
        found.append(
            Finding(
                "BAG-5",
                f"commit of {source.topic} goes back to {commits[first]} after "
                f"{commits[:first].max()}; {int((~keep).sum())} such message(s) skipped",
            )
        )
    return Series(commits[keep], np.ascontiguousarray(raw.rows[keep, 2:]))


def _target_boundaries(
    mapping: TopicMapping,
    decoded: Decoded,
    resolved: Mapping[tuple[str, str], FieldInfo],
    found: list[Finding],
) -> tuple[Ints, Ints]:
    """``(commits, log times)`` of the target rule's boundaries: each new commit of the step
    topic (a repeated commit is a resend, not a step)."""
    topic = mapping.step.topic or ""
    raw = series(decoded, FieldSource(topic, ()), _stamp_paths(mapping), resolved, True)
    commits = _stamp_commits(raw.rows, mapping.step.period_ns or 1)
    if len(commits) == 0:
        return commits, raw.keys
    before = np.concatenate(([np.iinfo(np.int64).min], np.maximum.accumulate(commits)[:-1]))
    new = commits > before
    for i in np.flatnonzero(commits < before)[:100]:
        found.append(
            Finding(
                "BAG-5",
                f"target commit on {topic} goes back to {commits[i]} after {before[i]} at log "
                f"time {raw.keys[i]} ns; target commits must not decrease",
            )
        )
    return commits[new], raw.keys[new]


def _commit_findings(commits: Indices, times: Ints, topic: str) -> list[Finding]:
    """BAG-5 where the commit index does not increase, BAG-6 where it skips. Compared, never
    subtracted: a difference overflows the index's type (``2**63 - 1`` to ``-2**63`` would
    read as ``+1``; a ``uint64`` index cast to int64 would wrap)."""
    found: list[Finding] = []
    if len(commits) < 2:
        return found
    before, after = commits[:-1], commits[1:]
    rises = after > before
    # after - 1 cannot overflow where after > before; where it wraps, ``rises`` masks it out
    skips = rises & (after - 1 > before)
    for i in np.flatnonzero(~rises)[:100]:
        found.append(
            Finding(
                "BAG-5",
                f"commit index on {topic} goes from {commits[i]} to {commits[i + 1]} "
                f"at log time {times[i + 1]} ns; commit indices must increase",
            )
        )
    for i in np.flatnonzero(skips)[:100]:
        missing = int(commits[i + 1]) - int(commits[i]) - 1
        found.append(
            Finding(
                "BAG-6",
                f"commit index on {topic} jumps from {commits[i]} to "
                f"{commits[i + 1]} at log time {times[i + 1]} ns: {missing} "
                "commit(s) missing from the bag",
            )
        )
    return found


def _reward_function(name: str) -> Callable[[AgentId, Any, Any, Any], float]:
    from marlspec.conformance.targets import load_target

    try:
        fn = load_target(name)
    except LoadError as err:
        raise ReplayError(f"reward function: {err}") from err
    if not callable(fn):
        raise ReplayError(f"reward function {name!r} is a {type(fn).__name__}, not a callable")
    return fn  # type: ignore[no-any-return]


def _rewards(
    agent: AgentId,
    mapping_reward: Any,
    observations: Floats,
    actions: Floats | None,
    reward_series: Series | None,
    boundary_keys: Ints,
) -> Floats:
    steps = len(observations) - 1
    if reward_series is not None:
        idx = np.searchsorted(reward_series.keys, boundary_keys, side="right") - 1
        total = np.concatenate(([0.0], np.cumsum(reward_series.rows[:, 0])))
        return np.asarray(total[idx[1:] + 1] - total[idx[:-1] + 1], dtype=np.float64)
    function = mapping_reward.function
    if function == RewardFunction.ZERO:
        return np.zeros(steps, dtype=np.float64)
    if function == RewardFunction.OBSERVATION_DELTA_NORM:
        components = mapping_reward.components
        used = observations if components is None else observations[:, list(components)]
        return np.asarray(np.linalg.norm(np.diff(used, axis=0), axis=1), dtype=np.float64)
    fn = _reward_function(function)
    out = np.empty(steps, dtype=np.float64)
    for t in range(steps):
        action = 0 if actions is None else actions[t]
        try:
            out[t] = float(fn(agent, observations[t], action, observations[t + 1]))
        except Exception as err:
            raise ReplayError(
                f"reward function {function!r} raised {type(err).__name__}: {err} (agent "
                f"{agent!r}, step {t})"
            ) from err
    return out


@dataclass(slots=True)
class _Sampled:
    """One agent's sources, each with its sample index at every boundary (-1: no value yet)."""

    observation: list[tuple[Series, Ints]]
    action: list[tuple[Series, Ints]]
    reward: Series | None


def _no_step(message: str) -> ContractViolation:
    return ContractViolation([Finding("BAG-4", message)])


def _sample(
    mapping: TopicMapping,
    decoded: Decoded,
    resolved: Mapping[tuple[str, str], FieldInfo],
    keys: Ints,
    by_time: bool,
    found: list[Finding],
) -> tuple[dict[AgentId, _Sampled], int, int]:
    """Every agent's sources sampled at the boundaries, and the range of boundaries
    ``[start, end)`` at which they all have a value."""
    target = mapping.step.rule is StepRule.TARGET
    sampled: dict[AgentId, _Sampled] = {}
    start, end = 0, len(keys)

    def values_of(source: FieldSource) -> Series:
        if target:
            return _commit_series(mapping, decoded, source, resolved, found)
        return series(decoded, source, source.fields, resolved, by_time)

    for agent in mapping.agents:
        kinds: list[list[tuple[Series, Ints]]] = []
        for lag, sources in ((0, agent.observation), (1, agent.action)):
            kind: list[tuple[Series, Ints]] = []
            for source in sources:
                values = values_of(source)
                if len(values.keys) == 0:
                    raise _no_step(
                        f"{agent.name}: no message on {source.topic} gives "
                        f"{', '.join(source.fields)}"
                        + (" and matches the where conditions" if source.where else "")
                    )
                if target:  # the first message of the boundary's commit or later
                    idx = np.searchsorted(values.keys, keys, side="left")
                    end = min(end, int(np.count_nonzero(idx < len(values.keys))))
                    idx = np.minimum(idx, len(values.keys) - 1)
                else:  # sample and hold: the latest message at or before the boundary
                    idx = np.searchsorted(values.keys, keys, side="right") - 1
                    have = idx >= 0
                    # an action is sampled at the end of its step: it must exist one boundary on
                    first = int(np.argmax(have)) - lag if have.any() else len(keys)
                    start = max(start, first)
                kind.append((values, idx))
            kinds.append(kind)
        reward = agent.reward
        reward_series = None
        if reward.topic is not None and reward.field is not None:
            only = FieldSource(reward.topic, (reward.field,))
            reward_series = values_of(only)
        sampled[agent.name] = _Sampled(kinds[0], kinds[1], reward_series)
    return sampled, start, end


def _frames(
    mapping: TopicMapping,
    sampled: Mapping[AgentId, _Sampled],
    keys: Ints,
    start: int,
    end: int,
) -> tuple[dict[AgentId, _AgentFrames], dict[AgentId, Any], dict[AgentId, Any]]:
    """Per agent: the frames of boundaries ``start .. end - 1``, the observation and action
    spaces."""
    frames: dict[AgentId, _AgentFrames] = {}
    observation_spaces: dict[AgentId, Any] = {}
    action_spaces: dict[AgentId, Any] = {}
    for agent in mapping.agents:
        own = sampled[agent.name]
        observations = np.concatenate([s.rows[i[start:end]] for s, i in own.observation], axis=1)
        observations.setflags(write=False)
        actions = None
        if own.action:
            actions = np.concatenate([s.rows[i[start + 1 : end]] for s, i in own.action], axis=1)
            actions.setflags(write=False)
        components = agent.reward.components
        if components is not None and max(components) >= observations.shape[1]:
            raise ReplayError(
                f"{agent.name} reward: component {max(components)} is out of range (the "
                f"observation has {observations.shape[1]} components)"
            )
        rewards = _rewards(agent.name, agent.reward, observations, actions, own.reward, keys)
        frames[agent.name] = _AgentFrames(observations, actions, rewards)
        observation_spaces[agent.name] = spaces.Box(
            agent.low, agent.high, shape=(observations.shape[1],), dtype=np.float64
        )
        action_spaces[agent.name] = (
            spaces.Discrete(1)
            if actions is None
            else spaces.Box(-np.inf, np.inf, shape=(actions.shape[1],), dtype=np.float64)
        )
    return frames, observation_spaces, action_spaces


def load_topic_replay(bag: Bag, mapping: TopicMapping) -> Replay:
    """The episodes ``mapping`` reads from ``bag``.

    Raises:
        ContractViolation: BAG-1 to BAG-4 findings that leave nothing to replay.
        ReplayError: a reward function that cannot be loaded or raises.
    """
    resolved, findings = check_sources(bag, mapping)
    if findings:
        raise ContractViolation(findings)
    messages = bag.read(mapping.topics())
    if not messages:
        raise _no_step(
            f"the bag has no message on the mapped topics ({', '.join(mapping.topics())})"
        )
    decoded = Decoded(bag, messages)
    loaded: list[Finding] = bag.load_findings(mapping.topics())
    commits: Indices | None
    if mapping.step.rule is StepRule.TARGET:
        keys, times = _target_boundaries(mapping, decoded, resolved, loaded)
        commits, by_time = keys, False
    else:
        keys, times, commits, by_time = _boundaries(mapping, decoded, messages, resolved)
        if commits is not None:
            loaded += _commit_findings(commits, times, mapping.step.topic or "")
    sampled, start, end = _sample(mapping, decoded, resolved, keys, by_time, loaded)
    steps = end - start - 1
    if steps < 1:
        raise _no_step(
            f"no step to replay: {len(keys)} step boundaries, of which "
            f"{max(0, end - start)} come once every observation and action source has a "
            "message (two are needed for one step)"
        )
    frames, observation_spaces, action_spaces = _frames(
        mapping, sampled, keys[start:end], start, end
    )
    names = tuple(a.name for a in mapping.agents)
    per_episode = mapping.episode_steps or steps
    kept_times = times[start:end]
    kept_commits = None if commits is None else commits[start:end]
    shared = _Shared(names, frames, kept_times, kept_commits)
    episodes = tuple(
        _TopicEpisode(shared, first, min(per_episode, steps - first))
        for first in range(0, steps, per_episode)
    )
    return Replay(
        names,
        ReadOnlyDict(observation_spaces),
        ReadOnlyDict(action_spaces),
        False,
        None,
        episodes,
        tuple(loaded),
    )
