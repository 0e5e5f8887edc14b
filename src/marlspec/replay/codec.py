"""The canonical value encoding: how recordings store values, and what the digest hashes.

One byte string per value, the same for equal values whatever their history, so it serves twice:
the recorder stores observations, actions, rewards, infos and states with it, and
:class:`~marlspec.replay.StepDataDigest` hashes it. It keeps types exactly (``float`` and
``np.float32`` differ, so do ``list`` and ``tuple``), so a decoded value re-encodes to the same
bytes. Format (version 1), one tag byte then the body, integers big-endian:

``N`` None · ``T``/``F`` bool · ``i`` int in 8 bytes · ``I`` larger int, decimal ·
``f`` float (IEEE 754 double) · ``s`` str (UTF-8) · ``b`` bytes ·
``a`` ndarray: dtype, ndim, dims, C-order data · ``g`` numpy scalar: dtype, data ·
``l`` list · ``t`` tuple · ``d`` mapping, entries sorted by their encoded key ·
``r`` any other object, as its ``repr`` (lossy: it decodes to an :class:`Opaque`).

Lengths are 4-byte unsigned; dtype strings are numpy's ``dtype.str`` (byte order included).
Mappings decode to ``dict`` (a ``ReadOnlyDict`` encodes like any mapping). Arrays of objects or
of structured dtypes are encoded as opaque.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marlspec.contracts.frozen import ReadOnlyDict

__all__ = [
    "CodecError",
    "Opaque",
    "decode",
    "encode",
    "encode_mapping_parts",
    "encode_tuple_parts",
]

_U32 = struct.Struct(">I")
_I64 = struct.Struct(">q")
_F64 = struct.Struct(">d")
_U64 = struct.Struct(">Q")
_I64_MIN, _I64_MAX = -(2**63), 2**63 - 1


class CodecError(ValueError):
    """Bytes that are not a valid encoding."""


@dataclass(frozen=True, slots=True)
class Opaque:
    """A value the encoding could not keep: only its ``repr`` was recorded."""

    repr: str


def _simple_dtype(dtype: np.dtype[Any]) -> bool:
    return dtype.fields is None and not dtype.hasobject and dtype.subdtype is None


_DTYPES: dict[np.dtype[Any], bytes] = {}


def _dtype_bytes(dtype: np.dtype[Any]) -> bytes:
    known = _DTYPES.get(dtype)
    if known is None:
        text = dtype.str.encode("ascii")
        known = _DTYPES[dtype] = bytes((len(text),)) + text
    return known


def _none(value: None) -> bytes:
    return b"N"


def _bool(value: bool) -> bytes:
    return b"T" if value else b"F"


def _float(value: float) -> bytes:
    return b"f" + _F64.pack(value)


def _int(value: int) -> bytes:
    if _I64_MIN <= value <= _I64_MAX:
        return b"i" + _I64.pack(value)
    text = str(value).encode("ascii")
    return b"I" + _U32.pack(len(text)) + text


_STRS: dict[str, bytes] = {}


def _str(value: str) -> bytes:
    known = _STRS.get(value)
    if known is not None:
        return known
    data = value.encode("utf-8", "surrogatepass")
    out = b"s" + _U32.pack(len(data)) + data
    if len(value) <= 64 and len(_STRS) < 4096:  # agent ids and info keys repeat every step
        _STRS[value] = out
    return out


def _bytes(value: bytes | bytearray) -> bytes:
    return b"b" + _U32.pack(len(value)) + bytes(value)


_ARRAY_HEADS: dict[tuple[np.dtype[Any], tuple[int, ...]], bytes] = {}


def _array(value: np.ndarray) -> bytes:
    dtype = value.dtype
    shape = value.shape
    head = _ARRAY_HEADS.get((dtype, shape))
    if head is None:  # dtype, ndim, dims and data length: the same for every step's array
        if not _simple_dtype(dtype):
            return _opaque(value)
        dims = b"".join([_U64.pack(n) for n in shape])
        size = _U32.pack(value.size * dtype.itemsize)
        head = b"a" + _dtype_bytes(dtype) + bytes((len(shape),)) + dims + size
        if len(_ARRAY_HEADS) < 4096:
            _ARRAY_HEADS[(dtype, shape)] = head
    return head + value.tobytes()


def _scalar(value: np.generic) -> bytes:
    if not _simple_dtype(value.dtype):
        return _opaque(value)
    return b"g" + _dtype_bytes(value.dtype) + value.tobytes()


_EMPTY_MAPPING = b"d" + _U32.pack(0)
_ONE_ENTRY = b"d" + _U32.pack(1)


_PLANS: dict[tuple[str, ...], tuple[bytes, list[tuple[bytes, str]]]] = {}


def _mapping(value: Mapping[Any, Any]) -> bytes:
    size = len(value)
    if size == 0:
        return _EMPTY_MAPPING
    if size == 1:  # one agent: nothing to sort
        for key, item in value.items():
            return _ONE_ENTRY + _enc(key) + _enc(item)
    keys = tuple(value)
    if not all(type(k) is str for k in keys):  # (a str subclass would hit a str plan)
        entries = sorted([(_enc(k), _enc(v)) for k, v in value.items()])
        return b"d" + _U32.pack(size) + b"".join([k + v for k, v in entries])
    plan = _PLANS.get(keys)
    if plan is None:
        # agent-keyed mappings repeat their keys every step: sort and encode them once
        plan = (b"d" + _U32.pack(size), sorted([(_str(k), k) for k in keys]))
        if len(_PLANS) < 4096:
            _PLANS[keys] = plan
    head, ordered = plan
    return head + b"".join([encoded + _enc(value[key]) for encoded, key in ordered])


def _tuple(value: tuple[Any, ...]) -> bytes:
    return b"t" + _U32.pack(len(value)) + b"".join([_enc(v) for v in value])


def _list(value: list[Any]) -> bytes:
    return b"l" + _U32.pack(len(value)) + b"".join([_enc(v) for v in value])


def _opaque(value: object) -> bytes:
    data = repr(value).encode("utf-8", "replace")
    return b"r" + _U32.pack(len(data)) + data


_EXACT: dict[type, Callable[[Any], bytes]] = {
    type(None): _none,
    bool: _bool,
    float: _float,
    int: _int,
    str: _str,
    np.ndarray: _array,
    dict: _mapping,
    ReadOnlyDict: _mapping,
    tuple: _tuple,
    list: _list,
    bytes: _bytes,
    np.float64: _scalar,
    np.float32: _scalar,
    np.int64: _scalar,
    np.int32: _scalar,
    np.bool_: _scalar,
}


def _enc(value: Any) -> bytes:
    exact = _EXACT.get(type(value))
    if exact is not None:
        return exact(value)
    if isinstance(value, np.ndarray):
        return _array(value)
    if isinstance(value, np.generic):
        return _scalar(value)
    if isinstance(value, bool):
        return _bool(value)
    if isinstance(value, int):  # IntEnum and other int subclasses: their integer value
        return _int(int(value))
    if isinstance(value, float):
        return _float(float(value))
    if isinstance(value, str):
        return _str(str(value))
    if isinstance(value, bytes | bytearray):
        return _bytes(value)
    if isinstance(value, Mapping):
        return _mapping(value)
    if isinstance(value, tuple):
        return _tuple(tuple(value))
    if isinstance(value, list):
        return _list(list(value))
    return _opaque(value)


def encode(value: Any) -> bytes:
    """The canonical encoding of ``value``."""
    return _enc(value)


def encode_tuple_parts(parts: Sequence[bytes]) -> bytes:
    """The encoding of a tuple whose items' encodings are ``parts``."""
    return b"t" + _U32.pack(len(parts)) + b"".join(parts)


def encode_mapping_parts(entries: Iterable[tuple[bytes, bytes]]) -> bytes:
    """The encoding of a mapping given ``(encoded key, encoded value)`` pairs."""
    ordered = sorted(entries)
    return b"d" + _U32.pack(len(ordered)) + b"".join([k + v for k, v in ordered])


_U32_FROM = _U32.unpack_from
_I64_FROM = _I64.unpack_from
_F64_FROM = _F64.unpack_from
_U64_FROM = _U64.unpack_from


class _Reader:
    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.end = len(data)
        self.pos = 0

    def need(self, size: int) -> int:
        """Reserve ``size`` bytes; return where they start."""
        start = self.pos
        if start + size > self.end:
            raise CodecError(f"encoding ends early: needed {size} bytes at offset {start}")
        self.pos = start + size
        return start

    def u32(self) -> int:
        value: int = _U32_FROM(self.data, self.need(4))[0]
        return value

    def chunk(self) -> bytes:
        size = self.u32()
        start = self.need(size)
        return self.data[start : start + size]

    def dtype(self) -> np.dtype[Any]:
        size = self.data[self.need(1)]
        start = self.need(size)
        try:
            return np.dtype(self.data[start : start + size].decode("ascii"))
        except (TypeError, ValueError, UnicodeDecodeError) as err:
            raise CodecError(f"bad dtype in encoding: {err}") from err

    def value(self) -> Any:
        tag = self.data[self.need(1)]
        if tag == 0x73:  # s
            return self.chunk().decode("utf-8", "surrogatepass")
        if tag == 0x64:  # d
            count = self.u32()
            return {self.value(): self.value() for _ in range(count)}
        if tag == 0x61:  # a
            dtype = self.dtype()
            ndim = self.data[self.need(1)]
            start = self.need(8 * ndim)
            shape = tuple(_U64_FROM(self.data, start + 8 * i)[0] for i in range(ndim))
            try:
                return np.frombuffer(self.chunk(), dtype=dtype).reshape(shape)
            except ValueError as err:
                raise CodecError(f"array data does not fit its shape {shape}: {err}") from err
        if tag == 0x66:  # f
            return _F64_FROM(self.data, self.need(8))[0]
        if tag == 0x69:  # i
            return _I64_FROM(self.data, self.need(8))[0]
        if tag == 0x54:  # T
            return True
        if tag == 0x46:  # F
            return False
        if tag == 0x4E:  # N
            return None
        if tag == 0x74:  # t
            return tuple([self.value() for _ in range(self.u32())])
        if tag == 0x6C:  # l
            return [self.value() for _ in range(self.u32())]
        if tag == 0x67:  # g
            dtype = self.dtype()
            start = self.need(dtype.itemsize)
            return np.frombuffer(self.data, dtype=dtype, count=1, offset=start)[0]
        if tag == 0x62:  # b
            return self.chunk()
        if tag == 0x49:  # I
            return int(self.chunk().decode("ascii"))
        if tag == 0x72:  # r
            return Opaque(self.chunk().decode("utf-8", "replace"))
        raise CodecError(f"unknown tag {bytes((tag,))!r} at offset {self.pos - 1}")


def decode(data: bytes) -> Any:
    """The value ``data`` encodes (arrays come back read-only).

    Raises:
        CodecError: for bytes that are not exactly one encoded value.
    """
    reader = _Reader(bytes(data))
    try:
        value = reader.value()
    except CodecError:
        raise
    except (TypeError, ValueError, struct.error) as err:  # an unhashable key, bad text...
        raise CodecError(f"invalid encoding: {err}") from err
    if reader.pos != reader.end:
        raise CodecError(f"{len(reader.data) - reader.pos} trailing bytes after the value")
    return value
