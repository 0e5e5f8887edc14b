"""AG-7 across processes: the determinism run again, in a second child with another hash seed.

A fresh agent in the same process shares its ``hash()`` of strings (and so the order of sets of
strings) with the first: an agent whose actions depend on ``hash(some_string)`` chooses alike
there and differently in a new interpreter. So the parent starts a second child with another
``PYTHONHASHSEED`` (``python -m marlspec.conformance.agent_child --rerun ...``), which runs a
fresh agent on each env where the agent declared determinism, exactly as the in-process
determinism run does, and sends back the fingerprints of its actions; the parent compares them
with the first child's. Fingerprints are strings made in the children, so no object of the
agent's is unpickled in the parent.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from marlspec.checks.findings import Finding

from .agent_probe import FaultyAdapter, Probe, ScheduledFault

__all__ = [
    "HASH_SEED_VAR",
    "Trace",
    "action_trace",
    "compare_traces",
    "fingerprint",
    "hash_seeds",
    "rerun_one_env",
]

HASH_SEED_VAR = "PYTHONHASHSEED"

Trace = list[tuple[int, int, str, str]]
"""Per ``get_action`` answer: episode, step, fingerprint, a short repr for the report."""


def fingerprint(value: Any) -> str:
    """An exact text of an action (or joint action): equal texts, equal values; the order of a
    mapping's keys does not count."""
    if isinstance(value, np.ndarray):
        return f"array({value.dtype.str},{value.shape},{value.tolist()!r})"
    if isinstance(value, np.generic):
        return f"{value.dtype.str}:{value.item()!r}"
    if isinstance(value, Mapping):
        items = sorted((fingerprint(k), fingerprint(v)) for k, v in value.items())
        return "{" + ",".join(f"{k}:{v}" for k, v in items) + "}"
    if isinstance(value, list | tuple):
        return f"{type(value).__name__}(" + ",".join(fingerprint(v) for v in value) + ")"
    return f"{type(value).__name__}:{value!r}"


def action_trace(actions: Sequence[tuple[int, int, Mapping[Any, Any]]], episodes: int) -> Trace:
    """The fingerprints of the answers of the first ``episodes`` episodes."""
    return [
        (episode, step, fingerprint(answer), repr(dict(answer))[:200])
        for episode, step, answer in actions
        if episode < episodes
    ]


def hash_seeds(environ: Mapping[str, str] = os.environ) -> tuple[str, str]:
    """The hash seeds of the check's child and of the rerun child: the one this process was
    given (``1`` when none or ``random``), and the next one (they always differ)."""
    given = environ.get(HASH_SEED_VAR, "")
    first = int(given) if given.isdigit() and int(given) <= 4294967295 else 1
    return str(first), str((first + 1) % 4294967296)


def rerun_one_env(
    agent_target: str,
    factory: Any,
    make_env: Callable[[], Any],
    env_name: str,
    seed: int,
    episodes: int,
    notify: Callable[[tuple[Any, ...]], None],
) -> Trace:
    """In the rerun child: a fresh agent, the env and seed of the determinism run; its trace."""
    from marlspec.checks.findings import FindingLog, Mode
    from marlspec.envs import adapt
    from marlspec.trainer.agent import agent_view
    from marlspec.trainer.trainer import Trainer

    from .targets import agent_from

    def build() -> Any:
        return FaultyAdapter(adapt(make_env(), FindingLog(Mode.COLLECT)))

    spec = build().spec
    notify(("call", "the agent factory", None, None))
    agent = agent_from(factory, agent_target, agent_view(spec), instance=False)
    notify(("done",))
    probe = Probe(agent, notify, env_name, spec.action_spaces)
    Trainer(build, probe, validation=None, max_steps=200, recoverable=(ScheduledFault,)).run(
        episodes=episodes, seed=seed, raise_on_failure=False
    )
    return action_trace(probe.actions, episodes)


def compare_traces(env_name: str, first: Trace, second: Trace, hash_seed: str) -> list[Finding]:
    """AG-7 at the first answer that differs between the two processes."""
    for (episode, step, mine, shown), (_, _, theirs, shown_again) in zip(
        first, second, strict=False
    ):
        if mine != theirs:
            return [
                Finding(
                    "AG-7",
                    f"[{env_name}] declared deterministic, but a fresh agent in a second process "
                    f"(PYTHONHASHSEED={hash_seed}) chose {shown_again} where the first chose "
                    f"{shown} (do actions depend on hash() of a str, the order of a set, id()?)",
                    episode,
                    step,
                )
            ]
    return []
