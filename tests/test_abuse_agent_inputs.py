"""Agents that change what they were handed: spaces, infos, observations (AG-2, SP-4).

An agent gets its own copies of the env's spaces, so changing one cannot move the bounds SP-4
checks against; ``marlspec check-agent`` also reports the change itself (AG-2). A write counts as
AG-2 by where it was refused, never by its message: an agent that raises an exception whose text
says "read-only" is an agent that raised (EXC-2).
"""

from __future__ import annotations

import textwrap
import threading

import numpy as np
import pytest
from gymnasium import spaces

from marlspec import RandomAgent, Trainer
from marlspec.conformance import check_agent
from marlspec.conformance.agent_clauses import is_refused_write
from marlspec.contracts.frozen import freeze
from marlspec.envs.references import BoxControl, DictMulti
from marlspec.errors import ReadOnlyError
from marlspec.trainer.agent import ActionRequest

BOX = "marlspec.envs.references:BoxControl"
DICT = "marlspec.envs.references:DictMulti"

AGENTS = '''
import numpy as np
from gymnasium import spaces
from marlspec import RandomAgent


class WidensBoxThenLeavesIt(RandomAgent):
    """Widens the Box it was handed to +-100, then acts at 50: outside the env's bounds."""

    def __init__(self, spec):
        super().__init__()

    def get_action(self, request):
        actions = super().get_action(request)
        for agent in request.agents:
            space = request.action_spaces[agent]
            if isinstance(space, spaces.Box):
                space.low[...] = -100.0
                space.high = np.full(space.shape, 100.0, dtype=space.dtype)
                actions[agent] = np.full(space.shape, 50.0, dtype=space.dtype)
        return actions


class WidensTheFactorySpec(RandomAgent):
    """Widens the Box spaces of the EnvSpec its factory is given, then acts outside them."""

    def __init__(self, spec):
        super().__init__()
        for space in spec.action_spaces.values():
            space.high[...] = 100.0

    def get_action(self, request):
        return {a: np.full(2, 50.0, dtype=np.float32) for a in request.agents}


class AddsAnEntryToTheDictSpace(RandomAgent):
    """Adds an entry to the Dict observation space of TrainStart.env."""

    def __init__(self, spec):
        super().__init__()

    def on_train_start(self, data):
        super().on_train_start(data)
        for space in data.env.observation_spaces.values():
            space.spaces["extra"] = spaces.Discrete(2)


class RaisesTypeErrorReadOnly(RandomAgent):
    """Raises TypeError("read-only") itself, from after_step."""

    def __init__(self, spec):
        super().__init__()

    def after_step(self, data):
        if data.step == 1:
            raise TypeError("read-only")


class RaisesKeyErrorReadOnly(RandomAgent):
    """Raises KeyError("read-only") itself, from get_action."""

    def __init__(self, spec):
        super().__init__()

    def get_action(self, request):
        if request.step == 1:
            raise KeyError("read-only")
        return super().get_action(request)


class RaisesReadOnlyError(RandomAgent):
    """Raises marlspec's own ReadOnlyError itself: still not a refused write."""

    def __init__(self, spec):
        super().__init__()

    def get_action(self, request):
        from marlspec.errors import ReadOnlyError

        if request.step == 1:
            raise ReadOnlyError("this mapping belongs to a marlspec contract and is read-only")
        return super().get_action(request)


class SamplesTheSpaceItWasHanded(RandomAgent):
    """Samples straight from request.action_spaces (changes only their generators): correct."""

    deterministic = False  # the spaces' generators are not seeded from the run

    def __init__(self, spec):
        super().__init__()

    def get_action(self, request):
        return {a: request.action_spaces[a].sample() for a in request.agents}
'''


@pytest.fixture(scope="module")
def agents(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("agents") / "hostile_agents.py"
    path.write_text(textwrap.dedent(AGENTS), encoding="utf-8")
    return str(path)


def clauses(report) -> set[str]:
    return {f.clause for f in report.violations}


# -- spaces: check-agent -------------------------------------------------------------------


def test_an_agent_that_widens_its_box_and_acts_outside_it_fails(agents):
    report = check_agent(f"{agents}:WidensBoxThenLeavesIt", env=BOX, episodes=2)
    assert report.verdict == "fail"
    assert {"SP-4", "AG-2"} <= clauses(report)


def test_widening_the_spaces_the_factory_was_given_changes_nothing_sp4_checks(agents):
    report = check_agent(f"{agents}:WidensTheFactorySpec", env=BOX, episodes=2)
    assert report.verdict == "fail"
    assert {"SP-4", "AG-2"} <= clauses(report)


def test_an_agent_that_adds_an_entry_to_a_dict_space_is_ag2(agents):
    report = check_agent(f"{agents}:AddsAnEntryToTheDictSpace", env=DICT, episodes=2)
    assert clauses(report) == {"AG-2"}


def test_sampling_from_the_spaces_handed_is_not_a_change(agents):
    report = check_agent(f"{agents}:SamplesTheSpaceItWasHanded", env=BOX, episodes=2)
    assert report.verdict == "pass", [f.message for f in report.violations]


# -- spaces: the trainer -------------------------------------------------------------------


class _Widener(RandomAgent):
    """Widens every Box it is handed and acts at its new upper bound."""

    def __init__(self) -> None:
        super().__init__(seed=0)
        self.started_with: object = None

    def on_train_start(self, data) -> None:
        super().on_train_start(data)
        self.started_with = data.env

    def get_action(self, request: ActionRequest) -> dict:
        out = {}
        for agent in request.agents:
            space = request.action_spaces[agent]
            space.high[...] = 100.0
            out[agent] = space.high.copy()
        return out


def test_the_trainer_hands_agents_copies_and_checks_actions_against_the_envs_spaces():
    env = BoxControl()
    before = {a: env.action_space(a).high.copy() for a in env.possible_agents}
    agent = _Widener()
    trainer = Trainer(env, agent, validation="collect", max_steps=3)
    summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    assert "SP-4" in {f.clause for f in summary.findings}
    for a in env.possible_agents:
        assert np.array_equal(env.action_space(a).high, before[a])
        assert trainer.env_spec.action_spaces[a] is env.action_space(a)
        assert agent.started_with.action_spaces[a] is not env.action_space(a)
        assert agent.started_with.observation_spaces[a] is not env.observation_space(a)


def test_one_space_shared_by_several_ids_stays_one_shared_copy():
    env = DictMulti()
    shared = spaces.Discrete(4)
    env.action_space = lambda agent: shared  # every id has the very same space object
    trainer = Trainer(env, RandomAgent(0), validation="collect", max_steps=2)
    handed = trainer._agent_spec.action_spaces
    assert len({id(s) for s in handed.values()}) == 1
    assert next(iter(handed.values())) is not shared


# -- where a write was refused, not what the message says ----------------------------------


def _raised(action) -> BaseException:
    try:
        action()
    except BaseException as err:  # the exception is the test's subject
        return err
    raise AssertionError("expected an exception")


def test_writes_refused_by_frozen_inputs_are_refused_writes():
    observation = freeze({"level": np.zeros(3, dtype=np.float32), "info": {}})
    level = observation["level"]

    def store() -> None:
        level[0] = 1.0

    def in_place() -> None:
        array = level
        array += 1.0

    def clip() -> None:
        np.clip(level, -1, 1, out=level)

    refused = [
        _raised(store),
        _raised(in_place),
        _raised(clip),
        _raised(lambda: level.fill(0.0)),
        _raised(lambda: observation.__setitem__("new", 1)),
        _raised(lambda: observation["info"].update(x=1)),
        _raised(lambda: ActionRequest(0, 0, (), {}, {}, {}).__setattr__("step", 3)),
    ]
    assert all(is_refused_write(err) for err in refused), refused


def test_an_exception_that_only_says_read_only_is_not_a_refused_write():
    def own_value_error() -> None:
        raise ValueError("assignment destination is read-only")

    def own_readonly_error() -> None:
        raise ReadOnlyError("this mapping belongs to a marlspec contract and is read-only")

    def rethrown_text() -> None:
        try:
            freeze(np.zeros(2))[0] = 1
        except ValueError as err:
            raise ValueError(str(err)) from None

    raised = [
        _raised(own_value_error),
        _raised(own_readonly_error),
        _raised(rethrown_text),
        _raised(lambda: {}["read-only"]),
        _raised(lambda: int("read-only")),
        _raised(threading.Lock().release),
    ]
    assert not any(is_refused_write(err) for err in raised), raised


@pytest.mark.parametrize(
    "name", ["RaisesTypeErrorReadOnly", "RaisesKeyErrorReadOnly", "RaisesReadOnlyError"]
)
def test_an_agent_raising_read_only_text_itself_is_exc2(agents, name):
    report = check_agent(f"{agents}:{name}", env=BOX, episodes=2)
    assert clauses(report) == {"EXC-2"}
