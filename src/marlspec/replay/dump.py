"""TransitionDump: every transition a replay fed the trainer, as JSON Lines or a NumPy ``.npz``.

``marlspec replay BAG --dump FILE`` uses it, so a user can look at what the trainer saw. A
``.jsonl`` file (any other suffix too) gets one object per transition::

    {"episode": 0, "step": 3, "agents": ["robot"], "observations": {"robot": [0.1, 0.2]},
     "actions": {...}, "rewards": {...}, "terminations": {...}, "truncations": {...},
     "next_observations": {...}, "next_agents": [...], "infos": {...}, "state": null,
     "next_state": null, "bag": {"log_time_ns": ..., "commit": null, "logged_actions": {...}}}

Arrays become (nested) lists, NumPy scalars plain numbers, non-finite floats the strings
``"NaN"``, ``"Infinity"``, ``"-Infinity"`` (strict JSON has no such numbers), and any other
object its ``repr``. A ``.npz`` file holds ``episode`` and ``step`` (one row per transition) and,
per agent ``A`` and field ``F`` (``observation``, ``action``, ``reward``, ``next_observation``,
``terminated``, ``truncated``), the array ``F/A`` of the rows where ``A`` acted, with ``index/A``
giving those rows.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from marlspec.contracts.records import StepData, TrainEnd, TrainStart
from marlspec.trainer.control import RunControl
from marlspec.trainer.hooks import Callback

from .env import BagStep

__all__ = ["TransitionDump", "jsonable"]

_NONFINITE = {math.inf: "Infinity", -math.inf: "-Infinity"}


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON data (see the module docstring)."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        return "NaN" if math.isnan(value) else _NONFINITE[value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return repr(value)


_PER_AGENT = (
    ("observation", "observations"),
    ("action", "actions"),
    ("reward", "rewards"),
    ("next_observation", "next_observations"),
    ("terminated", "terminations"),
    ("truncated", "truncations"),
)


class TransitionDump(Callback):
    """Writes every ``after_step`` transition to ``path`` (``.npz``: NumPy arrays; else JSONL).

    The file is opened at ``on_train_start`` (a replay that never starts writes none) and is
    complete at ``on_train_end``. A write that fails (a full disk, a device that refuses it)
    raises nothing into the run, whose findings are about the bag: the dump stops, asks the
    run to stop, and says why in :attr:`error` (the command's exit 2).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.count = 0
        """Transitions written."""
        self.error: str | None = None
        """Why the dump could not be written (``None``: it was, or is being, written)."""
        self._npz = self.path.suffix.lower() == ".npz"
        self._file: IO[str] | None = None
        self._rows: list[StepData] = []
        self._control: RunControl | None = None

    def on_train_start(self, data: TrainStart) -> None:
        self.count = 0
        self._rows = []
        self.error = None
        self._control = data.control
        if not self._npz:
            with self._writing():
                self._file = self.path.open("w", encoding="utf-8")

    def after_step(self, data: StepData) -> None:
        if self.error is not None:
            return
        self.count += 1
        if self._npz:
            self._rows.append(data)
            return
        if self._file is None:
            return
        bag = data.extras.get(BagStep)
        line = {
            "episode": data.episode,
            "step": data.step,
            "agents": list(data.agents),
            "observations": jsonable(data.observations),
            "actions": jsonable(data.actions),
            "rewards": jsonable(data.rewards),
            "terminations": jsonable(data.terminations),
            "truncations": jsonable(data.truncations),
            "next_observations": jsonable(data.next_observations),
            "next_agents": list(data.next_agents),
            "infos": jsonable(data.infos),
            "state": jsonable(data.state),
            "next_state": jsonable(data.next_state),
            "bag": None
            if bag is None
            else {
                "log_time_ns": bag.log_time_ns,
                "commit": bag.commit,
                "logged_actions": jsonable(bag.logged_actions),
            },
        }
        with self._writing():
            self._file.write(json.dumps(line, separators=(",", ":")) + "\n")

    def on_train_end(self, data: TrainEnd) -> None:
        self.close()

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if self._file is not None:
            with self._writing():
                self._file.close()  # what is still buffered is written here
            self._file = None
        if self._npz and self.error is None:
            savez: Any = np.savez  # Any: its stubs type **kwds as its allow_pickle flag
            with self._writing():
                savez(self.path, **self._arrays())
        self._rows = []

    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        """Turn a failed write into :attr:`error`, the file dropped and the run asked to stop."""
        try:
            yield
        except OSError as err:
            self.error = f"cannot write --dump {self.path}: {err.strerror or err}"
            if self._file is not None:
                with contextlib.suppress(OSError):
                    self._file.close()
                self._file = None
            self._rows = []
            if self._control is not None:
                self._control.request_stop("the --dump file could not be written")

    def _arrays(self) -> dict[str, np.ndarray]:
        rows = self._rows
        arrays: dict[str, np.ndarray] = {
            "episode": np.array([r.episode for r in rows], dtype=np.int64),
            "step": np.array([r.step for r in rows], dtype=np.int64),
        }
        agents: list[Any] = []
        for r in rows:
            agents += [a for a in r.agents if a not in agents]
        for agent in agents:
            index = [i for i, r in enumerate(rows) if agent in r.agents]
            arrays[f"index/{agent}"] = np.array(index, dtype=np.int64)
            for name, attr in _PER_AGENT:
                values = [getattr(rows[i], attr).get(agent) for i in index]
                try:
                    arrays[f"{name}/{agent}"] = np.stack([np.asarray(v) for v in values])
                except ValueError:  # shapes differ: keep the objects (np.load(allow_pickle=True))
                    stacked = np.empty(len(values), dtype=object)
                    stacked[:] = values
                    arrays[f"{name}/{agent}"] = stacked
        return arrays
