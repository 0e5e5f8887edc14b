"""The CI gate tells the learner placements apart: ``marlspec check-agent`` passes QMIX with the
async learner (a thread) and the process learner, and fails the same agent with the sequential
learner on AG-4 (learning stalls acting), by the command a user runs.

The demo's update is real work (``DEMO_CONFIG``: a 256-unit GRU unrolled over 32 sampled
episodes: 125 to 210 ms per update on one core of this 2-core machine at load 2, up to 370 ms
when the cores are shared; the budget is 50 ms),
requested every 4 transitions from the second episode on. The default 3 episodes are needed:
check-agent injects a fault at step 2 of the second episode, so the third is the first long
episode with updates (with `--episodes 2` almost none run).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("torch")

pytestmark = pytest.mark.timeout(240)

ENV = "marlspec.envs.references:MaskedGrid"


def check_agent(target: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "marlspec", "check-agent", target, "--env", ENV, "--json", "-"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.fixture(scope="module")
def verdicts() -> dict[str, tuple[int, dict]]:
    # one after another: three checks with torch learners at once on two cores (and the other
    # xdist worker) pushed the process learner's get_action p99 to 109 ms once (AG-3, 50 ms)
    out = {}
    for mode in ("async", "process", "sequential"):
        proc = check_agent(f"marlspec.agents.qmix:make_{mode}_demo")
        stdout, stderr = proc.communicate(timeout=200)
        assert stdout, stderr
        out[mode] = (proc.returncode, json.loads(stdout))
    return out


def statuses(report: dict) -> dict[str, str]:
    return {check["name"]: check["status"] for check in report["checks"]}


def test_check_agent_passes_qmix_with_the_async_learner(verdicts):
    code, report = verdicts["async"]
    assert code == 0, report["violations"]
    assert report["verdict"] == "pass"
    assert statuses(report)["AG-4"] == "pass"
    assert statuses(report)["AG-5"] == "pass"  # pending_work() is 0 after every on_flush
    assert statuses(report)["AG-6"] == "pass"  # the learner thread is joined


def test_check_agent_passes_qmix_with_the_learner_in_its_own_process(verdicts):
    code, report = verdicts["process"]
    assert code == 0, report["violations"]
    assert report["verdict"] == "pass"
    assert statuses(report)["AG-4"] == "pass"
    assert statuses(report)["AG-5"] == "pass"
    assert statuses(report)["AG-6"] == "pass"  # the learner process and its sender are gone


def test_check_agent_fails_qmix_with_the_sequential_learner_on_ag4_only(verdicts):
    code, report = verdicts["sequential"]
    assert code == 1
    assert report["verdict"] == "fail"
    assert {v["clause"] for v in report["violations"]} == {"AG-4"}
    assert statuses(report)["AG-7"] == "pass"  # sequential is deterministic, as it declares
