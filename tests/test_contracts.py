"""Contracts are frozen: consumers cannot change what another consumer sees."""

from __future__ import annotations

import dataclasses
import pickle
from dataclasses import dataclass

import numpy as np
import pytest
from corpus import ReferenceEnv

from marlspec import Callback, Extras, StepData, Trainer
from marlspec.contracts import ReadOnlyDict, freeze


def test_step_data_fields_cannot_be_reassigned():
    data = StepData(0, 0, ("a",), {}, {}, {}, {}, {}, {}, {}, ())
    with pytest.raises(dataclasses.FrozenInstanceError):
        data.step = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    "mutate",
    [
        lambda d: d.__setitem__("k", 1),
        lambda d: d.__delitem__("a"),
        lambda d: d.pop("a"),
        lambda d: d.update(k=1),
        lambda d: d.clear(),
        lambda d: d.setdefault("k", 1),
        lambda d: d.popitem(),
    ],
)
def test_a_read_only_dict_refuses_every_mutation(mutate):
    frozen = ReadOnlyDict({"a": 1})
    with pytest.raises(TypeError, match="read-only"):
        mutate(frozen)
    assert frozen == {"a": 1}


def test_a_read_only_dict_is_still_a_dict_and_round_trips_through_pickle():
    frozen = ReadOnlyDict({"a": 1})
    assert isinstance(frozen, dict)
    again = pickle.loads(pickle.dumps(frozen))
    assert again == frozen
    assert isinstance(again, ReadOnlyDict)


def test_freeze_copies_arrays_so_the_owner_cannot_change_the_copy():
    source = np.zeros(3)
    frozen = freeze({"obs": source, "seq": [source, 1]})
    source[0] = 9.0
    assert frozen["obs"][0] == 0.0
    assert frozen["seq"][0][0] == 0.0
    assert isinstance(frozen["seq"], tuple)
    assert not frozen["obs"].flags.writeable


def test_freeze_deep_copies_unknown_objects():
    class Box:
        def __init__(self):
            self.items = [1]

    box = Box()
    frozen = freeze(box)
    box.items.append(2)
    assert frozen.items == [1]


class Zero:
    def get_action(self, request):
        return dict.fromkeys(request.agents, 0)


@dataclass(frozen=True)
class Commit:
    index: int


def test_extras_are_typed_and_keyed_by_type():
    extras = Extras([Commit(4)])
    assert extras.get(Commit) == Commit(4)
    assert extras[Commit].index == 4
    assert Commit in extras
    assert extras.get(int) is None
    with pytest.raises(KeyError, match="no extras payload of type int"):
        extras[int]


def test_extras_refuse_mutable_payloads_and_duplicates():
    @dataclass
    class Mutable:
        x: int

    with pytest.raises(TypeError, match="frozen dataclass"):
        Extras([Mutable(1)])
    with pytest.raises(ValueError, match="two extras payloads"):
        Extras([Commit(1), Commit(2)])


def test_an_env_attaches_extras_to_each_transition_without_touching_the_trainer():
    class CommittingEnv(ReferenceEnv):
        def marlspec_extras(self):
            return [Commit(self.t)]

    seen = []

    class Reader(Callback):
        def on_reset(self, data):
            seen.append(("reset", data.extras[Commit].index))

        def after_step(self, data):
            seen.append((data.step, data.extras[Commit].index))

    with Trainer(CommittingEnv, Zero(), [Reader()]) as trainer:
        trainer.run(episodes=1)
    assert seen[:3] == [("reset", 0), (0, 1), (1, 2)]
