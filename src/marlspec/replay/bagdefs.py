"""The message definitions a bag's connections carry: parsed, and checked against each other.

Each connection of a bag may carry the definition of its type (mcap always does; sqlite3 bags
of rosbag2 Iron and later do), and a definition may define the types it uses too. rosbags'
typestore holds one definition per type name, so two connections that define one type
differently (two recordings merged, a package changed between two split files, a forged file)
cannot both be decoded: whichever definition is registered decodes the messages of both, a
false PASS when the bytes happen to fit. :func:`bag_definitions` parses every connection's
definition once and names those conflicts (BAG-3 for each topic whose type uses one).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

__all__ = ["BagDefinitions", "bag_definitions"]


@dataclass(frozen=True, slots=True)
class BagDefinitions:
    """What a bag's connections define."""

    types: dict[str, Any]
    """Type name -> rosbags field definition (``(consts, fields)``), the last one parsed."""
    unparsed: dict[str, Exception]
    """Type name -> why its connection's definition does not parse."""
    conflicting: dict[str, str]
    """Type name -> which connections define it differently, and how (BAG-3)."""


def parse_definition(msgtype: str, fmt: Any, data: str) -> dict[str, Any]:
    """The types a definition text of ``msgtype`` defines (``.msg`` or IDL, as rosbag2 stores
    them), itself and the types it embeds."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if fmt == MessageDefinitionFormat.MSG:
        return dict(get_types_from_msg(data, msgtype))
    types: dict[str, Any] = {}
    sep = "=" * 80 + "\n"
    if data.startswith(f"{sep}IDL: "):
        for part in data.split(sep)[1:]:
            _, idl = part.split("\n", 1)
            types.update(get_types_from_idl(idl))
    else:
        types.update(get_types_from_idl(data))
    return types


def _node_text(node: Any) -> str:
    """A rosbags field node as a .msg type: ``float64``, ``pkg/msg/T``, ``uint8[4]``, ``T[]``."""
    kind, detail = node[0], node[1]
    if kind == 1:  # BASE: (type, string bound)
        return str(detail[0])
    if kind == 2:  # NAME
        return str(detail)
    if kind in (3, 4):  # ARRAY, SEQUENCE: (element node, size or bound)
        inner = _node_text(detail[0])
        return f"{inner}[{detail[1]}]" if kind == 3 else f"{inner}[]"
    return repr(detail)


def fields_text(definition: Any) -> str:
    """The fields of a rosbags definition (``(consts, fields)``) as quoted .msg lines."""
    text = ", ".join(f"{_node_text(node)} {name}" for name, node in definition[1])
    text = text if len(text) <= 80 else text[:77] + "..."
    return repr(text or "no fields")


def bag_definitions(connections: Iterable[Any]) -> BagDefinitions:
    """Parse the definition each of ``connections`` (rosbags connections) carries; two that
    give one type different fields are a conflict (constants and comments do not count)."""
    from rosbags.interfaces import MessageDefinitionFormat

    types: dict[str, Any] = {}
    where: dict[str, str] = {}
    unparsed: dict[str, Exception] = {}
    conflicting: dict[str, str] = {}
    for connection in connections:
        msgdef = connection.msgdef
        if msgdef.format == MessageDefinitionFormat.NONE or not msgdef.data.strip():
            continue
        try:
            parsed = parse_definition(connection.msgtype, msgdef.format, msgdef.data)
        except Exception as err:  # rosbags raises several kinds for a bad definition
            unparsed[connection.msgtype] = err
            continue
        here = f"topic {connection.topic} (connection {connection.id})"
        for name, definition in parsed.items():
            known = types.get(name)
            if known is not None and list(known[1]) != list(definition[1]):
                conflicting.setdefault(
                    name,
                    f"the bag defines {name} more than once, differently: {where[name]} as "
                    f"{fields_text(known)}, {here} as {fields_text(definition)}; one definition "
                    "cannot decode the messages of both (whichever is parsed last would decode "
                    "every one)",
                )
            types[name] = definition
            where[name] = here
    return BagDefinitions(types, unparsed, conflicting)
