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
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CodecError", "Opaque", "decode", "encode"]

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


def _dtype_bytes(dtype: np.dtype[Any]) -> bytes:
    text = dtype.str.encode("ascii")
    return bytes((len(text),)) + text


def _put(value: Any, out: list[bytes]) -> None:
    kind = type(value)
    if value is None:
        out.append(b"N")
    elif kind is bool:
        out.append(b"T" if value else b"F")
    elif kind is float:
        out.append(b"f" + _F64.pack(value))
    elif kind is int:
        if _I64_MIN <= value <= _I64_MAX:
            out.append(b"i" + _I64.pack(value))
        else:
            text = str(value).encode("ascii")
            out.append(b"I" + _U32.pack(len(text)) + text)
    elif kind is str:
        data = value.encode("utf-8", "surrogatepass")
        out.append(b"s" + _U32.pack(len(data)) + data)
    elif kind is np.ndarray or isinstance(value, np.ndarray):
        _put_array(value, out)
    elif isinstance(value, np.generic):
        if _simple_dtype(value.dtype):
            out.append(b"g" + _dtype_bytes(value.dtype) + value.tobytes())
        else:
            _put_opaque(value, out)
    elif isinstance(value, bytes | bytearray):
        out.append(b"b" + _U32.pack(len(value)) + bytes(value))
    elif isinstance(value, Mapping):
        entries = []
        for key, item in value.items():
            key_out: list[bytes] = []
            _put(key, key_out)
            item_out: list[bytes] = []
            _put(item, item_out)
            entries.append((b"".join(key_out), b"".join(item_out)))
        entries.sort()
        out.append(b"d" + _U32.pack(len(entries)))
        for key_bytes, item_bytes in entries:
            out.append(key_bytes)
            out.append(item_bytes)
    elif kind is tuple or kind is list:
        out.append((b"t" if kind is tuple else b"l") + _U32.pack(len(value)))
        for item in value:
            _put(item, out)
    elif isinstance(value, int):  # IntEnum and other int subclasses: their integer value
        _put(int(value), out)
    elif isinstance(value, float):
        _put(float(value), out)
    elif isinstance(value, str):
        _put(str(value), out)
    elif isinstance(value, tuple | list):
        _put(tuple(value) if isinstance(value, tuple) else list(value), out)
    else:
        _put_opaque(value, out)


def _put_array(value: np.ndarray, out: list[bytes]) -> None:
    if not _simple_dtype(value.dtype):
        _put_opaque(value, out)
        return
    data = np.ascontiguousarray(value).tobytes()
    head = [b"a", _dtype_bytes(value.dtype), bytes((value.ndim,))]
    head += [_U64.pack(n) for n in value.shape]
    out.append(b"".join(head) + _U32.pack(len(data)) + data)


def _put_opaque(value: object, out: list[bytes]) -> None:
    data = repr(value).encode("utf-8", "replace")
    out.append(b"r" + _U32.pack(len(data)) + data)


def encode(value: Any) -> bytes:
    """The canonical encoding of ``value``."""
    out: list[bytes] = []
    _put(value, out)
    return b"".join(out)


class _Reader:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, size: int) -> bytes:
        end = self.pos + size
        if end > len(self.data):
            raise CodecError(f"encoding ends early: needed {size} bytes at offset {self.pos}")
        chunk = self.data[self.pos : end]
        self.pos = end
        return chunk

    def u32(self) -> int:
        value: int = _U32.unpack(self.take(4))[0]
        return value

    def dtype(self) -> np.dtype[Any]:
        size = self.take(1)[0]
        try:
            return np.dtype(self.take(size).decode("ascii"))
        except (TypeError, ValueError, UnicodeDecodeError) as err:
            raise CodecError(f"bad dtype in encoding: {err}") from err

    def value(self) -> Any:
        tag = self.take(1)
        if tag == b"N":
            return None
        if tag == b"T":
            return True
        if tag == b"F":
            return False
        if tag == b"i":
            return _I64.unpack(self.take(8))[0]
        if tag == b"f":
            return _F64.unpack(self.take(8))[0]
        if tag == b"s":
            return self.take(self.u32()).decode("utf-8", "surrogatepass")
        if tag == b"a":
            dtype = self.dtype()
            ndim = self.take(1)[0]
            shape = tuple(_U64.unpack(self.take(8))[0] for _ in range(ndim))
            data = self.take(self.u32())
            try:
                return np.frombuffer(data, dtype=dtype).reshape(shape)
            except ValueError as err:
                raise CodecError(f"array data does not fit its shape {shape}: {err}") from err
        if tag == b"g":
            dtype = self.dtype()
            return np.frombuffer(self.take(dtype.itemsize), dtype=dtype)[0]
        if tag == b"d":
            count = self.u32()
            return {self.value(): self.value() for _ in range(count)}
        if tag == b"t":
            return tuple(self.value() for _ in range(self.u32()))
        if tag == b"l":
            return [self.value() for _ in range(self.u32())]
        if tag == b"b":
            return self.take(self.u32())
        if tag == b"I":
            return int(self.take(self.u32()).decode("ascii"))
        if tag == b"r":
            return Opaque(self.take(self.u32()).decode("utf-8", "replace"))
        raise CodecError(f"unknown tag {tag!r} at offset {self.pos - 1}")


def decode(data: bytes) -> Any:
    """The value ``data`` encodes (arrays come back read-only).

    Raises:
        CodecError: for bytes that are not exactly one encoded value.
    """
    reader = _Reader(bytes(data))
    try:
        value = reader.value()
    except (TypeError, UnicodeDecodeError, struct.error) as err:  # an unhashable key, bad text
        raise CodecError(f"invalid encoding: {err}") from err
    if reader.pos != len(reader.data):
        raise CodecError(f"{len(reader.data) - reader.pos} trailing bytes after the value")
    return value
