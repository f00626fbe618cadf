"""ROS2 ``.db3`` storage files checked before rosbags reads them: rosbag2's schema, and no row
fetched past the memory ceiling.

SQLite computes what its schema says when a row is read: a generated column, a view or a
trigger can make a 4 MB file return a 900 MB blob per row, or cost seconds per row. rosbag2 and
rosbags write plain tables only, so a database is read only when its schema is theirs:

- the tables rosbags reads (``messages``, ``topics``; ``schema``, ``metadata``,
  ``message_definitions`` where present) are tables, not views or virtual tables, and hold the
  columns rosbags reads; extra columns and tables are allowed (newer rosbag2 releases added
  ``offered_qos_profiles``, ``type_description_hash``, ``schema``, ``metadata`` and
  ``message_definitions`` one by one);
- no column anywhere is generated, and the database has no view, trigger or virtual table
  (rosbag2 writes none); indexes are allowed (their values are stored, not computed on read);
  at most ``MAX_SCHEMA_ENTRIES`` tables and indexes;
- at most ``MAX_TOPICS`` topics (``too_many_topics``) and ``MAX_DEFINITIONS`` message
  definitions: rosbags looks each topic's type up in every definition, so its open costs the
  product of the two (10,000 x 1,000: ~1 s).

Schema history (rosbag2's ``schema.schema_version``; older files have no ``schema`` table):
1 (Dashing, Eloquent): ``topics(id, name, type, serialization_format)``, ``messages(id,
topic_id, timestamp, data)``; 2 (Foxy, Galactic): ``topics.offered_qos_profiles``; 3 (Humble):
the ``schema`` and ``metadata`` tables; 4 (Iron, Jazzy, Kilted, Rolling; rosbags' writer):
``topics.type_description_hash`` and ``message_definitions(id, topic_type, encoding,
encoded_message_definition, type_description_hash)``.

Messages are then read by ``Checked`` (the sqlite3 storage of rosbags with one change): each
row's ``length(data)`` is asked of SQLite first (it reads only the row's header), and a row over
the ceiling is refused before its data is fetched.
"""

from __future__ import annotations

from collections.abc import Collection, Generator
from pathlib import Path
from typing import Any

from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from ..errors import SourceError
from .base import MAX_TOPICS, clean_name, too_many_topics

# the columns rosbags reads, by table (a table that is there must have them)
COLUMNS: dict[str, frozenset[str]] = {
    "messages": frozenset({"id", "topic_id", "timestamp", "data"}),
    "topics": frozenset({"id", "name", "type", "serialization_format"}),
    "schema": frozenset({"schema_version"}),
    "metadata": frozenset({"metadata_version", "metadata"}),
    "message_definitions": frozenset(
        {"topic_type", "encoding", "encoded_message_definition", "type_description_hash"}
    ),
}
REQUIRED = ("messages", "topics")
MAX_SCHEMA_ENTRIES = 100  # tables and indexes (rosbag2: up to 6 tables and 1 index)
# rows of message_definitions (one per type; rosbags looks each topic's type up in all of them)
MAX_DEFINITIONS = 1_000
_GENERATED = (2, 3)  # table_xinfo's ``hidden``: a virtual or a stored generated column


class SchemaError(ValueError):
    """A database whose schema is not rosbag2's (see the module text)."""

    def __init__(self, why: str, path: Path | None = None) -> None:
        super().__init__(f"not a rosbag2 database: {why}")
        self.why, self.path = why, path


class RowTooLarge(ValueError):
    """A message row whose data is past the ceiling (refused before it is fetched)."""

    def __init__(self, size: int, limit: int, topic: str) -> None:
        super().__init__(f"a message of {size} bytes is over the limit of {limit} bytes")
        self.size, self.limit, self.topic = size, limit, topic


def _connect(path: Path) -> Any:
    import apsw

    return apsw.Connection(
        f"file:{path}?immutable=1", flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI
    )


def _quoted(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def check_schema(path: Path) -> None:
    """Raise ``SchemaError`` unless ``path``'s schema is rosbag2's (see the module text), or the
    ``SourceError`` of ``too_many_topics``; a database SQLite cannot read is left to rosbags,
    which says why (it fails on the same SQLite error)."""
    import apsw

    try:
        con = _connect(path)
    except apsw.Error:
        return
    try:
        _check(con, path)
    except apsw.Error:
        return  # damaged: rosbags reports SQLite's own reason
    except SchemaError as err:
        err.path = path
        raise
    finally:
        con.close()


def _check(con: Any, path: Path) -> None:
    entries = list(
        con.execute(
            "SELECT type, name, rootpage, coalesce(substr(sql, 1, 40), '') FROM sqlite_master"
        )
    )
    if len(entries) > MAX_SCHEMA_ENTRIES:
        raise SchemaError(
            f"its schema holds {len(entries)} tables and indexes, over the limit of "
            f"{MAX_SCHEMA_ENTRIES} (rosbag2 writes 2 to 6 tables and an index)"
        )
    tables: list[str] = []
    for kind, name, rootpage, sql in entries:
        kind, name = str(kind), str(name)
        shown = name if name in COLUMNS else repr(name[:100])
        if kind in ("view", "trigger"):
            raise SchemaError(f"{shown} is a {kind} (rosbag2 writes plain tables only)")
        if kind == "table" and (not rootpage or " VIRTUAL " in f" {str(sql).upper()} "):
            raise SchemaError(f"{shown} is a virtual table (rosbag2 writes plain tables only)")
        if kind == "table":
            tables.append(name)
    for table in REQUIRED:
        if table not in tables:
            raise SchemaError(f"it has no {table} table")
    for table in tables:
        cols = list(con.execute(f"PRAGMA table_xinfo({_quoted(table)})"))
        names = {str(c[1]) for c in cols}
        for c in cols:
            if int(c[6]) in _GENERATED:
                raise SchemaError(
                    f"{table[:100]}.{str(c[1])[:100]} is a generated column (rosbag2 stores "
                    "every value)"
                )
        missing = sorted(COLUMNS.get(table, frozenset()) - names)
        if missing:
            raise SchemaError(f"its {table} table lacks the columns {missing}")
    ((n,),) = con.execute("SELECT count(*) FROM topics")
    if int(n) > MAX_TOPICS:
        raise too_many_topics(path, int(n))
    if "message_definitions" in tables:
        ((n,),) = con.execute("SELECT count(*) FROM message_definitions")
        if int(n) > MAX_DEFINITIONS:
            raise SourceError(
                f"damaged or hostile recording: it holds {n} message definitions, over the limit "
                f"of {MAX_DEFINITIONS}",
                path=path,
                hint="rosbag2 stores one per message type, and real recordings use a few hundred "
                "types at most: the file is damaged or crafted",
            )


class Checked(Sqlite3Reader):
    """rosbags' sqlite3 storage reader, its schema checked before it is opened and each
    message's size before its data is fetched (``max_row_bytes``)."""

    max_row_bytes = 1 << 62

    def open(self) -> None:
        if not isinstance(self.path, Path):  # rosbags' other paths (its VFS) are never ours
            raise SourceError("not a file path", path=str(self.path))
        check_schema(self.path)
        super().open()

    def messages(
        self,
        connections: Collection[Any],
        start: int | None = None,
        stop: int | None = None,
    ) -> Generator[tuple[Any, int, bytes], None, None]:
        """As rosbags' own, with ``typeof(data)`` and ``length(data)`` asked first: a row over
        ``max_row_bytes`` raises ``RowTooLarge`` and one whose data is not a blob ``ValueError``,
        before its data is read."""
        if self.dbconn is None:
            raise ValueError("the storage is not open")
        ids = tuple({x.id for x in connections})
        query = [
            "SELECT topics.id, messages.timestamp, typeof(messages.data), length(messages.data), "
            "CASE WHEN typeof(messages.data) = 'blob' AND length(messages.data) <= ? "
            "THEN messages.data END",
            "FROM messages JOIN topics ON messages.topic_id=topics.id",
            f"WHERE topics.id IN ({','.join('?' for _ in ids)})",
        ]
        args: list[Any] = [self.max_row_bytes, *ids]
        if start is not None:
            query.append("AND messages.timestamp >= ?")
            args.append(start)
        if stop is not None:
            query.append("AND messages.timestamp < ?")
            args.append(stop)
        query.append("ORDER BY timestamp")
        connmap = {x.id: x for x in self.connections}
        for cid, timestamp, kind, size, data in self.dbconn.execute(" ".join(query), args):
            if data is None:
                conn = connmap[cid]
                if kind != "blob":
                    raise ValueError(
                        f"a message on topic {clean_name(conn.topic)} holds {kind} where rosbag2 "
                        "stores a blob"
                    )
                raise RowTooLarge(int(size), self.max_row_bytes, str(conn.topic))
            yield connmap[cid], timestamp, data


def checked_storage(limit: int) -> type[Checked]:
    """A ``Checked`` storage class refusing rows over ``limit`` bytes."""
    return type("Checked", (Checked,), {"max_row_bytes": int(limit)})
