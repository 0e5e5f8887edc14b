"""Action scripts and reproducers: a seed plus the joint action of every step.

A reproducer is everything needed to replay a failing run exactly: the target, the run seed
(episode ``i`` resets with ``seed + i``), and per episode the list of joint actions. It is
saved as JSON (``--save-repro``), replayed by ``marlspec check TARGET --replay-repro PATH``, and
printed as a runnable Python snippet.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from marlspec.errors import LoadError

__all__ = [
    "Reproducer",
    "decode_action",
    "encode_action",
    "load_reproducers",
    "save_reproducers",
]

_FORMAT = "marlspec-reproducer/1"


def encode_action(value: Any) -> Any:
    """A JSON-safe form of an action that :func:`decode_action` turns back into the same value."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, np.generic):
        return {"__scalar__": value.item(), "dtype": str(value.dtype)}
    if isinstance(value, bool | int | float | str) or value is None:
        return value
    if isinstance(value, Mapping):
        return {"__dict__": {str(k): encode_action(v) for k, v in value.items()}}
    if _is_graph(value):  # a NamedTuple: saved as a tuple, it replayed as one (no .nodes)
        return {"__graph__": [encode_action(v) for v in value]}
    if isinstance(value, tuple | list):
        return {
            "__tuple__" if isinstance(value, tuple) else "__list__": [
                encode_action(v) for v in value
            ]
        }
    raise TypeError(f"cannot record an action of type {type(value).__name__}")


def decode_action(value: Any) -> Any:
    """The action :func:`encode_action` encoded."""
    if isinstance(value, dict):
        if "__ndarray__" in value:
            return np.asarray(value["__ndarray__"], dtype=value["dtype"])
        if "__scalar__" in value:
            return np.dtype(value["dtype"]).type(value["__scalar__"])
        if "__dict__" in value:
            return {k: decode_action(v) for k, v in value["__dict__"].items()}
        if "__tuple__" in value:
            return tuple(decode_action(v) for v in value["__tuple__"])
        if "__graph__" in value:
            from gymnasium.spaces import GraphInstance

            return GraphInstance(*(decode_action(v) for v in value["__graph__"]))
        if "__list__" in value:
            return [decode_action(v) for v in value["__list__"]]
    return value


def _is_graph(value: Any) -> bool:
    """Whether ``value`` is a gymnasium ``GraphInstance`` (only looked up when gymnasium is
    loaded: an action can be one only then)."""
    spaces = sys.modules.get("gymnasium.spaces")
    return spaces is not None and isinstance(value, spaces.GraphInstance)


@dataclass(frozen=True, slots=True)
class Reproducer:
    """A failing run, shrunk, ready to replay.

    Attributes:
        target: the env target (``module:attr``), or a description for a Python factory.
        seed: the run seed.
        episodes: per episode, the joint action of each step.
        clause: the clause the run breaks.
        max_steps: the step limit per episode the run used.
    """

    target: str
    seed: int
    episodes: tuple[tuple[Mapping[str, Any], ...], ...]
    clause: str | None = None
    max_steps: int | None = None

    @property
    def steps(self) -> int:
        """Steps over all episodes."""
        return sum(len(e) for e in self.episodes)

    def to_json(self) -> dict[str, Any]:
        """The JSON object saved by ``--save-repro``."""
        return {
            "format": _FORMAT,
            "target": self.target,
            "clause": self.clause,
            "seed": self.seed,
            "max_steps": self.max_steps,
            "episodes": [
                [{str(a): encode_action(v) for a, v in joint.items()} for joint in episode]
                for episode in self.episodes
            ],
        }

    @classmethod
    def from_json(cls, data: Any, *, source: str = "<json>") -> Reproducer:
        """Parse a reproducer object.

        Raises:
            LoadError: for anything that is not a reproducer, with the reason.
        """
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise LoadError(f'{source}: not a marlspec reproducer (no "format": "{_FORMAT}")')
        try:
            episodes = tuple(
                tuple({a: decode_action(v) for a, v in joint.items()} for joint in episode)
                for episode in data["episodes"]
            )
            repro = cls(
                str(data["target"]),
                data["seed"],
                episodes,
                data.get("clause"),
                data.get("max_steps"),
            )
        except (KeyError, TypeError, ValueError, AttributeError, RecursionError) as err:
            raise LoadError(
                f"{source}: malformed reproducer ({type(err).__name__}: {err})"
            ) from None
        problem = repro._problem()
        if problem is not None:
            raise LoadError(f"{source}: malformed reproducer ({problem})")
        return repro

    def _problem(self) -> str | None:
        """Why this reproducer cannot be replayed as it says, or ``None``: a replay of no
        episode passed a failing env (every clause "pass", nothing run), a seed or step limit
        out of range was coerced (``1.9`` ran seed 1, ``-1`` failed a correct env), and a
        huge count of empty episodes ran for minutes."""
        from marlspec.spec.clauses import CLAUSES

        if type(self.seed) is not int or self.seed < 0:
            return f"seed must be a whole number of at least 0, got {self.seed!r}"
        steps = self.max_steps
        if steps is not None and (type(steps) is not int or not 1 <= steps <= MOST_STEPS):
            return f"max_steps must be null or a whole number from 1 to {MOST_STEPS}, got {steps!r}"
        if self.clause is not None and (type(self.clause) is not str or self.clause not in CLAUSES):
            return f"clause must be null or a clause ID of the spec, got {self.clause!r}"
        if not self.episodes and self.clause != "API-7":  # API-7's replay steps a fresh instance
            return "no episode to replay (a replay of nothing would pass any env)"
        if len(self.episodes) > MOST_EPISODES:
            return f"{len(self.episodes)} episodes, more than the {MOST_EPISODES} a check runs"
        return None

    def snippet(self) -> str:
        """A runnable Python snippet that replays this run and prints its findings."""
        episodes = json.dumps(self.to_json()["episodes"])
        return (
            "from marlspec.conformance import Reproducer, replay_reproducer\n"
            f"repro = Reproducer.from_json({{'format': {_FORMAT!r}, 'target': {self.target!r}, "
            f"'seed': {self.seed}, 'max_steps': {self.max_steps!r}, 'clause': {self.clause!r}, "
            f"'episodes': {episodes}}})\n"
            "print(replay_reproducer(repro).findings)\n"
        )


def fitted(repro: Reproducer, action_spaces: Mapping[Any, Any]) -> Reproducer:
    """``repro`` with each joint action keyed by the env's own agent ids (``action_spaces``'
    keys), its actions checked against their spaces.

    A saved reproducer's keys are JSON strings: an env whose ids are ints (``0``, ``1``) got
    none of its recorded actions (``"0"`` is not ``0``) and its replay drew others, a different
    run. A key that names no agent, or an action a basic space (Discrete, MultiDiscrete,
    MultiBinary, Box, Text) does not contain, was edited by hand or comes from another env:
    the env would be blamed for refusing it. A top-level ``Graph`` action that a file saved
    before ``GraphInstance`` was tagged (``"__graph__"``) holds as a plain tuple is a
    ``GraphInstance`` again (the env read ``action.nodes``: EXC-1 in the replay).

    Raises:
        LoadError: a key or an action that does not fit the env, naming where.
    """
    from gymnasium import spaces

    basic = (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Box, spaces.Text)
    by_name = {str(agent): agent for agent in action_spaces}  # one name each (API-2)
    episodes = []
    for e, episode in enumerate(repro.episodes):
        steps = []
        for s, joint in enumerate(episode):
            out: dict[Any, Any] = {}
            for key, saved in joint.items():
                agent = key if key in action_spaces else by_name.get(str(key))
                where = f"episode {e}, step {s}: the action for {str(key)!r}"
                if agent is None:
                    raise LoadError(
                        f"{repro.target}: the reproducer's {where} names none of the env's "
                        f"agents ({', '.join(map(repr, by_name))}): it was edited or is of "
                        "another env"
                    )
                space = action_spaces[agent]
                action = saved
                if isinstance(space, spaces.Graph) and type(saved) is tuple and len(saved) == 3:
                    action = spaces.GraphInstance(*saved)  # saved as a plain tuple
                if isinstance(space, basic) and not _contains(space, action):
                    raise LoadError(
                        f"{repro.target}: the reproducer's {where} is {action!r:.80}, not in "
                        f"its action space {space}: it was edited or is of another env"
                    )
                out[agent] = action
            steps.append(out)
        episodes.append(tuple(steps))
    return dataclasses.replace(repro, episodes=tuple(episodes))


def _contains(space: Any, action: Any) -> bool:
    try:
        return bool(space.contains(action))
    except Exception:  # an action of a type the space cannot even compare
        return False


MOST_BYTES = 256 << 20
"""The largest reproducer file read (256 MiB; a long shrunk run of image actions is MBs)."""
MOST_EPISODES = 10_000
"""More episodes than any check runs (its profile's, and the determinism runs')."""
MOST_STEPS = 10**6
"""The largest step limit a reproducer may give (a replay without one uses this)."""


class _KeyTwice(ValueError):
    """A JSON object of a reproducer file names a key twice."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are unique: with two ``"episodes"`` keys ``json`` keeps the
    last, and appending ``, "episodes": []`` to a saved reproducer made it replay nothing."""
    seen: set[str] = set()
    for key, _ in pairs:
        if key in seen:
            raise _KeyTwice(f"the key {key!r} is given twice in one object")
        seen.add(key)
    return dict(pairs)


def save_reproducers(path: str | Path, reproducers: Sequence[Reproducer]) -> None:
    """Write reproducers as a JSON list."""
    Path(path).write_text(
        json.dumps([r.to_json() for r in reproducers], indent=1) + "\n", encoding="utf-8"
    )


def load_reproducers(path: str | Path) -> list[Reproducer]:
    """Read what :func:`save_reproducers` wrote (a single object is accepted too).

    Raises:
        LoadError: missing file, not a regular file or too large, not JSON (a key given twice
            included), not reproducers, or none.
    """
    source = str(path)
    file = Path(path)
    if file.exists() and not file.is_file():  # a FIFO blocks, /dev/zero never ends
        raise LoadError(f"{source}: not a regular file (a reproducer file is JSON)")
    try:
        with file.open("rb") as handle:
            raw = handle.read(MOST_BYTES + 1)
    except OSError as err:
        raise LoadError(f"{source}: cannot read ({err.strerror or err})") from None
    if len(raw) > MOST_BYTES:
        raise LoadError(f"{source}: larger than {MOST_BYTES} bytes: no reproducer is")
    try:
        data = json.loads(raw.decode("utf-8"), object_pairs_hook=_unique_keys)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise LoadError(f"{source}: not JSON ({err})") from None
    except _KeyTwice as err:
        raise LoadError(f"{source}: not a reproducer file: {err}") from None
    except (RecursionError, ValueError) as err:  # nested too deep; an int past the digit limit
        raise LoadError(f"{source}: not JSON marlspec can read ({type(err).__name__})") from None
    items = data if isinstance(data, list) else [data]
    if not items:  # replaying nothing would pass any target: --save-repro never writes []
        raise LoadError(f"{source}: holds no reproducers (an empty list)")
    return [Reproducer.from_json(item, source=source) for item in items]
