"""Action scripts and reproducers: a seed plus the joint action of every step.

A reproducer is everything needed to replay a failing run exactly: the target, the run seed
(episode ``i`` resets with ``seed + i``), and per episode the list of joint actions. It is
saved as JSON (``--save-repro``), replayed by ``marlspec check TARGET --replay-repro PATH``, and
printed as a runnable Python snippet.
"""

from __future__ import annotations

import json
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
        if "__list__" in value:
            return [decode_action(v) for v in value["__list__"]]
    return value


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
            return cls(
                str(data["target"]),
                int(data["seed"]),
                episodes,
                data.get("clause"),
                data.get("max_steps"),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise LoadError(
                f"{source}: malformed reproducer ({type(err).__name__}: {err})"
            ) from None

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


def save_reproducers(path: str | Path, reproducers: Sequence[Reproducer]) -> None:
    """Write reproducers as a JSON list."""
    Path(path).write_text(
        json.dumps([r.to_json() for r in reproducers], indent=1) + "\n", encoding="utf-8"
    )


def load_reproducers(path: str | Path) -> list[Reproducer]:
    """Read what :func:`save_reproducers` wrote (a single object is accepted too).

    Raises:
        LoadError: missing file, not JSON, not reproducers, or none.
    """
    source = str(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise LoadError(f"{source}: cannot read ({err.strerror or err})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise LoadError(f"{source}: not JSON ({err})") from None
    items = data if isinstance(data, list) else [data]
    if not items:  # replaying nothing would pass any target: --save-repro never writes []
        raise LoadError(f"{source}: holds no reproducers (an empty list)")
    return [Reproducer.from_json(item, source=source) for item in items]
