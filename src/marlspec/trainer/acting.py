"""The action path of one step: ask each agent object for its ids' actions (TC-1).

This is the only call that shapes the env. :class:`ActionPath` groups the active ids by agent
object, builds each object's :class:`ActionRequest` (the parts nobody reads are
``NOT_CAPTURED``), checks the answers, and returns the dict the env is handed; the frozen joint
action for ``StepData`` is made only when a record is built (:func:`freeze_actions`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from marlspec.checks.findings import Finding
from marlspec.checks.transitions import joint_action_findings
from marlspec.contracts.builders import builder
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.events import Phase, Source
from marlspec.contracts.frozen import ALONE, ReadOnlyDict, freeze, getrefcount
from marlspec.contracts.needs import NOT_CAPTURED
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation

from .agent import ActionRequest
from .failure import Failure

__all__ = ["ActionPath", "freeze_actions", "group_agents", "restrict"]

_PLAIN_ACTIONS = frozenset({int, np.int64, np.int32, float, np.float32, np.float64, bool})


class ActionPath:
    """Asks the agent objects for actions.

    Args:
        groups: ``(agent object, its ids)`` in possible-agent order (:func:`group_agents`).
        owner: the agent object of every possible id.
        agent_spec: the spec agents are handed (copies of the spaces).
        request: the positional ``ActionRequest`` builder (the trainer's masks the parts nobody
            reads: :class:`~marlspec.trainer.capture.Capture`); by default every part is kept.
    """

    __slots__ = (
        "_agent_spec",
        "_groups",
        "_last",
        "_last_parts",
        "_one",
        "_owner",
        "_parts",
        "_request",
    )

    def __init__(
        self,
        groups: list[tuple[Any, tuple[AgentId, ...]]],
        owner: dict[AgentId, Any],
        agent_spec: EnvSpec,
        request: Callable[..., ActionRequest] | None = None,
    ) -> None:
        self._request = request or builder(ActionRequest)
        self._groups = groups
        self._owner = owner
        self._agent_spec = agent_spec
        self._one = groups[0][0] if len(groups) == 1 else None  # one object acts for every id
        self._parts: dict[
            tuple[AgentId, ...], tuple[ReadOnlyDict[AgentId, Any], frozenset[AgentId]]
        ] = {}
        self._last: tuple[AgentId, ...] | None = None  # the ids of the last request, its parts
        self._last_parts: tuple[ReadOnlyDict[AgentId, Any], frozenset[AgentId]] = (
            ReadOnlyDict(),
            frozenset(),
        )

    @property
    def agents(self) -> list[Any]:
        """The agent objects, each once, in possible-agent order."""
        return [agent for agent, _ in self._groups]

    def ask(
        self,
        index: int,
        step: int,
        active: tuple[AgentId, ...],
        observations: Mapping[AgentId, Any],
        infos: Mapping[AgentId, Any],
    ) -> dict[AgentId, Any]:
        """The joint action for ``active``, as a dict for the env that nobody else holds: the
        agent's own answer when it kept no reference to it, else a copy.

        Raises:
            Failure: phase ``get_action``, source ``agent``: an agent raised, or its answer was
                not a mapping covering exactly its ids (TC-1).
        """
        one = self._one
        if one is None:
            return self._ask_each(index, step, active, observations, infos)
        if active is self._last:  # the same tuple while nobody leaves: no hash, no lookup
            spaces, wanted = self._last_parts
        else:
            spaces, wanted = self._last_parts = self._request_parts(active)
            self._last = active
        try:
            answer = one.get_action(self._request(index, step, active, observations, infos, spaces))
        except BaseException as err:
            raise Failure(Phase.GET_ACTION, Source.AGENT, err) from err
        if type(answer) is not dict or answer.keys() != wanted:
            _check_answer(one, active, answer)
        elif getrefcount(answer) == ALONE:  # a dict nobody else holds: the env may have it
            return answer
        return dict(answer)

    def _ask_each(
        self,
        index: int,
        step: int,
        active: tuple[AgentId, ...],
        observations: Mapping[AgentId, Any],
        infos: Mapping[AgentId, Any],
    ) -> dict[AgentId, Any]:
        """``ask`` with several agent objects: each is asked for its active ids."""
        owned: dict[int, tuple[Any, list[AgentId]]] = {}
        for agent_id in active:
            owner = self._owner[agent_id]
            owned.setdefault(id(owner), (owner, []))[1].append(agent_id)
        sent: dict[AgentId, Any] = {}
        for owner, id_list in owned.values():
            ids = tuple(id_list)
            spaces, wanted = self._request_parts(ids)
            request = self._request(
                index,
                step,
                ids,
                observations if ids == active else restrict(observations, ids),
                infos if ids == active else restrict(infos, ids),
                spaces,
            )
            try:
                answer = owner.get_action(request)
            except BaseException as err:
                raise Failure(Phase.GET_ACTION, Source.AGENT, err) from err
            if type(answer) is not dict or answer.keys() != wanted:
                _check_answer(owner, ids, answer)
            sent.update(answer)
        return sent

    def _request_parts(
        self, ids: tuple[AgentId, ...]
    ) -> tuple[ReadOnlyDict[AgentId, Any], frozenset[AgentId]]:
        """The action spaces and the id set of an ActionRequest for ``ids`` (cached)."""
        parts = self._parts.get(ids)
        if parts is None:
            spaces = self._agent_spec.action_spaces
            parts = (ReadOnlyDict({a: spaces[a] for a in ids}), frozenset(ids))
            self._parts[ids] = parts
        return parts


def _check_answer(owner: Any, ids: tuple[AgentId, ...], answer: Any) -> None:
    """TC-1 for an answer that is not a dict with exactly ``ids`` as keys.

    Raises:
        Failure: phase ``get_action``, source ``agent``, when it is not a mapping covering
            exactly ``ids``.
    """
    if not isinstance(answer, Mapping):
        raise Failure(
            Phase.GET_ACTION,
            Source.AGENT,
            ContractViolation(
                [
                    Finding(
                        "TC-1",
                        f"get_action of {type(owner).__name__} must return a mapping "
                        f"from agent id to action, got {type(answer).__name__}",
                    )
                ]
            ),
        )
    wrong = joint_action_findings(ids, answer)
    if wrong:
        raise Failure(Phase.GET_ACTION, Source.AGENT, ContractViolation(wrong))


def freeze_actions(sent: dict[AgentId, Any]) -> ReadOnlyDict[AgentId, Any]:
    """The frozen joint action recorded in ``StepData`` (a copy: the env may edit ``sent``).

    Raises:
        Failure: phase ``get_action``, source ``agent``, for an action that cannot be copied.
    """
    try:
        for value in sent.values():  # an int first: the common case, one identity test
            if type(value) is not int and type(value) not in _PLAIN_ACTIONS:
                return ReadOnlyDict({a: freeze(v) for a, v in sent.items()})
        return ReadOnlyDict(sent)  # immutable numbers: nothing to copy
    except BaseException as err:  # an action that cannot even be copied
        raise Failure(Phase.GET_ACTION, Source.AGENT, err) from err


def group_agents(
    agents: Any, possible: tuple[AgentId, ...]
) -> tuple[list[tuple[Any, tuple[AgentId, ...]]], dict[AgentId, Any]]:
    """Resolve ``agents`` into (agent object, its ids) groups in possible-agent order.

    Raises:
        ValueError: a mapping that does not have one entry per possible agent.
        TypeError: an agent without ``get_action``.
    """
    if isinstance(agents, Mapping):
        missing = [a for a in possible if a not in agents]
        extra = [a for a in agents if a not in possible]
        if missing or extra:
            raise ValueError(
                "the agents mapping must have one entry per possible agent; "
                + (f"missing {missing!r} " if missing else "")
                + (f"unknown {extra!r}" if extra else "")
            )
        owner = {a: agents[a] for a in possible}
    else:
        owner = dict.fromkeys(possible, agents)
    groups: dict[int, tuple[Any, list[AgentId]]] = {}
    for agent_id, obj in owner.items():
        if not callable(getattr(obj, "get_action", None)):
            raise TypeError(
                f"the agent for {agent_id!r} ({type(obj).__name__}) has no get_action(request) "
                "method; see marlspec.Agent"
            )
        groups.setdefault(id(obj), (obj, []))[1].append(agent_id)
    return [(obj, tuple(ids)) for obj, ids in groups.values()], owner


def restrict(values: Mapping[AgentId, Any], ids: tuple[AgentId, ...]) -> Any:
    """``values`` (whose keys cover ``ids``) restricted to ``ids``: itself when it has no other
    key, and ``NOT_CAPTURED`` stays ``NOT_CAPTURED``."""
    if values is NOT_CAPTURED or len(values) == len(ids):
        return values
    return ReadOnlyDict({a: values[a] for a in ids})
