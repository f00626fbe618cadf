"""ROS1 bags without a usable index (cut off, or never closed by the recorder), read by scanning.

What ``rosbag reindex`` does: walk the records from the start of the file; every complete chunk
is decompressed (within the memory ceiling of ``bounded``) and its connection and message
records are read. The first record that runs past the end of the file ends the walk; what its
chunk still holds is salvaged record by record, and ``recovery`` says how many bytes and which
time range were lost (from the last recovered message on; the end is unknown, as the index that
would tell it is gone). Records that are damaged but complete are skipped and counted.

A chunk costs what the file holds (``bounded``): it is decompressed within the recording's
``Budget``, refused after its first piece when that piece is no record (a chunk of zeros), and
walked for at most ``bounded.max_records`` records of its compressed bytes; a record without an
``op`` field ends the chunk as damage.

Format (ROS bag v2.0): ``#ROSBAG V2.0\\n``, then records of ``<u32 header length><header: fields
of <u32 length>name=value><u32 data length><data>``; field ``op`` says the record kind.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from ..errors import SourceError
from . import bounded
from .base import MAX_TOPICS, RawMessage, clean_name, normalise_msgtype, too_many_topics
from .bounded import DEFAULT_MAX_CHUNK_BYTES
from .types import Definition

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAG_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONN = (
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
    0x07,
)


def fields(header: bytes | memoryview) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header (raises ``ValueError`` when malformed)."""
    out = {}
    i, n = 0, len(header)
    while i < n:
        if i + 4 > n:
            raise ValueError("record header field cut")
        ln = int.from_bytes(header[i : i + 4], "little")
        if ln > n - i - 4:
            raise ValueError("record header field runs past the header")
        kv = bytes(header[i + 4 : i + 4 + ln])
        name, sep, value = kv.partition(b"=")
        if not sep:
            raise ValueError("record header field without '='")
        out[name.decode("latin-1")] = value
        i += 4 + ln
    return out


def _u32(b: bytes) -> int:
    return int.from_bytes(b[:4], "little")


def _time_ns(b: bytes) -> int:
    return _u32(b[:4]) * 1_000_000_000 + _u32(b[4:8])


class Ros1ScanReader:
    """A ROS1 bag read front to back by its chunk records (see the module docstring)."""

    def __init__(
        self,
        path: Path,
        max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
        reason: str | None = None,
    ) -> None:
        """``reason``: why the bag's index was not used (what rosbags said), for the report."""
        self.path = Path(path)
        self.kind = "ros1-bag"
        self.reason = reason
        self.max_chunk_bytes = int(max_chunk_bytes)
        with self.path.open("rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise SourceError("not a ROS1 bag (no '#ROSBAG V2.0' magic)", path=self.path)
        self._recovery: dict[str, Any] | None = None
        self.conns: dict[int, tuple[str, str, Definition | None]] = {}

    def topics(self) -> dict[str, str] | None:
        return None  # known only once scanned

    def message_count(self, topics: set[str]) -> int | None:
        return None

    def source_files(self) -> list[Path]:
        return [self.path]

    def definitions(self) -> dict[str, Definition]:
        return {}

    def time_ranges(self) -> dict[str, tuple[int, int]] | None:
        return None

    def log_span(self) -> tuple[int, int] | None:
        return None

    @property
    def recovery(self) -> dict[str, Any] | None:
        return self._recovery

    def close(self) -> None:
        pass

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        size = self.path.stat().st_size
        budget = bounded.Budget(size, self.max_chunk_bytes)
        span: list[int | None] = [None, None]
        bad: list[dict[str, Any]] = []
        lost: dict[str, Any] | None = None
        chunks = 0
        with self.path.open("rb") as f:
            f.seek(len(MAGIC))
            while True:
                pos = f.tell()
                if pos == size:
                    break
                rec = _read_record(f, size, self.max_chunk_bytes)
                if rec is None:  # runs past the end of the file: the cut
                    salvaged = yield from self._salvage(f, pos, size, topics, span, budget)
                    lost = {
                        "at_byte": pos,
                        "bytes_lost": size - pos,
                        "start_ns": span[1],
                        "end_ns": None,
                        "salvaged_records_from_cut_chunk": salvaged,
                    }
                    break
                if isinstance(rec, str):  # complete but unusable (over the limit, malformed)
                    bad.append({"at_byte": pos, "error": rec})
                    if rec.startswith("malformed"):
                        lost = {
                            "at_byte": pos,
                            "bytes_lost": size - pos,
                            "start_ns": span[1],
                            "end_ns": None,
                        }
                        break
                    continue
                hdr, data = rec
                if hdr.get("op", b"\x00")[:1] == bytes([OP_CHUNK]):
                    try:
                        raw = self._decompress(hdr, data, budget)
                    except SourceError:
                        raise
                    except Exception as err:
                        bad.append({"at_byte": pos, "error": f"{type(err).__name__}: {err}"})
                        continue
                    chunks += 1
                    most = len(raw) if raw is data else bounded.max_records(len(data))
                    del data
                    yield from self._records(raw, topics, span, strict_bad=bad, at=pos, most=most)
                    del raw
                else:  # connections and messages may also stand outside chunks
                    yield from self._record(hdr, data, topics, span)
        # always reported: even a bag whose every chunk survived had lost its index
        self._recovery = {
            "complete": lost is None and not bad,
            "file_size": size,
            "truncated": lost,
            "corrupt_records": bad,
            "recovered_log_range_ns": list(span),
            "chunks_recovered": chunks,
            "method": "chunk scan, as rosbag reindex (the bag's index is missing or cut off)",
            **({"reason": self.reason} if self.reason else {}),
        }

    def _decompress(
        self, hdr: dict[str, bytes], data: bytes, budget: bounded.Budget | None = None
    ) -> bytes:
        comp = hdr.get("compression", b"none").decode("latin-1")
        declared = _u32(hdr["size"]) if "size" in hdr else None
        if comp == "none":
            return data
        if comp in ("bz2", "lz4"):
            fn = bounded.bz2 if comp == "bz2" else bounded.lz4
            return fn(data, self.max_chunk_bytes, declared, _records_head(declared), budget)
        raise ValueError(f"unknown chunk compression {comp!r}")

    def _record(
        self, hdr: dict[str, bytes], data: bytes, topics: set[str], span: list[int | None]
    ) -> Iterator[RawMessage]:
        """A connection record (remembered) or a message record (yielded if wanted); other
        records (indexes, chunk infos) are skipped."""
        op = hdr.get("op", b"\x00")[:1]
        if op == bytes([OP_CONN]):
            self._connection(hdr, data)
        elif op == bytes([OP_MSG]):
            yield from self._message(hdr, data, topics, span)

    def _connection(self, hdr: dict[str, bytes], data: bytes) -> None:
        cid = _u32(hdr["conn"])
        if cid in self.conns:
            return
        if len(self.conns) >= MAX_TOPICS:
            raise too_many_topics(self.path, len(self.conns) + 1, "connections")
        ch = fields(data)
        topic = clean_name(ch.get("topic") or hdr.get("topic", b""))
        msgtype = normalise_msgtype(clean_name(ch.get("type", b"")))
        text = ch.get("message_definition", b"").decode("utf-8", "replace")
        d = Definition(msgtype, "msg", text) if text.strip() else None
        self.conns[cid] = (topic, msgtype, d)

    def _message(
        self, hdr: dict[str, bytes], data: bytes, topics: set[str], span: list[int | None]
    ) -> Iterator[RawMessage]:
        conn = self.conns.get(_u32(hdr["conn"]))
        t = _time_ns(hdr["time"])
        span[0] = t if span[0] is None else min(span[0], t)
        span[1] = t if span[1] is None else max(span[1], t)
        if conn is not None and conn[0] in topics:
            yield RawMessage(conn[0], conn[1], t, data, "ros1", conn[2])

    def _records(
        self,
        raw: bytes,
        topics: set[str],
        span: list[int | None],
        strict_bad: list[dict[str, Any]] | None = None,
        at: int = 0,
        most: int | None = None,
    ) -> Iterator[RawMessage]:
        """The connection and message records of decompressed chunk data (complete ones, at most
        ``most``); a record without an ``op`` field, or one past ``most``, ends the chunk (and is
        described in ``strict_bad``)."""
        mv = memoryview(raw)
        i, n, count = 0, len(raw), 0
        most = len(raw) if most is None else most
        while i + 4 <= n:
            hl = _u32(bytes(mv[i : i + 4]))
            if i + 4 + hl + 4 > n:
                break
            try:
                hdr = fields(mv[i + 4 : i + 4 + hl])
                count += 1
                if "op" not in hdr:
                    raise ValueError(f"a record without an op field at byte {i} of the chunk")
                if count > most:
                    raise ValueError(
                        f"the chunk holds more than {most} records, over the limit of "
                        f"{bounded.RECORDS_PER_BYTE} per byte of its compressed data "
                        f"(+{bounded.RECORDS_SLACK})"
                    )
            except ValueError as err:
                if strict_bad is not None:
                    strict_bad.append({"at_byte": at, "error": f"chunk record: {err}"})
                return
            j = i + 4 + hl
            dl = _u32(bytes(mv[j : j + 4]))
            if j + 4 + dl > n:
                break
            yield from self._record(hdr, bytes(mv[j + 4 : j + 4 + dl]), topics, span)
            i = j + 4 + dl

    def _salvage(
        self,
        f: BinaryIO,
        pos: int,
        size: int,
        topics: set[str],
        span: list[int | None],
        budget: bounded.Budget | None = None,
    ) -> Generator[RawMessage, None, int]:
        """What a chunk cut by the end of the file still holds; returns how many messages."""
        f.seek(pos)
        part = f.read(min(size - pos, self.max_chunk_bytes))
        try:
            hl = _u32(part[:4])
            hdr = fields(part[4 : 4 + hl])
            if hdr.get("op", b"")[:1] != bytes([OP_CHUNK]):
                return 0
            data = part[4 + hl + 4 :]
            comp = hdr.get("compression", b"none").decode("latin-1")
            if comp == "none":
                raw, most = data, len(data)
            elif comp in ("bz2", "lz4"):
                fn = bounded.bz2 if comp == "bz2" else bounded.lz4
                raw = fn(data, self.max_chunk_bytes, None, _records_head(None), budget)
                most = bounded.max_records(len(data))
            else:
                return 0
        except SourceError:
            raise
        except Exception:
            return 0
        del part, data
        count = 0
        for m in self._records(raw, topics, span, most=most):
            count += 1
            yield m
        return count


def _records_head(declared: int | None) -> bounded.Head:
    """A ``bounded`` head check: the first bytes of a chunk's data start with a record (a
    header of fields, ``op`` among them)."""

    def check(piece: bytes) -> None:
        if len(piece) < 4:
            return
        hl = _u32(piece[:4])
        why = None
        if hl == 0 or hl > 1 << 20:
            why = f"a record header of {hl} bytes"
        elif len(piece) >= 4 + hl:
            try:
                if "op" not in fields(piece[4 : 4 + hl]):
                    why = "a record header without an op field"
            except ValueError as err:
                why = str(err)
        if why is not None:
            raise ValueError(
                f"the chunk declares {declared} bytes, but its first bytes are no records ({why}): "
                "the rest was not decompressed"
            )

    return check


def _read_record(f: BinaryIO, size: int, limit: int) -> tuple[dict[str, bytes], bytes] | str | None:
    """The next record, ``None`` when it runs past the end of the file, or a string saying why
    a complete record was skipped."""
    pos = f.tell()
    head = f.read(4)
    if len(head) < 4:
        return None
    hl = _u32(head)
    if pos + 4 + hl + 4 > size:
        return None
    if hl > 1 << 20:
        return f"malformed record header of {hl} bytes"
    try:
        hdr = fields(f.read(hl))
    except ValueError as err:
        return f"malformed record header ({err})"
    dl = _u32(f.read(4))
    if pos + 8 + hl + dl > size:
        return None
    if dl > limit:
        f.seek(dl, 1)
        return f"record of {dl} bytes is over the limit of {limit} bytes (max_chunk_bytes)"
    return hdr, f.read(dl)
