"""What the env child sends back: outcomes the checker's process can read without user code.

An info may hold anything (PettingZoo allows it, and a trainer in the env's own process would
never notice): a lambda, a lock, a generator, an instance of a class of the env's own module. The
env child (:mod:`.remote`) pickles every outcome it sends, and the checker's process unpickles it;
that must neither fail (a lock does not pickle) nor import the env's modules there (user code
runs only in the child, DESIGN.md; unpickling an instance imports its class's module, and a
``__reduce__`` could run anything). So an outcome is pickled by a pickler that lets through only
values of the standard containers and of a few known libraries (numpy, gymnasium, marlspec)
that the checker's :func:`loads` takes (a value of an unusual type, such as a masked array or a
``defaultdict``, once its own pickle has loaded through :func:`loads` in the child), and puts an
:class:`Unpicklable` naming the type in the place of anything else (a ufunc, ``numpy.finfo``),
keeping the structure around it. The env is not blamed: an exception in the env process is
EXC-1, and this is none.

That pickler runs in the child, next to user code, so it is a courtesy, not the guard: code in the
child can replace it, or send its own bytes. The guard is :func:`loads`, which the checker's
process uses for every message of every supervised child (:meth:`.child.Child.receive`): an
unpickler that resolves only data types of those libraries and the few functions numpy and
``copyreg`` rebuild their values with. A message naming anything else (``builtins.exec``, a class
of the user's module, ``numpy.memmap``) raises :class:`ForeignObject` and is never loaded.
"""

from __future__ import annotations

import builtins
import collections
import dataclasses
import enum
import hashlib
import importlib
import io
import pickle
import sys
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.errors import LoadError

__all__ = [
    "ForeignObject",
    "Unpicklable",
    "loads",
    "portable_spec",
    "send_transferable",
    "transferable",
    "transferable_bytes",
]

_SAFE_ROOTS = frozenset(
    {
        "builtins",
        "collections",
        "datetime",
        "decimal",
        "fractions",
        "numpy",
        "gymnasium",
        "marlspec",
        "_codecs",
        "copyreg",
    }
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
    digest: str = ""
    """A digest of the value's own pickle, made in the env's process (empty when it does not
    pickle there either): two placeholders of one type are equal only when their values pickle
    alike, so an info of the env's own class that changes from run to run is still seen (DET-1)."""

    def __repr__(self) -> str:
        return f"<unpicklable {self.type_name}>"


def _type_name(value: Any) -> str:
    kind = type(value)
    return f"{kind.__module__}.{kind.__qualname__}"


def _digest(value: Any) -> str:
    """A digest of what ``value`` holds, the same in every process for an equal value: its
    attributes, items and array bytes walked in a canonical order (the items of a set and of a
    mapping sorted, so neither ``PYTHONHASHSEED`` nor insertion order counts), not its pickle (a
    set pickles in hash order). Empty when nothing of it can be read."""
    parts: list[str] = []
    try:
        _canonical(value, parts, 0)
    except Exception:  # an attribute or item that raises when read: only the type counts
        return ""
    if len(parts) == 1 or parts[1:] == [""]:  # a function, a lock: nothing but its type
        return ""
    return hashlib.sha256("\x1f".join(parts).encode("utf-8", "surrogatepass")).hexdigest()[:32]


_MAX_PARTS = 20_000
"""Values walked for one digest at most (a bigger one is compared on its first ones)."""


def _canonical(value: Any, parts: list[str], depth: int) -> None:
    import numpy as np

    if len(parts) > _MAX_PARTS or depth > 24:
        parts.append("...")
        return
    kind = type(value)
    if value is None or kind in (bool, int, float, complex, str, bytes):
        parts.append(f"{kind.__name__}:{value!r}")
    elif isinstance(value, np.ndarray) and not value.dtype.hasobject:
        data = hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()
        parts.append(f"array:{value.dtype.str}:{value.shape}:{data}")
    elif isinstance(value, np.generic):
        parts.append(f"{value.dtype.str}:{value.item()!r}")
    elif isinstance(value, Mapping | set | frozenset):
        items = value.items() if isinstance(value, Mapping) else ((v, None) for v in value)
        texts = []
        for key, item in items:
            sub: list[str] = []
            _canonical(key, sub, depth + 1)
            _canonical(item, sub, depth + 1)
            texts.append("\x1e".join(sub))
        parts.append(f"{_type_name(value)}{{{len(texts)}")
        parts.extend(sorted(texts))
    elif isinstance(value, list | tuple | np.ndarray):  # (an array here holds objects)
        parts.append(f"{_type_name(value)}[{len(value)}")
        for item in value:
            _canonical(item, parts, depth + 1)
    else:
        parts.append(_type_name(value))
        state = getattr(value, "__dict__", None)
        fields = dict(state) if isinstance(state, dict) else {}
        for slots in (getattr(c, "__slots__", ()) for c in kind.__mro__):
            for name in (slots,) if isinstance(slots, str) else slots:
                if name not in ("__dict__", "__weakref__") and hasattr(value, name):
                    fields[name] = getattr(value, name)
        if fields:
            _canonical(fields, parts, depth + 1)
        elif not isinstance(value, _ROUTINES):  # an object of C: what it says of itself,
            text = repr(value)  # unless that is its address
            parts.append("" if " at 0x" in text else f"={text}")


def _named(value: Any) -> bool:
    """Whether pickle writes ``value`` as its module and name (a class, a function; Cython's
    functions too, such as numpy's ``__pyx_unpickle_SeedSequence``)."""
    return isinstance(value, _ROUTINES) or type(value).__name__ in _CYTHON_FUNCTIONS


_CYTHON_FUNCTIONS = frozenset({"cython_function_or_method", "fused_cython_function"})


def _found_as_claimed(owner: Any) -> bool:
    """Whether ``owner`` (a class or routine) is found under the module and name it claims, in
    a module of :data:`_SAFE_ROOTS` (a class that sets its ``__module__`` to ``"builtins"`` is
    not taken at its word)."""
    module = getattr(owner, "__module__", None)
    if not isinstance(module, str) or module.partition(".")[0] not in _SAFE_ROOTS:
        return False
    found: Any = sys.modules.get(module)
    for part in str(getattr(owner, "__qualname__", "")).split("."):
        found = getattr(found, part, None)
    return found is owner


def _safe(value: Any) -> bool:
    """Whether ``value`` crosses as itself: unpickling it in the checker (:func:`loads`) loads
    it, and imports only modules of :data:`_SAFE_ROOTS`.

    A class or routine must be one :func:`loads` resolves by its name. An instance must be of a
    class found under the module and name it claims; an instance of a type whose pickles
    :func:`loads` always takes (arrays, numpy scalars, marlspec's records...) is taken at once,
    any other (a masked array, a ``Generator``, a ``defaultdict``, a ufunc) only when its own
    pickle loads there (its parts are vetted the same way as they are pickled): else it is sent
    as a placeholder, never as bytes the checker refuses."""
    if _named(value):
        if _RESOLVED.get(id(value)) is value:
            return True
        if not (_found_as_claimed(value) and _loads_by_name(value)):
            return False
        _RESOLVED[id(value)] = value
        return True
    kind = type(value)
    usual = _USUAL.get(id(kind))
    if usual is None or usual[0] is not kind:
        if not _found_as_claimed(kind):
            return False
        usual = _USUAL[id(kind)] = (kind, _usual(kind))
    return usual[1] or _loads_here(value)


_BY_NAME: dict[tuple[str, str], bool] = {}
"""Per module and name of a class or routine of :data:`_SAFE_ROOTS`: whether :func:`loads`
resolves it."""
_RESOLVED: dict[int, Any] = {}
"""The classes and routines found where they claim to be and resolved by :func:`loads`, by id
(no user ``__hash__`` runs; they are of :data:`_SAFE_ROOTS`, so few, and kept)."""
_USUAL: dict[int, tuple[type, bool]] = {}
"""Per type of :data:`_SAFE_ROOTS` found where it claims to be, by id: whether every value's
pickle loads (else each value's is tried)."""


def _loads_by_name(value: Any) -> bool:
    """Whether :func:`loads` resolves ``value`` (found where it claims) by its name."""
    key = (str(value.__module__), str(value.__qualname__))
    known = _BY_NAME.get(key)
    if known is None:
        try:
            known = _find(*key) is value
        except ForeignObject:
            known = False
        _BY_NAME[key] = known
    return known


def _usual(kind: type) -> bool:
    """Whether every value of ``kind`` pickles to what :func:`loads` takes, whatever it holds
    (its parts are vetted on their own): numpy's plain arrays, scalars and dtypes, the value
    types of the standard library (not a ``defaultdict``: it is rebuilt by calling its
    factory), marlspec's records and gymnasium's spaces."""
    import numpy as np

    if kind is np.ndarray or issubclass(kind, np.generic | np.dtype):
        return True
    root = kind.__module__.partition(".")[0]
    if root == "builtins":
        return kind.__name__ in _BUILTINS or issubclass(kind, BaseException)
    if root in _PLAIN_ROOTS:
        return kind is not collections.defaultdict
    return root in ("marlspec", "gymnasium") and _data_type(kind)


_TRIED: list[dict[int, tuple[Any, bool]]] = []
"""While a message is pickled, one dict: the values tried so far (each kept alive, so that no
other value takes its id) and whether their pickles load."""


def _loads_here(value: Any) -> bool:
    """Whether ``value``'s own pickle (its parts vetted as they are pickled) loads through
    :func:`loads`; a value being tried counts as loading (its parts are what is tried)."""
    if not _TRIED:  # not within a message's pickling: a record of its own
        _TRIED.append({})
        try:
            return _loads_here(value)
        finally:
            _TRIED.clear()
    tried = _TRIED[0]
    key = id(value)
    if key in tried:
        return tried[key][1]
    tried[key] = (value, True)  # itself, while its own pickle is made and loaded
    kind = type(value)
    try:
        before = _PLACEHOLDERS[0]
        data = _dumps(value)
        whole = _PLACEHOLDERS[0] == before  # no part of it was replaced
        if whole and kind in _LOADED:
            return True
        loads(data)
    except Exception:  # ForeignObject, or a rebuilder that refused a placeholder
        tried[key] = (value, False)
        return False
    if whole:
        _LOADED.add(kind)
    return True


_PLACEHOLDERS = [0]
"""How many placeholders this process's pickler has written."""
_LOADED: set[type] = set()
"""The types of values whose pickle, with no part replaced, loaded through :func:`loads`:
another such value is taken without loading it (its names were all resolved as they were
pickled, its rebuilders are its type's; loading is what costs, about 200 µs a value)."""


class _Pickler(pickle.Pickler):
    """Pickles values of safe modules as usual and anything else as an :class:`Unpicklable`."""

    def reducer_override(self, obj: Any) -> Any:
        if _safe(obj):
            return NotImplemented
        array = _tensor_as_array(obj)
        if array is not None:
            return array.__reduce__()
        _PLACEHOLDERS[0] += 1
        return (Unpicklable, (_type_name(obj), _digest(obj)))


def _tensor_as_array(value: Any) -> Any:
    """A tensor of an array library (torch, jax, cupy: a value with ``__dlpack__`` and
    ``__array__``, not a class) as the numpy array it converts to, or ``None``.

    gymnasium judges such an observation by ``np.asarray`` of it (``Box.contains``), and an env
    that returns torch tensors (VMAS-style) is a correct env: sent as a placeholder, SP-1
    failed it and DET could not compare it. The array crosses as itself (its dtype: a float64
    tensor for a float32 space is SP-1 here, as a float64 array is). One that does not convert
    (a ``meta`` tensor, bfloat16) stays a placeholder."""
    from marlspec.checks.compare import tensor_array

    kind = type(value)
    if isinstance(value, type) or not (hasattr(kind, "__dlpack__") and hasattr(kind, "__array__")):
        return None
    array = tensor_array(value)  # a tensor needing a gradient too: detach().cpu()
    return None if array is None or array.dtype.hasobject else array


# -- the checker's side: what it loads -------------------------------------------------------


class ForeignObject(pickle.UnpicklingError):
    """A message named a global that the checker's process does not load.

    Attributes:
        name: ``module.name`` as the message gave it.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        super().__init__(
            f"it sent a value that is not transferable: an object naming {name}, which "
            "marlspec does not load outside the child (only data of the standard library, "
            "numpy, gymnasium and marlspec crosses; marlspec's pickler in the child sends any "
            "other value as a placeholder, and this one came past it)"
        )


_REBUILDERS = frozenset(
    {
        ("copyreg", "_reconstructor"),
        ("_codecs", "encode"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy.ma.core", "_mareconstruct"),
        ("numpy.random._pickle", "__bit_generator_ctor"),
        ("numpy.random._pickle", "__generator_ctor"),
        ("numpy.random._pickle", "__randomstate_ctor"),
        ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
        ("marlspec.contracts.extras", "Extras"),
    }
)
"""The functions that are not types but rebuild values of safe types (numpy's arrays, scalars,
masked arrays and generators; ``copyreg``'s default reduction; bytes of protocol 2), and
marlspec's one record part that is no dataclass (``Extras``, whose payloads are checked as they
are unpickled). Each builds data from its arguments and calls nothing it is given but types
this unpickler resolved: ``_mareconstruct(subtype, baseclass, shape, dtype)`` is
``ndarray.__new__`` twice and ``subtype.__new__``; numpy's generator constructors look a name up
in their fixed table of bit generators, or call a class or callable of the message (one this
unpickler resolved, which the message could call itself); Cython's
``__pyx_unpickle_SeedSequence`` checks a checksum and calls ``SeedSequence.__new__``."""
_BUILTINS = frozenset(
    {"bool", "bytearray", "bytes", "complex", "dict", "float", "frozenset", "int", "list"}
    | {"range", "set", "slice", "str", "tuple", "Ellipsis", "NotImplemented"}
)
_PLAIN_ROOTS = frozenset({"collections", "datetime", "decimal", "fractions"})
"""Standard modules every type of which is a value type (containers, dates, numbers)."""


def _data_type(found: Any) -> bool:
    """Whether ``found`` is a class that builds plain data when called with any arguments: a
    dataclass, an enum, an exception, a container or number subclass, a gymnasium space or a
    numpy array (a masked one too), scalar, dtype, generator or polynomial (never
    ``numpy.memmap``, which opens a file, nor ``finfo`` and ``iinfo``, whose class caches a
    crafted state would rewrite)."""
    import numpy as np

    if not isinstance(found, type):
        return False
    if issubclass(found, np.memmap):
        return False
    if dataclasses.is_dataclass(found) or issubclass(found, enum.Enum | BaseException):
        return True
    if issubclass(found, tuple | list | dict | set | frozenset | int | float | str | bytes):
        return True
    if issubclass(found, np.ndarray | np.generic | np.dtype | np.random.BitGenerator):
        return True
    if issubclass(found, np.random.Generator | np.random.RandomState | np.random.SeedSequence):
        return True
    polynomials = sys.modules.get("numpy.polynomial._polybase")
    if polynomials is not None and issubclass(found, polynomials.ABCPolyBase):
        return True  # a state of coefficient arrays (its __setstate__ sets the instance's dict)
    from gymnasium import spaces

    return issubclass(found, spaces.Space)


_IMPORTABLE = frozenset(
    {"collections", "datetime", "decimal", "fractions", "copyreg", "_codecs"}
    | {"numpy.ma", "numpy.ma.core", "numpy.polynomial", "numpy.polynomial._polybase"}
    | {f"numpy.polynomial.{kind}" for kind in ("polynomial", "chebyshev", "legendre")}
    | {f"numpy.polynomial.{kind}" for kind in ("laguerre", "hermite", "hermite_e")}
)
"""Modules :func:`loads` may import, with marlspec's own (:func:`_ours`); any other module must
already be loaded in the checker's process (importing one runs its code: ``numpy.f2py.__main__``
runs f2py, ``marlspec.__main__`` the CLI). numpy's masked arrays and polynomials are imported
the first time a message names them (numpy does not import them itself)."""
_CONSTANTS = frozenset({("marlspec.contracts.needs", "NOT_CAPTURED")})
"""The module-level values of marlspec that pickle by name."""


def _ours(module: str) -> bool:
    """A module of marlspec's own that importing runs nothing but definitions (every one but
    ``marlspec.__main__``, the CLI)."""
    parts = module.split(".")
    return (
        parts[0] == "marlspec" and "__main__" not in parts and all(p.isidentifier() for p in parts)
    )


def _resolve(module: str, name: str) -> Any:
    """``module.name`` read from the module's and classes' own dicts: no import (unless
    :data:`_IMPORTABLE`), no module ``__getattr__``, no descriptor runs."""
    loaded = sys.modules.get(module)
    if loaded is None and (module in _IMPORTABLE or _ours(module)):
        loaded = importlib.import_module(module)
    if loaded is None:
        raise ForeignObject(f"{module}.{name}")
    found: Any = loaded
    for part in name.split("."):
        space = vars(found) if isinstance(found, types.ModuleType | type) else None
        if space is None or part not in space:
            raise ForeignObject(f"{module}.{name}")
        found = space[part]
    return found


def _allowed_instance(value: Any) -> bool:
    """Whether pickle may write state into ``value`` (BUILD) or items into it: an instance of
    an allowed data type, never a class, module or routine (a class's attributes set by a
    crafted BUILD would change how the checker's own code runs)."""
    if isinstance(value, (type, types.ModuleType, *_ROUTINES)):
        return False
    kind = type(value)
    return kind.__module__.partition(".")[0] in _PLAIN_ROOTS or _data_type(kind)


def _guarded_load(
    plain: Callable[[Any], None], opcode: bytes, where: int, marked: bool
) -> Callable[[Any], None]:
    """``plain`` (an opcode's load), run only when the object it writes into is an
    :func:`_allowed_instance` (found ``where`` on the stack, or on the stack below the mark)."""

    def load(self: Any) -> None:
        stack = self.metastack[-1] if marked else self.stack
        target = stack[where] if stack else None
        if not _allowed_instance(target):
            raise ForeignObject(f"{_type_name(target)} (written into by opcode {opcode!r})")
        plain(self)
        if opcode == pickle.BUILD and dataclasses.is_dataclass(target):
            # state set past __init__: checked as if built (a Finding's clause, its str fields)
            check = getattr(type(target), "__post_init__", None)
            if check is not None:
                check(target)

    return load


def _find(module: str, name: str) -> Any:
    """The global ``module.name`` a message names, if it is one that may be loaded.

    Raises:
        ForeignObject: it is not.
    """
    qualified = f"{module}.{name}"
    root = module.partition(".")[0]
    if root not in _SAFE_ROOTS:
        raise ForeignObject(qualified)
    if module == "builtins":
        value = vars(builtins).get(name)
        if name in _BUILTINS or (isinstance(value, type) and issubclass(value, BaseException)):
            return value
        raise ForeignObject(qualified)
    found = _resolve(module, name)
    if (module, name) in _REBUILDERS or (module, name) in _CONSTANTS:
        return found
    if (root in _PLAIN_ROOTS and isinstance(found, type)) or _data_type(found):
        return found
    raise ForeignObject(qualified)


class _Unpickler(pickle._Unpickler):  # the Python one: its opcodes can be guarded one by one
    dispatch: ClassVar[dict[int, Callable[[Any], None]]] = dict(pickle._Unpickler.dispatch)

    def find_class(self, module: str, name: str) -> Any:
        return _find(module, name)

    # The opcodes that write into an object already built (its state, its items): only into
    # instances of data types. A crafted BUILD on a class sets the class's attributes (a
    # property of the report replaced by True), on a module its globals (this allowlist).
    for _opcode, _where, _marked in (
        (pickle.BUILD, -2, False),
        (pickle.APPEND, -2, False),
        (pickle.SETITEM, -3, False),
        (pickle.APPENDS, -1, True),
        (pickle.SETITEMS, -1, True),
        (pickle.ADDITEMS, -1, True),
    ):
        dispatch[_opcode[0]] = _guarded_load(dispatch[_opcode[0]], _opcode, _where, _marked)
    del _opcode, _where, _marked


def loads(data: bytes) -> Any:
    """Unpickle a message from a supervised child without loading anything of the user's.

    Raises:
        ForeignObject: the message names a global outside the data types that may cross, or
            writes into an object that is not an instance of one.
        pickle.UnpicklingError, EOFError, ...: the bytes are not a pickle, or build no value
            (a constructor of an allowed type refused its arguments).
    """
    return _Unpickler(io.BytesIO(data)).load()


def _dumps(value: Any) -> bytes:
    outermost = not _TRIED
    if outermost:
        _TRIED.append({})
    try:
        buffer = io.BytesIO()
        _Pickler(buffer, pickle.HIGHEST_PROTOCOL).dump(value)
        return buffer.getvalue()
    finally:
        if outermost:
            _TRIED.clear()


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
        LoadError: a space of the env's own class that marlspec cannot rebuild, or a possible
            agent without an action space.
    """
    observation = {
        a: _portable_space(s, f"observation_space({a!r})")
        for a, s in spec.observation_spaces.items()
    }
    action = {a: _portable_space(s, f"action_space({a!r})") for a, s in spec.action_spaces.items()}
    for agent, space in action.items():
        if space is None:
            raise LoadError(
                f"action_space({agent!r}) returned None: marlspec draws the check's actions from "
                "each possible agent's action space, so an env must declare one (a gymnasium "
                "space)"
            )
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
