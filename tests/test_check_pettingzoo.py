"""``check_env`` against the real world: PettingZoo's own butterfly, classic and sisl envs.

A correct env passes; an env with a bug confirmed by hand (``docs/findings.md``, with a plain
PettingZoo reproducer) fails with exactly that clause. Each env is checked with a small profile,
in its own interpreter, two at a time (``verdicts``, once per module). The slowest envs are left
to ``scripts/check_pettingzoo.py``, which runs the quick profile on all of them; an env whose
extra is not installed is skipped with the import error.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from marlspec.conformance import Profile

ROOT = Path(__file__).resolve().parent.parent


def _load_sweep() -> Any:
    """``scripts/check_pettingzoo.py``: the env list and the known findings live there."""
    spec = importlib.util.spec_from_file_location(
        "check_pettingzoo", ROOT / "scripts" / "check_pettingzoo.py"
    )
    if spec is None or spec.loader is None:
        raise ImportError("scripts/check_pettingzoo.py cannot be loaded")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


sweep = _load_sweep()

pytestmark = [
    pytest.mark.timeout(300),
    # Box2D's SWIG bindings and pygame warn on import; missing_dependency() imports them here.
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    pytest.mark.filterwarnings("ignore::UserWarning"),
]

SMALL = Profile(examples=2, episodes=2, max_steps=200, drawn_steps=8, det_episodes=1)

SLOW: dict[str, str] = {
    "butterfly.pistonball": "20 agents with (457, 120, 3) image observations: "
    "43 s with the small profile (pass), 151 s with the quick one, since a marlspec bug was fixed "
    "(test_the_quick_profile_finishes_on_a_correct_env_with_many_agents)",
    "sisl.pursuit": "8 pursuers, 500-step episodes: 50 s with the small profile "
    "(pass), 173 s with the quick one, on 2 busy cores",
}
"""Env families left to ``scripts/check_pettingzoo.py`` (quick profile): this file stays short."""

ENVS = sweep.pettingzoo_envs()

RUNNER = """
import sys
from pathlib import Path
from marlspec.conformance import Profile, check_env
profile = Profile(*map(int, sys.argv[3:8]))
Path(sys.argv[2]).write_text(check_env(sys.argv[1], profile=profile, seed=0).dumps())
"""
"""Writes the report to a file: what an env prints on import never mixes with it."""


@dataclass(frozen=True)
class Outcome:
    report: dict[str, Any] | None
    skipped: str | None = None
    error: str = ""

    def clauses(self, key: str) -> set[str]:
        assert self.report is not None, self.error
        return {f["clause"] for f in self.report[key]}


def run_check(module: str, work: Path) -> Outcome:
    missing = sweep.missing_dependency(module)
    if missing is not None:
        return Outcome(None, skipped=f"{module} is not installed here ({missing})")
    out = work / f"{module}.json"
    fields = (SMALL.examples, SMALL.episodes, SMALL.max_steps, SMALL.drawn_steps)
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER, module, str(out), *map(str, (*fields, SMALL.det_episodes))],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    if proc.returncode != 0 or not out.exists():
        return Outcome(None, error=f"exit {proc.returncode}: {proc.stderr[-2000:]}")
    return Outcome(json.loads(out.read_text()))


@pytest.fixture(scope="module")
def verdicts(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[dict[str, Outcome]]:
    """Every env this session selected, checked two at a time (one per core)."""
    wanted = sorted(
        {
            item.callspec.params["module"]
            for item in request.session.items
            if getattr(item, "module", None) is request.module
            and "module" in getattr(getattr(item, "callspec", None), "params", {})
            and sweep.family(item.callspec.params["module"]) not in SLOW
        }
    )
    work = tmp_path_factory.mktemp("pettingzoo")
    with ThreadPoolExecutor(max_workers=2) as pool:
        yield dict(zip(wanted, pool.map(lambda m: run_check(m, work), wanted), strict=True))


def _params() -> list[Any]:
    return [
        pytest.param(m, id=m.removeprefix("pettingzoo."))
        if sweep.family(m) not in SLOW
        else pytest.param(
            m, id=m.removeprefix("pettingzoo."), marks=pytest.mark.skip(SLOW[sweep.family(m)])
        )
        for m in ENVS
    ]


# -- the list of envs ----------------------------------------------------------------------


def test_the_walk_finds_envs_of_every_family():
    for family in sweep.FAMILIES:
        assert any(m.startswith(f"pettingzoo.{family}.") for m in ENVS), family
    assert "pettingzoo.classic.rps_v2" in ENVS


def test_every_known_finding_and_slow_env_names_an_env_family_that_exists():
    families = {sweep.family(m) for m in ENVS}
    assert set(sweep.KNOWN_FINDINGS) <= families
    assert set(SLOW) <= families


def test_a_new_version_of_an_env_gets_its_familys_verdict():
    assert sweep.expected_clause("pettingzoo.sisl.multiwalker_v10") == "EXC-1"
    assert sweep.expected_clause("pettingzoo.sisl.multiwalker_v109") == "EXC-1"
    assert sweep.unexpected("pettingzoo.sisl.multiwalker_v109", "fail", ["EXC-1"]) is None
    assert sweep.expected_clause("pettingzoo.classic.go_v7") is None
    assert sweep.unexpected("pettingzoo.classic.go_v7", "pass", []) is None


def test_a_new_version_that_changes_the_verdict_is_reported_with_what_changed():
    fixed = sweep.unexpected("pettingzoo.sisl.multiwalker_v11", "pass", [])
    assert fixed is not None
    assert "expected fail EXC-1" in fixed
    assert "v11 no longer fails EXC-1" in fixed
    assert sweep.KNOWN_FINDINGS["sisl.multiwalker"].confirmed in fixed
    more = sweep.unexpected(
        "pettingzoo.butterfly.knights_archers_zombies_v12", "fail", ["DET-2", "TC-3"]
    )
    assert more is not None
    assert "fails TC-3 besides DET-2" in more
    broken = sweep.unexpected("pettingzoo.classic.go_v7", "fail", ["SP-4"])
    assert broken is not None
    assert "expected pass" in broken
    assert "got fail SP-4" in broken


# -- verdicts ------------------------------------------------------------------------------


@pytest.mark.parametrize("module", _params())
def test_each_pettingzoo_env_gets_its_established_verdict(verdicts, module):
    outcome = verdicts[module]
    if outcome.skipped:
        pytest.skip(outcome.skipped)
    assert outcome.report is not None, outcome.error
    failed = sorted(outcome.clauses("violations"))
    problem = sweep.unexpected(module, outcome.report["verdict"], failed)
    assert problem is None, f"{problem}\n{outcome.report['violations']}"


# -- the hand-made reproducers of docs/findings.md -----------------------------------------

FINDINGS = ROOT / "docs" / "findings.md"
REPRODUCER = re.compile(
    r"^```py\n(.*?)^```\n\nprints\n\n```text\n(.*?)^```$", re.MULTILINE | re.DOTALL
)
"""A plain-PettingZoo reproducer (a ``py`` block) and the ``text`` block of what it prints."""


def reproducers() -> list[Any]:
    found = REPRODUCER.findall(FINDINGS.read_text("utf-8"))
    return [pytest.param(code, out, id=f"findings-{n}") for n, (code, out) in enumerate(found, 1)]


def test_findings_md_has_a_reproducer_for_each_finding():
    assert len(reproducers()) == len(sweep.KNOWN_FINDINGS) + 1  # and hanabi's SP-5


@pytest.mark.parametrize(("code", "expected"), reproducers())
def test_each_reproducer_in_findings_md_still_shows_its_bug(code, expected, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env={**os.environ, "PYGAME_HIDE_SUPPORT_PROMPT": "1"},
    )
    last = (proc.stderr.strip().splitlines() or [""])[-1]
    if proc.returncode != 0 and last.startswith(("ModuleNotFoundError", "ImportError")):
        pytest.skip(f"the env is not installed here ({last})")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == expected.strip(), (
        "the reproducer no longer prints what docs/findings.md says: if PettingZoo fixed the "
        "bug, update docs/findings.md and KNOWN_FINDINGS in scripts/check_pettingzoo.py"
    )


# -- marlspec bugs the sweep turned up, now fixed: each test pins its fix ------------------

STATE_RAISES = '''
import functools
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class StateRaises(ParallelEnv):
    """Correct except that state() raises once an agent has left (multiwalker_v10's bug)."""

    metadata = {"name": "state_raises_v0"}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []
        self.t = 0

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(0.0, 9.0, shape=(1,), dtype=np.float32)

    @functools.cache
    def action_space(self, agent):
        return spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return {a: np.zeros(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() before reset()")
        self.t += 1
        obs = {a: np.full(1, self.t, np.float32) for a in self.agents}
        terms = {a: self.t >= 2 for a in self.agents}
        self.agents = [a for a in self.agents if not terms[a]]
        return obs, dict.fromkeys(obs, 0.0), terms, dict.fromkeys(obs, False), {a: {} for a in obs}

    def state(self):
        if self.t >= 2:
            raise AttributeError("'NoneType' object has no attribute 'position'")
        return np.zeros(2, np.float32)
'''


def test_an_exception_in_state_is_reported_as_raised_by_state(tmp_path):
    from marlspec.conformance import check_env

    env_file = tmp_path / "state_raises.py"
    env_file.write_text(STATE_RAISES)
    tiny = Profile(examples=1, episodes=1, max_steps=5, drawn_steps=2, det_episodes=1)
    report = check_env(f"{env_file}:StateRaises", profile=tiny, seed=0)
    exc = [f for f in report.violations if f.clause == "EXC-1"]
    assert exc, report.findings
    assert "state()" in exc[0].message, exc[0].message


def test_a_game_without_randomness_is_not_warned_that_seeds_do_not_matter():
    from marlspec.conformance import check_env

    tiny = Profile(examples=1, episodes=1, max_steps=20, drawn_steps=4, det_episodes=1)
    report = check_env("pettingzoo.classic.tictactoe_v3", profile=tiny, seed=0, strict=True)
    assert "DET-3" not in {f.clause for f in report.findings}
    assert report.verdict == "pass"


MANY_AGENTS = '''
import functools
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class ManyAgents(ParallelEnv):
    """Correct: 40 agents with a Box(1,) action each, all truncated after 30 steps."""

    metadata = {"name": "many_agents_v0"}

    def __init__(self):
        self.possible_agents = [f"a{i}" for i in range(40)]
        self.agents = []
        self.t = 0

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    @functools.cache
    def action_space(self, agent):
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        self.agents, self.t = list(self.possible_agents), 0
        obs = {a: self.rng.uniform(-1, 1, 1).astype(np.float32) for a in self.agents}
        return obs, {a: {} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() before reset()")
        self.t += 1
        obs = {a: np.asarray(actions[a], np.float32) for a in self.agents}
        truncs = dict.fromkeys(self.agents, self.t >= 30)
        self.agents = [] if self.t >= 30 else self.agents
        return obs, dict.fromkeys(obs, 0.0), dict.fromkeys(obs, False), truncs, {a: {} for a in obs}
'''


def test_the_quick_profile_finishes_on_a_correct_env_with_many_agents(tmp_path):
    env_file = tmp_path / "many_agents.py"
    env_file.write_text(MANY_AGENTS)
    out = tmp_path / "report.json"
    proc = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{env_file}:ManyAgents", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,  # the drawn-scalar budget keeps it to seconds
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(out.read_text())["verdict"] == "pass"
