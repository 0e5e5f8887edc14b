"""The hot path builds what the plain path builds: records, frozen copies and findings.

* Records made by the positional builders equal (and pickle like) records made by the dataclass
  ``__init__``; the one-pass freezing of observation dicts gives what freezing value by value
  gives.
* A trainer whose listeners declare less (``reads``) hands them records equal to the full
  records in every declared part, with ``NOT_CAPTURED`` in the others, and its validators find
  exactly what they find with the full record: on drawn envs (the references and the corpus
  mutants), seeds and actions.
* With nobody reading the state, ``env.state()`` is never called; with validators on it is.
"""

from __future__ import annotations

import copy
import dataclasses
import numbers
import pickle
import types
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from corpus import ENV_MUTANTS, ReferenceAecEnv, ReferenceEnv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marlspec import Callback, Needs, NotCapturedError, RandomAgent, ResetData, StepData, Trainer
from marlspec.checks import FindingLog, Mode
from marlspec.checks.compare import values_equal
from marlspec.checks.transitions import outcome_findings
from marlspec.contracts import NOT_CAPTURED, ReadOnlyDict, freeze, freeze_mapping
from marlspec.contracts.builders import builder
from marlspec.contracts.frozen import EMPTY, freeze_infos
from marlspec.contracts.records import StepStart
from marlspec.envs.base import IntegrityProbe, check_outcome_types
from marlspec.envs.references import BoxControl, DictMulti, MaskedGrid
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.errors import ContractViolation, ReadOnlyError
from marlspec.trainer import ActionRequest
from marlspec.trainer.acting import freeze_actions
from marlspec.trainer.state import add_returns

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# the mutants that end a run by raising in the env itself, or hang, are no transition sources
_RUNNABLE_MUTANTS = [m for m in ENV_MUTANTS if m.CLAUSE not in {"EXC-1", "TO-1"}]
ENVS: list[Any] = [
    RendezvousEnv,
    MaskedGrid,
    BoxControl,
    DictMulti,
    ReferenceEnv,
    ReferenceAecEnv,
    *_RUNNABLE_MUTANTS,
]

PARTS = {
    Needs.OBSERVATIONS: ("observations", "next_observations"),
    Needs.INFOS: ("infos",),
    Needs.STATE: ("state", "next_state"),
    Needs.EXTRAS: ("extras",),
}


class Keep(Callback):
    """Keeps every ResetData, StepStart and StepData it is handed."""

    def __init__(self, reads: Needs | None = None) -> None:
        if reads is not None:
            self.reads = reads
        self.records: list[Any] = []

    def on_reset(self, data: ResetData) -> None:
        self.records.append(data)

    def before_step(self, data: StepStart) -> None:
        self.records.append(data)

    def after_step(self, data: StepData) -> None:
        self.records.append(data)


class Blind(RandomAgent):
    """A RandomAgent that reads neither observations nor infos (no masks): it declares so."""

    reads = Needs.NONE

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        return {a: self._space(a, request.action_spaces[a]).sample() for a in request.agents}


def _findings(summary: Any) -> list[tuple[str, str, Any, Any, Any]]:
    return [(f.clause, f.message, f.episode, f.step, f.agent) for f in summary.findings]


def _same(a: Any, b: Any) -> bool:
    """Equal field by field, arrays by dtype and value (copies of records hold new arrays)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    if dataclasses.is_dataclass(a):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and a != a:  # NaN (a NaN reward is a TC-5 mutant)
        return b != b
    return bool(a == b)


# -- builders and freezing ------------------------------------------------------------------

_arrays = st.lists(st.floats(-1e6, 1e6, width=32), min_size=1, max_size=6).map(
    lambda xs: np.asarray(xs, dtype=np.float32)
)
_ids = st.lists(st.sampled_from(["a", "b", "c", "d"]), unique=True, max_size=4).map(tuple)


@SETTINGS
@given(
    ids=_ids,
    episode=st.integers(0, 100),
    step=st.integers(0, 1000),
    rewards=st.dictionaries(st.sampled_from("abcd"), st.floats(allow_nan=False)),
    obs=st.dictionaries(st.sampled_from("abcd"), _arrays),
    state=st.one_of(st.none(), _arrays),
)
def test_a_built_record_equals_pickles_and_refuses_writes_like_an_initialised_one(
    ids: tuple[str, ...],
    episode: int,
    step: int,
    rewards: dict[str, float],
    obs: dict[str, np.ndarray],
    state: np.ndarray | None,
) -> None:
    frozen_obs = freeze_mapping(obs)
    values: dict[type[Any], tuple[Any, ...]] = {
        StepData: (
            episode,
            step,
            ids,
            frozen_obs,
            ReadOnlyDict(dict.fromkeys(ids, 1)),
            ReadOnlyDict(rewards),
            ReadOnlyDict(dict.fromkeys(ids, False)),
            ReadOnlyDict(dict.fromkeys(ids, True)),
            ReadOnlyDict(),
            frozen_obs,
            ids,
            freeze(state),
            NOT_CAPTURED,
            NOT_CAPTURED,
        ),
        ResetData: (episode, ids, ids, frozen_obs, ReadOnlyDict(), freeze(state), NOT_CAPTURED),
        StepStart: (episode, step, ids, frozen_obs, ReadOnlyDict()),
        ActionRequest: (episode, step, ids, frozen_obs, NOT_CAPTURED, ReadOnlyDict()),
    }
    for cls, args in values.items():
        plain = cls(*args)
        fast = builder(cls)(*args)
        assert type(fast) is cls
        assert fast == plain
        assert _same(pickle.loads(pickle.dumps(fast)), plain)
        assert _same(copy.deepcopy(fast), plain)
        assert [getattr(fast, f.name) for f in dataclasses.fields(cls)] == [
            getattr(plain, f.name) for f in dataclasses.fields(cls)
        ]
        with pytest.raises(dataclasses.FrozenInstanceError):
            fast.episode = 1  # type: ignore[misc]


def test_a_builder_refuses_what_it_cannot_build_faithfully() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        x: int

        def __post_init__(self) -> None:
            pass

    @dataclasses.dataclass(frozen=True)
    class Unslotted:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Base:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Derived(Base):  # its twin could not share the base's slot layout
        y: int

    for cls in (Checked, Unslotted, Derived, int):
        with pytest.raises(TypeError):
            builder(cls)
    assert builder(Base)(1) == Base(1)


@SETTINGS
@given(
    values=st.dictionaries(
        st.text(min_size=1, max_size=3),
        st.one_of(_arrays, st.just({}), st.integers(), _arrays.map(lambda a: {"mask": a})),
        max_size=5,
    )
)
def test_freezing_a_mapping_in_one_pass_gives_what_freezing_each_value_gives(
    values: dict[str, Any],
) -> None:
    fast = freeze_mapping(values)
    plain = {key: freeze(value) for key, value in values.items()}
    assert type(fast) is ReadOnlyDict
    assert fast.keys() == plain.keys()
    for key, value in fast.items():
        expected = plain[key]
        assert type(value) is type(expected)
        if isinstance(value, np.ndarray):
            assert value is not values[key]
            assert not value.flags.writeable
            assert _same(value, expected)
        else:
            assert _same(value, expected)
    with pytest.raises(ReadOnlyError):
        fast["new"] = 1


_INFO_VALUES = st.one_of(
    st.just({}),
    st.integers(),
    st.none(),
    st.dictionaries(st.text(max_size=2), st.integers()),
    st.just(EMPTY),  # what marlspec's own envs hand out (the replay env's infos)
    st.builds(ReadOnlyDict),  # another empty read-only dict
    st.builds(lambda: ReadOnlyDict({"k": 1})),
)


@SETTINGS
@given(
    infos=st.lists(
        st.dictionaries(st.sampled_from(["a", "b", "c", "d"]), _INFO_VALUES, max_size=4),
        min_size=1,
        max_size=6,
    )
)
def test_freezing_infos_one_after_another_gives_what_freezing_each_value_gives(
    infos: list[dict[str, Any]],
) -> None:
    # freeze_infos keeps the last all-empty infos it froze and shares it while the keys stay:
    # on any sequence of infos it must give what freezing each value gives, in the same order
    for values in infos:
        fast = freeze_infos(values)
        plain = {key: freeze(value) for key, value in values.items()}
        assert type(fast) is ReadOnlyDict
        assert fast == plain
        assert set(fast) == set(values)
        for key, value in fast.items():
            assert type(value) is type(plain[key])
            if type(values[key]) is dict:  # a copy: the env's own dict never leaks in
                assert value is not values[key]


def test_all_empty_infos_with_the_same_keys_share_one_frozen_mapping_the_env_cannot_reach():
    env_infos = {"a": {}, "b": {}}  # an env reusing its info dicts, filling one later
    first = freeze_infos(env_infos)
    assert first == {"a": {}, "b": {}}
    assert all(value is EMPTY for value in first.values())
    second = freeze_infos({"b": {}, "a": {}})  # same keys: the same frozen mapping, shared
    assert second is first
    env_infos["a"]["seen"] = 1  # what the env writes into its own dict later
    assert first == {"a": {}, "b": {}}
    filled = freeze_infos(env_infos)
    assert filled == {"a": {"seen": 1}, "b": {}}
    assert filled is not first
    fewer = freeze_infos({"a": {}})  # an agent left: a new frozen mapping
    assert fewer == {"a": {}}
    assert fewer is not first
    with pytest.raises(ReadOnlyError):
        first["c"] = {}


def test_an_info_whose_equality_raises_or_lies_is_frozen_like_any_value():
    class Raises(dict):  # an empty dict subclass whose == raises
        def __eq__(self, other: object) -> bool:
            raise RuntimeError("no comparing me")

        __hash__ = None  # type: ignore[assignment]

    freeze_infos({"a": {}})  # the template is now {"a": {}}
    frozen = freeze_infos({"a": Raises()})
    assert frozen == {"a": {}}
    assert type(frozen["a"]) is ReadOnlyDict


class _Lying:
    """A value whose == says yes to anything (and a hash, so it can sit in a set)."""

    def __eq__(self, other: object) -> bool:
        return True

    __hash__ = object.__hash__


_FLAGS = st.sampled_from(
    [True, False, np.bool_(True), np.bool_(False), 0, 1, 1.0, np.int8(0), None, "yes", _Lying()]
)
_INFO_KINDS = st.sampled_from(
    [{}, {"k": 1}, ReadOnlyDict(), types.MappingProxyType({}), [], None, (), _Lying()]
)
_ACTIONS = st.sampled_from(
    [0, 3, -1, True, 2.5, np.int64(1), np.int32(2), np.float32(0.5), np.float64(1.5),
     np.int8(1), np.array([1, 2]), [1], None, _Lying()]
)  # fmt: skip


def _plain_outcome_types(terms: dict[str, Any], truncs: dict[str, Any], infos: dict[str, Any]):
    """API-5 then API-4, value by value (what check_outcome_types must agree with)."""
    for what, flags in (("terminations", terms), ("truncations", truncs)):
        for agent, flag in flags.items():
            if not isinstance(flag, bool | np.bool_):
                return ("API-5", what, agent)
    for agent, info in infos.items():
        if not isinstance(info, Mapping):
            return ("API-4", "infos", agent)
    return None


@SETTINGS
@given(
    terms=st.dictionaries(st.sampled_from(["a", "b", "c"]), _FLAGS, max_size=3),
    truncs=st.dictionaries(st.sampled_from(["a", "b", "c"]), _FLAGS, max_size=3),
    infos=st.dictionaries(st.sampled_from(["a", "b", "c"]), _INFO_KINDS, max_size=3),
)
def test_the_outcome_type_checks_find_what_a_check_of_each_value_finds(
    terms: dict[str, Any], truncs: dict[str, Any], infos: dict[str, Any]
) -> None:
    # the identity-first loops of API-5/API-4 against isinstance value by value: the same
    # clause, for the same dict and agent, or nothing
    expected = _plain_outcome_types(terms, truncs, infos)
    try:
        check_outcome_types(terms, truncs, infos)
    except ContractViolation as err:
        (finding,) = err.findings
        assert expected is not None, finding
        clause, what, agent = expected
        assert (finding.clause, finding.agent) == (clause, agent)
        assert what in finding.message
    else:
        assert expected is None


@SETTINGS
@given(
    sent=st.dictionaries(st.sampled_from(["a", "b", "c"]), _ACTIONS, min_size=1, max_size=3),
    edit=st.sampled_from(["none", "replace", "swap-type", "lying", "delete", "add"]),
)
def test_the_joint_action_copies_keep_what_freezing_each_value_keeps(
    sent: dict[str, Any], edit: str
) -> None:
    # freeze_actions and the probe's copy skip freezing numbers: each must still equal a
    # value-by-value freeze, and the probe must report TC-6 exactly when the plain path does
    # (a value whose own == says yes to anything passes both: user code is not sandboxed)
    frozen = freeze_actions(dict(sent))
    assert type(frozen) is ReadOnlyDict
    assert set(frozen) == set(sent)
    for agent, value in sent.items():
        assert values_equal(frozen[agent], freeze(value))
        if isinstance(value, np.ndarray | list):  # mutable: the record holds a frozen copy
            assert frozen[agent] is not value
    log = FindingLog(Mode.COLLECT)
    probe = IntegrityProbe(log)
    handed = dict(sent)
    given_env = probe.send(handed)
    assert given_env is handed  # a dict is handed over, not copied again
    first = next(iter(given_env))
    if edit == "replace":
        given_env[first] = "other"
    elif edit == "swap-type":  # an equal number of another type: not a change of value
        value = given_env[first]
        if type(value) is int and not isinstance(value, bool):
            given_env[first] = float(value)
    elif edit == "lying":  # equal to anything by its own ==: still a change
        given_env[first] = _Lying()
    elif edit == "delete":
        del given_env[first]
    elif edit == "add":
        given_env["z"] = 1
    probe.received({}, {})
    # the plain path: keys, then each value against a value-by-value freeze (values_equal)
    changed = given_env.keys() != sent.keys() or not all(
        values_equal(given_env[agent], freeze(value)) for agent, value in sent.items()
    )
    assert [f.clause for f in log.findings] == (["TC-6"] if changed else [])


_REWARDS = st.one_of(
    st.floats(-10, 10),
    st.integers(-5, 5),
    st.builds(
        lambda kind, v: kind(v),
        st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int32, np.int8]),
        st.integers(-5, 5),
    ),
    st.sampled_from([True, None, "1", np.bool_(True), complex(1, 0), np.array(1.0)]),
)


@SETTINGS
@given(
    steps=st.lists(
        st.dictionaries(st.sampled_from(["a", "b", "stranger"]), _REWARDS, max_size=3),
        max_size=5,
    )
)
def test_returns_add_what_a_plain_sum_of_real_rewards_adds(steps: list[dict[str, Any]]) -> None:
    # add_returns tests float and numpy's scalars by type before numbers.Real: the same sums
    possible = frozenset({"a", "b"})
    returns: dict[str, float] = {}
    plain: dict[str, float] = {}
    for rewards in steps:
        add_returns(returns, rewards, possible)
        for agent, reward in rewards.items():
            if agent in possible and isinstance(reward, numbers.Real):
                plain[agent] = plain.get(agent, 0.0) + float(reward)
    assert returns == plain
    assert list(returns) == list(plain)  # the same order: each agent at its first reward
    assert all(type(total) is float for total in returns.values())


@settings(SETTINGS, max_examples=300)  # cheap: no env, no trainer
@given(
    active=st.lists(st.sampled_from(["a", "b", "c", "d"]), unique=True, max_size=4),
    # what each of the five parts lacks (mostly nothing, so one missing part is drawn alone)
    lacking=st.lists(
        st.one_of(st.just(frozenset()), st.frozensets(st.sampled_from("abcd"), max_size=2)),
        min_size=5,
        max_size=5,
    ),
    extra=st.booleans(),
)
def test_tc2_finds_for_each_active_agent_exactly_the_parts_it_lacks(
    active: list[str], lacking: list[frozenset[str]], extra: bool
) -> None:
    # outcome_findings tests membership agent by agent: one finding per active agent that
    # lacks a part, naming every part it lacks, and none when every agent has every part
    every = frozenset(active) | ({"x"} if extra else set())  # "x": an agent that is not active
    parts = [every - lacks for lacks in lacking]
    dicts = [ReadOnlyDict(dict.fromkeys(keys, 0)) for keys in parts]
    found = outcome_findings(tuple(active), *dicts)
    names = ["reward", "termination", "truncation", "info", "next observation"]
    expected = {
        agent: [name for name, keys in zip(names, parts, strict=True) if agent not in keys]
        for agent in active
    }
    expected = {agent: lacks for agent, lacks in expected.items() if lacks}
    assert [f.agent for f in found] == list(expected)
    for finding in found:
        assert finding.clause == "TC-2"
        for name in names:
            assert (f"no {name}" in finding.message) == (name in expected[finding.agent])


@pytest.mark.parametrize("missing", range(5))
def test_tc2_finds_each_part_missing_alone(missing: int) -> None:
    names = ["reward", "termination", "truncation", "info", "next observation"]
    dicts = [ReadOnlyDict({"a": 0} if n == missing else {"a": 0, "b": 0}) for n in range(5)]
    (finding,) = outcome_findings(("a", "b"), *dicts)
    assert (finding.clause, finding.agent) == ("TC-2", "b")
    assert f"no {names[missing]} for" in finding.message


# -- declared reads: same records in what is declared, same findings ----------------------


@SETTINGS
@given(
    env_cls=st.sampled_from(ENVS),
    seed=st.integers(0, 2**16),
    reads=st.sampled_from(
        [Needs.NONE, Needs.OBSERVATIONS, Needs.INFOS | Needs.STATE, Needs.EXTRAS, Needs.ALL]
    ),
    validation=st.sampled_from([None, "collect"]),
)
def test_what_nobody_declares_is_not_captured_and_the_rest_is_the_full_record(
    env_cls: Any, seed: int, reads: Needs, validation: str | None
) -> None:
    def run(agent: Any, keep: Keep) -> Any:
        trainer = Trainer(env_cls(), agent, [keep], validation=validation, max_steps=30)
        summary = trainer.run(episodes=2, seed=seed, raise_on_failure=False)
        trainer.close()
        return summary, trainer.needs

    full_keep, lean_keep = Keep(), Keep(reads)
    full_summary, full_needs = run(Blind(seed), full_keep)
    lean_summary, needs = run(Blind(seed), lean_keep)
    assert full_needs == Needs.ALL
    assert _findings(lean_summary) == _findings(full_summary)
    assert lean_summary.steps == full_summary.steps
    assert _same(lean_summary.returns, full_summary.returns)
    assert lean_summary.status == full_summary.status
    assert len(lean_keep.records) == len(full_keep.records)
    validators = (Needs.OBSERVATIONS | Needs.INFOS | Needs.STATE) if validation else Needs.NONE
    assert needs == reads | validators
    for lean, full in zip(lean_keep.records, full_keep.records, strict=True):
        assert type(lean) is type(full)
        for field in dataclasses.fields(full):
            name = field.name
            captured = all(name not in names or part in needs for part, names in PARTS.items())
            if captured:
                assert _same(getattr(lean, name), getattr(full, name)), name
            else:
                assert getattr(lean, name) is NOT_CAPTURED, name


# -- what is not captured is not read, and cannot be used -----------------------------------


class CountsState(RendezvousEnv):
    def __init__(self) -> None:
        super().__init__(max_cycles=5)
        self.state_calls = 0
        self.extras_calls = 0

    def state(self) -> np.ndarray:
        self.state_calls += 1
        return super().state()

    def marlspec_extras(self) -> list[object]:
        self.extras_calls += 1
        return []


class ObsOnly(Callback):
    reads = Needs.OBSERVATIONS

    def __init__(self) -> None:
        self.seen: list[StepData] = []

    def get_action(self, request: ActionRequest) -> dict[str, int]:
        return dict.fromkeys(request.agents, 0)

    def after_step(self, data: StepData) -> None:
        self.seen.append(data)


@pytest.mark.parametrize(
    ("validation", "reads_state"), [(None, False), ("collect", True), ("strict", True)]
)
def test_the_state_is_read_only_when_someone_reads_it(
    validation: str | None, reads_state: bool
) -> None:
    env = CountsState()
    agent = ObsOnly()
    Trainer(env, agent, validation=validation).run(episodes=2, seed=0)
    assert (env.state_calls > 0) is reads_state
    assert env.extras_calls == 0
    assert agent.seen
    assert all(d.next_observations[a].size for d in agent.seen for a in d.agents)
    assert not agent.seen[0].observations["agent_0"].flags.writeable  # still frozen copies
    if not reads_state:  # nor infos: validators read them (TC-2), this agent does not
        with pytest.raises(NotCapturedError):
            _ = agent.seen[0].state.shape
        with pytest.raises(NotCapturedError):
            agent.seen[0].infos["agent_0"]
    with pytest.raises(NotCapturedError):
        len(agent.seen[0].extras)


def test_not_captured_is_one_value_that_refuses_every_use() -> None:
    assert pickle.loads(pickle.dumps(NOT_CAPTURED)) is NOT_CAPTURED
    assert copy.deepcopy(NOT_CAPTURED) is NOT_CAPTURED
    assert repr(NOT_CAPTURED) == "NOT_CAPTURED"
    for use in (
        lambda: NOT_CAPTURED["a"],
        lambda: bool(NOT_CAPTURED),
        lambda: list(NOT_CAPTURED),
        lambda: "a" in NOT_CAPTURED,
        lambda: NOT_CAPTURED.keys,
        lambda: NOT_CAPTURED.shape,
        lambda: np.asarray(NOT_CAPTURED) + 1,
    ):
        with pytest.raises(NotCapturedError):
            use()


def test_a_reads_that_is_not_a_needs_flag_is_refused_when_the_trainer_is_made() -> None:
    class Wrong(ObsOnly):
        reads = "observations"  # type: ignore[assignment]

    with pytest.raises(TypeError, match="Needs"):
        Trainer(RendezvousEnv(), Wrong(), validation=None)


def test_a_listener_of_no_record_costs_nothing_and_one_without_reads_gets_everything() -> None:
    class EndsOnly(Callback):
        def on_episode_end(self, data: Any) -> None:
            pass

    assert Trainer(RendezvousEnv(), ObsOnly(), [EndsOnly()], validation=None).needs == (
        Needs.OBSERVATIONS
    )
    assert Trainer(RendezvousEnv(), ObsOnly(), [Keep()], validation=None).needs == Needs.ALL
    # an agent without record hooks is handed only ActionRequests: observations and infos
    assert Trainer(RendezvousEnv(), RandomAgent(0), validation=None).needs == (
        Needs.OBSERVATIONS | Needs.INFOS
    )


_PARTS = {
    "obs": (0, "next observation"),
    "rewards": (1, "reward"),
    "terms": (2, "termination"),
    "truncs": (3, "truncation"),
    "infos": (4, "info"),
}


class Drops(RendezvousEnv):
    """Rendezvous whose third step lacks ``part`` for ``who``; with ``leave``, agent_0 also
    leaves at that step (then the adapter's one-pass API-3/TC-2 test does not apply)."""

    def __init__(self, part: str, leave: bool, who: str) -> None:
        super().__init__(n_agents=3, max_cycles=12)
        self.part, self.leave, self.who, self.t = part, leave, who, 0

    def reset(self, seed: int | None = None, options: Any = None) -> Any:
        self.t = 0
        return super().reset(seed=seed, options=options)

    def step(self, actions: Any) -> Any:
        self.t += 1
        out = [dict(d) for d in super().step(actions)]
        if self.t == 3:
            if self.leave:
                gone, self.agents = self.agents[0], self.agents[1:]
                out[2][gone] = True
            out[_PARTS[self.part][0]].pop(self.who, None)
        return tuple(out)


@pytest.mark.parametrize("validation", [None, "collect"])
@pytest.mark.parametrize("who", ["agent_0", "agent_1", "agent_2"])
@pytest.mark.parametrize("leave", [False, True])
@pytest.mark.parametrize("part", list(_PARTS))
def test_a_missing_part_fails_the_step_whichever_pass_finds_it(
    part: str, leave: bool, who: str, validation: str | None
) -> None:
    """The parallel adapter tests API-3 and TC-2 in one pass when nobody left (and tells the
    trainer, StepOutcome.complete); every missing part is still the failure it was: API-3 for
    an observation or info of an agent still live, else TC-2 naming the part."""
    summary = Trainer(Drops(part, leave, who), RandomAgent(seed=0), validation=validation).run(
        episodes=1, seed=0, raise_on_failure=False
    )
    assert summary.steps == 2
    (report,) = summary.exceptions
    assert isinstance(report.error, ContractViolation)
    (finding,) = report.error.findings
    live = not (leave and who == "agent_0")
    if part in ("obs", "infos") and live:
        what = "observation" if part == "obs" else "info"
        assert (finding.clause, str(finding.message)) == (
            "API-3",
            f"step() returned no {what} for live agent {who!r}",
        )
    else:
        assert (finding.clause, finding.message) == (
            "TC-2",
            f"the step returned no {_PARTS[part][1]} for active agent {who!r}",
        )


def test_the_trainer_trusts_the_adapters_tc2_only_for_its_own_active_tuple() -> None:
    """StepOutcome.complete counts only when it is the very tuple the trainer acted with: an
    equal copy (what crosses a process boundary) is tested again."""
    from marlspec.envs.parallel import ParallelAdapter

    class Forged(ParallelAdapter):
        def step(self, actions: Any, frozen: Any = None) -> Any:
            outcome = super().step(actions, frozen)
            rewards = ReadOnlyDict({a: r for a, r in outcome.rewards.items() if a != "agent_1"})
            return outcome._replace(rewards=rewards, complete=tuple(list(outcome.agents)))

    log = FindingLog(Mode.COLLECT)
    adapter = Forged(RendezvousEnv(n_agents=3, max_cycles=12), log, checks=False)
    summary = Trainer(adapter, RandomAgent(seed=0), validation=None).run(
        episodes=1, seed=0, raise_on_failure=False
    )
    (report,) = summary.exceptions
    assert [f.clause for f in report.error.findings] == ["TC-2"]
    assert summary.steps == 0


class Claims(Mapping[str, Any]):
    """A mapping whose ``in`` says yes to every key, whatever it holds."""

    def __init__(self, items: dict[str, Any]) -> None:
        self._items = items

    def __getitem__(self, key: str) -> Any:
        return self._items[key]

    def __iter__(self) -> Any:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: object) -> bool:
        return True


class ClaimsAll(RendezvousEnv):
    """Rendezvous whose ``part`` lacks agent_1 at every step, in a mapping that claims it."""

    def __init__(self, part: str) -> None:
        super().__init__(n_agents=3, max_cycles=6)
        self.part = part

    def step(self, actions: Any) -> Any:
        out = [dict(d) for d in super().step(actions)]
        index = _PARTS[self.part][0]
        out[index].pop("agent_1", None)
        out[index] = Claims(out[index])
        return tuple(out)


@pytest.mark.parametrize("part", list(_PARTS))
def test_a_mapping_that_claims_a_missing_part_is_still_tc2_at_the_first_step(part: str) -> None:
    """The adapter's one-pass TC-2 counts only for exact dicts: a mapping whose ``in`` lies is
    tested by the trainer on the frozen copy, so no incomplete transition is delivered even with
    validation off."""
    summary = Trainer(ClaimsAll(part), RandomAgent(seed=0), validation=None).run(
        episodes=1, seed=0, raise_on_failure=False
    )
    assert summary.steps == 0
    (report,) = summary.exceptions
    assert [(f.clause, f.message) for f in report.error.findings] == [
        ("TC-2", f"the step returned no {_PARTS[part][1]} for active agent 'agent_1'")
    ]


class EditsActions(RendezvousEnv):
    """Rewrites every action it is handed (a TC-6 violation) and remembers the dict."""

    def __init__(self) -> None:
        super().__init__(n_agents=2, max_cycles=4)
        self.handed: list[Any] = []

    def step(self, actions: Any) -> Any:
        self.handed.append(actions)
        result = super().step(actions)
        for agent in list(actions):
            actions[agent] = 99
        return result


class KeepsAnswers:
    """Answers with a dict it keeps (a replay buffer of its own actions)."""

    def __init__(self) -> None:
        self.answers: list[dict[str, int]] = []

    def get_action(self, request: Any) -> dict[str, int]:
        answer = {a: 1 for a in request.agents}
        self.answers.append(answer)
        return answer


class ForgetsAnswers:
    def get_action(self, request: Any) -> dict[str, int]:
        return {a: 1 for a in request.agents}


def test_an_answer_the_agent_keeps_is_copied_before_the_env_has_it() -> None:
    env, agent, seen = EditsActions(), KeepsAnswers(), Keep()
    Trainer(env, agent, [seen], validation=None).run(episodes=1, seed=0)
    steps = [r for r in seen.records if isinstance(r, StepData)]
    assert len(agent.answers) == len(env.handed) == 4
    assert all(kept == {"agent_0": 1, "agent_1": 1} for kept in agent.answers)
    assert not any(kept is handed for kept, handed in zip(agent.answers, env.handed, strict=True))
    assert [dict(r.actions) for r in steps] == [{"agent_0": 1, "agent_1": 1}] * 4


def test_an_answer_nobody_else_holds_is_handed_to_the_env_as_it_is() -> None:
    """No copy where none is needed, and the record's joint action is still the frozen one made
    before the env edited the dict."""
    env, seen = EditsActions(), Keep()
    handed_ids: list[int] = []

    class Spy(ForgetsAnswers):
        def get_action(self, request: Any) -> dict[str, int]:
            answer = super().get_action(request)
            handed_ids.append(id(answer))
            return answer

    Trainer(env, Spy(), [seen], validation=None).run(episodes=1, seed=0)
    assert [id(d) for d in env.handed] == handed_ids
    assert all(d == {"agent_0": 99, "agent_1": 99} for d in env.handed)
    steps = [r for r in seen.records if isinstance(r, StepData)]
    assert [dict(r.actions) for r in steps] == [{"agent_0": 1, "agent_1": 1}] * 4


def test_a_builder_sets_its_fixed_fields_whatever_it_is_passed() -> None:
    build = builder(StepStart, {"observations": NOT_CAPTURED, "infos": NOT_CAPTURED})
    record = build(0, 1, ("a",), {"a": np.zeros(2)}, {"a": {}})
    assert record == StepStart(0, 1, ("a",), NOT_CAPTURED, NOT_CAPTURED)
    assert type(record) is StepStart
    with pytest.raises(TypeError, match="no fields"):
        builder(StepStart, {"next_state": None})


class Requests:
    """Keeps every request it is handed (and declares ``reads``); always answers 0."""

    def __init__(self, reads: Needs) -> None:
        self.reads = reads
        self.requests: list[ActionRequest] = []

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        self.requests.append(request)
        return dict.fromkeys(request.agents, 0)


@pytest.mark.parametrize("reads", [Needs.NONE, Needs.OBSERVATIONS, Needs.INFOS, Needs.ALL])
def test_a_request_carries_what_its_agent_reads_at_every_step(reads: Needs) -> None:
    """The step loop carries what nobody reads as the adapter gave it (the env's own dicts):
    the request builder masks it at every step, not only at the first."""
    agent = Requests(reads)
    Trainer(RendezvousEnv(n_agents=3, max_cycles=6), agent, validation=None).run(episodes=2, seed=0)
    assert len(agent.requests) > 4
    for request in agent.requests:
        for part, name in ((Needs.OBSERVATIONS, "observations"), (Needs.INFOS, "infos")):
            value = getattr(request, name)
            if part in reads:
                assert type(value) is ReadOnlyDict, (request.step, name)
                assert set(value) == set(request.agents)
            else:
                assert value is NOT_CAPTURED, (request.step, name)
