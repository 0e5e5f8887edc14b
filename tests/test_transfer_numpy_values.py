"""numpy's own values in observations and infos cross to the checker, or cross as placeholders.

The checker's allowlist unpickler (``conformance.transfer.loads``) refused numpy's masked arrays
(``numpy.ma.core._mareconstruct``) and polynomials, and the child's pickler put a placeholder in
the place of Cython's ``__pyx_unpickle_SeedSequence``, so a ``Generator``, a bit generator or a
``SeedSequence`` arrived as bytes the checker could not load: a correct env with one in an info
was killed and blamed (EXC-1, "killed by marlspec: it sent an object naming ..."), 5 s of wait
per refusal. Values whose rebuilders only build data now cross as themselves; what stays refused
(a ufunc, ``finfo``, ``iinfo``, an ``ndindex`` iterator: a callable, or a cached object a crafted
state would rewrite) crosses as a placeholder like any value the checker does not load.
"""

from __future__ import annotations

import collections
import json
import pickle
import textwrap
import time

import numpy as np
import pytest
from cli_run import marlspec

from marlspec.conformance.remote import EnvHost
from marlspec.conformance.transfer import ForeignObject, Unpicklable, loads, transferable_bytes
from marlspec.errors import EnvCrashed

pytestmark = pytest.mark.timeout(300)


def _plain(value):
    """``value`` with its arrays as lists (comparable with ``==``)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def _held(value):
    """What ``value`` holds, comparable with ``==``."""
    if isinstance(value, np.ma.core.MaskedConstant):
        return "masked" if value is np.ma.masked else "another masked constant"
    if isinstance(value, np.ma.MaskedArray):
        return value.data.tolist(), np.ma.getmaskarray(value).tolist(), value.fill_value
    if isinstance(value, np.random.Generator):
        return _plain(value.bit_generator.state)
    if isinstance(value, np.random.RandomState):
        return _plain(value.get_state(legacy=False))
    if isinstance(value, np.random.BitGenerator):
        return _plain(value.state)
    if isinstance(value, np.random.SeedSequence):
        return value.entropy, value.spawn_key, value.pool_size, value.n_children_spawned
    if isinstance(value, np.polynomial.polynomial.ABCPolyBase):
        return value.coef.tolist(), value.domain.tolist(), value.window.tolist(), value.symbol
    raise AssertionError(f"no comparison for {type(value).__name__}")


def _same(loaded, value) -> bool:
    return _held(loaded) == _held(value)


CROSSING = [
    np.ma.masked_array([1.0, 2.0, 3.0], mask=[False, True, False]),
    np.ma.masked_array([(1, 2.0)], dtype=[("a", "i4"), ("b", "f8")])[0],  # an mvoid
    np.ma.masked,
    np.polynomial.Polynomial([1.0, 2.0]),
    np.polynomial.Chebyshev([0.5, -1.0], domain=[0, 2]),
    np.random.default_rng(3),
    np.random.PCG64(4),
    np.random.MT19937(5),
    np.random.SeedSequence(6),
    np.random.RandomState(7),
]


@pytest.mark.parametrize("value", CROSSING, ids=lambda v: type(v).__name__)
def test_numpys_data_values_cross_as_themselves(value):
    loaded = loads(transferable_bytes({"x": value}))["x"]
    assert type(loaded) is type(value)
    assert _same(loaded, value)
    assert _same(loads(pickle.dumps(value, protocol=5)), value)  # as plain pickle writes them


@pytest.mark.parametrize(
    "value",
    [np.add, np.finfo(np.float32), np.iinfo(np.int16), np.ndindex(2, 3)],
    ids=lambda v: type(v).__name__,
)
def test_what_stays_refused_crosses_as_a_placeholder_never_a_refusal(value):
    with pytest.raises(ForeignObject):  # the checker still refuses them when sent as they are
        loads(pickle.dumps(value, protocol=5))
    loaded = loads(transferable_bytes({"x": value, "kept": np.arange(3)}))
    assert isinstance(loaded["x"], Unpicklable)
    assert (loaded["kept"] == np.arange(3)).all()


def test_a_value_whose_rebuild_would_call_a_placeholder_is_a_placeholder_itself():
    # the defaultdict's factory (a lambda) is a placeholder: defaultdict(placeholder) raised
    # TypeError in the checker, and the env was killed for bytes that are not a message
    counts = collections.defaultdict(lambda: 0, {"hits": 3})
    loaded = loads(transferable_bytes({"x": counts, "plain": collections.defaultdict(int)}))
    assert loaded["x"] == Unpicklable("collections.defaultdict", loaded["x"].digest)
    assert type(loaded["plain"]) is collections.defaultdict  # a factory that crosses: as is


ENVS = """
import collections
import numpy as np
from marlspec.envs.references import MaskedGrid


class _WithInfo(MaskedGrid):
    def extra(self):
        raise NotImplementedError

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        return obs, {a: {**i, "x": self.extra()} for a, i in infos.items()}

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        return obs, rewards, terms, truncs, {a: {**i, "x": self.extra()} for a, i in infos.items()}


class MaskedInfo(_WithInfo):
    def extra(self):  # a lidar scan with its out-of-range beams masked
        return np.ma.masked_array([1.0, 2.0, 3.0], mask=[False, True, False])


class PolyInfo(_WithInfo):
    def extra(self):
        return np.polynomial.Polynomial([1.0, 2.0])


class GeneratorInfo(_WithInfo):
    def extra(self):
        return {"rng": np.random.default_rng(0), "seeds": np.random.SeedSequence(1)}


class UfuncInfo(_WithInfo):
    def extra(self):
        return {"reduce_with": np.add, "limits": np.finfo(np.float32), "cells": np.ndindex(2)}


class CounterInfo(_WithInfo):
    def extra(self):
        return collections.defaultdict(lambda: 0, {"hits": 1})
"""

BYPASS = """
import marlspec.conformance.transfer as transfer
transfer._safe = lambda value: True  # the child's courtesy pickler, switched off


class Bypassing(UfuncInfo):
    pass
"""


@pytest.fixture(scope="module")
def envs(tmp_path_factory: pytest.TempPathFactory):
    where = tmp_path_factory.mktemp("numpy_values")
    (where / "values.py").write_text(textwrap.dedent(ENVS), encoding="utf-8")
    (where / "bypass.py").write_text(
        "from values import *\n" + textwrap.dedent(BYPASS), encoding="utf-8"
    )
    return where


@pytest.mark.parametrize("name", ["MaskedInfo", "PolyInfo", "UfuncInfo", "CounterInfo"])
def test_a_correct_env_with_numpy_values_in_its_infos_passes(envs, name):
    out = marlspec("check", f"values.py:{name}", "--json", "-", cwd=envs)
    assert out.returncode == 0, out.stderr[-2000:]  # was 1: EXC-1, the env "killed by marlspec"
    report = json.loads(out.stdout)
    assert report["violations"] == []


def test_generators_in_an_info_reach_the_checker_as_generators(envs, monkeypatch):
    # (a whole check of such an env fails DET-1: checks.compare tells two generators apart by
    # identity, whatever their states)
    monkeypatch.chdir(envs)
    with EnvHost(str(envs / "values.py") + ":GeneratorInfo", timeout=30) as host:
        info = host.make().reset(0, None).infos["agent_0"]
    assert isinstance(info["x"]["rng"], np.random.Generator)
    assert _same(info["x"]["rng"], np.random.default_rng(0))
    assert _same(info["x"]["seeds"], np.random.SeedSequence(1))


def test_a_value_sent_past_the_childs_pickler_is_said_to_be_untransferable(envs):
    out = marlspec("check", "bypass.py:Bypassing", "--json", "-", "--timeout", "5", cwd=envs)
    assert out.returncode == 1, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert {v["clause"] for v in report["violations"]} == {"EXC-1"}
    message = report["violations"][0]["message"]
    assert "not transferable" in message
    assert "numpy.add" in message
    assert "died" not in message  # was "the env process died during reset() (killed by ...)"


def test_a_refused_value_ends_its_call_at_once(envs, monkeypatch):
    # the refusal waited 5 s for the env's process to exit by itself, which it never does
    monkeypatch.chdir(envs)
    with EnvHost(str(envs / "bypass.py") + ":Bypassing", timeout=30) as host:
        adapter = host.make()
        started = time.monotonic()
        with pytest.raises(EnvCrashed, match="not transferable"):
            adapter.reset(0, None)
        assert time.monotonic() - started < 4.0
