"""The ROS 2 connector: a built-in multi-robot sim node and a commit-stepped PettingZoo env.

``import marlspec.ros`` needs no ROS 2: rclpy is imported when a node is made (a sim, a
connector), and a missing rclpy raises one clear error ("install marlspec[ros]").

- :class:`Ros2ParallelEnv` -- the connector env; :class:`ConnectorConfig` (and
  :func:`load_config` for TOML) say which graph it attaches to.
- :func:`demo_env` -- the embedded default: the built-in sim (3 robots, 20 Hz) as a child process
  with the connector attached; :func:`gazebo_demo_env` the same in Gazebo style, attached by
  ``examples/ros/gazebo_style.toml`` alone.
- :class:`SimConfig`, :class:`SimProcess` -- the built-in sim (``marlspec sim``).
- :class:`CommitMilestone`, :class:`ActionAge`, :class:`Stability` -- the typed extras of every
  reset and step; :class:`ActionAgeMetrics` writes them to CSV; :class:`RosValidator` checks the
  ROS clauses on them.
- :class:`FaultRelay`, :func:`start_relay` -- the fault relay (``marlspec faults``) between a
  graph and the connector, applying a seeded :class:`FaultSchedule` (:func:`load_schedule`).
- :class:`RosTask` -- what observations, rewards and terminations come from (the built-in
  :class:`BuiltinTask`, or yours: ``Ros2ParallelEnv(task=...)``, ``task = "pkg.mod:Task"``).
- :class:`FaultPlan`, :class:`FaultProbe` -- what ``marlspec check --faults`` sets in the env's
  process (every connector built there attaches through a relay) and what each reset reports.
- :func:`replay_mapping` -- the mapping that replays the raw topics of a run recorded with a
  ``raw_sink`` (``docs/replay.md``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from marlspec import _lazy

if TYPE_CHECKING:
    from .board import BoardStats
    from .commit import (
        TRUNCATION_AGE,
        WARNING_AGE,
        ActionAge,
        CommitCodec,
        CommitMilestone,
        Stability,
        stability_of,
    )
    from .config import (
        DEFAULT_ACTIONS,
        CommandFields,
        ConnectorConfig,
        JoinConfig,
        JoinedTopic,
        ObservationFields,
        QosConfig,
        ServiceCall,
        TaskConfig,
        load_config,
    )
    from .demo import demo_env, embedded_env, gazebo_demo_env
    from .env import Ros2ParallelEnv
    from .errors import CommitTimeout, RosGraphError, RosUnavailable, SimExited, SimStartError
    from .faults import FaultRelay, start_relay, through_relay
    from .injection import FaultPlan, FaultProbe
    from .metrics import ActionAgeMetrics, ActionAgeSummary
    from .process import ChildProcess, DomainLease, SimProcess, lease_domain
    from .recording import observation_fields, replay_mapping
    from .schedule import (
        Burst,
        FaultRule,
        FaultSchedule,
        Partition,
        RelayConfig,
        Stall,
        load_schedule,
    )
    from .simconfig import SimConfig, SimFaults
    from .tasks import BuiltinTask, RosTask, TaskError, TaskResult, TaskStep
    from .validate import RosValidator, ros_findings


def __getattr__(name: str) -> Any:  # the names above load on first use (marlspec._lazy)
    return _lazy.resolve(__name__, name)


def __dir__() -> list[str]:
    return _lazy.names(__name__)


__all__ = [
    "DEFAULT_ACTIONS",
    "TRUNCATION_AGE",
    "WARNING_AGE",
    "ActionAge",
    "ActionAgeMetrics",
    "ActionAgeSummary",
    "BoardStats",
    "BuiltinTask",
    "Burst",
    "ChildProcess",
    "CommandFields",
    "CommitCodec",
    "CommitMilestone",
    "CommitTimeout",
    "ConnectorConfig",
    "DomainLease",
    "FaultPlan",
    "FaultProbe",
    "FaultRelay",
    "FaultRule",
    "FaultSchedule",
    "JoinConfig",
    "JoinedTopic",
    "ObservationFields",
    "Partition",
    "QosConfig",
    "RelayConfig",
    "Ros2ParallelEnv",
    "RosGraphError",
    "RosTask",
    "RosUnavailable",
    "RosValidator",
    "ServiceCall",
    "SimConfig",
    "SimExited",
    "SimFaults",
    "SimProcess",
    "SimStartError",
    "Stability",
    "Stall",
    "TaskConfig",
    "TaskError",
    "TaskResult",
    "TaskStep",
    "demo_env",
    "embedded_env",
    "gazebo_demo_env",
    "lease_domain",
    "load_config",
    "load_schedule",
    "observation_fields",
    "replay_mapping",
    "ros_findings",
    "stability_of",
    "start_relay",
    "through_relay",
]
