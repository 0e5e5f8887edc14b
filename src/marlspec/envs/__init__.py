"""Env adapters: one ParallelEnv-shaped face for PettingZoo Parallel, AEC and Gymnasium envs."""

from __future__ import annotations

from typing import Any

from marlspec.checks.findings import FindingLog
from marlspec.checks.snapshot import first_seen
from marlspec.errors import LoadError

from .aec import AecAdapter
from .base import AdapterBase, EnvAdapter, IntegrityProbe, ResetOutcome, StepOutcome, stepper
from .gym import GYM_AGENT, GymAdapter
from .parallel import ParallelAdapter

__all__ = [
    "GYM_AGENT",
    "AdapterBase",
    "AecAdapter",
    "EnvAdapter",
    "GymAdapter",
    "IntegrityProbe",
    "ParallelAdapter",
    "ResetOutcome",
    "StepOutcome",
    "adapt",
    "env_kind",
    "stepper",
]


def env_kind(env: Any) -> str:
    """``"parallel"``, ``"aec"`` or ``"gymnasium"``.

    Raises:
        LoadError: for an object that is none of these.
    """
    import gymnasium
    from pettingzoo.utils.env import AECEnv, ParallelEnv

    if isinstance(env, ParallelEnv):
        return "parallel"
    if isinstance(env, AECEnv):
        return "aec"
    if isinstance(env, gymnasium.Env):
        return "gymnasium"
    if hasattr(env, "agent_selection") and hasattr(env, "observe"):
        return "aec"
    if hasattr(env, "possible_agents") and hasattr(env, "step") and hasattr(env, "reset"):
        return "parallel"
    raise LoadError(
        f"{type(env).__name__} is not a PettingZoo ParallelEnv or AECEnv nor a gymnasium.Env"
    )


def adapt(
    env: Any, log: FindingLog, probe: IntegrityProbe | None = None, *, checks: bool = True
) -> EnvAdapter:
    """Wrap ``env`` in the adapter for its kind; ``checks=False`` skips the per-step API checks
    that are not needed to build a transition (a parallel env's hot path). With a ``probe``
    (validating), a copy of each of the env's spaces is taken as the adapter reads them
    (:func:`~marlspec.checks.snapshot.first_seen`: SP-2 compares them later, for a space edited
    in place)."""
    if isinstance(env, AdapterBase):
        env.bind_log(log)
        return env  # type: ignore[return-value]
    kind = env_kind(env)
    adapter: EnvAdapter
    if kind == "aec":
        adapter = AecAdapter(env, log, probe)
    elif kind == "gymnasium":
        adapter = GymAdapter(env, log, probe)
    else:
        adapter = ParallelAdapter(env, log, probe, checks=checks)
    if probe is not None:  # validating: the spaces as first seen, for SP-2 in place
        first_seen(adapter.spec)
    return adapter
