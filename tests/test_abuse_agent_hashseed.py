"""AG-7 across processes: an agent whose actions depend on ``hash()`` of a string fails.

Within one process ``hash()`` of a str is stable, so the in-process determinism run cannot see
it; the check runs the determinism run again in a second child with another ``PYTHONHASHSEED``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from marlspec.conformance.agent_rerun import hash_seeds

GRID = "marlspec.envs.references:MaskedGrid"

AGENT = '''
import os
import numpy as np

class SetOrder:
    """Explores by ``hash()`` of its ids and the iteration order of a set of strings."""

    deterministic = DETERMINISTIC

    def __init__(self, spec):
        self.names = {"stay", "up", "down", "left", "right"}

    def get_action(self, request):
        HANG
        order = list(self.names)
        actions = {}
        for agent in request.agents:
            legal = np.flatnonzero(request.infos[agent]["action_mask"])
            pick = hash(agent) + request.step + order.index("up")
            actions[agent] = int(legal[pick % len(legal)])
        return actions
'''


def _agent(tmp_path: Path, deterministic: bool = True, hang: str = "pass") -> str:
    path = tmp_path / "set_order.py"
    text = AGENT.replace("DETERMINISTIC", str(deterministic)).replace("HANG", hang)
    path.write_text(text)
    return f"{path}:SetOrder"


def _check(target: str, *args: str, hash_seed: str | None = None) -> tuple[int, dict]:
    env = dict(os.environ)
    if hash_seed is None:
        env.pop("PYTHONHASHSEED", None)
    else:
        env["PYTHONHASHSEED"] = hash_seed
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "marlspec",
            "check-agent",
            target,
            "--env",
            GRID,
            "--json",
            "-",
            "--episodes",
            "2",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert result.stdout, result.stderr
    return result.returncode, json.loads(result.stdout)


@pytest.mark.parametrize("hash_seed", [None, "0", "4294967295"])
def test_actions_that_depend_on_a_string_hash_fail_ag7(tmp_path, hash_seed):
    code, report = _check(_agent(tmp_path), hash_seed=hash_seed)
    assert code == 1
    assert {v["clause"] for v in report["violations"]} == {"AG-7"}


def test_without_the_promise_the_same_agent_passes_with_ag7_not_exercised(tmp_path):
    code, report = _check(_agent(tmp_path, deterministic=False))
    assert code == 0
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses["AG-7"] == "skip"


def test_a_hang_in_the_second_process_is_to2_and_ag7_is_not_passed(tmp_path):
    second = hash_seeds(os.environ | {"PYTHONHASHSEED": "5"})[1]
    hang = f"if os.environ.get('PYTHONHASHSEED') == {second!r}: __import__('time').sleep(600)"
    target = _agent(tmp_path, hang=hang)
    path = Path(target.rpartition(":")[0])
    text = path.read_text().replace("list(self.names)", "sorted(self.names)")
    path.write_text(text.replace("hash(agent)", "len(agent)"))  # hash-free, but for the hang
    code, report = _check(target, "--timeout", "1", hash_seed="5")
    assert code == 1
    assert {v["clause"] for v in report["violations"]} == {"TO-2"}
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses["AG-7"] != "pass"


@pytest.mark.parametrize("given", ["", "random", "0", "1", "4294967295", "9999999999", "x"])
def test_the_two_hash_seeds_always_differ(given):
    first, second = hash_seeds({"PYTHONHASHSEED": given})
    assert first != second
    assert 0 <= int(second) <= 4294967295
