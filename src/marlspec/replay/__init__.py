"""rosbag2 replay through the trainer, and recording runs to bags.

- :class:`RosbagReplayEnv`: a bag (mcap or sqlite3) as a PettingZoo ``ParallelEnv``, through a
  typed mapping (:func:`load_mapping` reads TOML, or YAML with PyYAML);
- :func:`replay_bag`: the bag through the :class:`~marlspec.Trainer` with every validator,
  in logged-action or evaluation mode (what ``marlspec replay`` runs);
- :class:`BagRecorder`: a callback recording a run into a bag, chunk by chunk, that survives
  SIGKILL and replays to the same StepData digest (:class:`StepDataDigest`).

Importing this package needs no rosbags; opening or writing a bag without it raises
:class:`ReplayError` ("install marlspec[bag]"). See ``docs/replay.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from marlspec import _lazy

if TYPE_CHECKING:
    from .agreement import AgentAgreement, AgreementMeter
    from .bag import ORDER_KEY, Storage
    from .digest import StepDataDigest
    from .env import BagStep, LoggedActionAgent, RosbagReplayEnv
    from .errors import EpisodeCut, NotARecording, ReplayError
    from .mapping import (
        AgentMapping,
        FieldSource,
        RecordedRunMapping,
        ReplayMapping,
        RewardFunction,
        RewardSource,
        StepBoundary,
        StepRule,
        TopicMapping,
        load_mapping,
        parse_mapping,
    )
    from .recorder import BagRecorder, RawTopicSink
    from .run import ReplayMode, ReplayResult, replay_bag
    from .typedefs import TypeChoice


def __getattr__(name: str) -> Any:  # the names above load on first use (marlspec._lazy)
    return _lazy.resolve(__name__, name)


def __dir__() -> list[str]:
    return _lazy.names(__name__)


__all__ = [
    "ORDER_KEY",
    "AgentAgreement",
    "AgentMapping",
    "AgreementMeter",
    "BagRecorder",
    "BagStep",
    "EpisodeCut",
    "FieldSource",
    "LoggedActionAgent",
    "NotARecording",
    "RawTopicSink",
    "RecordedRunMapping",
    "ReplayError",
    "ReplayMapping",
    "ReplayMode",
    "ReplayResult",
    "RewardFunction",
    "RewardSource",
    "RosbagReplayEnv",
    "StepBoundary",
    "StepDataDigest",
    "StepRule",
    "Storage",
    "TopicMapping",
    "TypeChoice",
    "load_mapping",
    "parse_mapping",
    "replay_bag",
]
