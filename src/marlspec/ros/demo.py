"""``demo_env``: the embedded default target (``marlspec check marlspec.ros:demo_env``)."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from .config import SimConfig, TaskConfig
from .env import Ros2ParallelEnv
from .process import SimProcess, lease_domain

if TYPE_CHECKING:
    from marlspec.replay.recorder import RawTopicSink

__all__ = ["DEMO_MAX_STEPS", "DEMO_SIM", "demo_env", "embedded_env"]

DEMO_SIM = SimConfig(robots=3, rate=20.0)
"""The demo's sim: 3 robots at 20 Hz."""
DEMO_MAX_STEPS = 60
"""Steps per demo episode (3 s of sim time at 20 Hz)."""


def embedded_env(
    sim: SimConfig,
    *,
    max_steps: int = 200,
    raw_sink: RawTopicSink | None = None,
    env_class: type[Ros2ParallelEnv] = Ros2ParallelEnv,
    **changes: object,
) -> Ros2ParallelEnv:
    """Start ``sim`` as a child process on a leased ROS domain and attach a connector to it.

    The child, the domain lease and the connector's node all end with ``env.close()``.
    ``changes`` override fields of the connector configuration (``step_timeout=...``);
    ``raw_sink`` records the raw topics (see :class:`~marlspec.ros.Ros2ParallelEnv`);
    ``env_class`` is the connector's class (a subclass: :mod:`marlspec.ros.mutants`).
    """
    lease = lease_domain()
    try:
        if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ:
            # the connector's own context reads this at init: keep the private graph on this host
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        process = SimProcess(sim, domain_id=lease.domain_id).start()
    except BaseException:
        lease.release()
        raise
    task = TaskConfig(arena_size=sim.arena_size, max_steps=max_steps)
    config = sim.connector(domain_id=lease.domain_id, task=task, **changes)
    # closes both if it fails
    return env_class(config, sim=process, domain=lease, raw_sink=raw_sink)


def demo_env() -> Ros2ParallelEnv:
    """The built-in sim (3 robots, 20 Hz) as a child process, with the connector attached.

    A zero-argument factory: ``Trainer(marlspec.ros.demo_env, ...)`` rebuilds it after a step
    timeout; ``env.close()`` stops the child.
    """
    return embedded_env(DEMO_SIM, max_steps=DEMO_MAX_STEPS)
