"""Single ``.mcap`` files in ROS2 (CDR) or ROS1 encoding, read record by record.

The file is walked front to back, one record (or one decompressed chunk) in memory at a time,
so memory stays bounded and neither the summary nor the index is needed. A file whose end is cut
off yields every complete record before the cut; ``recovery`` then says how many bytes and which
time range were lost (exact when the cut chunk's header survived, else open-ended).
We do not use mcap's non-seeking fallback for log-time order, which sorts all messages in memory.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, ReadDataStream, Schema

from ..errors import SourceError
from . import bounded
from .base import RawMessage, clean_name, normalise_msgtype
from .bounded import DEFAULT_MAX_CHUNK_BYTES
from .types import Definition

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END, OP_FOOTER = (
    0x03,
    0x04,
    0x05,
    0x06,
    0x0F,
    0x02,
)
_MAX_RECORD = 1 << 32


class McapFileReader:
    """``max_chunk_bytes``: the most memory one record or one decompressed chunk may take; a
    chunk or record past it is skipped and counted as damage (``recovery.corrupt_records``)."""

    def __init__(self, path: Path, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> None:
        self.path = Path(path)
        self.max_chunk_bytes = int(max_chunk_bytes)
        self.kind = "mcap"
        with self.path.open("rb") as f:
            if f.read(8) != MAGIC:
                raise SourceError(
                    "not an MCAP file (bad magic bytes)",
                    path=self.path,
                    hint="check the file; only complete MCAP v0 files start with \\x89MCAP0",
                )
        self._recovery: dict[str, Any] | None = None
        self._profile: str | None = None

    def _summary(self) -> Any:
        """The file's summary section, read once (``None`` for unindexed or cut files)."""
        if not hasattr(self, "_summary_read"):
            try:
                with self.path.open("rb") as f:
                    self._summary_read = make_reader(f).get_summary()
            except (McapError, OSError, ValueError, EOFError, Exception):  # damaged tail
                self._summary_read = None
        return self._summary_read

    def message_count(self, topics: set[str]) -> int | None:
        """Messages on ``topics`` by the file's statistics record (``None`` without one)."""
        summary = self._summary()
        if summary is None or summary.statistics is None or not summary.channels:
            return None
        counts = summary.statistics.channel_message_counts
        return sum(
            counts.get(cid, 0)
            for cid, ch in summary.channels.items()
            if clean_name(ch.topic) in topics
        )

    def topics(self) -> dict[str, str] | None:
        summary = self._summary()
        if summary is None or not summary.channels:
            return None
        out = {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            out[clean_name(ch.topic)] = normalise_msgtype(clean_name(sch.name)) if sch else ""
        return out

    def source_files(self) -> list[Path]:
        return [self.path]

    def definitions(self) -> dict[str, Definition]:
        summary = self._summary()
        if summary is None or not summary.channels:
            return {}
        out = {}
        for ch in summary.channels.values():
            d = schema_definition(summary.schemas.get(ch.schema_id))
            if d is not None:
                out[clean_name(ch.topic)] = d
        return out

    def time_ranges(self) -> dict[str, tuple[int, int]] | None:
        return None

    def log_span(self) -> tuple[int, int] | None:
        """(first, last) log time from the statistics record, when the file has one."""
        summary = self._summary()
        st = None if summary is None else summary.statistics
        if st is None or not st.message_count:
            return None
        return int(st.message_start_time), int(st.message_end_time)

    @property
    def recovery(self) -> dict[str, Any] | None:
        return self._recovery

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        walk = _Walk(topics)
        size = self.path.stat().st_size
        clean = False
        lost: dict[str, Any] | None = None
        bad: list[dict[str, Any]] = []
        with self.path.open("rb") as f:
            f.seek(8)
            while True:
                pos = f.tell()
                head = f.read(9)
                if len(head) < 9:
                    lost = {
                        "at_byte": pos,
                        "bytes_lost": size - pos,
                        "start_ns": walk.last_log,
                        "end_ns": None,
                    }
                    break
                op = head[0]
                length = int.from_bytes(head[1:], "little")
                if op in (
                    OP_FOOTER,
                    OP_DATA_END,
                ):  # the summary follows: the data section is complete
                    clean = True
                    break
                if length > _MAX_RECORD or pos + 9 + length > size:
                    lost = yield from self._cut_record(f, op, length, pos, size, walk)
                    break
                if length > self.max_chunk_bytes:  # never read a record past the memory limit
                    bad.append(
                        {
                            "at_byte": pos,
                            "error": f"record of {length} bytes is over the limit "
                            f"of {self.max_chunk_bytes} bytes (max_chunk_bytes)",
                        }
                    )
                    f.seek(pos + 9 + length)
                    continue
                body = f.read(length)
                inner: list[str] = []  # records of a sound chunk that do not parse
                try:
                    if op == OP_CHUNK:
                        records = _chunk_records(body, self.max_chunk_bytes, inner)
                    else:
                        records = _parse_record(op, body)
                except Exception as err:  # a corrupt or undecodable record: skip it, count it
                    bad.append({"at_byte": pos, "error": f"{type(err).__name__}: {err}"})
                    continue
                bad += [{"at_byte": pos, "error": f"a record in the chunk: {e}"} for e in inner]
                yield from walk.consume(records)
        if not clean or bad:
            self._recovery = {
                "complete": False,
                "file_size": size,
                "truncated": lost,
                "corrupt_records": bad,
                "recovered_log_range_ns": [walk.first_log, walk.last_log],
            }
        else:
            self._recovery = None

    def _cut_record(self, f: Any, op: int, length: int, pos: int, size: int, walk: _Walk):
        """The record that runs past the end of the file: salvage what a cut chunk still holds
        and describe the loss (the cut chunk's own time range when its header survived)."""
        start_ns = end_ns = None
        salvaged = 0
        if op == OP_CHUNK:
            # what the file still holds, never the declared length (which may be anything)
            part = f.read(min(length, size - pos - 9, self.max_chunk_bytes))
            if len(part) >= 16:
                start_ns = int.from_bytes(part[:8], "little")
                end_ns = int.from_bytes(part[8:16], "little")
            records = _salvage_chunk(part, self.max_chunk_bytes)
            salvaged = len(records)
            yield from walk.consume(records)
            if salvaged and walk.last_log is not None:
                start_ns = max(start_ns or 0, walk.last_log)
        return {
            "salvaged_records_from_cut_chunk": salvaged,
            "at_byte": pos,
            "bytes_lost": size - pos,
            "start_ns": start_ns if start_ns is not None else walk.last_log,
            "end_ns": end_ns,
        }

    def close(self) -> None:
        pass


class _Walk:
    """Schemas and channels seen so far, the log-time range, and the filter to wanted topics."""

    def __init__(self, topics: set[str]) -> None:
        self.topics = topics
        self.schemas: dict[int, Schema] = {}
        self.defs: dict[int, Definition | None] = {}
        self.channels: dict[int, Channel] = {}
        self.first_log: int | None = None
        self.last_log: int | None = None

    def consume(self, records: list[Any]) -> Iterator[RawMessage]:
        for r in records:
            if isinstance(r, Schema):
                self.schemas[r.id] = r
                self.defs[r.id] = schema_definition(r)
            elif isinstance(r, Channel):
                self.channels[r.id] = r
            elif isinstance(r, Message):
                t = int(r.log_time)
                self.first_log = t if self.first_log is None else self.first_log
                self.last_log = t if self.last_log is None else max(self.last_log, t)
                ch = self.channels.get(r.channel_id)
                if ch is None or ch.topic not in self.topics:
                    continue
                sch = self.schemas.get(ch.schema_id)
                enc = "ros1" if ch.message_encoding == "ros1" else "cdr"
                yield RawMessage(
                    ch.topic,
                    normalise_msgtype(sch.name) if sch else "",  # names cleaned when parsed
                    t,
                    r.data,
                    enc,
                    self.defs.get(ch.schema_id),
                )


class _Fields:
    """The fields of one record body, each checked against what the body holds (a length that
    runs past the record is an error, never a short read)."""

    def __init__(self, body: bytes) -> None:
        self.body, self.i = body, 0

    def take(self, n: int) -> bytes:
        if n > len(self.body) - self.i:
            raise ValueError(
                f"a field of {n} bytes runs past the record ({len(self.body) - self.i} left)"
            )
        out = self.body[self.i : self.i + n]
        self.i += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def name(self) -> str:
        """A length-prefixed string, made safe to print (``clean_name``)."""
        return clean_name(self.take(self.u32()))


def _parse_record(op: int, body: bytes) -> list[Any]:
    if op == OP_SCHEMA:
        r = _Fields(body)
        sid, name, encoding = r.u16(), r.name(), r.name()
        return [Schema(id=sid, name=name, encoding=encoding, data=r.take(r.u32()))]
    if op == OP_CHANNEL:
        r = _Fields(body)
        cid, sid, topic, encoding = r.u16(), r.u16(), r.name(), r.name()
        r.take(r.u32())  # the metadata map: not used
        return [Channel(id=cid, topic=topic, message_encoding=encoding, metadata={}, schema_id=sid)]
    if op == OP_MESSAGE:
        return [Message.read(ReadDataStream(io.BytesIO(body)), len(body))]
    return []


def _chunk_records(body: bytes, limit: int, bad: list[str] | None = None) -> list[Any]:
    """The records of a complete chunk record, decompressed within ``limit`` bytes (the declared
    uncompressed size counts against the limit too) and checked against its CRC; a record of a
    sound chunk that does not parse is skipped and described in ``bad``."""
    import zlib

    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    declared = int(chunk.uncompressed_size)
    raw = _decompress(chunk.compression, chunk.data, limit, declared)
    if len(raw) != declared:
        raise ValueError(f"chunk holds {len(raw)} bytes, its header says {declared}")
    if chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return _split_records(raw, strict=True, bad=bad)


def _decompress(compression: str, data: bytes, limit: int, declared: int | None = None) -> bytes:
    """A chunk's records, decompressed within ``limit`` (and ``declared``) bytes."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        return bounded.zstd(data, limit, declared)
    if compression == "lz4":
        return bounded.lz4(data, limit, declared)
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _split_records(raw: bytes, strict: bool = False, bad: list[str] | None = None) -> list[Any]:
    """Schemas, channels and messages of a record stream (``strict``: a malformed stream raises;
    else the complete records before the damage). With ``bad``, a record whose framing is sound
    but whose body does not parse is skipped and described there."""
    out: list[Any] = []
    i = 0
    while i + 9 <= len(raw):
        op = raw[i]
        n = int.from_bytes(raw[i + 1 : i + 9], "little")
        if i + 9 + n > len(raw):
            if strict:
                raise ValueError(f"record at {i} runs past the chunk")
            break
        try:
            out += _parse_record(op, raw[i + 9 : i + 9 + n])
        except Exception as err:
            if bad is not None:
                bad.append(f"op {op:#04x} at {i}: {type(err).__name__}: {err}")
            elif strict:
                raise
            else:
                break
        i += 9 + n
    if strict and i != len(raw):
        raise ValueError("trailing bytes in chunk")
    return out


def _salvage_chunk(part: bytes, limit: int = DEFAULT_MAX_CHUNK_BYTES) -> list[Any]:
    """Complete records from the readable prefix of a chunk cut off by the end of the file.

    Uncompressed chunks are parsed as they are; zstd and lz4 chunks are stream-decompressed as
    far as the bytes go, never past ``limit`` bytes. Returns schemas, channels and messages."""
    try:
        rd = ReadDataStream(io.BytesIO(part))
        rd.read8(), rd.read8(), rd.read8(), rd.read4()
        compression = rd.read_prefixed_string()
        rd.read8()  # declared length of the records (cut)
        data = part[rd.count :]
    except Exception:
        return []
    try:
        raw = _decompress(compression, data, limit)
    except Exception:  # over the limit, undecodable or unknown: nothing to salvage
        return []
    return _split_records(raw)


def schema_definition(schema: Schema | None) -> Definition | None:
    """The message definition an MCAP schema record holds (``ros1msg``/``ros2msg`` text, or
    ``ros2idl``); ``None`` for a missing or empty schema."""
    if schema is None or not schema.data:
        return None
    fmt = {"ros1msg": "msg", "ros2msg": "msg", "ros2idl": "idl"}.get(
        schema.encoding, schema.encoding
    )
    try:
        text = bytes(schema.data).decode()
    except UnicodeDecodeError:
        return None
    return Definition(normalise_msgtype(clean_name(schema.name)), fmt, text)
