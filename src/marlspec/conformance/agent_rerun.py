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

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from marlspec.checks.compare import plain_scalar
from marlspec.checks.findings import Finding

from .agent_probe import FaultyAdapter, Probe, ScheduledFault
from .child import HASH_SEED_VAR, hash_seeds  # re-exported: where check-agent found them

__all__ = [
    "HASH_SEED_VAR",
    "Trace",
    "action_trace",
    "compare_traces",
    "fingerprint",
    "hash_seeds",
    "rerun_one_env",
]

Trace = list[tuple[int | None, int | None, str, str]]
"""Per ``get_action`` answer (a wrong one too: TC-1) and per exception the agent raised, in
the order they came: episode, step, fingerprint, what the report shows ("chose ...", "raised
...")."""


def fingerprint(value: Any) -> str:
    """An exact text of an action (or joint action): equal texts, equal values; the order of a
    mapping's keys does not count."""
    if isinstance(value, np.ndarray):
        return f"array({value.dtype.str},{value.shape},{np.ndarray.tolist(value)!r})"
    if isinstance(value, np.generic):
        return f"{value.dtype.str}:{value.item()!r}"
    if isinstance(value, Mapping):
        items = sorted((fingerprint(k), fingerprint(v)) for k, v in value.items())
        return "{" + ",".join(f"{k}:{v}" for k, v in items) + "}"
    if isinstance(value, list | tuple):
        return f"{type(value).__name__}(" + ",".join(fingerprint(v) for v in value) + ")"
    return f"{type(value).__name__}:{plain_scalar(value)!r}"  # a subclass's repr not asked


def action_trace(probe: Probe, episodes: int) -> Trace:
    """What the agent did in the first ``episodes`` episodes: its answers and, where they came,
    the exceptions it raised (so a run the agent ended early differs from one that went on;
    both children build their traces here, the same way).

    An exception outside the episodes counts only from ``on_train_start``: one from
    ``on_train_end`` comes after however many episodes the run had (the check's first run may
    have more than the determinism run) and is reported as EXC-2 where it happens.
    """
    entries: list[tuple[tuple[int, int], tuple[int | None, int | None, str, str]]] = [
        (
            (at, 0),
            (
                episode,
                step,
                f"!raised {type(err).__qualname__} in {call}",
                f"raised {type(err).__name__} in {call}",
            ),
        )
        for call, episode, step, err, at in probe.raised
        if (episode is None and call == "on_train_start")
        or (episode is not None and episode < episodes)
    ]
    entries += [
        ((index, 1), (episode, step, fingerprint(answer), f"chose {repr(answer)[:200]}"))
        for index, (episode, step, answer) in enumerate(probe.actions)
        if episode < episodes
    ]
    entries.sort(key=lambda entry: entry[0])  # an exception before the answers that followed it
    return [entry for _, entry in entries]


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
    from marlspec.trainer.agent import agent_view
    from marlspec.trainer.trainer import Trainer

    from .targets import adapted_env, agent_from

    def build() -> Any:
        return FaultyAdapter(adapted_env(make_env, env_name))

    spec = build().spec
    notify(("call", "the agent factory", None, None))
    agent = agent_from(factory, agent_target, agent_view(spec), instance=False)
    notify(("done",))
    probe = Probe(agent, notify, env_name, spec.action_spaces)
    Trainer(build, probe, validation=None, max_steps=200, recoverable=(ScheduledFault,)).run(
        episodes=episodes, seed=seed, raise_on_failure=False
    )
    notify(("call", "repr() of its actions", None, None))  # the agent's objects: it may hang
    trace = action_trace(probe, episodes)
    notify(("done",))
    return trace


def compare_traces(env_name: str, first: Trace, second: Trace, hash_seed: str) -> list[Finding]:
    """AG-7 at the first entry that differs between the two processes' traces, or that one of
    them lacks (its run ended before)."""
    for index in range(max(len(first), len(second))):
        mine = first[index] if index < len(first) else None
        theirs = second[index] if index < len(second) else None
        if mine is not None and theirs is not None and mine[2] == theirs[2]:
            continue
        episode, step = (mine or theirs or (None, None))[:2]
        shown = "had ended its run" if mine is None else mine[3]
        shown_again = "ended its run" if theirs is None else theirs[3]
        return [
            Finding(
                "AG-7",
                f"[{env_name}] declared deterministic, but a fresh agent in a second process "
                f"(PYTHONHASHSEED={hash_seed}) {shown_again} where the first {shown} (do "
                "actions depend on hash() of a str, the order of a set, id()?)",
                episode,
                step,
            )
        ]
    return []
