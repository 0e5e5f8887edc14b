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

from marlspec.contracts.records import StepData, TrainStart
from marlspec.trainer.hooks import Callback

from .codec import encode, encode_tuple_parts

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
_OBSERVATIONS = STEP_FIELDS.index("observations")
_STATE = STEP_FIELDS.index("state")


def step_key(data: StepData) -> tuple[Any, ...]:
    """The part of a StepData the digest covers, in :data:`STEP_FIELDS` order."""
    key: tuple[Any, ...] = _fields(data)
    return key


class StepDataDigest(Callback):
    """Hashes every transition of a run; :attr:`hexdigest` is the digest so far.

    The digest of a run is SHA-256 over ``encode(step_key(data))`` of each transition in
    order. The observations (and state) of a step are usually the very objects of the previous
    step's next ones, whose encoding is then reused.

    Args:
        at: step counts (transitions since the run began) at which to remember the digest, in
            :attr:`checkpoints` (a recording's checkpoints are checked this way).
    """

    def __init__(self, at: Iterable[int] = ()) -> None:
        self._hash = hashlib.sha256()
        self._at = frozenset(at)
        self.count = 0
        """Transitions hashed so far."""
        self.checkpoints: dict[int, str] = {}
        """The digest after each count in ``at`` that was reached."""
        self.parts: dict[str, bytes] = {}
        """The encoding of each field of the last transition (the recorder reuses them)."""
        self._previous: tuple[object, bytes, object, bytes] | None = None

    @property
    def hexdigest(self) -> str:
        """The digest of the transitions so far."""
        return self._hash.hexdigest()

    def on_train_start(self, data: TrainStart) -> None:
        self._hash = hashlib.sha256()
        self.count = 0
        self.checkpoints = {}
        self._previous = None

    def after_step(self, data: StepData) -> None:
        self.update(data)

    def update(self, data: StepData) -> None:
        """Add one transition (what ``after_step`` does)."""
        previous = self._previous
        values = _fields(data)
        if previous is None:
            encoded = list(map(encode, values))
        else:  # the observations and state are usually the last step's next ones: same bytes
            encoded = [
                previous[1]
                if i == _OBSERVATIONS and value is previous[0]
                else previous[3]
                if i == _STATE and value is previous[2]
                else encode(value)
                for i, value in enumerate(values)
            ]
        parts = dict(zip(STEP_FIELDS, encoded, strict=True))
        self._previous = (
            data.next_observations,
            parts["next_observations"],
            data.next_state,
            parts["next_state"],
        )
        self.parts = parts
        self._hash.update(encode_tuple_parts(encoded))
        self.count += 1
        if self.count in self._at:
            self.checkpoints[self.count] = self._hash.hexdigest()
