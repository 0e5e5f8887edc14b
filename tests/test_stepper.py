"""The trainer steps an adapter through ``step_fields`` (a plain tuple) only where that is what
its ``step`` does: ``stepper`` picks it for the class that defines both, and the class's own
``step`` for a subclass or an instance that replaces ``step``. Both calls build equal records."""

from __future__ import annotations

import dataclasses
import pickle
from typing import Any

import pytest
from corpus import ENV_MUTANTS, ReferenceEnv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marlspec import Callback, Needs, RandomAgent, Trainer
from marlspec.checks import FindingLog, Mode
from marlspec.envs import AdapterBase, StepOutcome, stepper
from marlspec.envs.parallel import ParallelAdapter
from marlspec.envs.references import BoxControl, DictMulti, MaskedGrid
from marlspec.envs.rendezvous import RendezvousEnv

_PARALLEL = [RendezvousEnv, MaskedGrid, BoxControl, DictMulti, ReferenceEnv]
_MUTANTS = [m for m in ENV_MUTANTS if m.CLAUSE not in {"EXC-1", "TO-1"}]


class Counted(ParallelAdapter):
    """Overrides ``step`` alone: the trainer must step it through that ``step``."""

    calls = 0

    def step(self, actions: Any, frozen: Any = None) -> StepOutcome:
        Counted.calls += 1
        return super().step(actions, frozen)


class Fields(ParallelAdapter):
    """Overrides ``step_fields`` alone: stepped through ``step`` (which calls it)."""

    calls = 0

    def step_fields(self, actions: Any, frozen: Any = None) -> tuple[Any, ...]:
        Fields.calls += 1
        return super().step_fields(actions, frozen)


class Records(Callback):
    reads = Needs.ALL

    def __init__(self) -> None:
        self.records: list[Any] = []

    def after_step(self, data: Any) -> None:
        self.records.append(data)


def _run(adapter: Any, validation: str | None, seed: int) -> tuple[list[bytes], Any]:
    seen = Records()
    summary = Trainer(adapter, RandomAgent(seed=seed), [seen], validation=validation).run(
        episodes=2, seed=seed, raise_on_failure=False
    )
    clauses = [f.clause for f in summary.findings]
    errors = [type(i.error).__name__ for i in summary.exceptions]
    # field by field: a whole record's pickle also encodes which objects it shares (its memo)
    fields = [
        [pickle.dumps(getattr(r, f.name)) for f in dataclasses.fields(r)] for r in seen.records
    ]
    return fields, (summary.steps, clauses, errors)


def test_the_class_that_defines_both_is_stepped_through_step_fields() -> None:
    adapter = ParallelAdapter(RendezvousEnv(n_agents=2, max_cycles=4), FindingLog(Mode.COLLECT))
    assert stepper(adapter) == adapter.step_fields


@pytest.mark.parametrize("kind", [Counted, Fields])
def test_a_subclass_that_overrides_one_of_the_two_is_stepped_through_step(
    kind: type[Counted] | type[Fields],
) -> None:
    """``Counted`` overrides ``step`` (its own is called), ``Fields`` ``step_fields`` (called
    by ``step``): either way the trainer steps through ``step``, and each step calls the
    override once."""
    adapter = kind(RendezvousEnv(n_agents=2, max_cycles=4), FindingLog(Mode.COLLECT))
    assert stepper(adapter) == adapter.step
    kind.calls = 0
    summary = Trainer(adapter, RandomAgent(seed=0), validation=None).run(episodes=1, seed=0)
    assert kind.calls == summary.steps == 4


def test_an_instance_given_its_own_step_is_stepped_through_it() -> None:
    adapter = ParallelAdapter(RendezvousEnv(n_agents=2, max_cycles=4), FindingLog(Mode.COLLECT))
    calls: list[int] = []
    plain = adapter.step

    def step(actions: Any, frozen: Any = None) -> StepOutcome:
        calls.append(1)
        return plain(actions, frozen)

    adapter.step = step  # type: ignore[method-assign]
    assert stepper(adapter) is step
    summary = Trainer(adapter, RandomAgent(seed=0), validation=None).run(episodes=1, seed=0)
    assert len(calls) == summary.steps == 4


def test_an_adapter_without_step_fields_is_stepped_through_step() -> None:
    class Plain(AdapterBase):
        def step(self, actions: Any, frozen: Any = None) -> Any:
            return None

    adapter = Plain()
    assert stepper(adapter) == adapter.step


def test_step_is_the_named_tuple_of_step_fields() -> None:
    """Two adapters over equal envs: ``step`` and ``step_fields`` give equal fields."""
    log = FindingLog(Mode.COLLECT)
    one = ParallelAdapter(RendezvousEnv(n_agents=3, max_cycles=5), log)
    two = ParallelAdapter(RendezvousEnv(n_agents=3, max_cycles=5), log)
    one.reset(3, None)
    two.reset(3, None)
    for _ in range(5):
        actions = {a: 1 for a in one.raw.agents}
        named = one.step(dict(actions))
        fields = two.step_fields(dict(actions))
        assert type(named) is StepOutcome
        assert type(fields) is tuple
        assert len(named) == len(fields) == len(StepOutcome._fields)
        # field by field: the whole tuples' pickles differ in their memo (shared objects)
        assert [pickle.dumps(x) for x in named] == [pickle.dumps(x) for x in fields]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    env=st.sampled_from(_PARALLEL + _MUTANTS),
    validation=st.sampled_from([None, "collect"]),
    seed=st.integers(0, 2**16),
)
def test_both_calls_build_equal_records_and_findings(
    env: Any, validation: str | None, seed: int
) -> None:
    """Through ``step_fields`` (the plain adapter) and through ``step`` (a subclass that
    overrides it with itself): the same records, pickled, and the same findings and failures."""
    log = FindingLog(Mode.COLLECT)
    checks = validation is not None
    fast = _run(ParallelAdapter(env(), log, checks=checks), validation, seed)
    named = _run(Counted(env(), log, checks=checks), validation, seed)
    assert fast == named


@pytest.mark.parametrize("validation", [None, "collect"])
def test_the_trainer_calls_step_fields_on_a_plain_adapter(validation: str | None) -> None:
    calls: list[int] = []

    class Spy(ParallelAdapter):
        def step_fields(self, actions: Any, frozen: Any = None) -> tuple[Any, ...]:
            calls.append(1)
            return super().step_fields(actions, frozen)

        def step(self, actions: Any, frozen: Any = None) -> StepOutcome:
            raise AssertionError("the trainer stepped through step()")

    adapter = Spy(RendezvousEnv(n_agents=2, max_cycles=4), FindingLog(Mode.COLLECT))
    summary = Trainer(adapter, RandomAgent(seed=0), validation=validation).run(episodes=1, seed=0)
    assert len(calls) == summary.steps == 4
