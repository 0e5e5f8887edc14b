"""What the env child sends back: outcomes the checker's process can read without user code.

An info may hold anything (PettingZoo allows it, and a trainer in the env's own process would
never notice): a lambda, a lock, a generator, an instance of a class of the env's own module. The
env child (:mod:`.remote`) pickles every outcome it sends, and the checker's process unpickles it;
that must neither fail (a lock does not pickle) nor import the env's modules there (user code
runs only in the child, DESIGN.md; unpickling an instance imports its class's module, and a
``__reduce__`` could run anything). So an outcome is pickled by a pickler that lets through only
values of the standard containers and of a few known libraries (numpy, gymnasium, marlspec), and
puts an :class:`Unpicklable` naming the type in the place of anything else, keeping the
structure around it. The env is not blamed: an exception in the env process is EXC-1, and this
is none.
"""

from __future__ import annotations

import io
import pickle
import types
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from marlspec.contracts.frozen import ReadOnlyDict

__all__ = [
    "Unpicklable",
    "portable_spec",
    "send_transferable",
    "transferable",
    "transferable_bytes",
]

_SAFE_ROOTS = frozenset(
    {"builtins", "collections", "datetime", "numpy", "gymnasium", "marlspec", "_codecs", "copyreg"}
)
"""Top-level packages whose values may cross: importing them in the checker runs no user code."""
_MAX_DEPTH = 32
"""Deeper than this, a value that does not pickle is replaced as a whole."""
_ROUTINES = (
    type,
    types.FunctionType,
    types.BuiltinFunctionType,
    types.MethodType,
    types.BuiltinMethodType,
)


@dataclass(frozen=True, slots=True)
class Unpicklable:
    """Stands for a value the env returned that is not sent to the checker's process.

    Attributes:
        type_name: the qualified name of the value's type (``builtins.function``,
            ``_thread.lock``, ``my_env.Pose``...). Two placeholders of one type are equal, so
            the determinism checks compare what they can see and nothing else.
    """

    type_name: str

    def __repr__(self) -> str:
        return f"<unpicklable {self.type_name}>"


def _type_name(value: Any) -> str:
    kind = type(value)
    return f"{kind.__module__}.{kind.__qualname__}"


def _safe(value: Any) -> bool:
    """Whether unpickling ``value`` imports only modules of :data:`_SAFE_ROOTS`."""
    owner = value if isinstance(value, _ROUTINES) else type(value)
    module = getattr(owner, "__module__", None)
    return isinstance(module, str) and module.partition(".")[0] in _SAFE_ROOTS


class _Pickler(pickle.Pickler):
    """Pickles values of safe modules as usual and anything else as an :class:`Unpicklable`."""

    def reducer_override(self, obj: Any) -> Any:
        if _safe(obj):
            return NotImplemented
        return (Unpicklable, (_type_name(obj),))


def _dumps(value: Any) -> bytes:
    buffer = io.BytesIO()
    _Pickler(buffer, pickle.HIGHEST_PROTOCOL).dump(value)
    return buffer.getvalue()


def _pickles(value: Any) -> bool:
    try:
        _dumps(value)
    except Exception:  # whatever pickling raises (PicklingError, TypeError, AttributeError...)
        return False
    return True


def transferable(value: Any, depth: int = 0) -> Any:
    """``value`` with every leaf that does not pickle replaced by an :class:`Unpicklable`.

    Named tuples, tuples, lists and mappings (``ReadOnlyDict`` stays ``ReadOnlyDict``) are
    rebuilt around their items; any other value that does not pickle is replaced whole.
    """
    if _pickles(value):
        return value
    if depth < _MAX_DEPTH:
        if isinstance(value, tuple) and hasattr(value, "_fields"):  # ResetOutcome, StepOutcome
            return type(value)(*(transferable(v, depth + 1) for v in value))
        if type(value) in (tuple, list):
            return type(value)(transferable(v, depth + 1) for v in value)
        if isinstance(value, ReadOnlyDict) or type(value) is dict:
            items = {k: transferable(v, depth + 1) for k, v in value.items()}
            return ReadOnlyDict(items) if isinstance(value, ReadOnlyDict) else items
        if isinstance(value, Mapping):
            return {k: transferable(v, depth + 1) for k, v in value.items()}
    return Unpicklable(_type_name(value))


def transferable_bytes(message: Any) -> bytes:
    """``message`` pickled for the checker's process (placeholders where needed)."""
    try:
        return _dumps(message)
    except Exception:  # a value of a safe type that does not pickle (a generator)
        return _dumps(transferable(message))


def send_transferable(conn: Any, message: Any) -> None:
    """Send ``message`` on ``conn`` (a ``multiprocessing`` ``Connection``), made transferable.

    ``Connection.recv`` unpickles what ``send_bytes`` sent exactly as what ``send`` sent, so the
    receiving side needs nothing special.
    """
    conn.send_bytes(transferable_bytes(message))


def _portable_space(space: Any, where: str) -> Any:
    """``space`` as a plain gymnasium space the checker can unpickle and draw from.

    A space of a class defined in the env's own code would import that code in the checker's
    process when unpickled (and fail there outright for a file target), so a subclass of a
    gymnasium space is rebuilt as that gymnasium class with the same parameters; composite
    spaces are rebuilt around their parts.

    Raises:
        LoadError: ``space`` is of a class that subclasses no gymnasium space marlspec knows.
    """
    from gymnasium import spaces

    from marlspec.errors import LoadError

    if isinstance(space, spaces.Dict):
        parts = {k: _portable_space(v, f"{where}[{k!r}]") for k, v in space.spaces.items()}
        return (
            space
            if type(space) is spaces.Dict and all(parts[k] is v for k, v in space.spaces.items())
            else spaces.Dict(parts)
        )
    if isinstance(space, spaces.Tuple):
        items = tuple(_portable_space(v, f"{where}[{i}]") for i, v in enumerate(space.spaces))
        return (
            space
            if type(space) is spaces.Tuple
            and all(a is b for a, b in zip(items, space.spaces, strict=True))
            else spaces.Tuple(items)
        )
    if space is None or _safe(space):
        return space
    if isinstance(space, spaces.Box):
        return spaces.Box(space.low, space.high, space.shape, space.dtype)
    if isinstance(space, spaces.Discrete):
        return spaces.Discrete(int(space.n), start=int(space.start))
    if isinstance(space, spaces.MultiDiscrete):
        return spaces.MultiDiscrete(space.nvec, dtype=space.dtype, start=space.start)
    if isinstance(space, spaces.MultiBinary):
        return spaces.MultiBinary(space.n)
    raise LoadError(
        f"{where} is a {_type_name(space)}, a space class of the env's own code that subclasses "
        "no gymnasium Box, Discrete, MultiDiscrete, MultiBinary, Dict or Tuple: marlspec "
        "checks spaces outside the env's process and cannot use it there"
    )


def portable_spec(spec: Any) -> Any:
    """The :class:`~marlspec.EnvSpec` with every space made portable (see
    :func:`_portable_space`); ``spec`` itself when all its spaces are gymnasium's own.

    Raises:
        LoadError: a space of the env's own class that marlspec cannot rebuild.
    """
    import dataclasses

    observation = {
        a: _portable_space(s, f"observation_space({a!r})")
        for a, s in spec.observation_spaces.items()
    }
    action = {a: _portable_space(s, f"action_space({a!r})") for a, s in spec.action_spaces.items()}
    state = _portable_space(spec.state_space, "state_space")
    if (
        state is spec.state_space
        and all(observation[a] is s for a, s in spec.observation_spaces.items())
        and all(action[a] is s for a, s in spec.action_spaces.items())
    ):
        return spec
    return dataclasses.replace(
        spec, observation_spaces=observation, action_spaces=action, state_space=state
    )
