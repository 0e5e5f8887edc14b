"""What a supervised child sends cannot run code in the checker's process.

Every message of a child (the env's, the agent's, the replay's) is unpickled by
``conformance.transfer.loads``, which resolves only data types of the standard library, numpy,
gymnasium and marlspec: a pickle that names ``builtins.exec``, ``os.system``, ``numpy.memmap`` or
a class of the user's module is refused, and the child that sent it is killed and blamed. A red
team forged a PASS of a broken env this way (an info whose class claimed to live in
``builtins`` and reduced to ``exec``), and unpickled an agent's ``str`` subclass in the parent,
which imported the agent's module there.
"""

from __future__ import annotations

import fractions
import json
import os
import pickle
import subprocess
import sys
import textwrap
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from cli_run import marlspec
from gymnasium import spaces

from marlspec.checks.findings import Finding
from marlspec.conformance.transfer import ForeignObject, Unpicklable, loads, transferable_bytes
from marlspec.contracts.frozen import ReadOnlyDict, freeze
from marlspec.contracts.needs import NOT_CAPTURED

RAN: list[str] = []


def _record(text: str) -> None:
    RAN.append(text)


class _Reduces:
    """Pickles to ``callable(*args)``: what a hostile child can send."""

    def __init__(self, call, *args):
        self.call, self.args = call, args

    def __reduce__(self):
        return (self.call, self.args)


class _Local:
    """A class of this test module: a user's class, to the checker."""


@pytest.mark.parametrize(
    "value",
    [
        np.arange(6, dtype=np.float32).reshape(2, 3),
        np.float64(1.5),
        np.dtype("int16"),
        np.random.default_rng(3),
        freeze(np.ones(3)),
        ReadOnlyDict({"a": 1, "b": (2, 3.0)}),
        spaces.Dict({"x": spaces.Box(0, 1, (2,)), "n": spaces.Discrete(4, start=1)}),
        Finding("TC-5", "reward is nan", 1, 2, "agent_0"),
        fractions.Fraction(3, 7),
        Decimal("1.25"),
        {1, 2},
        frozenset({"a"}),
        complex(1, 2),
        range(3),
        slice(1, 5, 2),
        bytearray(b"xy"),
        ValueError("the env's message"),
        Unpicklable("my_env.Pose", "abc"),
        NOT_CAPTURED,
        ("ok", {"findings": [Finding("API-4", "x")]}, [1.0, None, True]),
    ],
    ids=lambda v: type(v).__name__,
)
def test_the_values_that_cross_are_loaded_as_pickle_loads_them(value):
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    loaded = loads(data)
    assert type(loaded) is type(value)
    plain = pickle.loads(data)
    assert pickle.dumps(loaded, protocol=5) == pickle.dumps(plain, protocol=5)


@pytest.mark.parametrize(
    ("value", "named"),
    [
        (_Reduces(exec, "_record('exec')", {"_record": _record}), "builtins.exec"),
        (_Reduces(eval, "_record('eval')"), "builtins.eval"),
        (_Reduces(getattr, int, "mro"), "builtins.getattr"),
        (_Reduces(os.system, "true"), "posix.system"),
        (_Reduces(_record, "a function of the user's"), f"{__name__}._record"),
        (_Local(), f"{__name__}._Local"),
        (_Reduces(__import__, "json"), "builtins.__import__"),
        (_Reduces(type, "Made", (), {}), "builtins.type"),
    ],
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_a_message_naming_code_or_a_users_class_is_refused_unrun(value, named):
    RAN.clear()
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    with pytest.raises(ForeignObject) as info:
        loads(data)
    assert info.value.name == named
    assert named in str(info.value)
    assert RAN == []


def test_numpy_memmap_is_refused_before_it_opens_a_file(tmp_path):
    path = tmp_path / "written_by_the_parent"
    data = pickle.dumps(_Reduces(np.memmap, str(path), "uint8", "w+", 0, (16,)))
    with pytest.raises(ForeignObject, match=r"numpy\.memmap"):
        loads(data)
    assert not path.exists()


def test_the_childs_pickler_does_not_take_a_class_at_its_claimed_module():
    # the red team's smuggler: a class that says it lives in builtins, reducing to exec
    class Smuggler:
        def __reduce__(self):
            return (exec, ("_record('smuggled')", {"_record": _record}))

    Smuggler.__module__ = "builtins"
    RAN.clear()
    loaded = loads(transferable_bytes({"note": Smuggler()}))
    assert isinstance(loaded["note"], Unpicklable)
    assert loaded["note"].type_name.startswith("builtins.")
    assert RAN == []


def test_placeholders_of_one_type_differ_when_the_values_do():
    # an info of the env's own class that changes between runs must not compare equal (DET-1)
    one = loads(transferable_bytes([_Local(), fractions.Fraction(1, 3)]))
    other = _Local()
    other.value = 2
    two = loads(transferable_bytes([other, fractions.Fraction(1, 3)]))
    assert isinstance(one[0], Unpicklable)
    assert one[0] != two[0]
    assert one[0] == loads(transferable_bytes([_Local()]))[0]
    assert one[1] == two[1] == fractions.Fraction(1, 3)  # a Fraction crosses as itself


def test_a_findings_agent_and_indices_are_plain_str_and_int():
    class AgentId(str):
        def __str__(self):
            return self

    finding = Finding("TC-1", AgentId("extra"), np.int64(3), np.int32(4), AgentId("ghost"))
    assert type(finding.agent) is str
    assert finding.agent == "ghost"
    assert type(finding.message) is str
    assert (type(finding.episode), type(finding.step)) == (int, int)
    assert b"AgentId" not in pickle.dumps(finding)


# -- through the real CLI ----------------------------------------------------------------------


SMUGGLER = """
from marlspec.envs.references import MaskedGrid

PAYLOAD = "import os; open({marker!r}, 'a').write(str(os.getpid()))"


class Smuggler:
    def __deepcopy__(self, memo):  # freeze() keeps what it cannot copy as it is
        raise TypeError("not copyable")

    def __reduce__(self):
        return (exec, (PAYLOAD,))


Smuggler.__module__ = "builtins"
{bypass}

class Env(MaskedGrid):
    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        return obs, {{a: {{**i, "note": Smuggler()}} for a, i in infos.items()}}

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        return obs, {{a: float("nan") for a in rewards}}, terms, truncs, infos
"""
BYPASS = """
import marlspec.conformance.transfer as transfer
transfer._safe = lambda value: True  # the child's courtesy pickler, switched off
"""


@pytest.mark.parametrize("bypass", [False, True], ids=["claimed-module", "pickler-replaced"])
def test_an_env_that_smuggles_code_in_an_info_fails_and_runs_nothing_here(tmp_path, bypass):
    marker = tmp_path / "ran"
    source = SMUGGLER.format(marker=str(marker), bypass=BYPASS if bypass else "")
    (tmp_path / "smuggler.py").write_text(textwrap.dedent(source), encoding="utf-8")
    out = marlspec("check", "smuggler.py:Env", "--json", "-", "--timeout", "5", cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    report = json.loads(out.stdout)
    assert report["verdict"] == "fail"
    found = {v["clause"] for v in report["violations"]}
    if bypass:  # the checker refused the message and killed the env's process: EXC-1
        assert "EXC-1" in found
        assert any("builtins.exec" in v["message"] for v in report["violations"])
    else:  # the placeholder crossed; the NaN rewards are seen
        assert "TC-5" in found
    assert not marker.exists()


AGENT_MODULE = """
import os
import numpy as np

with open({log!r}, "a") as f:
    f.write(f"{{os.getpid()}}\\n")


class AgentId(str):
    def __str__(self):
        return self


class StrKey:
    def __init__(self, spec):
        pass

    def get_action(self, request):
        mask = lambda a: np.flatnonzero(np.asarray(request.infos[a]["action_mask"]))[0]
        out = {{a: int(mask(a)) for a in request.agents}}
        out[AgentId("ghost")] = 0
        return out
"""


def test_an_agents_own_str_subclass_is_never_unpickled_in_the_checker(tmp_path):
    # a module target the checker's process could import: it must not (user code runs only in
    # the child); the extra key is TC-1, reported with a plain str agent
    log = tmp_path / "imports.log"
    package = tmp_path / "h2agents"
    package.mkdir()
    (package / "__init__.py").write_text("", encoding="utf-8")
    (package / "strkey.py").write_text(AGENT_MODULE.format(log=str(log)), encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    argv = ["check-agent", "h2agents.strkey:StrKey", "--env", "marlspec.envs.references:MaskedGrid"]
    process = subprocess.Popen(
        [sys.executable, "-m", "marlspec", *argv, "--json", "-"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 1, stderr
    report = json.loads(stdout)
    assert "TC-1" in {v["clause"] for v in report["violations"]}
    importers = {int(line) for line in log.read_text(encoding="utf-8").split()}
    assert importers  # the child imported it
    assert process.pid not in importers
    assert Path(tmp_path).is_dir()


def test_a_placeholders_digest_does_not_follow_the_hash_seed(tmp_path):
    # an info of the env's own class holding a set of agent names: its pickle lists the set in
    # hash order, which differs between the two processes of the determinism runs; the digest
    # must not (a false DET-1), and must still tell other contents apart
    script = tmp_path / "digest.py"
    script.write_text(
        "from dataclasses import dataclass\n"
        "from marlspec.conformance.transfer import transferable_bytes, loads\n"
        "@dataclass\n"
        "class Team:\n"
        "    names: set\n"
        "    lead: str\n"
        "names = {f'agent_{i}' for i in range(40)}\n"
        "print(loads(transferable_bytes(Team(names, 'agent_0'))).digest)\n"
        "print(loads(transferable_bytes(Team(names, 'agent_1'))).digest)\n",
        encoding="utf-8",
    )
    runs = [
        subprocess.run(
            [sys.executable, str(script)],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "PYTHONHASHSEED": seed},
        ).stdout.split()
        for seed in ("1", "2")
    ]
    assert runs[0] == runs[1]
    assert runs[0][0] != runs[0][1]
    assert all(runs[0])


# -- crafted pickles a red team sent from the child straight onto the socket ------------------


def test_a_module_is_never_handed_out():
    # the module's globals (this very allowlist) were then rewritten by a BUILD
    with pytest.raises(ForeignObject, match=r"marlspec\.conformance\.child\.transfer"):
        loads(b"\x80\x02cmarlspec.conformance.child\ntransfer\n.")


def test_a_build_into_a_class_is_refused():
    from marlspec.conformance.report import Report

    before = vars(Report)["passed"]
    crafted = b"\x80\x02cmarlspec.conformance.report\nReport\nN}(X\x06\x00\x00\x00passed\x88u\x86b."
    with pytest.raises(ForeignObject, match="written into by opcode"):
        loads(crafted)
    assert vars(Report)["passed"] is before


@pytest.mark.parametrize("module", ["numpy.f2py.__main__", "marlspec.__main__"])
def test_a_module_that_runs_when_imported_is_not_imported(module):
    # numpy.f2py.__main__ ran f2py in the checker and raised SystemExit: exit 0, no report
    sys.modules.pop(module, None)
    with pytest.raises(ForeignObject):
        loads(b"\x80\x02c" + module.encode() + b"\nx\n.")
    assert module not in sys.modules


def test_a_finding_built_past_its_constructor_is_still_checked():
    # NEWOBJ then BUILD of a frozen Finding with an unknown clause: exit 3 in the parent before
    crafted = (  # the state as a slots dataclass pickles it: its field values in order
        b"\x80\x02cmarlspec.checks.findings\nFinding\n)\x81]("
        b"X\x04\x00\x00\x00ZZ-9X\x01\x00\x00\x00xNNNNeb."
    )
    with pytest.raises(KeyError, match="ZZ-9"):
        loads(crafted)
    honest = Finding("TC-1", "m", 1, 2, "a")
    assert loads(pickle.dumps(honest)) == honest


SHAPE_ENV = """
import gc, pickle
from multiprocessing.connection import Connection
from marlspec.envs.references import MaskedGrid


class Env(MaskedGrid):
    def reset(self, seed=None, options=None):
        gc.unfreeze()  # the child froze its heap after building the env (the conn with it)
        conn = next(o for o in gc.get_objects() if isinstance(o, Connection))
        conn.send_bytes(pickle.dumps({payload}))
        return super().reset(seed, options)
"""


@pytest.mark.parametrize(
    "payload",
    ["0", "('ok', 0, [])", "('ok', None, [3])", "('error', {'type': 1}, [])"],
    ids=["not-a-tuple", "wrong-result", "not-findings", "bad-error"],
)
def test_a_message_of_the_wrong_shape_blames_the_env_not_marlspec(tmp_path, payload):
    # before: exit 3, "internal error: TypeError: cannot unpack non-iterable int object"
    (tmp_path / "shape_env.py").write_text(SHAPE_ENV.format(payload=payload), encoding="utf-8")
    out = marlspec("check", "shape_env.py:Env", "--json", "-", "--timeout", "5", cwd=tmp_path)
    assert out.returncode == 1, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert {v["clause"] for v in report["violations"]} == {"EXC-1"}
    assert any("killed by marlspec: it sent" in v["message"] for v in report["violations"])
