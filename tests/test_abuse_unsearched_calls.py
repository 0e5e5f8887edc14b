"""An env that misbehaves only in a call outside the search's runs still fails the check.

Besides the runs the search draws, ``marlspec check`` builds instances (one per run, one for the
API-7 probe) and runs the determinism comparison. A hang, crash or exception there used to be
dropped ("reported by the other phase"), so an env whose second instance hangs in its
constructor, or whose reset hangs for the one seed only the determinism runs use, was certified
PASS with DET "not exercised". Each case is a real env target checked through the real CLI;
the verdict, the JSON and the exit code must agree on the failure.
"""

from __future__ import annotations

import json
import re
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

from cli_run import marlspec

HEADER = "import time\nfrom marlspec.envs.references import MaskedGrid\n\nBUILT = []\n\n"


HANGS_ON_THE_FIFTH_RESET = """
class Env(MaskedGrid):
    def reset(self, seed=None, options=None):
        self.resets = getattr(self, "resets", 0) + 1
        if self.resets == 5:  # the quick search resets each instance twice
            time.sleep(1000)
        return super().reset(seed=seed, options=options)
"""
"""An env whose reset hangs on an instance's fifth reset: only the determinism runs reach it."""


def target(tmp_path: Path, body: str) -> str:
    (tmp_path / "unsearched.py").write_text(HEADER + textwrap.dedent(body))
    return "unsearched.py:Env"


def check(tmp_path: Path, name: str, *options: str) -> tuple[int, dict[str, object]]:
    out = marlspec("check", name, "--json", "-", *options, cwd=tmp_path, timeout=300)
    assert out.returncode in (0, 1), out.stderr
    report = json.loads(out.stdout)
    assert report["verdict"] == ("pass" if out.returncode == 0 else "fail")
    return out.returncode, report


def violations(report: dict[str, object]) -> list[tuple[str, str]]:
    found = report["violations"]
    assert isinstance(found, list)
    return [(v["clause"], v["message"]) for v in found]


def reported(found: list[tuple[str, str]], clause: str, *parts: str) -> bool:
    """Whether one violation of ``clause`` says every one of ``parts``."""
    return any(c == clause and all(p in m for p in parts) for c, m in found)


def test_an_env_whose_second_instance_hangs_in_its_constructor_fails_to_1(tmp_path):
    # every child process builds one instance fine (the check's load), then hangs: each hang
    # kills the child, so the next child builds one again -- a flaky-looking hang, still a hang
    name = target(
        tmp_path,
        """
        class Env(MaskedGrid):
            def __init__(self):
                if BUILT:
                    time.sleep(1000)
                BUILT.append(1)
                super().__init__()
        """,
    )
    code, report = check(tmp_path, name, "--timeout", "1", "--build-timeout", "2")
    assert code == 1
    found = violations(report)
    assert reported(found, "TO-1", "did not return within"), found
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses["TO-1"] == "fail"


def test_an_env_whose_later_instances_raise_in_the_constructor_fails_exc_1(tmp_path):
    name = target(
        tmp_path,
        """
        class Env(MaskedGrid):
            def __init__(self):
                if len(BUILT) >= 2:  # the load's instance and the API-7 probe's are fine
                    raise RuntimeError("no more instances")
                BUILT.append(1)
                super().__init__()
        """,
    )
    code, report = check(tmp_path, name, "--timeout", "5")
    assert code == 1
    found = violations(report)
    assert reported(found, "EXC-1", "no more instances", "building a fresh instance"), found


def test_a_reset_that_hangs_only_in_the_determinism_runs_fails_to_1(tmp_path):
    # the quick profile's search runs two episodes on each fresh instance; the determinism
    # runs reset instance B three times two (DET-1, DET-2, then DET-3's other seed)
    name = target(tmp_path, HANGS_ON_THE_FIFTH_RESET)
    code, report = check(tmp_path, name, "--timeout", "2")
    assert code == 1
    found = violations(report)
    assert reported(found, "TO-1", "in the determinism runs"), found


def test_a_correct_masked_env_passes_and_its_determinism_is_judged(tmp_path):
    # the DET-3 run replays the script under another seed, where MaskedGrid refuses a masked
    # move (ValueError): that leaves DET-3 unjudged, and DET-1 and DET-2 judged (they were all
    # skipped before)
    name = target(tmp_path, "class Env(MaskedGrid):\n    pass\n")
    code, report = check(tmp_path, name)
    assert code == 0, violations(report)
    assert report["coverage"]["determinism"]
    statuses = {c["name"]: (c["status"], c["detail"]) for c in report["checks"]}
    assert statuses["DET-1"][0] == statuses["DET-2"][0] == "pass"
    status, detail = statuses["DET-3"]
    assert status == "skip"
    # the seed is the replayed script's + 7919 (the script is the search's most varied passing run)
    assert re.fullmatch(
        r"not exercised: the run with seed \d+ raised ValueError \(the replayed actions need "
        r"not be valid under another seed\)",
        detail,
    ), detail


def test_the_junit_file_agrees_with_the_exit_code_on_a_hang_outside_the_runs(tmp_path):
    name = target(tmp_path, HANGS_ON_THE_FIFTH_RESET)
    junit = tmp_path / "junit.xml"
    out = marlspec(
        "check", name, "--timeout", "2", "--junit", str(junit), cwd=tmp_path, timeout=300
    )
    assert out.returncode == 1, out.stderr
    root = ET.parse(junit).getroot()
    assert int(root.attrib["failures"]) >= 1
    failed = [
        case.attrib["name"] for case in root.iter("testcase") if case.find("failure") is not None
    ]
    assert any("TO-1" in name for name in failed), failed


def test_an_attribute_that_hangs_when_marlspec_looks_for_a_generator_leaves_det_3_unjudged(
    tmp_path,
):
    # the seeds change nothing (reset re-seeds with 0), so the check looks inside instance B for
    # a random generator, through env.unwrapped: a property that hangs there is marlspec's
    # reading, not an env call, so it is no finding, and DET-1 and DET-2 stay judged
    envs = Path(__file__).resolve().parent.parent / "conformance" / "envs"
    (tmp_path / "blind.py").write_text(
        "import sys, time\n"
        f"sys.path.insert(0, {str(envs)!r})\n"
        "from reference import ReferenceEnv\n\n\n"
        "class Env(ReferenceEnv):\n"
        "    resets = 0\n\n"
        "    def reset(self, seed=None, options=None):\n"
        "        self.resets += 1\n"
        "        return super().reset(seed=0, options=options)\n\n"
        "    @property\n"
        "    def unwrapped(self):\n"
        "        if self.resets >= 6:  # only instance B, after the determinism runs\n"
        "            time.sleep(1000)\n"
        "        return self\n",
        "utf-8",
    )
    code, report = check(tmp_path, "blind.py:Env", "--timeout", "2")
    assert code == 0, violations(report)
    statuses = {c["name"]: (c["status"], c["detail"]) for c in report["checks"]}
    assert statuses["DET-1"][0] == statuses["DET-2"][0] == "pass"
    assert statuses["DET-3"][0] == "skip"
    assert "searching the env for a random generator failed" in statuses["DET-3"][1]
    assert "did not return within 2 s" in statuses["DET-3"][1]


def test_a_close_that_hangs_only_after_the_determinism_runs_fails_to_1(tmp_path):
    # only instance B of the determinism runs is reset six times before it is closed
    name = target(
        tmp_path,
        """
        class Env(MaskedGrid):
            def reset(self, seed=None, options=None):
                self.resets = getattr(self, "resets", 0) + 1
                return super().reset(seed=seed, options=options)

            def close(self):
                if getattr(self, "resets", 0) >= 5:
                    time.sleep(1000)
                super().close()
        """,
    )
    code, report = check(tmp_path, name, "--timeout", "2")
    assert code == 1
    found = violations(report)
    assert reported(found, "TO-1", "close() did not return", "in the determinism runs"), found


def test_a_factory_whose_later_instances_have_other_agents_fails_exc_1(tmp_path):
    # each instance is consistent on its own; the fourth and later have two agents where the
    # first had three: a trainer rebuilding it after a step timeout would fail, so the check does
    name = target(
        tmp_path,
        """
        class Env(MaskedGrid):
            def __init__(self):
                super().__init__()
                BUILT.append(1)
                if len(BUILT) > 3:
                    self.possible_agents = self.possible_agents[:2]
        """,
    )
    code, report = check(tmp_path, name, "--timeout", "5")
    assert code == 1
    found = violations(report)
    unlike = "a fresh instance of the env is unlike the first one: possible agents"
    assert reported(found, "EXC-1", unlike), found


def test_an_instance_that_breaks_a_contract_while_being_built_fails_with_its_clause(tmp_path):
    # the second instance (the API-7 probe's) and, in the other case, every one from the third
    # (the search's) have no possible agents: API-1, never an internal error (exit 3) or EXC-1
    for first_bad, body_cond in ((2, "len(BUILT) == 2"), (3, "len(BUILT) >= 3")):
        name = target(
            tmp_path,
            f"""
            class Env(MaskedGrid):
                def __init__(self):
                    super().__init__()
                    BUILT.append(1)
                    if {body_cond}:  # from build {first_bad} on
                        self.possible_agents = []
            """,
        )
        code, report = check(tmp_path, name, "--timeout", "5")
        assert code == 1
        found = violations(report)
        assert ("API-1", "the env has no possible_agents (a non-empty list of agent ids)") in (
            found
        ), found


def test_an_env_that_exits_building_the_api_7_probes_instance_fails_exc_1(tmp_path):
    # the second build is the API-7 probe's: SystemExit there was taken for "step() raised"
    name = target(
        tmp_path,
        """
        import sys


        class Env(MaskedGrid):
            def __init__(self):
                BUILT.append(1)
                if len(BUILT) == 2:
                    sys.exit(7)
                super().__init__()
        """,
    )
    code, report = check(tmp_path, name, "--timeout", "5")
    assert code == 1
    assert ("EXC-1", "env raised SystemExit: 7 (building a fresh instance, for API-7)") in (
        violations(report)
    )
