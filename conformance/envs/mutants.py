"""Single-bug mutants of ``ReferenceEnv``: each must fail with exactly its ``CLAUSE``."""

from __future__ import annotations

import functools
import os
import signal
import sys
import threading
from typing import Any

import numpy as np
from gymnasium import spaces
from reference import ReferenceEnv


class MissingReward(ReferenceEnv):
    """TC-2: no reward for agent_1 at step 1."""

    CLAUSE = "TC-2"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == 1:
            del rewards["agent_1"]
        return obs, rewards, terms, truncs, infos


class DoneAgentStays(ReferenceEnv):
    """TC-3: agent_2 terminates but stays in env.agents for one more step."""

    CLAUSE = "TC-3"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.outcome(actions)
        late = self.t > self.leave_at
        self.agents = [a for a in self.agents if not truncs[a] and (a != "agent_2" or not late)]
        return obs, rewards, terms, truncs, infos


class AgentVanishes(ReferenceEnv):
    """TC-3: agent_2 leaves env.agents without being marked done."""

    CLAUSE = "TC-3"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if "agent_2" in terms:
            terms["agent_2"] = False
        return obs, rewards, terms, truncs, infos


class NanReward(ReferenceEnv):
    """TC-5: a NaN reward at step 1."""

    CLAUSE = "TC-5"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == 1:
            rewards["agent_0"] = float("nan")
        return obs, rewards, terms, truncs, infos


class HugeReward(ReferenceEnv):
    """TC-5: an int reward of 10**400 at step 1: a real number, but past a float's range (it
    made marlspec check exit 3, math.isfinite raising OverflowError)."""

    CLAUSE = "TC-5"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == 1:
            rewards["agent_0"] = 10**400
        return obs, rewards, terms, truncs, infos


class PastIntBound(ReferenceEnv):
    """SP-1: int64 observations one above a bound near 2**63 (as floats the bound rounded up to
    2**63 and the check passed them)."""

    CLAUSE = "SP-1"
    HIGH = 2**63 - 1 - 500

    @functools.cache  # noqa: B019
    def observation_space(self, agent):
        return spaces.Box(0, self.HIGH, shape=(3,), dtype=np.int64)

    def observe(self, agent):
        above = self.HIGH + 400 if self.t == 1 and agent == "agent_0" else self.HIGH
        return np.array([self.t, 0, above], dtype=np.int64)


class EatsActions(ReferenceEnv):
    """TC-6: pops an entry of the joint action it was given."""

    CLAUSE = "TC-6"

    def step(self, actions):
        result = super().step(actions)
        actions.pop("agent_0", None)
        return result


class ReusesBuffers(ReferenceEnv):
    """TC-7: returns the same array per agent every step, rewritten in place."""

    CLAUSE = "TC-7"

    def reset(self, seed=None, options=None):
        self.buffers: dict[str, np.ndarray] = {}
        return super().reset(seed, options)

    def observe(self, agent):
        fresh = super().observe(agent)
        buf = getattr(self, "buffers", {}).setdefault(agent, fresh)
        buf[:] = fresh
        return buf


class FourTuple(ReferenceEnv):
    """API-1: step returns four values (the old Gym API)."""

    CLAUSE = "API-1"

    def step(self, actions):
        obs, rewards, terms, _truncs, infos = super().step(actions)
        return obs, rewards, terms, infos


class Revives(ReferenceEnv):
    """API-2: agent_2 comes back one step after it terminated."""

    CLAUSE = "API-2"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == self.leave_at + 1:
            self.agents.append("agent_2")
            obs["agent_2"] = self.observe("agent_2")
            infos["agent_2"] = {}
        return obs, rewards, terms, truncs, infos


class UnobservedAgent(ReferenceEnv):
    """API-3: no observation for a live agent after step 1."""

    CLAUSE = "API-3"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == 1:
            del obs["agent_1"]
        return obs, rewards, terms, truncs, infos


class ListInfo(ReferenceEnv):
    """API-4: an info that is a list, not a dict."""

    CLAUSE = "API-4"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        infos["agent_0"] = []
        return obs, rewards, terms, truncs, infos


class IntFlags(ReferenceEnv):
    """API-5: terminations as 0/1 integers."""

    CLAUSE = "API-5"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        return obs, rewards, {a: int(v) for a, v in terms.items()}, truncs, infos


class SharedKey(ReferenceEnv):
    """API-6 (SHOULD): a shared "common" entry in the observation dict."""

    CLAUSE = "API-6"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        obs["common"] = np.zeros(1, dtype=np.float32)
        return obs, rewards, terms, truncs, infos


class WrongDtype(ReferenceEnv):
    """SP-1: float64 observations for a float32 space."""

    CLAUSE = "SP-1"

    def observe(self, agent):
        return super().observe(agent).astype(np.float64)


class ShiftingSpace(ReferenceEnv):
    """SP-2: observation_space answers with a different space once stepped."""

    CLAUSE = "SP-2"

    def observation_space(self, agent):
        if self.t > 0:
            return spaces.Box(-10.0, 10.0, shape=(4,), dtype=np.float32)
        return super().observation_space(agent)


class GrowingState(ReferenceEnv):
    """SP-3: state() changes shape as the episode goes on."""

    CLAUSE = "SP-3"

    def state(self):
        return np.zeros(2 + self.t, dtype=np.float32)


class RaisesInStep(ReferenceEnv):
    """EXC-1: step raises at step 1."""

    CLAUSE = "EXC-1"

    def step(self, actions):
        if self.t == 1:
            raise RuntimeError("simulated env crash")
        return super().step(actions)


class HangsInStep(ReferenceEnv):
    """TO-1: step blocks at step 1 until ``release`` is set (tests set it in teardown)."""

    CLAUSE = "TO-1"
    release = threading.Event()

    def step(self, actions):
        if self.t == 1:
            self.release.wait(30)
        return super().step(actions)


class Unseeded(ReferenceEnv):
    """DET-1: reset ignores its seed and draws fresh entropy."""

    CLAUSE = "DET-1"

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng()
        return super().reset(None, options)


class IgnoresResetSeed(ReferenceEnv):
    """DET-2: seeded once at construction; reset(seed=...) does not re-seed."""

    CLAUSE = "DET-2"

    def reset(self, seed=None, options=None):
        return super().reset(None, options)


class SeedBlind(ReferenceEnv):
    """DET-3 (SHOULD): holds a seeded generator (``rng``) but never draws from it, so every seed
    gives the same episode."""

    CLAUSE = "DET-3"

    def observe(self, agent):
        return np.array([self.t, self.possible_agents.index(agent), 0.0], dtype=np.float32)


class KeepsDeparted(ReferenceEnv):
    """API-8: after agent_2 terminates, step keeps returning an observation and a reward for
    it (it is no longer in env.agents)."""

    CLAUSE = "API-8"

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t > self.leave_at:
            obs["agent_2"] = self.observe("agent_2")
            rewards["agent_2"] = 0.0
        return obs, rewards, terms, truncs, infos


DET_MUTANTS: tuple[type[Any], ...] = (Unseeded, IgnoresResetSeed, SeedBlind)

ENV_MUTANTS: tuple[type[Any], ...] = (
    MissingReward, DoneAgentStays, AgentVanishes, NanReward, EatsActions, ReusesBuffers,
    FourTuple, Revives, UnobservedAgent, ListInfo, IntFlags, SharedKey, WrongDtype,
    ShiftingSpace, GrowingState, RaisesInStep, HangsInStep, KeepsDeparted,
)


# -- mutants marlspec check finds through its env host (isolation, probes) ------------------
# These are not in ENV_MUTANTS: some kill or hang the process they run in, and API-7 and SP-5
# are checked by the env host of ``marlspec check``, not by an in-process trainer.


class StepsBeforeReset(ReferenceEnv):
    """API-7 (SHOULD): step() on a never-reset env returns empty dicts instead of raising."""

    CLAUSE = "API-7"

    def outcome(self, actions):
        if not self.agents and self.t == 0:
            return {}, {}, {}, {}, {}
        return super().outcome(actions)


class FreshSpaces(ReferenceEnv):
    """SP-5 (SHOULD): observation_space builds a new (equal) Box on every call."""

    CLAUSE = "SP-5"

    def observation_space(self, agent):
        return spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)


class DoubleBuffers(ReferenceEnv):
    """TC-7: two arrays per agent, taking turns: step t writes into buffer t % 2, so what a step
    returned is rewritten two steps later (the trainer's strict probe, one step back, misses it;
    marlspec check looks four back)."""

    CLAUSE = "TC-7"

    def reset(self, seed=None, options=None):
        self.pairs: dict[str, list[np.ndarray]] = {}
        return super().reset(seed, options)

    def observe(self, agent):
        fresh = super().observe(agent)
        pair = getattr(self, "pairs", {}).setdefault(agent, [fresh.copy(), fresh.copy()])
        buf = pair[self.t % 2]
        buf[:] = fresh
        return buf


class NarrowsActionsInPlace(ReferenceEnv):
    """SP-2: from step 1 on fewer moves are legal, and the env narrows its Discrete(3) action
    space in place (``n = 2``: the same object, so every answer is the object first seen);
    reset widens it again, and a move past the range is clamped."""

    CLAUSE = "SP-2"

    def reset(self, seed=None, options=None):
        for agent in self.possible_agents:
            self.action_space(agent).n = np.int64(3)
        return super().reset(seed, options)

    def step(self, actions):
        if self.t == 1:
            for agent in self.possible_agents:
                self.action_space(agent).n = np.int64(2)
        return super().step({agent: min(int(v), 1) for agent, v in actions.items()})


class NarrowsBoundsInPlace(ReferenceEnv):
    """SP-2: adaptive bounds: every step rewrites its Box observation space's bounds in place
    (-6..6 for the declared -10..10; the observations stay inside both)."""

    CLAUSE = "SP-2"

    def step(self, actions):
        for agent in self.possible_agents:
            space = self.observation_space(agent)
            space.low[:] = -6.0
            space.high[:] = 6.0
        return super().step(actions)


class SmoothsActionsLater(ReferenceEnv):
    """TC-6: Box actions; the env keeps the last joint action's arrays and smooths them in place
    at the next step (``old *= 0.5``): an action it was handed is changed one call later (the
    step that was handed it found it unchanged)."""

    CLAUSE = "TC-6"

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, seed=None, options=None):
        self.previous: dict[str, Any] = {}
        return super().reset(seed, options)

    def step(self, actions):
        for old in getattr(self, "previous", {}).values():
            np.multiply(old, 0.5, out=old)  # in place: the action sent one step earlier
        self.previous = dict(actions)
        obs, rewards, terms, truncs, infos = self.outcome(dict.fromkeys(actions, 1))
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


class NoObservationSpace(ReferenceEnv):
    """SP-1: observation_space() returns None, so no observation has a space to be in (the
    checker once took None for "nothing to check")."""

    CLAUSE = "SP-1"

    def observation_space(self, agent):
        return None


class RaisesInReset(ReferenceEnv):
    """EXC-1: reset raises."""

    CLAUSE = "EXC-1"

    def reset(self, seed=None, options=None):
        raise ValueError("simulated failure while resetting")


class ExitsInStep(ReferenceEnv):
    """EXC-1: step kills its process with os._exit(3) at step 1."""

    CLAUSE = "EXC-1"

    def step(self, actions):
        if self.t == 1:
            os._exit(3)
        return super().step(actions)


class SegfaultsInStep(ReferenceEnv):
    """EXC-1: step crashes its process with SIGSEGV at step 1 (a native crash)."""

    CLAUSE = "EXC-1"

    def step(self, actions):
        if self.t == 1:
            os.kill(os.getpid(), signal.SIGSEGV)
        return super().step(actions)


class CallsSysExit(ReferenceEnv):
    """EXC-1: step calls sys.exit(4) at step 1."""

    CLAUSE = "EXC-1"

    def step(self, actions):
        if self.t == 1:
            sys.exit(4)
        return super().step(actions)


class HangsForeverInStep(ReferenceEnv):
    """TO-1: step blocks forever at step 1 (waits on an event nobody sets)."""

    CLAUSE = "TO-1"

    def step(self, actions):
        if self.t == 1:
            threading.Event().wait()
        return super().step(actions)


class HangsInReset(ReferenceEnv):
    """TO-1: reset blocks forever (waits on an event nobody sets)."""

    CLAUSE = "TO-1"

    def reset(self, seed=None, options=None):
        threading.Event().wait()
        return super().reset(seed, options)


class OrdersAgentsBySet(ReferenceEnv):
    """DET-1: gives each agent an offset in the order of a set of their names, which follows
    the process's hash seed: every episode repeats itself within one process, and differs in
    the user's next program (a red team's false PASS while DET-1 ran in one process)."""

    CLAUSE = "DET-1"

    def reset(self, seed=None, options=None):
        _, infos = super().reset(seed, options)  # observed again once the offsets are drawn
        self.offset = {agent: i for i, agent in enumerate(set(self.agents))}
        return {agent: self.observe(agent) for agent in self.agents}, infos

    def observe(self, agent):
        obs = super().observe(agent)
        obs[2] = getattr(self, "offset", {}).get(agent, 0) / 10
        return obs


HOST_MUTANTS: tuple[type[Any], ...] = (
    StepsBeforeReset, FreshSpaces, DoubleBuffers, NoObservationSpace, RaisesInReset,
    ExitsInStep, SegfaultsInStep, CallsSysExit, HangsForeverInStep, HangsInReset,
    OrdersAgentsBySet,
)
"""Mutants only ``marlspec check`` (the isolated env host) can run and catch."""


# -- bugs only the determinism runs meet (they reset one instance more often than a search run,
# and build instance A in a second process): each fails with its clause, its reproducer the
# determinism runs' whole script (replayed as those runs)


class NanFromFifthReset(ReferenceEnv):
    """TC-5: NaN rewards from the instance's fifth reset on (an episode counter used as a
    curriculum's denominator): a search run resets its instance twice, the determinism runs
    reset instance B six times (a red team's false PASS: those runs had no validators)."""

    CLAUSE = "TC-5"
    nan_from = 5

    def __init__(self) -> None:
        super().__init__()
        self.resets = 0

    def reset(self, seed=None, options=None):
        self.resets += 1
        return super().reset(seed, options)

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.resets >= self.nan_from:
            rewards = {agent: float("nan") for agent in rewards}
        return obs, rewards, terms, truncs, infos


class ShortActionMask(ReferenceEnv):
    """API-9 (SHOULD): each info's action_mask has 2 entries for the 3 actions of Discrete(3)
    (one short: the mask of an older action set)."""

    CLAUSE = "API-9"

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        return obs, {a: {"action_mask": np.ones(2, np.int8)} for a in infos}

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        return obs, rewards, terms, truncs, {a: {"action_mask": np.ones(2, np.int8)} for a in infos}


class ReleasesInSetOrder(ReferenceEnv):
    """EXC-1: close() releases its resources in the order of a set of their names, and raises
    when "sim" comes before "gpu": an order the hash seed decides (under marlspec's default
    seeds only instance A's process, PYTHONHASHSEED=2, has it; a red team's false PASS)."""

    CLAUSE = "EXC-1"

    def close(self):
        released = []
        for name in {"gpu", "sim", "log"}:  # noqa: PLC0208 - the bug: the hash seed's order
            if name == "sim" and "gpu" not in released:
                self.sim_before_gpu()
            released.append(name)

    def sim_before_gpu(self):
        raise RuntimeError("sim released while the gpu context still holds it")


class WaitsInSetOrder(ReleasesInSetOrder):
    """TO-1: close() releases its resources in the order of a set of their names (as
    ReleasesInSetOrder), and waits forever for the gpu context when "sim" comes first."""

    CLAUSE = "TO-1"

    def sim_before_gpu(self):
        threading.Event().wait()


class GlobalRngFixedSeed(ReferenceEnv):
    """DET-3 (SHOULD): draws its observation noise from numpy's global generator, re-seeded with
    a constant in every reset: the seed given to reset() changes nothing, and the env holds no
    generator of its own (a red team's --strict PASS, DET-3 "not exercised")."""

    CLAUSE = "DET-3"

    def __init__(self) -> None:
        super().__init__()
        del self.rng

    def reseed(self, seed):
        np.random.seed(1234)  # the bug: the global generator, a constant seed

    def noise(self):
        return np.random.uniform(-1, 1)

    def reset(self, seed=None, options=None):
        self.reseed(seed)
        self.t = 0
        self.agents = list(self.possible_agents)
        return {a: self.observe(a) for a in self.agents}, {a: {} for a in self.agents}

    def observe(self, agent):
        return np.array([self.t, self.possible_agents.index(agent), self.noise()], np.float32)


class ListsAgentTwice(ReferenceEnv):
    """API-2: env.agents lists agent_1 twice from reset on (a roster built by concatenating two
    teams that share a member); every dict has one entry per id, so nothing else is wrong."""

    CLAUSE = "API-2"

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        self.agents = ["agent_0", "agent_1", "agent_1", "agent_2"]
        return obs, infos


class ClearsOnReset(ReferenceEnv):
    """TC-7: every observation is a fresh array, but the env keeps the last ones it returned and
    reset() zeroes them in place ("clear the history"), rewriting the previous episode's final
    observations after they were returned (the probe forgot them at a reset, unseen)."""

    CLAUSE = "TC-7"

    def reset(self, seed=None, options=None):
        for kept in getattr(self, "returned", {}).values():
            kept.fill(0.0)
        obs, infos = super().reset(seed, options)
        self.returned = dict(obs)
        return obs, infos

    def step(self, actions):
        result = super().step(actions)
        self.returned.update(result[0])
        return result


# -- re-seeding bugs the determinism runs' own seed never showed (DET-2): those runs replay the
# script with its run seed, which Hypothesis draws (never 0), and reset instance B again exactly
# `det_episodes` resets after its first run; they now also reset B with seed 0 twice in a row


class IgnoresSeedZero(ReferenceEnv):
    """DET-2: reset() re-seeds only ``if seed:``, so seed 0, the most common seed of all, is
    taken for no seed and the episode goes on from the generator's last state (a red team's
    false PASS in both profiles: no determinism run used seed 0)."""

    CLAUSE = "DET-2"

    def reset(self, seed=None, options=None):
        if seed:
            self.rng = np.random.default_rng(seed)
        return super().reset(None, options)


class AlternatesFirstMover(ReferenceEnv):
    """DET-2: which agent moves first alternates at every reset, whatever the seed (a count
    kept on the instance): an instance reset again an even number of resets later repeats
    itself, as instance B did two resets later in the quick profile (a red team's false PASS;
    a rotation among three players passed the full profile's three-episode runs so)."""

    CLAUSE = "DET-2"

    def __init__(self) -> None:
        super().__init__()
        self.first = 0

    def reset(self, seed=None, options=None):
        self.first = 1 - self.first
        return super().reset(seed, options)

    def observe(self, agent):
        obs = super().observe(agent)
        obs[1] = (self.possible_agents.index(agent) + self.first) % 3
        return obs
