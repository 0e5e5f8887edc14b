"""Opening an mcap chunk: its header read, its records decompressed (bounded), its CRC checked.

Both readers of mcap files that marlspec has beside rosbags use it: the salvage of a cut file
(:mod:`~marlspec.replay.salvage`) and the check of a complete file's summary against its data
(:mod:`~marlspec.replay.mcapcheck`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["ChunkContent", "CorruptMcap", "decompress", "open_chunk", "read_string"]

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK = struct.Struct("<QQQI")  # start, end, uncompressed size, CRC


class CorruptMcap(Exception):
    """A complete record of the file is wrong (a CRC mismatch, a record that does not parse)."""


def read_bytes(view: bytes | memoryview, pos: int) -> tuple[bytes, int]:
    """The length-prefixed bytes at ``pos`` of a record's body and the position after them.

    Raises:
        struct.error: the length or the bytes run past the body (what the summary and shape
            readers catch for a record that is too short).
    """
    (size,) = _U32.unpack_from(view, pos)
    end = pos + 4 + size
    if end > len(view):
        raise struct.error("a string runs past its record")
    return bytes(view[pos + 4 : end]), end


def read_string(view: bytes | memoryview, pos: int) -> tuple[str, int]:
    (size,) = _U32.unpack_from(view, pos)
    end = pos + 4 + size
    if end > len(view):
        raise CorruptMcap("a string runs past its record")
    return bytes(view[pos + 4 : end]).decode(), end


def decompress(data: bytes, compression: str, size: int) -> bytes:
    """A chunk's records, decompressed to the ``size`` its header gives, and never past it.

    rosbags decompresses a whole chunk whatever its header says, so a 32 kB zstd chunk took 2 GB
    before its size was compared; here the output stops one byte past ``size``, and a ``size``
    of more than half the memory free here is refused before anything is decompressed.

    Raises:
        CorruptMcap: an unknown compression, data that does not decompress, or decompresses to
            another size than the header's, or a header size beyond the free memory.
    """
    if compression == "":
        return data
    if compression not in _DECOMPRESSORS:
        raise CorruptMcap(f"unsupported chunk compression {compression!r}")
    room = _free_memory()
    if room is not None and size > room // 2:
        raise CorruptMcap(
            f"a chunk of {len(data)} compressed bytes says it decompresses to {size} bytes, "
            f"more than half the memory free here ({room} bytes): not decompressed (a "
            "decompression bomb, or a bag for a machine with more memory)"
        )
    out = bytearray()
    rest = data
    try:
        while rest and len(out) <= size:  # frame by frame, as many as the chunk holds
            decompressor = _DECOMPRESSORS[compression]()
            out += decompressor.decompress(rest, max_length=size + 1 - len(out))
            if not decompressor.eof:
                break  # cut short, or past the size: the length test below says which
            rest = decompressor.unused_data
    except Exception as err:  # the decompressor's own error for damaged data
        raise CorruptMcap(f"a chunk does not decompress: {err}") from err
    if len(out) != size:
        more = "more than" if len(out) > size else f"{len(out)} bytes, not"
        raise CorruptMcap(f"a chunk decompresses to {more} the {size} bytes its header says")
    return bytes(out)


def _zstd() -> Any:
    try:  # what rosbags decompresses zstd chunks with: the standard library's from 3.14
        from compression import zstd  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        from backports import zstd  # type: ignore[no-redef,unused-ignore]
    return zstd.ZstdDecompressor()


def _lz4() -> Any:
    import lz4.frame  # type: ignore[import-untyped,unused-ignore]  # what rosbags uses

    return lz4.frame.LZ4FrameDecompressor()


_DECOMPRESSORS: dict[str, Callable[[], Any]] = {"zstd": _zstd, "lz4": _lz4}
"""A fresh streaming decompressor (``decompress(data, max_length)``, ``eof``,
``unused_data``) for each chunk compression mcap names."""


def _free_memory() -> int | None:
    """The memory the kernel says is available (``MemAvailable``), in bytes; ``None`` where
    it does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


@dataclass(frozen=True, slots=True)
class ChunkContent:
    """A chunk record's header, and the records it holds, decompressed and CRC checked."""

    start: int
    end: int
    """The log times the header gives."""
    compression: str
    compressed: int
    """The size of the records as the chunk stores them (compressed or not)."""
    raw: bytes
    """The records, as many bytes as the header's uncompressed size."""


def open_chunk(body: bytes | memoryview, offset: int) -> ChunkContent:
    """The chunk record ``body`` (found at byte ``offset`` of its file) opened: its header read,
    its records decompressed to the size it gives and checked against the CRC it stores.

    Raises:
        CorruptMcap: the records are cut short, do not decompress, are not the size the header
            gives, or fail its CRC.
        struct.error: the header runs past the record.
        UnicodeDecodeError: the header's compression is no UTF-8.
    """
    start, end, size, crc = _CHUNK.unpack_from(body, 0)
    compression, pos = read_string(body, 28)
    (compressed,) = _U64.unpack_from(body, pos)
    data = bytes(body[pos + 8 : pos + 8 + compressed])
    if len(data) != compressed:
        raise CorruptMcap(f"the chunk at byte {offset} holds fewer bytes than it says")
    if not compression and len(data) != size:  # _decompress checks a compressed chunk's size
        raise CorruptMcap(
            f"the chunk at byte {offset} holds {len(data)} bytes of records, not the {size} bytes "
            "its header says"
        )
    raw = decompress(data, compression, size)
    if crc and zlib.crc32(raw) != crc:
        raise CorruptMcap(
            f"the chunk at byte {offset} (log times {start} to {end} ns) fails its CRC check "
            "(checksum mismatch): its messages were altered"
        )
    return ChunkContent(start, end, compression, compressed, raw)
