"""StepDataDigest: a SHA-256 of the canonical StepData stream of a run.

Each ``after_step`` adds the canonical encoding (:mod:`marlspec.replay.codec`) of the tuple
``(episode, step, agents, observations, actions, rewards, terminations, truncations, infos,
next_observations, next_agents, state, next_state)``. ``extras`` are left out: they describe
where a record came from (a bag's log times, a connector's commits), not the transition, so a
recorded run and its replay hash alike. Mappings are hashed in sorted key order, values with
their exact types.
"""

from __future__ import annotations

import hashlib
import operator
from collections.abc import Iterable
from typing import Any

from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import StepData, TrainStart
from marlspec.trainer.hooks import Callback

from .codec import encode

__all__ = ["STEP_FIELDS", "StepDataDigest", "step_key"]


STEP_FIELDS = (
    "episode",
    "step",
    "agents",
    "observations",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "infos",
    "next_observations",
    "next_agents",
    "state",
    "next_state",
)
"""The StepData fields the digest covers, in order."""


_fields = operator.attrgetter(*STEP_FIELDS)
_TUPLE_HEAD = b"t" + len(STEP_FIELDS).to_bytes(4, "big")  # encode_tuple_parts' head, 13 parts
_EMPTY_VALUE = object()  # stands for an empty mapping value in a memo key
_MEMO_LIMIT = 1024


def step_key(data: StepData) -> tuple[Any, ...]:
    """The part of a StepData the digest covers, in :data:`STEP_FIELDS` order."""
    key: tuple[Any, ...] = _fields(data)
    return key


def _flags_key(value: Any) -> tuple[tuple[str, object], ...] | None:
    """A hashable key that determines the encoding of a mapping from ``str`` keys to exact
    ``bool`` values or empty mappings (the flags and infos of nearly every step), else None.

    Only exact types enter a key, so two values with equal keys encode alike (``True`` and
    ``1`` compare equal but encode differently: an ``int`` never makes a key)."""
    if type(value) is not ReadOnlyDict and type(value) is not dict:
        return None
    key = []
    for name, item in value.items():
        if type(name) is not str:
            return None
        kind = type(item)
        if kind is bool:
            key.append((name, item))
        elif (kind is ReadOnlyDict or kind is dict) and not item:
            key.append((name, _EMPTY_VALUE))
        else:
            return None
    return tuple(key)


class StepDataDigest(Callback):
    """Hashes every transition of a run; :attr:`hexdigest` is the digest so far.

    The digest of a run is SHA-256 over ``encode(step_key(data))`` of each transition in
    order. The encoding is never recomputed when it is known: the observations, agents and
    state of a step are usually the very objects of the previous step's next ones (records
    are frozen, so the same object encodes to the same bytes), and a flag or info mapping
    made of exact bools and empty dicts is encoded once per distinct content.

    It reads observations, infos and state, never extras (the digest leaves them out), so a
    replay that only digests does not make the env build them.

    Args:
        at: step counts (transitions since the run began) at which to remember the digest, in
            :attr:`checkpoints` (a recording's checkpoints are checked this way).
    """

    reads = Needs.OBSERVATIONS | Needs.INFOS | Needs.STATE

    def __init__(self, at: Iterable[int] = ()) -> None:
        self._hash = hashlib.sha256()
        self._at = frozenset(at)
        self.count = 0
        """Transitions hashed so far."""
        self.checkpoints: dict[int, str] = {}
        """The digest after each count in ``at`` that was reached."""
        self._encoded: list[bytes] = []
        self._previous: tuple[object, bytes, object, bytes, object, bytes] | None = None
        self._memo: dict[tuple[tuple[str, object], ...], bytes] = {}
        self._episode: tuple[object, bytes] = (None, encode(None))  # the last episode's bytes
        self._infos: tuple[object, bytes] = (None, b"")  # the last infos object and its bytes

    @property
    def hexdigest(self) -> str:
        """The digest of the transitions so far."""
        return self._hash.hexdigest()

    @property
    def parts(self) -> dict[str, bytes]:
        """The encoding of each field of the last transition (the recorder reuses them)."""
        return dict(zip(STEP_FIELDS, self._encoded, strict=True)) if self._encoded else {}

    def on_train_start(self, data: TrainStart) -> None:
        self._hash = hashlib.sha256()
        self.count = 0
        self.checkpoints = {}
        self._previous = None
        self._encoded = []
        self._infos = (None, b"")

    def after_step(self, data: StepData) -> None:
        self.update(data)

    def _flags(self, value: Any) -> bytes:
        key = _flags_key(value)
        if key is None:
            return encode(value)
        memo = self._memo
        known = memo.get(key)
        if known is None:
            known = encode(value)
            if len(memo) < _MEMO_LIMIT:
                memo[key] = known
        return known

    def update(self, data: StepData) -> None:
        """Add one transition (what ``after_step`` does)."""
        (
            episode,
            step,
            agents,
            observations,
            actions,
            rewards,
            terminations,
            truncations,
            infos,
            next_observations,
            next_agents,
            state,
            next_state,
        ) = _fields(data)
        previous = self._previous
        # the observations, agents and state are usually the last step's next ones: same bytes
        if previous is not None and observations is previous[0]:
            observations_bytes = previous[1]
        else:
            observations_bytes = encode(observations)
        if previous is not None and agents is previous[2]:
            agents_bytes = previous[3]
        else:
            agents_bytes = encode(agents)
        if previous is not None and state is previous[4]:
            state_bytes = previous[5]
        else:
            state_bytes = encode(state)
        # the same object encodes to the same bytes (records are frozen): an episode's index,
        # the agents when nobody leaves, the infos frozen once and shared (freeze_infos)
        last_episode, episode_bytes = self._episode
        if episode is not last_episode or type(episode) is not int:
            episode_bytes = encode(episode)
            self._episode = (episode, episode_bytes)
        last_infos, infos_bytes = self._infos
        if infos is not last_infos or type(infos) is not ReadOnlyDict:
            infos_bytes = self._flags(infos)
            self._infos = (infos, infos_bytes)
        flags = self._flags
        encoded = [
            episode_bytes,
            encode(step),
            agents_bytes,
            observations_bytes,
            encode(actions),
            encode(rewards),
            flags(terminations),
            flags(truncations),
            infos_bytes,
            encode(next_observations),
            agents_bytes if next_agents is agents else encode(next_agents),
            state_bytes,
            encode(next_state),
        ]
        self._previous = (
            next_observations,
            encoded[9],
            next_agents,
            encoded[10],
            next_state,
            encoded[12],
        )
        self._encoded = encoded
        # the bytes of encode_tuple_parts(encoded): one update (a join costs less than 14)
        self._hash.update(b"".join([_TUPLE_HEAD, *encoded]))
        self.count += 1
        if self.count in self._at:
            self.checkpoints[self.count] = self._hash.hexdigest()
