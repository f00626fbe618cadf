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
from mcap.stream_reader import breakup_chunk

from ..errors import SourceError
from .base import RawMessage, normalise_msgtype

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END, OP_FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0F, 0x02
_MAX_RECORD = 1 << 32


class McapFileReader:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.kind = "mcap"
        with self.path.open("rb") as f:
            if f.read(8) != MAGIC:
                raise SourceError("not an MCAP file (bad magic bytes)", path=self.path,
                                  hint="check the file; only complete MCAP v0 files start with \\x89MCAP0")
        self._recovery: dict[str, Any] | None = None
        self._profile: str | None = None

    def topics(self) -> dict[str, str] | None:
        try:
            with self.path.open("rb") as f:
                summary = make_reader(f).get_summary()
        except (McapError, OSError, ValueError, EOFError, Exception):  # damaged tail: no summary
            return None
        if summary is None or not summary.channels:
            return None
        out = {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            out[ch.topic] = normalise_msgtype(sch.name) if sch else ""
        return out

    def source_files(self) -> list[Path]:
        return [self.path]

    @property
    def recovery(self) -> dict[str, Any] | None:
        return self._recovery

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        size = self.path.stat().st_size
        last_log = None
        first_log = None
        clean = False
        lost: dict[str, Any] | None = None
        bad_chunks: list[dict[str, Any]] = []

        def emit(rec: Message) -> RawMessage | None:
            ch = channels.get(rec.channel_id)
            if ch is None or ch.topic not in topics:
                return None
            sch = schemas.get(ch.schema_id)
            enc = "ros1" if ch.message_encoding == "ros1" else "cdr"
            return RawMessage(ch.topic, normalise_msgtype(sch.name) if sch else "", int(rec.log_time), rec.data, enc)

        def handle(op: int, body: bytes) -> Iterator[RawMessage]:
            if op == OP_SCHEMA:
                s = Schema.read(ReadDataStream(io.BytesIO(body)))
                schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = Channel.read(ReadDataStream(io.BytesIO(body)))
                channels[c.id] = c
            elif op == OP_MESSAGE:
                m = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
                out = emit(m)
                if out is not None:
                    yield out

        with self.path.open("rb") as f:
            f.seek(8)
            while True:
                pos = f.tell()
                head = f.read(9)
                if len(head) < 9:
                    lost = {"at_byte": pos, "bytes_lost": size - pos, "start_ns": last_log, "end_ns": None}
                    break
                op = head[0]
                length = int.from_bytes(head[1:], "little")
                if op == OP_FOOTER:
                    clean = True
                    break
                if op == OP_DATA_END:
                    # The summary follows; we have everything we need from the data section.
                    clean = True
                    break
                if length > _MAX_RECORD or pos + 9 + length > size:
                    start_ns = end_ns = None
                    salvaged = 0
                    if op == OP_CHUNK and length <= _MAX_RECORD:
                        part = f.read(length)
                        if len(part) >= 16:
                            start_ns = int.from_bytes(part[:8], "little")
                            end_ns = int.from_bytes(part[8:16], "little")
                        for r in _salvage_chunk(part):
                            salvaged += 1
                            if isinstance(r, Schema):
                                schemas[r.id] = r
                            elif isinstance(r, Channel):
                                channels[r.id] = r
                            elif isinstance(r, Message):
                                first_log = r.log_time if first_log is None else first_log
                                last_log = r.log_time if last_log is None else max(last_log, r.log_time)
                                out = emit(r)
                                if out is not None:
                                    yield out
                        if salvaged and last_log is not None:
                            start_ns = max(start_ns or 0, last_log)
                    lost = {
                        "salvaged_records_from_cut_chunk": salvaged,
                        "at_byte": pos,
                        "bytes_lost": size - pos,
                        "start_ns": start_ns if start_ns is not None else last_log,
                        "end_ns": end_ns,
                    }
                    break
                body = f.read(length)
                if op == OP_CHUNK:
                    try:
                        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                        records = breakup_chunk(chunk, validate_crc=True)
                    except Exception as err:  # corrupt or undecodable chunk: skip it, count it
                        bad_chunks.append({"at_byte": pos, "error": f"{type(err).__name__}: {err}"})
                        continue
                    for r in records:
                        if isinstance(r, Schema):
                            schemas[r.id] = r
                        elif isinstance(r, Channel):
                            channels[r.id] = r
                        elif isinstance(r, Message):
                            first_log = r.log_time if first_log is None else first_log
                            last_log = r.log_time if last_log is None else max(last_log, r.log_time)
                            out = emit(r)
                            if out is not None:
                                yield out
                    del records, chunk
                else:
                    if op == OP_MESSAGE and len(body) >= 22:
                        t = int.from_bytes(body[6:14], "little")
                        first_log = t if first_log is None else first_log
                        last_log = t if last_log is None else max(last_log, t)
                    try:
                        yield from handle(op, body)
                    except Exception as err:
                        bad_chunks.append({"at_byte": pos, "error": f"{type(err).__name__}: {err}"})
        if not clean or bad_chunks:
            self._recovery = {
                "complete": False,
                "file_size": size,
                "truncated": lost,
                "corrupt_records": bad_chunks,
                "recovered_log_range_ns": [first_log, last_log],
            }
        else:
            self._recovery = None

    def close(self) -> None:
        pass


def _salvage_chunk(part: bytes) -> list[Any]:
    """Complete records from the readable prefix of a chunk cut off by the end of the file.

    Uncompressed chunks are parsed as they are; zstd and lz4 chunks are stream-decompressed as
    far as the bytes go. Returns schemas, channels and messages (others dropped)."""
    try:
        rd = ReadDataStream(io.BytesIO(part))
        rd.read8(), rd.read8(), rd.read8(), rd.read4()
        compression = rd.read_prefixed_string()
        rd.read8()  # declared length of the records (cut)
        data = part[rd.count:]
    except Exception:
        return []
    try:
        if compression == "":
            raw = data
        elif compression == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.LZ4FrameDecompressor().decompress(data)
        else:
            return []
    except Exception:
        return []
    out: list[Any] = []
    i = 0
    while i + 9 <= len(raw):
        op = raw[i]
        n = int.from_bytes(raw[i + 1:i + 9], "little")
        if i + 9 + n > len(raw):
            break
        body = raw[i + 9:i + 9 + n]
        try:
            if op == OP_SCHEMA:
                out.append(Schema.read(ReadDataStream(io.BytesIO(body))))
            elif op == OP_CHANNEL:
                out.append(Channel.read(ReadDataStream(io.BytesIO(body))))
            elif op == OP_MESSAGE:
                out.append(Message.read(ReadDataStream(io.BytesIO(body)), n))
        except Exception:
            break
        i += 9 + n
    return out
