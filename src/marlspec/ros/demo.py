"""The embedded targets: ``marlspec check marlspec.ros:demo_env`` and ``...:gazebo_demo_env``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from .config import ConnectorConfig, TaskConfig, load_config
from .env import Ros2ParallelEnv
from .process import DomainLease, SimProcess, lease_domain
from .simconfig import SimConfig

if TYPE_CHECKING:
    from marlspec.replay.recorder import RawTopicSink

__all__ = [
    "DEMO_MAX_STEPS",
    "DEMO_SIM",
    "demo_env",
    "embedded_env",
    "gazebo_demo_config",
    "gazebo_demo_env",
    "gazebo_sim_for",
]

DEMO_SIM = SimConfig(robots=3, rate=20.0)
"""The demo's sim: 3 robots at 20 Hz."""
DEMO_MAX_STEPS = 60
"""Steps per demo episode (3 s of sim time at 20 Hz)."""

_GAZEBO_EXAMPLE = ("examples", "ros", "gazebo_style.toml")
_GAZEBO_PACKAGED = Path(__file__).with_name("gazebo_style.toml")


def _start_sim(sim: SimConfig) -> tuple[SimProcess, DomainLease]:
    """``sim`` started as a child process on a domain leased for it."""
    lease = lease_domain()
    try:
        if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ:
            # the connector's own context reads this at init: keep the private graph on this host
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return SimProcess(sim, domain_id=lease.domain_id).start(), lease
    except BaseException:
        lease.release()
        raise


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
    process, lease = _start_sim(sim)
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


def gazebo_demo_config() -> Path:
    """The Gazebo-style connector file: ``examples/ros/gazebo_style.toml`` of a source checkout,
    else the copy shipped in this package (the two are the same file; a test keeps them so).

    Raises:
        FileNotFoundError: when neither is there.
    """
    checkout = Path(__file__).resolve().parents[3]  # src/marlspec/ros/demo.py in a checkout
    example = checkout.joinpath(*_GAZEBO_EXAMPLE)
    if (checkout / "pyproject.toml").is_file() and example.is_file():
        return example
    if _GAZEBO_PACKAGED.is_file():
        return _GAZEBO_PACKAGED
    raise FileNotFoundError(f"neither {'/'.join(_GAZEBO_EXAMPLE)} nor {_GAZEBO_PACKAGED} exists")


def gazebo_sim_for(config: ConnectorConfig) -> SimConfig:
    """The built-in sim in Gazebo style that offers the graph ``config`` names: as many robots,
    its commit period as the control period, its arena, and a fixed world (seed 0: every start
    places the robots alike, as one Gazebo world file does; its reset goes back there).

    Raises:
        ValueError: when the robots are not ``<prefix>0``, ``<prefix>1``, ... (what the
            built-in sim names them).
    """
    first = config.robots[0] if config.robots else ""
    prefix = first[:-1] if first.endswith("0") else first
    expected = tuple(f"{prefix}{i}" for i in range(len(config.robots)))
    if not config.robots or config.robots != expected:
        raise ValueError(
            f"the built-in sim names its robots <prefix>0, <prefix>1, ...; got {config.robots!r}"
        )
    return SimConfig(
        robots=len(config.robots),
        rate=1.0 / config.commit_period,
        prefix=prefix,
        arena_size=config.task.arena_size,
        seed=0,
        style="gazebo",
    )


def gazebo_demo_env() -> Ros2ParallelEnv:
    """The built-in sim in Gazebo style as a child process, the connector attached to it by the
    configuration file alone (:func:`gazebo_demo_config`; only the leased domain id is added).

    ``marlspec check marlspec.ros:gazebo_demo_env`` certifies the foreign-graph path end to end:
    plain ``Twist`` commands, sim-time stamps as commits, an ``Empty`` reset that restarts sim
    time at 0.
    """
    config = load_config(gazebo_demo_config())
    process, lease = _start_sim(gazebo_sim_for(config))
    # closes both if it fails
    return Ros2ParallelEnv(config.replace(domain_id=lease.domain_id), sim=process, domain=lease)
