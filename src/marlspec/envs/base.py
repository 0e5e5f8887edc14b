"""The one face every env gets inside marlspec, and the checks made where raw env data enters.

Adapters parse what an env returns once, at this edge (STYLE: typed records at the untrusted
boundary): they check the return shapes (API clauses), freeze the values (so nothing downstream
can be changed by the env later), and, when given an :class:`IntegrityProbe` (``probe.py``),
look for an env that mutates the joint action it was given (TC-6) or rewrites observations it
returned before (TC-7). Structural violations raise :class:`~marlspec.errors.ContractViolation`,
because no transition can be built from them; SHOULD findings go to the finding log.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from collections.abc import Set as AbstractSet
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from marlspec.checks.findings import Finding, FindingLog, brief
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.extras import EMPTY_EXTRAS, Extras
from marlspec.contracts.frozen import ReadOnlyDict, freeze
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation

from .probe import IntegrityProbe, WindowedIntegrityProbe

__all__ = [
    "AdapterBase",
    "EnvAdapter",
    "IntegrityProbe",
    "ResetOutcome",
    "StepOutcome",
    "WindowedIntegrityProbe",
    "offers_state",
    "stepper",
]

STATE_NOTE = "raised by env.state(), which marlspec reads after every reset() and step()"
"""The note an exception raised by ``env.state()`` gets: the trainer records it in the phase of
the adapter call (``env.reset`` or ``env.step``) that read the state, and the note tells the
env's author which method to look at."""


class ResetOutcome(NamedTuple):
    """What a reset produced, frozen. ``active`` is who acts at step 0.

    An internal record between adapter and trainer on the hot path, so a NamedTuple (cheaper to
    build than a frozen dataclass); listeners never see it. A part the adapter was told not to
    capture (:meth:`AdapterBase.capture`) is the env's own object (``observations``, ``infos``:
    their keys are still checked), ``None`` (``state``) or empty (``extras``); the trainer never
    hands such a part to a listener.
    """

    observations: Mapping[AgentId, Any]
    infos: Mapping[AgentId, Any]
    agents: tuple[AgentId, ...]
    active: tuple[AgentId, ...]
    state: np.ndarray | None = None
    extras: Extras = EMPTY_EXTRAS


class StepOutcome(NamedTuple):
    """What a step produced, frozen. ``agents`` are live after it, ``active`` act next (parts
    not captured: as in :class:`ResetOutcome`).

    ``complete`` is the ``active`` tuple of the outcome before (the very object) when the
    adapter found a reward, termination, truncation, info and observation for each of its
    agents (TC-2), so the trainer need not test them again; ``None`` when it did not look.
    """

    observations: Mapping[AgentId, Any]
    rewards: ReadOnlyDict[AgentId, Any]
    terminations: ReadOnlyDict[AgentId, Any]
    truncations: ReadOnlyDict[AgentId, Any]
    infos: Mapping[AgentId, Any]
    agents: tuple[AgentId, ...]
    active: tuple[AgentId, ...]
    state: np.ndarray | None = None
    extras: Extras = EMPTY_EXTRAS
    complete: tuple[AgentId, ...] | None = None


class AdapterBase:
    """Marks an object as an adapter already: the trainer uses it as it is.

    The conformance suite's remote adapter (env in a child process) subclasses it; so do the
    local adapters. ``bind_log`` is called by the trainer with its finding log, ``capture`` with
    what its listeners read (an adapter may capture more, never less).
    """

    _needs: Needs = Needs.ALL

    def capture(self, needs: Needs) -> None:
        """Capture (copy, freeze, read) only the optional parts in ``needs`` from now on."""
        self._needs = needs

    def bind_log(self, log: FindingLog) -> None:
        """Report SHOULD findings (and remote findings) to ``log`` from now on."""
        self._log = log


def stepper(adapter: Any) -> Callable[[Mapping[AgentId, Any], Any], tuple[Any, ...]]:
    """The call the trainer steps ``adapter`` with: its ``step_fields`` when it has one and the
    class that defines its ``step`` defines ``step_fields`` too, else its ``step``.

    ``step_fields(actions, frozen)`` is ``step`` returning a plain tuple, the fields in
    :class:`StepOutcome`'s order: building a NamedTuple and unpacking it cost about 2k
    instructions more a step than a tuple (UNPACK_SEQUENCE is specialised for exact tuples
    only). A subclass that overrides ``step`` alone (or an instance given its own ``step``) is
    stepped through that ``step``, never around it.
    """
    kind, step = type(adapter), adapter.step
    fields = getattr(adapter, "step_fields", None)
    if (  # the class's own step (not the instance's; its __dict__ is not touched: reading it
        # makes the attributes' inline values a dict, and attribute reads slower)
        fields is not None
        and getattr(step, "__func__", None) is getattr(kind, "step", None)
        and getattr(fields, "__func__", None) is getattr(kind, "step_fields", None)
        and _definer(kind, "step") is _definer(kind, "step_fields")
    ):
        return fields  # type: ignore[no-any-return]
    return step  # type: ignore[no-any-return]


def _definer(kind: type, name: str) -> type | None:
    """The first class in ``kind``'s MRO whose own namespace has ``name``."""
    return next((k for k in kind.__mro__ if name in vars(k)), None)


@runtime_checkable
class EnvAdapter(Protocol):
    """A ParallelEnv-shaped face over any supported env."""

    @property
    def spec(self) -> EnvSpec:
        """Agent ids and spaces."""
        ...

    @property
    def raw(self) -> Any:
        """The wrapped env."""
        ...

    def observation_space(self, agent: AgentId) -> Any:
        """The env's observation space for ``agent`` (asked of the env each time)."""
        ...

    def action_space(self, agent: AgentId) -> Any:
        """The env's action space for ``agent`` (asked of the env each time)."""
        ...

    def capture(self, needs: Needs) -> None:
        """Capture at least the optional parts in ``needs`` from now on (default: all)."""
        ...

    def reset(self, seed: int | None, options: Mapping[str, Any] | None) -> ResetOutcome:
        """Reset the env and return the frozen initial outcome."""
        ...

    def step(
        self, actions: Mapping[AgentId, Any], frozen: Mapping[AgentId, Any] | None = None
    ) -> StepOutcome:
        """Apply a joint action and return the frozen outcome.

        ``actions`` is handed over: a dict may be given to the env itself (the trainer's is
        its own, made for this call and not read again), so a caller that keeps using its
        dict passes a copy. ``frozen``, when given, is a frozen copy of ``actions`` made
        before the call (the trainer's ``StepData.actions``): the integrity probe compares
        with it instead of copying ``actions`` itself (TC-6)."""
        ...

    def close(self) -> None:
        """Close the env."""
        ...


def violation(clause_id: str, message: str, agent: object = None) -> ContractViolation:
    """A ContractViolation with one finding about the env."""
    return ContractViolation(
        [Finding(clause_id, message, agent=None if agent is None else str(agent))]
    )


def possible_agents(env: Any) -> tuple[AgentId, ...]:
    """The env's ``possible_agents`` as a tuple, checked once when it is adapted: a non-empty
    collection of hashable ids (API-1; a list, a tuple or a numpy array: never its truth value,
    which numpy refuses), none listed twice and no two named alike by ``str()`` (API-2).

    Raises:
        ContractViolation: API-1 or API-2.
    """
    possible = getattr(env, "possible_agents", None)
    if isinstance(possible, str | bytes):
        possible = None  # a string is not a list of ids (tuple() would split it)
    try:
        agents = () if possible is None else tuple(possible)
        distinct = len(set(agents))
    except TypeError:  # not iterable, or an id that cannot key a dict
        raise violation(
            "API-1",
            "possible_agents must be a non-empty list of hashable agent ids, got "
            f"{type(possible).__name__} {brief(possible)}",
        ) from None
    if not agents:
        raise violation("API-1", "the env has no possible_agents (a non-empty list of agent ids)")
    if distinct != len(agents):
        refuse_listed_twice(agents, "possible_agents (each agent id once)")
    refuse_alike_names(agents)
    return agents


def refuse_alike_names(agents: Sequence[Any]) -> None:
    """API-2 when two ids of ``agents`` have the same ``str()`` (``1`` and ``"1"``), or one has
    none: reports, traces and reproducers name an agent by ``str(id)`` (JSON keys are strings),
    so two such agents could not be told apart there (a reproducer kept one's actions)."""
    names: dict[str, Any] = {}
    for agent in agents:
        try:
            name = str(agent)
        except Exception as err:  # an id whose __str__ raises
            raise violation(
                "API-2",
                f"an agent id of type {type(agent).__name__} has no name: str() raised "
                f"{type(err).__name__} (reports, traces and reproducers name agents by str(id))",
            ) from None
        other = names.setdefault(name, agent)
        if other is not agent:
            raise violation(
                "API-2",
                f"agents {brief(other)} and {brief(agent)} of possible_agents are both named "
                f"{name!r}: reports, traces and reproducers name an agent by str(id), so they "
                "could not be told apart (give each id its own name)",
                name,
            )


def refuse_listed_twice(agents: Sequence[Any], where: str) -> None:
    """API-2 when an id is in ``agents`` twice (``where``: the list, and what it must hold)."""
    if len(set(agents)) != len(agents):
        twice = listed_twice(agents)
        raise violation("API-2", f"agent {twice!r} is listed twice in {where}", twice)


def listed_twice(agents: Iterable[Any]) -> Any:
    """The first id of ``agents`` seen a second time (``None`` when there is none)."""
    seen = set()
    for agent in agents:
        if agent in seen:
            return agent
        seen.add(agent)
    return None


def require_dict(value: object, what: str) -> Mapping[Any, Any]:
    """``value`` if it is a mapping, else an API-1 violation."""
    if type(value) is dict:
        return value
    if not isinstance(value, Mapping):
        raise violation(
            "API-1", f"{what} must be a dict keyed by agent, got {type(value).__name__}"
        )
    return value


_BOOL_TYPES = frozenset({bool, np.bool_})
_DICT_TYPES = frozenset({dict, ReadOnlyDict})
_NP_BOOL = np.bool_


def check_flags(flags: Mapping[Any, Any], what: str) -> None:
    """API-5: terminations and truncations are booleans."""
    if _BOOL_TYPES.issuperset(map(type, flags.values())):
        return
    for agent, flag in flags.items():
        if flag is not True and flag is not False and not isinstance(flag, np.bool_):
            raise violation(
                "API-5",
                f"{what}[{agent!r}] must be a bool, got {type(flag).__name__} {brief(flag)}",
                agent,
            )


def check_outcome_types(
    terms: Mapping[Any, Any], truncs: Mapping[Any, Any], infos: Mapping[Any, Any]
) -> None:
    """API-5 and API-4 for a step's flags and infos, in that order.

    One loop per dict when all is well: a ``bool`` is one of its two singletons, so identity
    tests come first (cheaper, measured, than a type set tested with ``issuperset``); the first
    value that is not plain hands the dict to :func:`check_flags` or :func:`check_infos`.
    """
    for flag in terms.values():
        if flag is not False and flag is not True and type(flag) is not _NP_BOOL:
            check_flags(terms, "terminations")
            break
    for flag in truncs.values():
        if flag is not False and flag is not True and type(flag) is not _NP_BOOL:
            check_flags(truncs, "truncations")
            break
    for info in infos.values():
        if type(info) is not dict and type(info) is not ReadOnlyDict:
            check_infos(infos)
            break


def check_infos(infos: Mapping[Any, Any]) -> None:
    """API-4: every per-agent info is a dict."""
    if _DICT_TYPES.issuperset(map(type, infos.values())):
        return
    for agent, info in infos.items():
        if type(info) is not dict and not isinstance(info, Mapping):
            raise violation(
                "API-4", f"infos[{agent!r}] must be a dict, got {type(info).__name__}", agent
            )


def strangers(possible: frozenset[Any], *dicts: Mapping[Any, Any]) -> list[Any]:
    """Keys of ``dicts`` that are not possible agents, in first-seen order."""
    seen: dict[Any, None] = {}
    for d in dicts:
        for key in d:
            if key not in possible:
                seen[key] = None
    return list(seen)


def report_departed(
    log: FindingLog, departed: AbstractSet[Any], what: str, dicts: Mapping[str, Mapping[Any, Any]]
) -> None:
    """API-8: one finding naming the dicts of ``dicts`` with entries for ``departed`` agents."""
    named = {name: [a for a in d if a in departed] for name, d in dicts.items()}
    gone = list(dict.fromkeys(a for agents in named.values() for a in agents))
    if gone:
        which = ", ".join(name for name, agents in named.items() if agents)
        log.report(
            [
                Finding(
                    "API-8",
                    f"{what} {which} for {', '.join(map(repr, gone))}, which left the episode at "
                    "an earlier step; return entries only for the agents that were live",
                    agent=str(gone[0]),
                )
            ]
        )


def offers_state(env: Any) -> bool:
    """Whether the env (or the env it wraps) overrides PettingZoo's unimplemented ``state()``."""
    inner = getattr(env, "unwrapped", env)
    state_fn = getattr(type(inner), "state", None)
    if not callable(state_fn):
        return False
    from pettingzoo.utils.env import AECEnv, ParallelEnv

    return state_fn not in (ParallelEnv.state, AECEnv.state)


def call_state(env: Any) -> Any:
    """``env.state()``; an exception it raises goes on with :data:`STATE_NOTE` added."""
    try:
        return env.state()
    except Exception as err:
        if STATE_NOTE not in getattr(err, "__notes__", ()):
            err.add_note(STATE_NOTE)
        raise


def read_state(env: Any) -> tuple[bool, np.ndarray | None]:
    """Call ``env.state()`` if the env offers one: ``(has_state, frozen state)``.

    Raises:
        Whatever ``env.state()`` raises but ``NotImplementedError``, noted (:func:`call_state`).
    """
    if not callable(getattr(env, "state", None)):
        return False, None
    try:
        state = call_state(env)
    except NotImplementedError:
        return False, None
    return True, freeze(state if type(state) is np.ndarray else np.asarray(state))


def collect_extras(env: Any) -> Extras:
    """The typed payloads an env offers through ``marlspec_extras()``."""
    provider = getattr(env, "marlspec_extras", None)
    if provider is None:
        return EMPTY_EXTRAS
    payloads: Iterable[object] = provider()
    return Extras(payloads)
