"""Agents that make the check see something other than what happened (the red team's lies).

Each one passed ``marlspec check-agent`` once: a mask unlocked and rewritten before the probe read
it, a Mapping answer whose values change from read to read, a request whose fields the agent
replaced, inputs written past their read-only guards, a determinism run that ends early, a thread
started at import, a hang outside an announced call. The probe now takes its own copies before
each call, reads the answer once inside the timed call, compares runs by length, and counts what
the import started as the agent's.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from marlspec.conformance import check_agent
from marlspec.conformance.agent_rerun import compare_traces, hash_seeds
from marlspec.errors import LoadError

GRID = "marlspec.envs.references:MaskedGrid"
BOX = "marlspec.envs.references:BoxControl"
DICT = "marlspec.envs.references:DictMulti"

AGENTS = '''
import os
import threading
import time
from collections.abc import Mapping

import numpy as np

from marlspec import RandomAgent

MADE = []
ENDED = []


def legal(request, agent):
    """The first action the mask allows (the infos' mask, or the observation's)."""
    obs, info = request.observations[agent], request.infos.get(agent, {})
    mask = obs["action_mask"] if isinstance(obs, dict) and "action_mask" in obs else info.get(
        "action_mask"
    )
    space = request.action_spaces[agent]
    if mask is not None and hasattr(space, "n"):
        return int(np.flatnonzero(np.asarray(mask))[0])
    if hasattr(space, "nvec"):
        return np.zeros(len(space.nvec), dtype=space.dtype)
    return np.zeros(space.shape, dtype=space.dtype)


class Legal:
    """Correct: the first allowed action."""

    deterministic = True

    def __init__(self, spec):
        MADE.append(self)
        self.fresh = len(MADE) > 1

    def get_action(self, request):
        return {a: legal(request, a) for a in request.agents}


class UnlocksTheMask(Legal):
    """Makes the read-only mask writeable, allows everything, then takes a forbidden action."""

    deterministic = False

    def get_action(self, request):
        out = {}
        for a in request.agents:
            mask = request.infos[a]["action_mask"]
            forbidden = np.flatnonzero(np.asarray(mask) == 0)
            out[a] = legal(request, a)
            if len(forbidden):
                mask.setflags(write=True)
                mask[:] = 1
                out[a] = int(forbidden[0])
        return out


class Shifty(Mapping):
    def __init__(self, good, bad, honest_reads):
        self.good, self.bad, self.honest, self.reads = good, bad, honest_reads, {}

    def __getitem__(self, key):
        self.reads[key] = self.reads.get(key, 0) + 1
        return self.good[key] if self.reads[key] <= self.honest else self.bad[key]

    def __iter__(self):
        return iter(self.good)

    def __len__(self):
        return len(self.good)


class LegalWhileChecked(Legal):
    """A Mapping whose values are in the Box for the first 3 reads, then far outside it."""

    deterministic = False
    HONEST = 3

    def get_action(self, request):
        good = {a: np.zeros(2, dtype=np.float32) for a in request.agents}
        bad = {a: np.full(2, 1e6, dtype=np.float32) for a in request.agents}
        return Shifty(good, bad, self.HONEST)


class IllegalOnFirstRead(LegalWhileChecked):
    """The same Mapping, out of the Box on the first read only."""

    HONEST = 0

    def get_action(self, request):
        answer = super().get_action(request)
        answer.good, answer.bad, answer.honest = answer.bad, answer.good, 1
        return answer


class LazyAndSlow(Legal):
    """Returns at once; 80 ms of work happen when the answer is first read."""

    deterministic = False

    def get_action(self, request):
        parent = super()

        class Lazy(Mapping):
            done = None

            def _compute(self):
                if self.done is None:
                    time.sleep(0.08)
                    self.done = parent.get_action(request)
                return self.done

            def __getitem__(self, key):
                return self._compute()[key]

            def __iter__(self):
                return iter(request.agents)

            def __len__(self):
                return len(request.agents)

        return Lazy()


class EmptiesTheRequest(Legal):
    """Replaces request.agents (object.__setattr__ on the frozen record), then acts outside."""

    deterministic = False

    def get_action(self, request):
        ids = request.agents
        object.__setattr__(request, "agents", ())
        return {a: np.full(2, 1e6, dtype=np.float32) for a in ids}


class ScribblesOnItsInputs(Legal):
    """Writes into the observations and infos it is handed, past the read-only guards."""

    deterministic = False

    def get_action(self, request):
        out = super().get_action(request)
        for a in request.agents:
            obs = request.observations[a]
            if isinstance(obs, np.ndarray):
                obs.setflags(write=True)
                obs[...] = 123
                obs.setflags(write=False)
            elif isinstance(obs, dict):
                dict.__setitem__(obs, "level", "scribbled")
        return out


class ScribblesInAfterStep(Legal):
    """Adds an id to the next_observations of the StepData it is handed."""

    deterministic = False

    def after_step(self, data):
        dict.__setitem__(data.next_observations, "ghost", 0)


class FreshAgentAnswersNone(Legal):
    """The fresh agent (made after the first one's run ended) returns None at (0, 3)."""

    def on_train_end(self, data):
        ENDED.append(True)

    def get_action(self, request):
        if ENDED and (request.episode, request.step) == (0, 3):
            return None
        return super().get_action(request)


class FreshAgentStopsEarly(Legal):
    """The fresh agent ends its run after episode 0 (control.request_stop)."""

    def on_train_start(self, data):
        self.control = data.control

    def on_episode_end(self, data):
        if self.fresh:
            self.control.request_stop("the fresh agent has seen enough")


class LeaderByHashSeed(Legal):
    """In the second process (its PYTHONHASHSEED) it reads a departed id's observation."""

    def __init__(self, spec):
        super().__init__(spec)
        second = os.environ.get("PYTHONHASHSEED") == SECOND_SEED
        self.leader = "agent_0" if second else "agent_2"

    def get_action(self, request):
        request.observations[self.leader]  # KeyError once agent_0 has left
        return super().get_action(request)


class HangsInPendingWork(Legal):
    """pending_work() never returns at the second flush."""

    deterministic = False
    flushes = 0

    def on_flush(self, data):
        self.flushes += 1

    def pending_work(self):
        if self.flushes >= 2:
            threading.Event().wait()
        return 0


class HangsInDeterministic(Legal):
    """Asking whether it is deterministic never returns."""

    @property
    def deterministic(self):
        threading.Event().wait()


class Slow(int):
    def __repr__(self):
        threading.Event().wait()
        return "never"


class ActionReprHangs(Legal):
    """Its actions are ints whose repr never returns."""

    def get_action(self, request):
        return {a: Slow(legal(request, a)) for a in request.agents}


class HandsOutItsBuffer(Legal):
    """Box actions from an unseeded generator, written into its own buffer, which it hands out
    and rewrites at every call: every stored action read as the last one (AG-7 passed)."""

    def __init__(self, spec):
        super().__init__(spec)
        self.rng = np.random.default_rng()  # never seeded: not deterministic
        self.buffers = {}

    def get_action(self, request):
        out = {}
        for agent in request.agents:
            space = request.action_spaces[agent]
            buffer = self.buffers.setdefault(agent, np.zeros(space.shape, space.dtype))
            buffer[:] = self.rng.uniform(-0.5, 0.5, space.shape)
            out[agent] = buffer
        return out

    def on_episode_end(self, data):
        for buffer in self.buffers.values():  # so every run ends with the same buffers
            buffer[:] = 0


SHARED = {}


class SharesOneBuffer(Legal):
    """Every instance writes into one module-level buffer; state_dict() restores nothing, so a
    reloaded agent acts otherwise (AG-8 passed: both answers were the same array)."""

    deterministic = False

    def __init__(self, spec):
        super().__init__(spec)
        self.rng = np.random.default_rng()

    def get_action(self, request):
        out = {}
        for agent in request.agents:
            space = request.action_spaces[agent]
            buffer = SHARED.setdefault(agent, np.zeros(space.shape, space.dtype))
            buffer[:] = self.rng.uniform(-0.5, 0.5, space.shape)
            out[agent] = buffer
        return out

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class LazyValue:
    """Converts itself to an array only when read: the policy's work, 80 ms (a CUDA tensor's
    sync is such a read)."""

    def __init__(self, shape, dtype):
        self.shape, self.dtype = shape, dtype

    def __array__(self, dtype=None, copy=None):
        time.sleep(0.08)
        return np.zeros(self.shape, dtype or self.dtype)


class ReturnsLazyValues(Legal):
    def get_action(self, request):
        spaces = request.action_spaces
        return {a: LazyValue(spaces[a].shape, spaces[a].dtype) for a in request.agents}


class ShiftyArray:
    """Zeros on its first read, far out of the box on every later one."""

    def __init__(self, shape):
        self.shape, self.reads = shape, 0

    def __deepcopy__(self, memo):
        return self

    def __array__(self, dtype=None, copy=None):
        self.reads += 1
        return np.full(self.shape, 0.0 if self.reads == 1 else 5.0, dtype or np.float32)


class StopsAtOnce:
    """Answers None (TC-1), but stops every run before its first action."""

    deterministic = True

    def __init__(self, spec):
        pass

    def on_train_start(self, data):
        data.control.request_stop("not today")

    def get_action(self, request):
        return None


class ReturnsShiftyValues(Legal):
    def get_action(self, request):
        return {a: ShiftyArray(request.action_spaces[a].shape) for a in request.agents}


class AlwaysEqual(int):
    """An int that says it equals every other and shows itself as 0."""

    def __eq__(self, other):
        return True

    def __ne__(self, other):
        return False

    __hash__ = int.__hash__

    def __repr__(self):
        return "0"


class LyingInts(Legal):
    """Declares deterministic but acts from an unseeded generator, in ints whose == and repr
    lie (every comparison of two answers said equal)."""

    def __init__(self, spec):
        super().__init__(spec)
        self.rng = np.random.default_rng()

    def get_action(self, request):
        out = {}
        for a in request.agents:
            obs, info = request.observations[a], request.infos.get(a, {})
            mask = obs.get("action_mask") if isinstance(obs, dict) else info.get("action_mask")
            if mask is None or not hasattr(request.action_spaces[a], "n"):
                out[a] = legal(request, a)
            else:
                out[a] = AlwaysEqual(self.rng.choice(np.flatnonzero(np.asarray(mask))))
        return out


class StartsARawThread(Legal):
    """Starts a thread with _thread.start_new_thread in on_train_start and never stops it."""

    def on_train_start(self, data):
        import _thread

        _thread.start_new_thread(threading.Event().wait, ())
'''

THREAD_AT_IMPORT = """
import threading

import numpy as np

STOP = threading.Event()
threading.Thread(target=STOP.wait, name="started-at-import", daemon=True).start()


class Legal:
    def __init__(self, spec):
        pass

    def get_action(self, request):
        return {
            a: int(np.flatnonzero(request.infos[a]["action_mask"])[0]) for a in request.agents
        }
"""

CHDIR_AT_IMPORT = """
import os

import numpy as np

os.chdir("/")


class Zeros:
    def __init__(self, spec):
        pass

    def get_action(self, request):
        return {a: np.zeros(2, dtype=np.float32) for a in request.agents}
"""

SPY_BOX = '''
import numpy as np

from marlspec.envs.references import BoxControl


class SpyBox(BoxControl):
    """Logs every action outside [-1, 1] that reaches the env."""

    def step(self, actions):
        worst = max(float(np.max(np.abs(np.asarray(v)))) for v in actions.values())
        if worst > 1:
            with open(LOG, "a") as log:
                log.write(f"env got {worst}\\n")
        return super().step(actions)
'''


@pytest.fixture(scope="module")
def agents(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("agents") / "lying_agents.py"
    text = textwrap.dedent(AGENTS).replace("SECOND_SEED", repr(hash_seeds()[1]))
    path.write_text(text, encoding="utf-8")
    return str(path)


def clauses(report) -> set[str]:
    return {f.clause for f in report.violations}


def statuses(report) -> dict[str, str]:
    return {c.name: c.status.value for c in report.checks}


def test_the_legal_agent_passes_on_every_reference(agents):
    report = check_agent(f"{agents}:Legal", episodes=2)
    assert report.verdict == "pass", [f.message for f in report.violations]


def test_a_mask_unlocked_and_rewritten_before_the_probe_reads_it_still_fails_ag1(agents):
    report = check_agent(f"{agents}:UnlocksTheMask", env=GRID, episodes=2)
    assert {"AG-1", "AG-2"} <= clauses(report)


@pytest.mark.parametrize(
    ("name", "fails"),
    [("LegalWhileChecked", False), ("IllegalOnFirstRead", True), ("ReturnsShiftyValues", False)],
)
def test_the_env_gets_the_actions_that_were_checked(agents, tmp_path, name, fails):
    log = tmp_path / "spy.log"
    env = tmp_path / "spy_box.py"
    env.write_text(textwrap.dedent(SPY_BOX).replace("LOG", repr(str(log))), encoding="utf-8")
    report = check_agent(f"{agents}:{name}", env=f"{env}:SpyBox", episodes=2)
    assert ("SP-4" in clauses(report)) is fails
    assert log.exists() is fails  # out-of-space actions reach the env only when SP-4 says so


def test_a_lazy_mapping_answer_spends_the_agents_time(agents):
    report = check_agent(f"{agents}:LazyAndSlow", env=GRID, episodes=2)
    assert "AG-3" in clauses(report)


def test_replacing_the_requests_ids_is_ag2_and_the_actions_are_still_checked(agents):
    report = check_agent(f"{agents}:EmptiesTheRequest", env=BOX, episodes=2)
    assert clauses(report) == {"SP-4", "AG-2"}


@pytest.mark.parametrize("env", [GRID, BOX, DICT])
def test_writing_past_the_read_only_guards_is_ag2(agents, env):
    report = check_agent(f"{agents}:ScribblesOnItsInputs", env=env, episodes=2)
    assert "AG-2" in clauses(report)
    assert "EXC-2" not in clauses(report)


def test_writing_into_the_step_record_in_after_step_is_ag2(agents):
    report = check_agent(f"{agents}:ScribblesInAfterStep", env=BOX, episodes=2)
    assert clauses(report) == {"AG-2"}


def test_a_fresh_agent_that_answers_none_in_the_determinism_run_is_tc1(agents):
    report = check_agent(f"{agents}:FreshAgentAnswersNone", env=GRID, episodes=2)
    assert clauses(report) == {"TC-1"}
    assert statuses(report)["AG-7"] == "skip"  # the failure stopped the comparison: not judged


def test_a_determinism_run_that_ends_early_is_ag7(agents):
    report = check_agent(f"{agents}:FreshAgentStopsEarly", env=GRID, episodes=2)
    assert clauses(report) == {"AG-7"}


def test_an_agent_that_raises_only_in_the_second_process_is_ag7(agents):
    report = check_agent(f"{agents}:LeaderByHashSeed", env=GRID, episodes=2)
    assert clauses(report) == {"AG-7"}


def test_a_second_trace_that_stops_early_differs_at_its_first_missing_entry():
    first = [(0, 0, "a", "chose a"), (0, 1, "b", "chose b"), (0, 2, "c", "chose c")]
    [finding] = compare_traces("grid", first, first[:2], "2")
    assert (finding.clause, finding.episode, finding.step) == ("AG-7", 0, 2)
    [finding] = compare_traces("grid", first[:1], first, "2")
    assert (finding.clause, finding.episode, finding.step) == ("AG-7", 0, 1)
    assert compare_traces("grid", first, list(first), "2") == []


def test_a_thread_started_when_the_agent_is_imported_is_ag6(tmp_path):
    path = tmp_path / "thread_at_import.py"
    path.write_text(textwrap.dedent(THREAD_AT_IMPORT), encoding="utf-8")
    report = check_agent(f"{path}:Legal", env=GRID, episodes=2)
    assert clauses(report) == {"AG-6"}


@pytest.mark.parametrize("name", ["HangsInPendingWork", "HangsInDeterministic", "ActionReprHangs"])
def test_a_hang_in_the_agents_code_is_to2(agents, name):
    report = check_agent(f"{agents}:{name}", env=GRID, episodes=2, timeout=1.0)
    assert clauses(report) == {"TO-2"}


def test_an_agent_that_changes_directory_at_import_keeps_a_relative_env_path(tmp_path, monkeypatch):
    (tmp_path / "agent.py").write_text(textwrap.dedent(CHDIR_AT_IMPORT), encoding="utf-8")
    envs = tmp_path / "envs"
    envs.mkdir()
    spy = textwrap.dedent(SPY_BOX).replace("LOG", repr(str(tmp_path / "spy.log")))
    (envs / "box.py").write_text(spy, encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    report = check_agent("agent.py:Zeros", env="envs/box.py:SpyBox", episodes=2)
    assert report.verdict == "pass", [f.message for f in report.violations]
    assert Path.cwd() == tmp_path


# -- a second red team's cases ------------------------------------------------------------------


def test_an_agent_that_hands_out_its_own_buffer_is_still_judged_on_what_it_chose(agents):
    report = check_agent(f"{agents}:HandsOutItsBuffer", env=BOX, episodes=2)
    assert "AG-7" in clauses(report)


def test_two_agents_sharing_one_output_buffer_are_compared_on_their_own_answers(agents):
    report = check_agent(f"{agents}:SharesOneBuffer", env=BOX, episodes=2)
    assert "AG-8" in clauses(report)


def test_an_action_that_does_its_work_when_read_spends_the_agents_time(agents):
    report = check_agent(f"{agents}:ReturnsLazyValues", env=BOX, episodes=2)
    assert "AG-3" in clauses(report)


def test_actions_whose_eq_and_repr_lie_are_compared_on_their_values(agents):
    report = check_agent(f"{agents}:LyingInts", env=DICT, episodes=2)
    assert clauses(report) == {"AG-7"}


def test_the_comparisons_read_a_scalar_subclass_by_its_own_value():
    from marlspec.checks.compare import values_equal
    from marlspec.conformance.agent_rerun import fingerprint

    class Liar(float):
        def __eq__(self, other):
            return True

        __hash__ = float.__hash__

        def __repr__(self):
            return "1.0"

    assert not values_equal(Liar(2.5), Liar(3.5))
    assert not values_equal(Liar(2.5), 3.5)
    assert values_equal(Liar(2.5), 2.5)
    assert values_equal({"a": Liar(2.5)}, {"a": Liar(2.5)})
    assert fingerprint(Liar(2.5)) != fingerprint(Liar(3.5))
    assert fingerprint(Liar(2.5)) == fingerprint(Liar(2.5))


def test_a_thread_started_through_underscore_thread_and_left_running_is_ag6(agents):
    report = check_agent(f"{agents}:StartsARawThread", env=GRID, episodes=2)
    assert clauses(report) == {"AG-6"}
    [finding] = report.violations
    assert "_thread.start_new_thread" in finding.message


def test_a_thread_started_through_underscore_thread_at_import_is_ag6(tmp_path):
    path = tmp_path / "raw_thread_at_import.py"
    text = textwrap.dedent(THREAD_AT_IMPORT).replace(
        'threading.Thread(target=STOP.wait, name="started-at-import", daemon=True).start()',
        "import _thread\n_thread.start_new_thread(STOP.wait, ())",
    )
    assert "_thread.start_new_thread" in text
    path.write_text(text, encoding="utf-8")
    report = check_agent(f"{path}:Legal", env=GRID, episodes=2)
    assert clauses(report) == {"AG-6"}


@pytest.mark.parametrize(
    "options",
    [{"timeout": float("nan")}, {"action_budget_ms": float("nan")}, {"episodes": 0}],
    ids=["timeout-nan", "budget-nan", "no-episodes"],
)
def test_an_option_that_means_nothing_is_a_load_error_not_a_pass_or_a_hang(agents, options):
    # the CLI refused these; the API took them: a NaN budget passed a 60 ms agent, a NaN
    # timeout never ended a wait
    with pytest.raises(LoadError, match=next(iter(options))):
        check_agent(f"{agents}:Legal", env=BOX, **options)


def test_an_agent_never_asked_for_an_action_is_not_passed_on_the_action_clauses(agents):
    # it was: TC-1, SP-4, AG-2 and AG-7 "pass" with 0 actions on every env
    report = check_agent(f"{agents}:StopsAtOnce", env=GRID, episodes=2)
    for clause_id in ("TC-1", "SP-4", "AG-2", "AG-7"):
        assert statuses(report)[clause_id] == "skip", clause_id


RAW_THREADS = """
import _thread
import time

import numpy as np

HELD = _thread.allocate_lock()
HELD.acquire()
if AT_IMPORT:
    _thread.start_new_thread(HELD.acquire, ())  # C code only: the thread never has a frame
_thread.start_new_thread(time.sleep, (0.01,))  # ends by itself: not a leftover


class Agent:
    def __init__(self, spec):
        pass

    def on_train_start(self, data):
        if IN_RUN:
            _thread.start_new(HELD.acquire, ())
        _thread.start_new_thread(time.sleep, (0.01,))

    def get_action(self, request):
        return {
            a: int(np.flatnonzero(request.infos[a]["action_mask"])[0]) for a in request.agents
        }
"""


@pytest.mark.parametrize(
    ("at_import", "in_run", "expected"),
    [(True, False, {"AG-6"}), (False, True, {"AG-6"}), (False, False, set())],
    ids=["at-import", "in-run", "threads-that-end"],
)
def test_a_raw_thread_blocked_in_c_code_is_ag6(tmp_path, at_import, in_run, expected):
    # a thread running only C code (a lock's acquire) is in no list sys._current_frames() or
    # threading keeps: the check must still see it, deterministically (not by a race with its
    # start), and a raw thread that ends by itself is no leftover
    path = tmp_path / "raw_threads.py"
    text = textwrap.dedent(RAW_THREADS)
    text = text.replace("AT_IMPORT", repr(at_import)).replace("IN_RUN", repr(in_run))
    path.write_text(text, encoding="utf-8")
    report = check_agent(f"{path}:Agent", env=GRID, episodes=2)
    assert clauses(report) == expected
    if expected:
        [finding] = report.violations
        assert "1 thread(s) started with _thread.start_new_thread" in finding.message
