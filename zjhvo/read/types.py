"""Message types of one recording: the definitions it stores first, rosbags' built-in stores after.

A recording says what its messages are: ROS1 bags in their connection headers, MCAP files in
their schema records, ROS2 bags (rosbag2 >= Iron) in ``message_definitions``. ``TypeRegistry``
learns those definitions as the reader meets them and decodes each message with the definition
its own recording gave; a type the recording does not define (older ROS2 bags, MCAP files without
schemas) is decoded with the built-in Noetic (ROS1) or Humble (CDR) store. ``origin(msgtype)``
says which, for ``zjhvo inspect``.

``tf/tfMessage`` (ROS1's tf package) has the wire format of ``tf2_msgs/TFMessage`` and is read as
that when the recording does not define it.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from typing import Any

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from ..errors import SourceError

log = logging.getLogger(__name__)

MAX_NESTING = 64  # types within types: real messages nest a handful deep
# one stored definition, with its dependencies: real ones take 0.2-60 KB (sensor_msgs/Image with
# comments ~3 KB, nav_msgs/Odometry ~6 KB, moveit's planning scene ~60 KB) and hold up to a few
# hundred fields. rosbags' cost: ~1 ms a field to parse, register and generate the code that
# decodes it (2,000 fields: ~2.3 s), ~20 ms a type, ~1.8 us a byte of comments (256 KiB: ~0.5 s)
MAX_DEFINITION_BYTES = 256 << 10
MAX_DEFINITION_FIELDS = 2_000
# what one registry (one recording) parses in all, in fields: each definition costs its fields,
# DEFINITION_COST more and a field per COMMENT_BYTES of its text (~5 s at the limit); past it
# definitions are not parsed (``inspect`` learns every topic's type; ``convert`` only the
# profile's, a handful)
MAX_RECORDING_FIELDS = 5_000
DEFINITION_COST = 10
COMMENT_BYTES = 512
TF_TYPE = "tf2_msgs/msg/TFMessage"
ALIASES = {"tf/msg/tfMessage": TF_TYPE}  # same wire format, read as the standard type


@dataclass(frozen=True, slots=True)
class Definition:
    """A message definition as stored: ``format`` is ``"msg"`` (ROS1 / ROS2 ``.msg`` text with
    its dependencies after ``MSG:`` separators) or ``"idl"``."""

    msgtype: str
    format: str
    text: str


@cache
def builtin_store(encoding: str) -> Any:
    """The built-in typestore for ``"ros1"`` (Noetic) or ``"cdr"`` (Humble) messages; Noetic's lacks
    ``tf2_msgs``, so it is added."""
    ts = get_typestore(Stores.ROS1_NOETIC if encoding == "ros1" else Stores.ROS2_HUMBLE)
    if TF_TYPE not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_TYPE))
    return ts


class TypeRegistry:
    """Decodes the messages of one recording (one encoding: ``"ros1"`` or ``"cdr"``)."""

    def __init__(self, encoding: str) -> None:
        self.encoding = encoding
        self._own = get_typestore(Stores.EMPTY)
        self._origin: dict[str, str] = {}
        self.problems: dict[str, str] = {}  # msgtype -> why its own definition was not used
        self.fields_left = MAX_RECORDING_FIELDS  # of the definitions this registry may parse

    def learn(self, definition: Definition | None) -> None:
        """Register a definition the recording stores (once per type; a bad one is noted and the
        built-in store used for that type)."""
        if definition is None or definition.msgtype in self._origin:
            return
        name = definition.msgtype
        if definition.format not in ("msg", "idl") or not definition.text.strip():
            self._origin[name] = "built-in"
            if definition.format not in ("none", ""):
                self.problems[name] = f"{definition.format} definitions are not parsed"
            return
        try:
            fields, why = size_of(definition)
            if why is not None:
                raise ValueError(why)
            cost = fields + DEFINITION_COST + len(definition.text) // COMMENT_BYTES
            if cost > self.fields_left:
                raise ValueError(
                    f"the recording's definitions hold more than {MAX_RECORDING_FIELDS} fields in "
                    f"all, over the limit (this one counts {cost}: its fields, {DEFINITION_COST} "
                    f"more, and one per {COMMENT_BYTES} bytes of its text)"
                )
            self.fields_left -= cost
            if definition.format == "msg":
                types = get_types_from_msg(definition.text, name)
            else:
                types = _idl_types(definition.text)
            why = nesting_problem(types, self._own.fielddefs)
            if why is not None:
                raise ValueError(why)
            self._own.register(types)
            self._origin[name] = "recording"
        except Exception as err:  # unparsable, clashing, recursive (RecursionError), too deep
            self._origin[name] = "built-in"
            self.problems[name] = f"{type(err).__name__}: {err}"
            log.debug("definition of %s not used: %s", name, err)

    def origin(self, msgtype: str) -> str:
        """``"recording"``, ``"built-in"`` or ``"unknown"`` (no definition anywhere)."""
        if self._origin.get(msgtype) == "recording":
            return "recording"
        if self._store_for(msgtype) is not None:
            return "built-in"
        return "unknown"

    def _store_for(self, msgtype: str) -> tuple[Any, str] | None:
        if self._origin.get(msgtype) == "recording" and msgtype in self._own.types:
            return self._own, msgtype
        ts = builtin_store(self.encoding)
        name = ALIASES.get(msgtype, msgtype)
        if name in ts.types:
            return ts, name
        return None

    def fields(self, msgtype: str) -> list[tuple[str, Any]] | None:
        """``[(name, rosbags field type), ...]`` of a type, or ``None`` when unknown."""
        found = self._store_for(msgtype)
        if found is None:
            return None
        ts, name = found
        return list(ts.fielddefs[name][1])

    def deserialize(self, data: bytes | memoryview, msgtype: str, topic: str = "") -> Any:
        found = self._store_for(msgtype)
        if found is None:
            if msgtype in self.problems:
                raise SourceError(
                    f"the recording's definition of message type {msgtype!r} cannot be used "
                    f"({self.problems[msgtype]})",
                    topic=topic,
                    hint="it is not a standard ROS type either: the file is damaged or crafted",
                )
            raise SourceError(
                f"no definition of message type {msgtype!r}",
                topic=topic,
                hint="the recording stores no definition of it and it is not a standard ROS type; "
                "record with a recorder that stores definitions (rosbag, ros2 bag >= Iron, mcap)",
            )
        ts, name = found
        try:
            if self.encoding == "ros1":
                return ts.deserialize_ros1(data, name)
            return ts.deserialize_cdr(data, name)
        except RecursionError as err:
            raise SourceError(
                f"the definition of {msgtype} nests too deeply to decode a message",
                topic=topic,
                hint="the recording's definitions are damaged or crafted",
            ) from err
        except Exception as err:
            raise SourceError(
                f"cannot deserialise a {msgtype} message ({type(err).__name__}: {err})",
                topic=topic,
                hint="the message bytes are damaged or do not match the type's definition",
            ) from err


def size_of(definition: Definition) -> tuple[int, str | None]:
    """A definition's fields, and why it is too big to parse (``MAX_DEFINITION_FIELDS``, then
    ``MAX_DEFINITION_BYTES``) or ``None``; counted without parsing, in the first
    ``MAX_DEFINITION_BYTES`` characters (past them the size refuses it anyway): fields are lines
    that are neither blank, comments nor the ``MSG:``/``IDL:`` separators of its dependencies
    (``;`` in IDL)."""
    text = definition.text
    head = text[: MAX_DEFINITION_BYTES + 1]
    if definition.format == "idl":
        fields = head.count(";")
    else:
        fields = sum(1 for line in io.StringIO(head) if _is_field(line))
    if fields > MAX_DEFINITION_FIELDS:
        more = "at least " if len(text) > len(head) else ""
        return fields, (
            f"the definition has {more}{fields} fields, over the limit of "
            f"{MAX_DEFINITION_FIELDS} fields"
        )
    n = len(text.encode("utf-8", "surrogatepass")) if len(text) * 4 > MAX_DEFINITION_BYTES else 0
    if n > MAX_DEFINITION_BYTES:
        return fields, (
            f"the definition takes {n} bytes, over the limit of {MAX_DEFINITION_BYTES} bytes"
        )
    return fields, None


def _is_field(line: str) -> bool:
    s = line.strip()
    return bool(s) and not s.startswith(("#", "MSG:", "IDL:", "===="))


def _refs(fields: Any) -> Iterator[str]:
    """The names of the message types the fields of one type hold (through arrays too)."""
    for _, desc in fields:
        node, args = desc
        while int(node) in (3, 4):  # Nodetype.ARRAY, Nodetype.SEQUENCE: ((node, args), size)
            node, args = args[0]
        if int(node) == 2:  # Nodetype.NAME
            yield str(args)


def nesting_problem(types: dict[str, Any], known: dict[str, Any] | None = None) -> str | None:
    """Why the types of a definition cannot be used (a type that holds itself, or types nested
    past ``MAX_NESTING``), else ``None``; walked without recursion. ``known``: types already
    registered, which the new ones may hold."""
    known = known or {}

    def fields_of(n: str) -> Any:
        return types[n] if n in types else known.get(n)

    # the types each one holds, of those reached from the new ones only (never all ``known``)
    kids: dict[str, list[str]] = {}

    def kids_of(n: str) -> list[str]:
        if n not in kids:
            d = fields_of(n)
            kids[n] = [k for k in _refs(d[1]) if fields_of(k) is not None] if d else []
        return kids[n]

    depth: dict[str, int] = {}
    for root in types:
        if root in depth:
            continue
        stack, on_path = [(root, 0)], {root}
        while stack:
            node, i = stack[-1]
            if i < len(kids_of(node)):
                stack[-1] = (node, i + 1)
                k = kids[node][i]
                if k in on_path:
                    return f"type {k} holds itself (through {node})"
                if k not in depth:
                    if len(stack) >= MAX_NESTING:
                        return f"types nest more than {MAX_NESTING} deep (from {root})"
                    stack.append((k, 0))
                    on_path.add(k)
            else:
                depth[node] = 1 + max((depth[k] for k in kids[node]), default=0)
                if depth[node] > MAX_NESTING:
                    return f"types nest more than {MAX_NESTING} deep (from {node})"
                on_path.discard(node)
                stack.pop()
    return None


_IDL_SEP = "=" * 80 + "\n"


def _idl_types(text: str) -> Any:
    """The types of an IDL definition, or of several joined by ``====...\nIDL: <name>`` (as
    rosbag2 stores a type with its dependencies)."""
    if not text.startswith(f"{_IDL_SEP}IDL: "):
        return get_types_from_idl(text)
    out: dict[str, Any] = {}
    for part in text.split(_IDL_SEP)[1:]:
        _, idl = part.split("\n", 1)
        out.update(get_types_from_idl(idl))
    return out
