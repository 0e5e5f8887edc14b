"""Recordings: the bags :class:`~marlspec.replay.BagRecorder` writes, loaded for exact replay.

A recording holds, under its namespace (``/marlspec`` by default):

- ``run``: one record, the run header (agents, spaces, state space, env kind, seed);
- ``events``: every event of the run as its JSON trace line;
- ``reset``: per episode, the ``ResetData`` fields;
- ``step``: per step, the outcome fields of ``StepData`` (the actions, rewards, terminations,
  truncations, infos, next observations, next agents and next state; the observations and
  state of step ``t`` are the next ones of step ``t - 1``, or the reset's) and its extras as
  ``{"module.QualifiedName": {field: value}}``;
- ``checkpoint``: at the end of each chunk, the transition count and the StepData digest so far.

The events say how each episode ended; an episode the original trainer cut (a step limit, a
stop, a failure) or that the recording itself ends in is marked ``cut``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from marlspec.checks.findings import Finding
from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation

from .bag import Bag, Message, bag_violation
from .codec import CodecError, decode
from .errors import NotARecording, ReplayError
from .frames import Replay, ResetFrame, StepFrame
from .mapping import RecordedRunMapping
from .msgs import EVENT_TYPE, RECORD_TYPE
from .spaces import space_from_value

__all__ = ["RECORDING_FORMAT", "load_recorded_replay", "recording_topics"]

RECORDING_FORMAT = 1
"""The version of the recording layout this module reads and the recorder writes."""

_KINDS = ("run", "events", "reset", "step", "checkpoint")


def recording_topics(namespace: str) -> dict[str, str]:
    """The topic of each record kind under ``namespace``."""
    return {kind: f"{namespace}/{kind}" for kind in _KINDS}


@dataclass(slots=True)
class _Record:
    kind: str
    episode: int
    step: int
    payload: bytes
    log_time_ns: int

    def value(self) -> Any:
        try:
            return decode(self.payload)
        except CodecError as err:
            raise bag_violation(
                f"the {self.kind} record at log time {self.log_time_ns} ns does not decode: {err}"
            ) from err


@dataclass(slots=True)
class _RecordedEpisode:
    """One recorded episode; records decode when the replay reaches them."""

    index: int
    reset: _Record | None = None
    records: list[_Record] = field(default_factory=list)
    reason: str | None = None
    cut: str | None = None
    _reset: ResetFrame | None = None
    _steps: dict[int, StepFrame] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.records)

    @property
    def has_reset(self) -> bool:
        return self.reset is not None

    def reset_frame(self) -> ResetFrame:
        if self._reset is None:
            if self.reset is None:
                raise ReplayError(f"the recording has no reset of episode {self.index}")
            value = self.reset.value()
            self._reset = ResetFrame(
                value["observations"],
                value["infos"],
                tuple(value["agents"]),
                value["state"],
                self.reset.log_time_ns,
                None,
                value.get("extras"),
            )
        return self._reset

    def _frame(self, step: int) -> StepFrame:
        frame = self._steps.pop(step, None)
        if frame is None:
            record = self.records[step]
            value = record.value()
            frame = StepFrame(
                value["next_observations"],
                value["rewards"],
                value["terminations"],
                value["truncations"],
                value["infos"],
                tuple(value["next_agents"]),
                value["next_state"],
                ReadOnlyDict(value["actions"]),
                record.log_time_ns,
                None,
                value.get("extras"),
            )
        return frame

    def logged_actions(self, step: int) -> Mapping[AgentId, Any]:
        frame = self._frame(step)
        self._steps[step] = frame  # step_frame comes next; decode once
        return frame.logged_actions

    def step_frame(self, step: int) -> StepFrame:
        return self._frame(step)


def _records(bag: Bag, messages: Sequence[Message], topics: Mapping[str, str]) -> list[_Record]:
    kinds = {topic: kind for kind, topic in topics.items()}
    out = []
    for message in messages:
        kind = kinds[message[1]]
        if kind == "events":
            event = bag.decode(message, EVENT_TYPE)
            out.append(_Record("events", -1, -1, str(event.line).encode("utf-8"), message[0]))
        else:
            rec = bag.decode(message, RECORD_TYPE)
            out.append(
                _Record(kind, int(rec.episode), int(rec.step), bytes(rec.payload), message[0])
            )
    return out


def _header(records: list[_Record], topic: str) -> dict[str, Any]:
    headers = [r for r in records if r.kind == "run"]
    if len(headers) != 1:
        raise bag_violation(f"a recording holds one run header on {topic}, this one {len(headers)}")
    value = headers[0].value()
    if not isinstance(value, dict) or value.get("format") != RECORDING_FORMAT:
        got = value.get("format") if isinstance(value, dict) else type(value).__name__
        raise ReplayError(
            f"the recording has format {got!r}; this marlspec reads format {RECORDING_FORMAT}"
        )
    if value.get("kind") == "aec":
        raise ReplayError(
            "the recording is of an AEC env; replay gives a ParallelEnv, whose turns would differ "
            "(record parallel or gymnasium envs to replay them exactly)"
        )
    return value


def _episodes(records: list[_Record]) -> tuple[list[_RecordedEpisode], bool, str]:
    """The episodes, whether the run ended (``on_train_end``), and how far it got (text)."""
    episodes: dict[int, _RecordedEpisode] = {}
    complete = False
    for record in records:
        if record.kind == "events":
            try:
                line = json.loads(record.payload)
                event, episode = line["event"], line.get("episode")
            except (ValueError, KeyError, TypeError) as err:
                raise bag_violation(f"an event record is not a trace line: {err}") from err
            if event == "on_episode_start" and isinstance(episode, int):
                episodes.setdefault(episode, _RecordedEpisode(episode))
            elif event == "on_episode_end" and episode in episodes:
                episodes[episode].reason = str(line.get("reason"))
            elif event == "on_train_end":
                complete = True
        elif record.kind == "reset":
            episodes.setdefault(record.episode, _RecordedEpisode(record.episode)).reset = record
        elif record.kind == "step":
            ep = episodes.setdefault(record.episode, _RecordedEpisode(record.episode))
            if record.step != len(ep.records):
                raise bag_violation(
                    f"episode {record.episode}: step record {record.step} follows "
                    f"{len(ep.records)} step records (a recording's steps are 0, 1, 2, ...)"
                )
            ep.records.append(record)
    ordered = [episodes[i] for i in sorted(episodes)]
    where = "no episode"
    for ep in ordered:
        last_agents: tuple[Any, ...] | None = None
        if ep.records:
            last_agents = ep.step_frame(len(ep.records) - 1).agents
        elif ep.reset is not None:
            last_agents = ep.reset_frame().agents
        if ep.reset is None or last_agents:
            ep.cut = ep.reason if ep.reason not in (None, "done") else "cut"
        where = f"episode {ep.index}, {ep.steps} step(s)"
    return ordered, complete, where


def load_recorded_replay(bag: Bag, mapping: RecordedRunMapping) -> Replay:
    """The episodes of a marlspec recording.

    Raises:
        ContractViolation: BAG-1 to BAG-4 findings that leave nothing to replay.
        ReplayError: a recording of another format or of an AEC env.
    """
    topics = recording_topics(mapping.namespace)
    missing = [topics[k] for k in ("run", "events") if topics[k] not in bag.topics]
    if missing:
        have = ", ".join(sorted(bag.topics)) or "none"
        raise NotARecording(
            [
                Finding(
                    "BAG-2",
                    f"not a marlspec recording under {mapping.namespace}: the bag "
                    f"lacks {', '.join(missing)} (its topics: {have}); write a topic mapping "
                    "for it, or set [recorded] namespace",
                )
            ]
        )
    present = {k: t for k, t in topics.items() if t in bag.topics}
    types = bag.format_findings(present.values()) + bag.require_types(present.values())
    if types:
        raise ContractViolation(types)
    records = _records(bag, bag.read(list(present.values())), present)
    header = _header(records, topics["run"])
    try:
        possible = tuple(header["possible_agents"])
        observation_spaces = {
            a: space_from_value(header["observation_spaces"][a], f"observation space of {a!r}")
            for a in possible
        }
        action_spaces = {
            a: space_from_value(header["action_spaces"][a], f"action space of {a!r}")
            for a in possible
        }
        has_state = bool(header["has_state"])
        state_space = (
            None
            if header.get("state_space") is None
            else space_from_value(header["state_space"], "state space")
        )
    except KeyError as err:
        raise bag_violation(f"the run header lacks {err}") from err
    episodes, complete, where = _episodes(records)
    if not any(ep.has_reset for ep in episodes):
        raise ContractViolation(
            [
                Finding(
                    "BAG-4",
                    "the recording holds no episode with a reset (the run recorded no transition)",
                )
            ]
        )
    findings = bag.load_findings(present.values())
    if not complete:
        findings.append(
            Finding(
                "BAG-8",
                f"the recording ends without on_train_end (it was cut, at {where}); "
                "it replays up to its last complete chunk",
            )
        )
    checkpoints = []
    for record in records:
        if record.kind == "checkpoint":
            value = record.value()
            checkpoints.append((int(value["steps"]), str(value["digest"])))
    return Replay(
        possible,
        ReadOnlyDict(observation_spaces),
        ReadOnlyDict(action_spaces),
        has_state,
        state_space,
        tuple(episodes),
        tuple(findings),
        tuple(checkpoints),
        kind="recorded",
    )
