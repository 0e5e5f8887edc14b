"""The agents ``check_env`` acts with: one whose actions Hypothesis draws, one that replays.

:class:`DrawingAgent` draws the actions of the first steps of each episode from Hypothesis (so
they shrink), then takes seeded random actions; :class:`ScriptAgent` replays a recorded action
script (a reproducer, the determinism runs). Both honour action masks.
"""

from __future__ import annotations

import random
import zlib
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from gymnasium import spaces as gym_spaces

from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId, StepData
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback

from .actions import Mask, action_strategy, fallback_action, read_mask

if TYPE_CHECKING:  # hypothesis is imported when a search runs, not by the env's child process
    from hypothesis import strategies as st

__all__ = ["DrawingAgent", "ScriptAgent", "scalars"]


def scalars(space: Any) -> int:
    """How many scalars one action of ``space`` takes to draw."""
    if isinstance(space, gym_spaces.Discrete):
        return 1
    try:
        return max(1, int(gym_spaces.flatdim(space)))
    except Exception:  # a space gymnasium cannot flatten: count it as one seeded draw
        return 1


class _MaskReader:
    """Reads each agent's ``action_mask`` for the request it acts on; keeps the first one that
    does not fit its action space as an API-9 finding (one per run: the next ones say the same)."""

    def __init__(self) -> None:
        self.findings: list[Finding] = []
        """API-9 findings of this run (a SHOULD: warnings unless strict)."""

    def mask(self, request: ActionRequest, agent: AgentId, space: Any) -> Mask:
        mask = read_mask(request.observations[agent], request.infos.get(agent, {}), space)
        if mask.problem is not None and not self.findings:
            self.findings.append(
                Finding(
                    "API-9",
                    f"{mask.problem}: it does not fit the action space {space} of {agent!r}, "
                    "so marlspec drew this agent's actions without a mask (a move the env "
                    "then refused, EXC-1, may be one the mask meant to forbid). "
                    f"{_convention(space)}",
                    request.episode,
                    request.step,
                    str(agent),
                )
            )
        return mask


def _convention(space: Any) -> str:
    """How a mask of ``space`` is given (empty for a space whose masks marlspec does not use)."""
    where = '"action_mask" in the observation dict or in the info'
    if isinstance(space, gym_spaces.Discrete):
        return f"Give an int8 (or bool) array of one 0 or 1 per action as {where} (PettingZoo's)."
    if isinstance(space, gym_spaces.MultiDiscrete):
        return f"Give a tuple of one such array per sub-action as {where} (gymnasium's)."
    return ""


class DrawingAgent(_MaskReader):
    """Acts with actions Hypothesis draws (first ``drawn`` steps of an episode), then with
    seeded random actions; masks in observations or infos are honoured."""

    budget = 512
    """Scalars drawn from Hypothesis per run at most: many agents would otherwise overrun one
    Hypothesis example (each run discarded mid-episode, the check never ending)."""

    def __init__(self, data: st.DataObject | None, drawn: int, seed: int) -> None:
        super().__init__()
        self._data = data
        self._drawn = drawn
        self._left = self.budget
        self._numpy = False
        self._rng = random.Random(seed)  # noqa: S311 - reproducible actions, not secrets
        self.episodes: list[list[dict[AgentId, Any]]] = []
        """Every joint action given, per episode (a failed step's included)."""
        self.draw_error: Exception | None = None
        """An error Hypothesis raised from a draw (such as ``FlakyStrategyDefinition`` when an
        env behaves differently on a replay): the trainer reports it as the agent's, so the
        search re-raises it to Hypothesis after the run instead of taking it for a finding."""

    def get_action(self, request: ActionRequest) -> dict[AgentId, Any]:
        while len(self.episodes) <= request.episode:
            self.episodes.append([])
            self._numpy = self._draw_numpy()
        actions: dict[AgentId, Any] = {}
        self.episodes[request.episode].append(actions)
        for agent in request.agents:
            space = request.action_spaces[agent]
            mask = self.mask(request, agent, space).usable
            size = scalars(space)
            if self._data is not None and request.step < self._drawn and size <= self._left:
                self._left -= size
                try:
                    strategy = action_strategy(space, mask, numpy=self._numpy)
                    actions[agent] = self._data.draw(strategy)
                except Exception as err:
                    if type(err).__module__.startswith("hypothesis."):
                        self.draw_error = err
                    raise
            else:
                actions[agent] = fallback_action(space, self._rng.getrandbits(32), mask)
        return actions

    def _draw_numpy(self) -> bool:
        """Whether this episode's drawn ``Discrete`` actions are numpy integers (as
        ``space.sample()`` and numpy policies give) rather than Python ints: drawn per episode,
        so both are sent and a failure shrinks to the one the env cannot take."""
        if self._data is None or self._drawn <= 0:
            return False
        from hypothesis import strategies as st

        try:
            return bool(self._data.draw(st.booleans(), label="numpy integer actions"))
        except Exception as err:
            if type(err).__module__.startswith("hypothesis."):
                self.draw_error = err
            raise


class ScriptAgent(_MaskReader, Callback):
    """Replays a recorded script; past its end, deterministic seeded actions.

    With ``stop_at_end`` the run stops once the last scripted step is done (a reproducer ends
    where its failure is).
    """

    def __init__(
        self, episodes: tuple[tuple[Mapping[AgentId, Any], ...], ...], *, stop_at_end: bool = False
    ) -> None:
        super().__init__()
        self._episodes = episodes
        self._stop_at_end = stop_at_end
        self._control: Any = None

    def on_train_start(self, data: Any) -> None:
        self._control = data.control

    def on_reset(self, data: Any) -> None:
        last = len(self._episodes) - 1
        if self._stop_at_end and data.episode == last and not self._episodes[last]:
            self._control.request_stop("end of the reproducer's script (a failure at reset)")

    def after_step(self, data: StepData) -> None:
        last = len(self._episodes) - 1
        if (
            self._stop_at_end
            and data.episode == last
            and data.step >= len(self._episodes[last]) - 1
        ):
            self._control.request_stop("end of the reproducer's script")

    def get_action(self, request: ActionRequest) -> dict[AgentId, Any]:
        script = self._episodes[request.episode] if request.episode < len(self._episodes) else ()
        joint = script[request.step] if request.step < len(script) else {}
        out = {}
        for agent in request.agents:
            space = request.action_spaces[agent]
            mask = self.mask(request, agent, space).usable  # read for each: a replay's API-9
            if agent in joint:
                out[agent] = joint[agent]
            else:
                # crc32, not hash(): str hashes differ between processes, and a replay runs
                # in another process than the check that saved the reproducer
                seed = zlib.crc32(repr((request.episode, request.step, agent)).encode())
                out[agent] = fallback_action(space, seed, mask)
        return out
