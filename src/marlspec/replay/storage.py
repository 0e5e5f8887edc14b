"""Writing one complete rosbag2 storage file of a recording, and its metadata YAML.

Each chunk of a :class:`~marlspec.replay.BagRecorder` recording is written with the storage
plugins rosbags' ``Writer`` uses (``Writer.STORAGE_PLUGINS``) into a hidden temporary directory,
then renamed into the bag. The metadata is emitted here (block YAML, strings JSON-quoted) rather
than through ruamel, which costs tens of milliseconds a document.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from io import StringIO
from pathlib import Path
from typing import Any

from .bag import Storage

__all__ = ["TopicSpec", "dump_flow", "dump_yaml", "write_storage_file"]


@dataclass(frozen=True, slots=True)
class TopicSpec:
    """One topic of a recording: its type, definition, hash and QoS (both serializations)."""

    msgtype: str
    msgdef: str
    rihs01: str
    qos: tuple[Any, ...]
    qos_text: str
    """The QoS profiles as the storage file holds them (what rosbags' Writer writes)."""
    qos_metadata: list[Any]
    """The QoS profiles as metadata.yaml version 9 holds them."""


def write_storage_file(
    bag: Path,
    name: str,
    storage: Storage,
    topics: dict[str, TopicSpec],
    messages: list[tuple[str, int, bytes]],
) -> dict[str, Any]:
    """Write one complete storage file ``bag/name`` (through a hidden temporary directory, then
    an atomic rename) and return its rosbag2 metadata (version 9)."""
    from rosbags.interfaces import (
        Connection,
        ConnectionExtRosbag2,
        MessageDefinition,
        MessageDefinitionFormat,
    )
    from rosbags.rosbag2 import CompressionMode, StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage is Storage.MCAP else StoragePlugin.SQLITE3
    tmp = bag / f".{name}.tmp"
    if tmp.exists():  # left by an earlier write that failed
        shutil.rmtree(tmp)
    tmp.mkdir()
    writer = Writer.STORAGE_PLUGINS[plugin](tmp, CompressionMode.NONE)
    connection_db = getattr(writer, "conn", None)  # rosbags' sqlite3 writer holds its database
    if connection_db is not None:
        # no fsync per chunk: a killed process loses nothing the OS was handed (the chunk is
        # renamed into the bag only once complete); a power cut may lose the last chunks
        connection_db.execute("PRAGMA synchronous=OFF")
        connection_db.execute("PRAGMA journal_mode=MEMORY")
    connections = {}
    counts: dict[str, int] = {}
    added: set[str] = set()
    for number, (topic, spec) in enumerate(topics.items(), start=1):
        connection = Connection(
            id=number,
            topic=topic,
            msgtype=spec.msgtype,
            msgdef=MessageDefinition(MessageDefinitionFormat.MSG, spec.msgdef),
            digest=spec.rihs01,
            msgcount=0,
            ext=ConnectionExtRosbag2(
                serialization_format="cdr", offered_qos_profiles=list(spec.qos)
            ),
            owner=None,
        )
        if spec.msgtype not in added:
            writer.add_msgtype(connection)
            added.add(spec.msgtype)
        writer.add_connection(connection, spec.qos_text)
        connections[topic] = connection
        counts[topic] = 0
    first, last = 2**63 - 1, 0
    try:
        for topic, stamp, data in messages:
            writer.write(connections[topic], stamp, data)
            counts[topic] += 1
            first = min(first, stamp)
            last = max(last, stamp)
        count = len(messages)
        timing = {
            "starting_time": {"nanoseconds_since_epoch": first if count else 0},
            "duration": {"nanoseconds": max(0, last - first)},
        }
        info: dict[str, Any] = {
            "version": 9,
            "storage_identifier": storage.value,
            "relative_file_paths": [name],
            **timing,
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": spec.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": spec.qos_metadata,
                        "type_description_hash": spec.rihs01,
                    },
                    "message_count": counts[topic],
                }
                for topic, spec in topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": name, **timing, "message_count": count}],
            "custom_data": None,
            "ros_distro": "rosbags",
        }
        writer.close(9, dump_yaml(info))
    except BaseException:
        writer.abort()
        raise
    os.replace(writer.path, bag / name)
    shutil.rmtree(tmp, ignore_errors=True)
    return info


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if value is True or value is False:
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return json.dumps(str(value))  # a JSON string is a valid YAML double-quoted scalar


def _yaml_lines(value: Any, indent: int) -> list[str]:
    pad = " " * indent
    if isinstance(value, dict):
        if not value:
            return [pad + "{}"]
        lines = []
        for key, item in value.items():
            head = f"{pad}{key}:"
            if isinstance(item, dict | list) and item:
                lines.append(head)
                lines += _yaml_lines(item, indent + 2)
            else:
                lines.append(f"{head} {_yaml_lines(item, 0)[0]}")
        return lines
    if isinstance(value, list):
        if not value:
            return [pad + "[]"]
        lines = []
        for item in value:
            sub = _yaml_lines(item, indent + 2)
            lines.append(f"{pad}- {sub[0].lstrip()}")
            lines += sub[1:]
        return lines
    return [pad + _scalar(value)]


def dump_yaml(data: dict[str, Any]) -> str:
    """Block-style YAML of ``data`` (nested dicts, lists, ints, bools, None, strings)."""
    return "\n".join(_yaml_lines(data, 0))


def dump_flow(data: list[Any]) -> str:
    """The QoS list as rosbags' Writer serializes it for a storage file (ruamel, once a topic)."""
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    stream = StringIO()
    yaml.dump(data, stream)
    return stream.getvalue().strip()
