"""Reading what a bag's storage files hold, as ``ros2 bag play`` does.

rosbags' directory reader matches each storage file's connections to ``metadata.yaml``'s topics
by topic, type, serialization format **and offered QoS**, so a bag whose metadata writes the QoS
differently from its files (rosbag2's own ``talker`` test bags write infinite durations as 0)
yields no message at all. :func:`storage_messages` matches by topic, type, serialization format
and type hash only and reports the topics whose QoS differ (a BAG-10 warning).

A directory of storage files without ``metadata.yaml`` (a split bag whose metadata was lost)
opens as a :class:`FilesReader`: each file through rosbags on its own, in file order (by the
split index rosbag2 appends, ``name_0``, ``name_1``, ... ``name_10``), their topics merged.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

__all__ = ["FilesReader", "storage_files", "storage_messages"]

_SUFFIXES = (".mcap", ".db3")


def _file_order(path: Path) -> tuple[str, int, str]:
    match = re.fullmatch(r"(.*?)(\d+)", path.stem)
    if match is None:
        return (path.stem, -1, path.name)
    return (match[1], int(match[2]), path.name)


def storage_files(directory: Path) -> list[Path]:
    """The storage files of a directory without ``metadata.yaml``, in file order (one storage
    plugin: mcap files when there are any)."""
    for suffix in _SUFFIXES:
        files = [p for p in directory.iterdir() if p.is_file() and p.suffix.lower() == suffix]
        if files:
            return sorted(files, key=_file_order)
    return []


def _key(connection: Any) -> tuple[str, str, str]:
    return (
        connection.topic,
        connection.msgtype,
        str(getattr(connection.ext, "serialization_format", "cdr")),
    )


class FilesReader:
    """The storage files of a bag directory without ``metadata.yaml``, read like a rosbags
    ``Reader`` (``connections``, ``messages``, ``close``)."""

    def __init__(self, path: Path, files: list[Path]) -> None:
        from rosbags.rosbag2 import Reader

        self.path = path
        self.files = files
        self.is_open = True
        self._readers: list[Any] = []
        merged: dict[tuple[str, str, str], Any] = {}
        self._maps: list[dict[int, tuple[str, str, str]]] = []
        try:
            for file in files:
                reader = Reader(file)
                reader.open()
                self._readers.append(reader)
                ids = {}
                for connection in reader.connections:
                    key = _key(connection)
                    known = merged.get(key)
                    if known is None:
                        merged[key] = connection._replace(id=len(merged) + 1, owner=self)
                    else:
                        merged[key] = known._replace(msgcount=known.msgcount + connection.msgcount)
                    ids[connection.id] = key
                self._maps.append(ids)
        except BaseException:
            self.close()
            raise
        self._merged = merged
        self.connections: list[Any] = list(merged.values())

    def messages(self, connections: Collection[Any] = ()) -> Iterator[tuple[Any, int, bytes]]:
        wanted = {_key(c) for c in connections} or set(self._merged)
        for reader, ids in zip(self._readers, self._maps, strict=True):
            chosen = [c for c in reader.connections if ids[c.id] in wanted]
            if not chosen:
                continue
            for connection, log_time, data in reader.messages(chosen):
                yield self._merged[ids[connection.id]], log_time, data

    def close(self) -> None:
        self.is_open = False
        for reader in self._readers:
            if reader.is_open:
                reader.close()


def storage_messages(
    reader: Any, connections: Collection[Any], qos_differs: set[str]
) -> Iterator[tuple[Any, int, bytes]]:
    """The messages of ``connections`` (all when empty) that the storage files hold, whatever
    QoS ``metadata.yaml`` gives; adds to ``qos_differs`` each topic whose QoS differ.

    Only a rosbags ``Reader`` of a bag directory (uncompressed, or compressed per file) is read
    file by file; any other reader through its own ``messages``.
    """
    directory = getattr(reader, "storage", None)
    storages = getattr(directory, "storages", None)
    metadata = getattr(directory, "metadata", None)
    if storages is None or getattr(metadata, "compression_mode", None) == "message":
        yield from reader.messages(connections) if connections else reader.messages()
        return
    wanted = list(connections) or list(reader.connections)
    for storage in storages:
        connmap: dict[int, Any] = {}
        for stored in storage.connections:
            for meta in wanted:
                if _key(meta) != _key(stored):
                    continue
                if stored.digest and meta.digest and stored.digest != meta.digest:
                    continue
                connmap[stored.id] = meta
                if stored.ext != meta.ext:
                    qos_differs.add(meta.topic)
                break
        chosen = [c for c in storage.connections if c.id in connmap]
        if chosen:
            for stored, log_time, data in storage.messages(chosen):
                yield connmap[stored.id], log_time, data
