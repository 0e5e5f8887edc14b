"""The fused per-step guards find exactly what the validators they fuse find.

* Record level: every ``ResetData``/``StepData`` of drawn runs (references and the corpus
  mutants), with drawn damage (missing keys, NaN and non-float rewards, of agents that acted or
  not, wrong flags, agents that stay or vanish, actions and observations outside their spaces,
  broken continuity, repeated ids, changed and re-created spaces, a changing state), is fed to
  a ``StepChecks`` and to a ``TransitionValidator`` + ``SpaceValidator`` pair: the findings
  (clause, message, place) and, in strict mode, what each raises are the same.
* Trainer level: a trainer with the fused guards and one with the plain validators give the same
  summary (findings, exceptions, steps, returns) on the same drawn envs, seeds and modes.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_trainer_fastpath import ENVS, Blind, Keep

import marlspec.trainer.trainer as trainer_module
from marlspec import ResetData, StepData, Trainer
from marlspec.checks import FindingLog, Mode, SpaceValidator, TransitionValidator
from marlspec.checks.compare import values_equal
from marlspec.checks.fused import StepChecks
from marlspec.checks.spaces import membership, space_answers
from marlspec.checks.validators import default_validators
from marlspec.contracts import EnvSpec, ReadOnlyDict, freeze
from marlspec.envs import IntegrityProbe
from marlspec.envs.base import WindowedIntegrityProbe
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.errors import ContractViolation
from marlspec.trainer.acting import freeze_actions

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _records(env_cls: Any, seed: int) -> tuple[EnvSpec, list[Any]]:
    keep = Keep()
    trainer = Trainer(env_cls(), Blind(seed), [keep], validation=None, max_steps=12)
    trainer.run(episodes=2, seed=seed, raise_on_failure=False)
    trainer.close()
    return trainer.env_spec, [r for r in keep.records if isinstance(r, ResetData | StepData)]


class Spaces:
    """Answers the space queries with the spec's objects, or as told for one agent: a new equal
    object (SP-5) or another space (SP-2)."""

    def __init__(self, spec: EnvSpec) -> None:
        self.spec = spec
        self.agent: str | None = None
        self.answer = "same"

    def _ask(self, table: Any, agent: str) -> Any:
        space = table[agent]
        if agent != self.agent or self.answer == "same":
            return space
        if self.answer == "copy":
            return copy.deepcopy(space)
        return spaces.Discrete(97)

    def observation_space(self, agent: str) -> Any:
        return self._ask(self.spec.observation_spaces, agent)

    def action_space(self, agent: str) -> Any:
        return self._ask(self.spec.action_spaces, agent)


_NAN = float("nan")
_REWARDS = [_NAN, float("inf"), 2, np.float32(0.5), np.float64(_NAN), True, "x", 10**400, None]
_DAMAGE = [
    "none",
    "drop_reward",
    "drop_obs",
    "drop_action",
    "extra_action",
    "reward",
    "waiting_reward",
    "flip_done",
    "stays",
    "vanishes",
    "action",
    "observation",
    "continuity",
    "repeat_ids",
    "state",
    "list_agents",
    "copy_obs",
]


def _damaged(data: StepData, how: str, pick: int, value: Any) -> StepData:
    agents = data.agents
    if not agents:
        return data
    agent = agents[pick % len(agents)]

    def without(mapping: Any) -> Any:
        return ReadOnlyDict({k: v for k, v in mapping.items() if k != agent})

    def with_(mapping: Any, new: Any) -> Any:
        return ReadOnlyDict({**mapping, agent: new})

    change: dict[str, Any] = {}
    if how == "drop_reward":
        change["rewards"] = without(data.rewards)
    elif how == "drop_obs":
        change["next_observations"] = without(data.next_observations)
    elif how == "drop_action":
        change["actions"] = without(data.actions)
    elif how == "extra_action":
        change["actions"] = ReadOnlyDict({**data.actions, "stranger": 0})
    elif how == "reward":
        change["rewards"] = with_(data.rewards, value)
    elif how == "waiting_reward":  # a reward for an agent that did not act (AEC's waiting one)
        change["rewards"] = ReadOnlyDict({**data.rewards, "waiting": value})
    elif how == "flip_done":
        change["terminations"] = with_(data.terminations, not data.terminations[agent])
    elif how == "stays":
        change["next_agents"] = tuple(dict.fromkeys((*data.next_agents, agent)))
    elif how == "vanishes":
        change["next_agents"] = tuple(a for a in data.next_agents if a != agent)
    elif how == "action":
        change["actions"] = with_(data.actions, [99, np.int64(99), 1.5, np.zeros(2)][pick % 4])
    elif how == "observation":
        obs = np.asarray(data.next_observations[agent])
        wrong = [obs.astype(np.float64), obs + 1e6, np.full(obs.shape, np.nan, obs.dtype), 7]
        change["next_observations"] = with_(data.next_observations, wrong[pick % 4])
    elif how == "continuity":
        now = data.observations
        if now and agent in now and isinstance(now[agent], np.ndarray):
            change["observations"] = with_(now, now[agent] + 1)
    elif how == "copy_obs":  # equal values, new objects: no TC-4 finding either way
        change["observations"] = ReadOnlyDict(
            {k: copy.copy(v) for k, v in data.observations.items()}
        )
    elif how == "repeat_ids":
        change["agents"] = (*agents, agent)
    elif how == "state" and isinstance(data.next_state, np.ndarray):
        change["next_state"] = np.zeros(data.next_state.size + 1, np.float32)
    elif how == "list_agents":
        change["agents"] = list(agents)
    return dataclasses.replace(data, **change)


def _feed(guards: list[Any], record: Any) -> tuple[str, ...] | None:
    """Run the guards on ``record`` as the dispatcher does; the clauses of what one raised."""
    hook = "on_reset" if isinstance(record, ResetData) else "after_step"
    for guard in guards:
        try:
            getattr(guard, hook)(record)
        except ContractViolation as err:
            return tuple(f.clause for f in err.findings)
    return None


def _seen(log: FindingLog) -> list[tuple[Any, ...]]:
    return [(f.clause, f.message, f.episode, f.step, f.agent) for f in log.findings]


@SETTINGS
@given(
    env_cls=st.sampled_from(ENVS),
    seed=st.integers(0, 2**16),
    mode=st.sampled_from([Mode.COLLECT, Mode.STRICT]),
    damage=st.lists(
        st.tuples(
            st.sampled_from(_DAMAGE),
            st.integers(0, 7),
            st.sampled_from(_REWARDS),
            st.sampled_from(["same", "same", "copy", "other"]),
        ),
        min_size=1,
        max_size=30,
    ),
)
def test_the_fused_guard_finds_and_raises_what_the_two_validators_find_and_raise(
    env_cls: Any, seed: int, mode: Mode, damage: list[tuple[str, int, Any, str]]
) -> None:
    _compare(*_records(env_cls, seed), mode, damage)


_SWEEP = [
    (how, pick, value, answer)
    for how in _DAMAGE
    for pick in (0, 1, 2)
    for value in (_REWARDS if how in ("reward", "waiting_reward") else [None])
    for answer in (["same", "copy", "other"] if how == "none" else ["same"])
]


def _compare(
    spec: EnvSpec, records: list[Any], mode: Mode, damage: list[tuple[str, int, Any, str]]
) -> None:
    """Feed ``records``, record ``i`` damaged as ``damage[i % len(damage)]``, to both."""
    fused_log, plain_log = FindingLog(mode), FindingLog(mode)
    fused_env, plain_env = Spaces(spec), Spaces(spec)
    fused = [StepChecks(fused_log, spec, fused_env)]
    plain = [TransitionValidator(plain_log), SpaceValidator(plain_log, spec, plain_env)]
    for index, kept in enumerate(records):
        how, pick, value, answer = damage[index % len(damage)]
        record = _damaged(kept, how, pick, value) if isinstance(kept, StepData) else kept
        for env in (fused_env, plain_env):
            env.agent = spec.possible_agents[pick % len(spec.possible_agents)]
            env.answer = answer
        try:
            plain_raised: Any = _feed(plain, record)
        except Exception as err:  # a damaged value the validator cannot even look at
            plain_raised = type(err)
        try:
            fused_raised: Any = _feed(fused, record)
        except Exception as err:
            fused_raised = type(err)
        assert fused_raised == plain_raised, (index, how, pick, value, answer)
        assert _seen(fused_log) == _seen(plain_log), (index, how, pick, value, answer)
        assert fused_log.suppressed == plain_log.suppressed


@pytest.mark.parametrize("env_cls", ENVS, ids=lambda e: e.__name__)
def test_every_kind_of_damage_on_every_record_is_found_alike(env_cls: Any) -> None:
    """Each record of two episodes gets each damage of the sweep once (one pass per shift)."""
    spec, records = _records(env_cls, 7)
    for shift in range(len(_SWEEP)):
        _compare(spec, records, Mode.COLLECT, _SWEEP[shift:] + _SWEEP[:shift])


def test_the_plan_proves_a_correct_step_clean_without_the_validators() -> None:
    """On a correct env every step after the first of an episode passes the plan's own tests
    (else the fused guard would only ever be the two validators, slower)."""
    spec, records = _records(RendezvousEnv, 3)
    checks = StepChecks(FindingLog(Mode.STRICT), spec, Spaces(spec))
    proven = 0
    for record in records:
        if isinstance(record, ResetData):
            checks.on_reset(record)
            continue
        plan = checks._plan(record.agents, spec)
        answers = space_answers(checks.spaces.env, record.agents)
        clean = (
            plan is not None
            and plan.clean(record, checks.transitions._last, checks.spaces)
            and plan.stable(answers)
        )
        proven += clean
        checks.after_step(record)
    steps = sum(isinstance(r, StepData) for r in records)
    assert proven >= steps - 2 * len(spec.possible_agents)  # at most the steps agents leave at


def _summary(env_cls: Any, seed: int, validation: str, fused: bool) -> Any:
    keep = Keep()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(
            trainer_module, "default_validators", functools.partial(default_validators, fused=fused)
        )
        trainer = Trainer(env_cls(), Blind(seed), [keep], validation=validation, max_steps=30)
    summary = trainer.run(episodes=2, seed=seed, raise_on_failure=False)
    trainer.close()
    return summary, keep.records


@SETTINGS
@given(
    env_cls=st.sampled_from(ENVS),
    seed=st.integers(0, 2**16),
    validation=st.sampled_from(["collect", "strict"]),
)
def test_a_trainer_with_the_fused_guard_reports_what_one_with_the_validators_reports(
    env_cls: Any, seed: int, validation: str
) -> None:
    (fused, fused_records), (plain, plain_records) = (
        _summary(env_cls, seed, validation, fused=True),
        _summary(env_cls, seed, validation, fused=False),
    )
    assert [(f.clause, f.message, f.episode, f.step, f.agent) for f in fused.findings] == [
        (f.clause, f.message, f.episode, f.step, f.agent) for f in plain.findings
    ]
    assert [(e.phase, e.source, e.episode, e.step, type(e.error)) for e in fused.exceptions] == [
        (e.phase, e.source, e.episode, e.step, type(e.error)) for e in plain.exceptions
    ]
    assert (fused.status, fused.steps, fused.episodes) == (
        plain.status,
        plain.steps,
        plain.episodes,
    )
    assert [type(r) for r in fused_records] == [type(r) for r in plain_records]


_ACTION_VALUES = st.one_of(
    st.integers(-3, 3),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.sampled_from([np.int64(1), np.float32("nan"), np.float64(0.0), np.zeros(2), None, "a"]),
)


@SETTINGS
@given(
    sent=st.dictionaries(st.sampled_from(["a", "b", "c"]), _ACTION_VALUES, min_size=1),
    edits=st.dictionaries(st.sampled_from(["a", "b", "d"]), _ACTION_VALUES, max_size=2),
    obs=st.lists(st.sampled_from(["same", "bytes", "nan", "dtype", "list"]), min_size=1),
    recorded=st.booleans(),
)
def test_the_probe_reports_tc6_and_tc7_exactly_when_values_differ(
    sent: dict[str, Any], edits: dict[str, Any], obs: list[str], recorded: bool
) -> None:
    """The probe's fast paths (scalars compared with ==, arrays by their bytes) agree with
    ``values_equal`` on every drawn edit of the joint action and of the returned buffers,
    whether it copies the joint action itself or keeps the caller's frozen copy (``recorded``:
    what the trainer hands it, ``StepData.actions``)."""
    log = FindingLog(Mode.COLLECT)
    probe = IntegrityProbe(log)
    raws = {
        f"o{i}": np.array([1.0, np.nan if kind == "nan" else 2.0]) for i, kind in enumerate(obs)
    }
    raws |= {f"o{i}": [1, 2] for i, kind in enumerate(obs) if kind == "list"}
    frozen = {key: freeze(value) for key, value in raws.items()}
    probe.received(raws, frozen)
    handed = probe.send(sent, freeze_actions(sent) if recorded else None)
    copy_of = {key: freeze(value) for key, value in handed.items()}
    handed.update(edits)  # the env edits what it was handed
    for index, kind in enumerate(obs):  # and rewrites what it returned
        raw = raws[f"o{index}"]
        if kind == "bytes":
            raw[0] = 5.0
        elif kind == "nan":
            raw[1] = np.nan  # a NaN for a NaN: the same value
        elif kind == "dtype":
            raws[f"o{index}"] = raw.astype(np.float32)
    probe.received({}, {})
    tc6 = handed.keys() != copy_of.keys() or not all(
        values_equal(handed[k], copy_of[k]) for k in copy_of
    )
    tc7 = {f"o{i}" for i, kind in enumerate(obs) if kind == "bytes"}
    found = [(f.clause, f.agent) for f in log.findings]
    assert any(clause == "TC-6" for clause, _ in found) == tc6
    assert {agent for clause, agent in found if clause == "TC-7"} == tc7


_BOXES = [
    spaces.Box(0.0, 1.0, shape=(5,), dtype=np.float32),
    spaces.Box(-10.0, 10.0, shape=(2, 3), dtype=np.float64),
    spaces.Box(np.array([0.0, -1.0]), np.array([1.0, 1.0]), dtype=np.float32),  # not uniform
    spaces.Box(0, 255, shape=(70,), dtype=np.uint8),  # more than the Python-compared size
    spaces.Box(0, 254, shape=(70,), dtype=np.uint8),  # all but the dtype's top value
    spaces.Box(-128, 127, shape=(2, 2), dtype=np.int8),  # the full range, few elements
    spaces.Box(-1.0, 1.0, shape=(), dtype=np.float32),
]
_SPACES = [
    *_BOXES,
    spaces.Discrete(5),
    spaces.Discrete(3, start=-1),
    spaces.Discrete(4, dtype=np.int32),  # an int64 action does not cast safely to it
    spaces.Discrete(6, dtype=np.uint8),
    spaces.MultiBinary(3),
    spaces.Dict(
        {
            "observation": spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32),
            "action_mask": spaces.Box(0, 1, shape=(4,), dtype=np.int8),
            "turn": spaces.Discrete(2),
        }
    ),
]


@st.composite
def _values(draw: st.DrawFn, space: Any) -> Any:
    """Mostly arrays of the space's shape and dtype with values inside, sometimes not."""
    if isinstance(space, spaces.Dict):  # each key's value drawn for its subspace, sometimes
        # a key missing or added, or not a dict at all
        value = {key: draw(_values(sub)) for key, sub in space.spaces.items()}
        edit = draw(st.sampled_from(["none"] * 4 + ["drop", "add", "readonly", "list"]))
        if edit == "drop":
            value.pop(next(iter(value)))
        elif edit == "add":
            value["extra"] = 0
        elif edit == "readonly":
            return ReadOnlyDict(value)
        elif edit == "list":
            return list(value.values())
        return value
    if isinstance(space, spaces.Box):
        shape = draw(st.sampled_from([space.shape] * 4 + [(*space.shape, 1), (3,)]))
        dtype = draw(st.sampled_from([space.dtype] * 4 + [np.float64, np.int64]))
        inside = st.floats(float(np.min(space.low)), float(np.max(space.high)), width=32)
        odd = st.sampled_from([np.nan, np.inf, -np.inf, -0.5, 1.5, 255.0])
        size = int(np.prod(shape))
        items = draw(st.lists(inside, min_size=size, max_size=size))
        for index in draw(st.lists(st.integers(0, max(size - 1, 0)), max_size=2)):
            if size:
                items[index] = draw(odd)
        array = np.asarray(items, dtype=np.float64).reshape(shape)
        with np.errstate(invalid="ignore"):
            return draw(st.sampled_from([array.astype(dtype)] * 4 + [items, 0.5]))
    numpy_ints = st.builds(
        lambda kind, v: kind(v),
        st.sampled_from([np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint32, np.uint64]),
        st.integers(0, 6),
    )
    signed = st.builds(
        lambda kind, v: kind(v), st.sampled_from([np.int8, np.int64]), st.integers(-3, 6)
    )
    odd = st.sampled_from(
        [np.int64(2), 1.0, True, "a", np.bool_(True), np.float64(2.0), np.array(2)]
    )
    return draw(st.one_of(st.integers(-3, 6), numpy_ints, signed, odd))


@settings(SETTINGS, max_examples=400)
@given(data=st.data(), space=st.sampled_from(_SPACES))
def test_a_compiled_membership_test_answers_what_the_space_answers(
    data: st.DataObject, space: Any
) -> None:
    """The validators and the fused plan share ``membership``: it must be ``space.contains``."""
    value = data.draw(_values(space))
    try:
        expected = bool(space.contains(value))
    except Exception:
        expected = False
    assert membership(space)(value) is expected


@pytest.mark.parametrize("change", ["n", "start"])
def test_a_discrete_whose_bounds_are_reassigned_is_tested_with_its_new_bounds(change: str) -> None:
    """The compiled test keeps a Discrete's bounds as Python ints only while its ``start`` and
    ``n`` are the objects it was compiled with."""
    space = spaces.Discrete(5, start=1)
    test = membership(space)
    assert [test(v) for v in range(8)] == [bool(space.contains(v)) for v in range(8)]
    setattr(space, change, np.int64(2) if change == "n" else np.int64(-3))
    assert [test(v) for v in range(-4, 8)] == [bool(space.contains(v)) for v in range(-4, 8)]


@pytest.mark.parametrize("change", ["reassigned", "edited in place"])
def test_a_dict_space_whose_subspaces_change_is_tested_as_it_is_now(change: str) -> None:
    """The compiled Dict test holds the subspaces it was compiled with only while
    ``space.spaces`` is that mapping with that many keys; otherwise the space is asked."""
    space = spaces.Dict({"a": spaces.Discrete(3), "b": spaces.Discrete(2)})
    test = membership(space)
    values = [{"a": 1, "b": 1}, {"a": 1, "b": 2}, {"a": 1, "c": 0}, {"a": 1}, [1, 1]]
    assert [test(v) for v in values] == [bool(space.contains(v)) for v in values]
    if change == "reassigned":
        space.spaces = {"a": spaces.Discrete(3), "b": spaces.Discrete(5)}
    else:
        del space.spaces["b"]
        space.spaces["c"] = spaces.Discrete(1)
    assert [test(v) for v in values] == [bool(space.contains(v)) for v in values]


def test_a_full_range_integer_box_is_decided_by_dtype_and_shape_with_exact_bounds() -> None:
    """A Box whose bounds hold every value of its integer dtype contains every array of that
    dtype and shape; a bound short of the range is compared exactly (an int64 bound near
    2**63 as a float rounded past values it bounds: a false SP-1, and a false pass)."""
    image = spaces.Box(0, 255, shape=(457, 120, 3), dtype=np.uint8)
    frame = np.full((457, 120, 3), 255, dtype=np.uint8)
    assert membership(image)(frame) is True
    assert membership(image)(frame.astype(np.int16)) is bool(image.contains(frame.astype(np.int16)))
    top = np.iinfo(np.int64).max
    short = spaces.Box(low=0, high=top - 1000, shape=(2,), dtype=np.int64)
    inside, outside = np.array([0, top - 1000]), np.array([0, top - 500])
    assert membership(short)(inside) is bool(short.contains(inside)) is True
    assert membership(short)(outside) is bool(short.contains(outside)) is False
    # a bound that a float rounds up (to 2**63): the value above it must still be refused
    rounded_up = spaces.Box(low=0, high=top - 500, shape=(2,), dtype=np.int64)
    above = np.array([0, top - 100])
    assert float(top - 500) > top - 100  # what the earlier float bounds compared against
    assert membership(rounded_up)(above) is bool(rounded_up.contains(above)) is False


def test_a_discrete_near_the_int64_limit_is_tested_with_exact_bounds() -> None:
    """start + n past 2**63 wrapped as numpy int64s: every value was refused (a false SP-4)."""
    space = spaces.Discrete(2**62, start=2**62)
    values = [2**62 - 1, 2**62, 2**62 + 5, 2**63 - 1, np.int64(2**62 + 5), np.int64(2**63 - 1)]
    assert [membership(space)(v) for v in values] == [bool(space.contains(v)) for v in values]


def test_a_dict_observation_whose_key_cannot_be_compared_is_not_in_the_space() -> None:
    """A key whose == raises (its hash the same as a subspace's key) makes the compiled test ask
    the space, which refuses it; the compiled test raised it before, so the guard failed."""

    class Armed:
        armed = False

        def __hash__(self) -> int:
            return hash("a")

        def __eq__(self, other: object) -> bool:
            if Armed.armed:
                raise RuntimeError("no comparing me")
            return self is other

    space = spaces.Dict({"a": spaces.Discrete(3)})
    value = {Armed(): 1}
    Armed.armed = True
    assert membership(space)(value) is False


class AskedEnv(RendezvousEnv):
    """Rendezvous, logging every space query; from step ``at`` on, ``agent``'s ``kind`` space
    is answered as ``answer`` says: ``copy`` a new equal object (SP-5), ``other`` another
    space (SP-2)."""

    def __init__(self, agent: str, kind: str, answer: str, at: int = 3) -> None:
        super().__init__(n_agents=3, max_cycles=8)
        self.target, self.kind, self.answer, self.at = agent, kind, answer, at
        self.asked: list[tuple[str, str]] = []
        self.steps = 0

    def reset(self, seed: int | None = None, options: Any = None) -> Any:
        self.steps = 0
        return super().reset(seed=seed, options=options)

    def step(self, actions: Any) -> Any:
        self.steps += 1
        return super().step(actions)

    def _answer(self, kind: str, agent: str, space: Any) -> Any:
        self.asked.append((kind, agent))
        if agent != self.target or kind != self.kind or self.steps < self.at:
            return space
        return copy.deepcopy(space) if self.answer == "copy" else spaces.Discrete(97)

    def observation_space(self, agent: str) -> Any:
        return self._answer("observation", agent, super().observation_space(agent))

    def action_space(self, agent: str) -> Any:
        return self._answer("action", agent, super().action_space(agent))


@pytest.mark.parametrize("answer", ["copy", "other"])
@pytest.mark.parametrize("kind", ["observation", "action"])
@pytest.mark.parametrize("agent", ["agent_0", "agent_1", "agent_2"])
def test_the_fused_space_queries_ask_what_the_validator_asks_and_find_what_it_finds(
    agent: str, kind: str, answer: str
) -> None:
    """SP-2/SP-5 asked one agent at a time (``StepPlan.ask``): the same queries, in the same
    order, each once, and the same findings as the space validator's own, whichever agent's
    space changes (first, middle, last) and however."""
    runs = []
    for fused in (True, False):
        env = AskedEnv(agent, kind, answer)
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(
                trainer_module,
                "default_validators",
                functools.partial(default_validators, fused=fused),
            )
            trainer = Trainer(env, Blind(0), validation="collect")
        summary = trainer.run(episodes=2, seed=1)
        runs.append((env.asked, [(f.clause, f.message, f.step, f.agent) for f in summary.findings]))
    (fused_asked, fused_found), (plain_asked, plain_found) = runs
    assert fused_asked == plain_asked
    assert fused_found == plain_found
    assert {clause for clause, *_ in fused_found} >= {"SP-5" if answer == "copy" else "SP-2"}


@pytest.mark.parametrize("depth", [1, 2, 4])
@pytest.mark.parametrize("period", [1, 2, 3])
def test_the_probe_sees_a_buffer_reused_within_its_depth_once(depth: int, period: int) -> None:
    # a red team's double-buffered env (step t writes into buffer t % 2) passed marlspec check:
    # the probe compared one outcome back; with depth d it sees a buffer reused within d steps,
    # and reports each rewritten observation once
    log = FindingLog(Mode.COLLECT)
    probe = IntegrityProbe(log) if depth == 1 else WindowedIntegrityProbe(log, depth)
    buffers = [np.zeros(2) for _ in range(period)]
    for t in range(8):
        buffer = buffers[t % period]
        buffer[:] = t
        probe.received({"a": buffer}, {"a": freeze(buffer)})
    tc7 = [f for f in log.findings if f.clause == "TC-7"]
    calls = "one call" if period == 1 else f"{period} calls"
    if period > depth == 1:  # the trainer's probe: one call back, no memory of arrays
        assert tc7 == []
    elif period > depth:  # the check's: a ring past its window, by the array returned again
        assert len(tc7) == 8 - period
        assert all(
            f"returned {calls} earlier: it returned that very array" in f.message for f in tc7
        )
    else:
        assert len(tc7) == 8 - period  # each rewrite once, at the step that made it
        assert all(f"returned {calls} earlier" in f.message for f in tc7)


def test_a_fresh_array_each_step_is_no_finding_at_any_depth() -> None:
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    for t in range(10):
        fresh = np.full(2, t)
        probe.received({"a": fresh}, {"a": freeze(fresh)})
        if t == 5:
            probe.reset()
    assert log.findings == []
