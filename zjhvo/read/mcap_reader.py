"""Single ``.mcap`` files in ROS2 (CDR) or ROS1 encoding, read record by record.

The file is walked front to back, one record (or one decompressed chunk) in memory at a time,
so memory stays bounded and neither the summary nor the index is needed. A file whose end is cut
off yields every complete record before the cut; ``recovery`` then says how many bytes and which
time range were lost (exact when the cut chunk's header survived, else open-ended).
We do not use mcap's non-seeking fallback for log-time order, which sorts all messages in memory.

The summary section (topics, definitions and counts before reading) is read record by record too:
only its schema, channel and statistics records are parsed; a chunk or index in it is skipped,
never decompressed (mcap's own ``get_summary`` decompresses any chunk it meets there).

A chunk costs what the file holds (``bounded``): its records come from one decompression within
the recording's ``Budget``, a chunk whose first bytes are no records is refused after its first
piece, and a chunk holds at most ``bounded.max_records`` of its compressed bytes; its records
are walked in place, a message object made only for a wanted channel.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, ReadDataStream, Schema

from ..errors import SourceError
from . import bounded
from .base import MAX_TOPICS, RawMessage, clean_name, normalise_msgtype, too_many_topics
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
OP_STATISTICS = 0x0B
_MAX_RECORD = 1 << 32
_FOOTER = 9 + 20  # a footer record: summary start, summary offset start, CRC
_RECORD = struct.Struct("<BQ")  # a record's opcode and length
_MESSAGE = struct.Struct("<H4xQ")  # a message's channel id and log time (sequence skipped)
_MESSAGE_HEAD = 22  # channel id, sequence, log time, publish time
_STATISTICS = struct.Struct("<QHIIIIQQ")
# a statistics record's map of counts by channel: channel ids are u16, so at most 65,536 entries
_MAX_COUNTS_BYTES = 65536 * 10


@dataclass(frozen=True, slots=True)
class Statistics:
    """What an MCAP statistics record says (the counts by channel id)."""

    message_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: dict[int, int]


@dataclass(slots=True)
class Summary:
    """The schema, channel and statistics records of a summary section, by id."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None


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
        self._summary()  # read once, up front: a summary of too many channels fails here

    def _summary(self) -> Summary | None:
        """The file's summary section, read once (``None`` for unindexed, cut or damaged files;
        see the module text)."""
        if not hasattr(self, "_summary_read"):
            try:
                self._summary_read = read_summary(self.path, self.max_chunk_bytes)
            except (OSError, ValueError):  # damaged tail: read as unindexed
                self._summary_read = None
            if self._summary_read is not None and len(self._summary_read.channels) > MAX_TOPICS:
                raise too_many_topics(self.path, len(self._summary_read.channels), "channels")
        return self._summary_read

    def _counts(self) -> dict[str, int] | None:
        """Messages by topic from the statistics record (once: ``message_count`` is asked per
        topic)."""
        if not hasattr(self, "_counts_read"):
            summary = self._summary()
            self._counts_read: dict[str, int] | None = None
            if summary is not None and summary.statistics is not None and summary.channels:
                by_id = summary.statistics.channel_message_counts
                out: dict[str, int] = {}
                for cid, ch in summary.channels.items():
                    out[ch.topic] = out.get(ch.topic, 0) + by_id.get(cid, 0)
                self._counts_read = out
        return self._counts_read

    def message_count(self, topics: set[str]) -> int | None:
        """Messages on ``topics`` by the file's statistics record (``None`` without one)."""
        counts = self._counts()
        if counts is None:
            return None
        if 0 < len(topics) < len(counts):  # (an "every topic" set is empty)
            return sum(counts.get(t, 0) for t in topics)
        return sum(n for t, n in counts.items() if t in topics)

    def topics(self) -> dict[str, str] | None:
        summary = self._summary()
        if summary is None or not summary.channels:
            return None
        out = {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            out[ch.topic] = normalise_msgtype(sch.name) if sch else ""
        return out

    def source_files(self) -> list[Path]:
        return [self.path]

    def definitions(self) -> dict[str, Definition]:
        summary = self._summary()
        if summary is None or not summary.channels:
            return {}
        out = {}
        defs: dict[int, Definition | None] = {}  # one per schema, however many channels use it
        for ch in summary.channels.values():
            if ch.schema_id not in defs:
                defs[ch.schema_id] = schema_definition(summary.schemas.get(ch.schema_id))
            d = defs[ch.schema_id]
            if d is not None:
                out[ch.topic] = d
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
        size = self.path.stat().st_size
        walk = _Walk(topics, self.path)
        budget = bounded.Budget(size, self.max_chunk_bytes)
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
                    lost = yield from self._cut_record(f, op, length, pos, size, walk, budget)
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
                        raw = _chunk_records(body, self.max_chunk_bytes, budget)
                        records = []
                    else:
                        raw, records = b"", _parse_record(op, body)
                    del body
                except Exception as err:  # a corrupt or undecodable record: skip it, count it
                    bad.append({"at_byte": pos, "error": f"{type(err).__name__}: {err}"})
                    continue
                yield from walk.consume(records)
                yield from walk.consume_chunk(raw, inner)
                del raw
                bad += [{"at_byte": pos, "error": f"a record in the chunk: {e}"} for e in inner]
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

    def _cut_record(
        self,
        f: Any,
        op: int,
        length: int,
        pos: int,
        size: int,
        walk: _Walk,
        budget: bounded.Budget | None = None,
    ):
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
            raw = _salvage_chunk(part, self.max_chunk_bytes, budget)
            del part
            before = walk.records
            yield from walk.consume_chunk(raw, [])
            salvaged = walk.records - before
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

    def __init__(self, topics: set[str], path: Path | None = None) -> None:
        self.topics = topics
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.defs: dict[int, Definition | None] = {}
        self.channels: dict[int, Channel] = {}
        self.first_log: int | None = None
        self.last_log: int | None = None
        self.records = 0  # the records of chunks walked

    def learn(self, r: Any) -> None:
        """A schema or channel record (a channel past ``MAX_TOPICS`` fails the recording)."""
        if isinstance(r, Schema):
            self.schemas[r.id] = r
            self.defs.pop(r.id, None)  # parsed when first needed
        elif isinstance(r, Channel):
            self.channels[r.id] = r
            if len(self.channels) > MAX_TOPICS:
                raise too_many_topics(self.path, len(self.channels), "channels")

    def _definition(self, schema_id: int) -> Definition | None:
        if schema_id not in self.defs:
            self.defs[schema_id] = schema_definition(self.schemas.get(schema_id))
        return self.defs[schema_id]

    def _log(self, t: int) -> None:
        self.first_log = t if self.first_log is None else self.first_log
        self.last_log = t if self.last_log is None else max(self.last_log, t)

    def _message(self, cid: int, t: int, data: bytes) -> RawMessage:
        ch = self.channels[cid]
        sch = self.schemas.get(ch.schema_id)
        enc = "ros1" if ch.message_encoding == "ros1" else "cdr"
        return RawMessage(
            ch.topic,
            normalise_msgtype(sch.name) if sch else "",  # names cleaned when parsed
            t,
            data,
            enc,
            self._definition(ch.schema_id),
        )

    def _wanted(self, cid: int) -> bool:
        ch = self.channels.get(cid)
        return ch is not None and ch.topic in self.topics

    def consume(self, records: list[Any]) -> Iterator[RawMessage]:
        for r in records:
            if isinstance(r, Message):
                t = int(r.log_time)
                self._log(t)
                if self._wanted(r.channel_id):
                    yield self._message(r.channel_id, t, r.data)
            else:
                self.learn(r)

    def consume_chunk(self, raw: bytes, bad: list[str]) -> Iterator[RawMessage]:
        """The records of a chunk whose framing was checked (``_check_framing``), walked in
        place; a record whose body does not parse is skipped and described in ``bad``."""
        i, n = 0, len(raw)
        while i + 9 <= n:
            op, length = _RECORD.unpack_from(raw, i)
            start, end = i + 9, i + 9 + length
            if end > n:
                break
            self.records += 1
            if op == OP_MESSAGE:
                if length < _MESSAGE_HEAD:
                    bad.append(
                        f"op {op:#04x} at {i}: a message record of {length} bytes (at least "
                        f"{_MESSAGE_HEAD})"
                    )
                else:
                    cid, t = _MESSAGE.unpack_from(raw, start)
                    self._log(t)
                    if self._wanted(cid):
                        yield self._message(cid, t, raw[start + _MESSAGE_HEAD : end])
            elif op in (OP_SCHEMA, OP_CHANNEL):
                try:
                    for r in _parse_record(op, raw[start:end]):
                        self.learn(r)
                except SourceError:
                    raise
                except Exception as err:
                    bad.append(f"op {op:#04x} at {i}: {type(err).__name__}: {err}")
            i = end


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


def _chunk_records(body: bytes, limit: int, budget: bounded.Budget | None = None) -> bytes:
    """The records of a complete chunk record, decompressed within ``limit`` bytes (the declared
    uncompressed size counts against the limit too) and the recording's ``budget``, checked
    against its CRC and framed (``_check_framing``): walk them with ``_Walk.consume_chunk``."""
    import zlib

    r = _Fields(body)
    r.take(16)  # message start and end time
    declared, crc = struct.unpack("<QI", r.take(12))
    compression = r.take(r.u32()).decode("utf-8", "replace")
    n = int.from_bytes(r.take(8), "little")
    if n > len(body) - r.i:
        raise ValueError(f"the chunk's records of {n} bytes run past the record")
    data = memoryview(body)[r.i : r.i + n]
    raw = _decompress(compression, data, limit, declared, budget)
    if len(raw) != declared:
        raise ValueError(f"chunk holds {len(raw)} bytes, its header says {declared}")
    if crc and zlib.crc32(raw) != crc:
        raise ValueError("chunk CRC mismatch")
    most = len(raw) if compression == "" else bounded.max_records(len(data))
    _check_framing(raw, most)
    return raw


def _records_head(declared: int | None) -> bounded.Head:
    """A ``bounded`` head check: the first bytes of a chunk's records start with a record."""

    def check(piece: bytes) -> None:
        if len(piece) < 9:
            return
        op, n = _RECORD.unpack_from(piece)
        why = None
        if op == 0x00:
            why = "opcode 0x00, which no record has"
        elif declared is not None and 9 + n > declared:
            why = f"a record of {n} bytes"
        if why is not None:
            raise ValueError(
                f"the chunk declares {declared} bytes, but its first bytes are no records ({why}): "
                "the rest was not decompressed"
            )

    return check


def _decompress(
    compression: str,
    data: bytes | memoryview,
    limit: int,
    declared: int | None = None,
    budget: bounded.Budget | None = None,
) -> bytes:
    """A chunk's records, decompressed within ``limit`` (and ``declared``) bytes and ``budget``;
    a stream whose first piece is no records stops there."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        return bounded.zstd(data, limit, declared, _records_head(declared), budget)
    if compression == "lz4":
        return bounded.lz4(data, limit, declared, _records_head(declared), budget)
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _check_framing(raw: bytes, most: int) -> None:
    """That ``raw`` is a stream of whole records (opcode and length), at most ``most`` of them:
    a chunk is used whole or not at all."""
    i, n, count = 0, len(raw), 0
    while i + 9 <= n:
        op, length = _RECORD.unpack_from(raw, i)
        if op == 0x00:
            raise ValueError(f"no record at {i} of the chunk (opcode 0x00)")
        if length > n - i - 9:
            raise ValueError(f"record at {i} runs past the chunk")
        count += 1
        if count > most:
            raise ValueError(
                f"the chunk holds more than {most} records, over the limit of "
                f"{bounded.RECORDS_PER_BYTE} per byte of its compressed data "
                f"(+{bounded.RECORDS_SLACK})"
            )
        i += 9 + length
    if i != n:
        raise ValueError("trailing bytes in chunk")


def _complete_prefix(raw: bytes, most: int) -> bytes:
    """The complete records at the start of a record stream (at most ``most`` of them)."""
    i, n, count = 0, len(raw), 0
    while i + 9 <= n and count < most:
        op, length = _RECORD.unpack_from(raw, i)
        if op == 0x00 or length > n - i - 9:
            break
        count += 1
        i += 9 + length
    return raw if i == n else raw[:i]


def _salvage_chunk(
    part: bytes, limit: int = DEFAULT_MAX_CHUNK_BYTES, budget: bounded.Budget | None = None
) -> bytes:
    """The complete records from the readable prefix of a chunk cut off by the end of the file
    (walk them with ``_Walk.consume_chunk``).

    Uncompressed chunks are parsed as they are; zstd and lz4 chunks are stream-decompressed as
    far as the bytes go, never past ``limit`` bytes or the ``budget``."""
    try:
        rd = ReadDataStream(io.BytesIO(part))
        rd.read8(), rd.read8(), rd.read8(), rd.read4()
        compression = rd.read_prefixed_string()
        rd.read8()  # declared length of the records (cut)
        data = part[rd.count :]
    except Exception:
        return b""
    try:
        raw = _decompress(compression, data, limit, None, budget)
    except Exception:  # over the limit, undecodable or unknown: nothing to salvage
        return b""
    most = len(raw) if compression == "" else bounded.max_records(len(data))
    return _complete_prefix(raw, most)


def read_summary(path: Path, limit: int) -> Summary | None:
    """The schema, channel and statistics records of an MCAP file's summary section (``None``
    when the footer names none or the section is damaged); every other record, a chunk
    included, is skipped unread, and no record over ``limit`` bytes is read."""
    size = path.stat().st_size
    with path.open("rb") as f:
        if size < 2 * len(MAGIC) + _FOOTER:
            return None
        f.seek(size - len(MAGIC) - _FOOTER)
        tail = f.read(_FOOTER + len(MAGIC))
        op, length = _RECORD.unpack_from(tail)
        if tail[_FOOTER:] != MAGIC or op != OP_FOOTER or length != _FOOTER - 9:
            return None
        start = int.from_bytes(tail[9:17], "little")
        end = size - len(MAGIC) - _FOOTER
        if start == 0 or not len(MAGIC) <= start <= end:
            return None
        summary = Summary()
        f.seek(start)
        pos = start
        while pos < end:
            head = f.read(9)
            if len(head) < 9:
                return None
            op, length = _RECORD.unpack_from(head)
            if length > end - pos - 9:
                return None
            if op in (OP_SCHEMA, OP_CHANNEL, OP_STATISTICS) and length <= limit:
                body = f.read(length)
                if op == OP_STATISTICS:
                    summary.statistics = _statistics(body)
                for r in _parse_record(op, body):
                    if isinstance(r, Schema):
                        summary.schemas[r.id] = r
                    elif isinstance(r, Channel):
                        summary.channels[r.id] = r
            else:
                f.seek(length, 1)
            pos += 9 + length
    return summary


def _statistics(body: bytes) -> Statistics:
    """A statistics record (a map of counts past ``_MAX_COUNTS_BYTES`` is damage)."""
    r = _Fields(body)
    count, _, _, _, _, _, first, last = _STATISTICS.unpack(r.take(_STATISTICS.size))
    n = r.u32()
    if n > _MAX_COUNTS_BYTES or n % 10:
        raise ValueError(f"a statistics record's counts take {n} bytes")
    counts = dict(struct.iter_unpack("<HQ", r.take(n)))
    return Statistics(count, first, last, counts)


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
