"""ROS1 ``.bag`` and ROS2 bags (``.db3`` file, or a bag folder with sqlite3 or mcap storage) via
``rosbags``. Compression (ROS1 bz2/lz4 chunks, ROS2 zstd file/message mode) is handled by rosbags.

A ``.db3`` is read by ``rosbag2_sqlite.Checked`` (rosbags' sqlite3 storage, its schema checked
before a row is read and each message's size before its data is fetched); a recording of more
than ``MAX_TOPICS`` connections is refused (``too_many_topics``).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1 import ReaderError as ReaderError1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.rosbag2 import ReaderError as ReaderError2
from rosbags.rosbag2.reader import DirectoryReader

from ..errors import SourceError
from . import bounded
from .base import MAX_TOPICS, RawMessage, clean_name, too_many_topics
from .bounded import (
    DEFAULT_MAX_CHUNK_BYTES,
    DecompressionLimitError,
    StorageFileError,
    rosbags_limits,
)
from .rosbag2_sqlite import RowTooLarge, SchemaError, checked_storage
from .types import Definition

_LIMIT_HINT = (
    "a compressed chunk or message expands past the memory limit: the file is damaged or crafted; "
    "if it is genuine, raise the limit (--max-chunk-mb)"
)


def _open_hint(message: str, ros1: bool) -> str:
    """What to do about a bag rosbags refused, told by rosbags' own message."""
    m = message.lower()
    if "magic" in m or "seems to be empty" in m:
        return (
            "it is not a ROS1 bag (a .bag starts with '#ROSBAG V2.0'): check the file; ROS2 bags are "
            ".db3 or .mcap files or bag folders"
        )
    if "serialization format" in m:
        return (
            "zjhvo reads CDR-serialised ROS2 bags (and ROS1 bags): re-record with the default "
            "serialization, or convert the bag with `ros2 bag convert`"
        )
    if "not supported" in m:
        return "this bag format is not supported by the installed rosbags: upgrade it (pip install -U rosbags)"
    if "metadata" in m or "yaml" in m:
        return "the bag folder's metadata.yaml is damaged: restore it (ros2 bag reindex can rebuild it)"
    if "missing" in m:
        return "the bag folder lacks files its metadata.yaml lists: copy the whole folder"
    if ros1:
        return (
            "the bag may be truncated or unindexed: `rosbag reindex` it, or re-copy it; if it was still "
            "being written, wait until the recorder has closed it"
        )
    return "the bag may be damaged or still being written: re-copy it, or `ros2 bag reindex` it"


class RosbagsReader:
    """``max_chunk_bytes``: no chunk or message is decompressed past this many bytes (see
    ``bounded.rosbags_limits``); a bag that needs more is refused as damaged, never a MemoryError."""

    def __init__(self, path: Path, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> None:
        self.path = Path(path)
        self.max_chunk_bytes = int(max_chunk_bytes)
        self.kind = "ros1-bag" if self.path.suffix == ".bag" else "ros2-bag"
        self._is1 = self.path.suffix == ".bag"
        self._reader: Any = None
        self._open()

    def _open(self) -> None:
        try:
            with rosbags_limits(self.max_chunk_bytes):
                self._reader = (
                    Reader1(self.path) if self._is1 else _reader2(self.path, self.max_chunk_bytes)
                )
                self._reader.open()
                if self._is1:
                    self._bound_chunks()
                n = len(self._reader.connections)
                if n > MAX_TOPICS:
                    raise too_many_topics(self.path, n, "connections")
        except SourceError:
            self._close_quietly()
            raise
        except SchemaError as err:
            self._close_quietly()
            raise SourceError(
                str(err),
                path=err.path or self.path,
                hint="the file is damaged or crafted: re-copy it from the recorder",
            ) from err
        except (DecompressionLimitError, StorageFileError) as err:
            self._close_quietly()
            raise SourceError(
                f"damaged or hostile bag: {err}", path=self.path, hint=_LIMIT_HINT
            ) from err
        except RecursionError as err:
            self._close_quietly()
            raise SourceError(
                "damaged or hostile bag: its metadata (QoS profiles, message definitions) nests "
                "too deeply to read",
                path=self.path,
                hint="the file is damaged or crafted: re-copy it from the recorder",
            ) from err
        except UnicodeDecodeError as err:
            self._close_quietly()
            if not self._is1:
                raise SourceError(
                    f"text in the bag (a topic or type name, or its metadata) is not UTF-8 ({err})",
                    path=self.path,
                    hint="the file is damaged or crafted: re-copy it from the recorder",
                ) from err
            with self.path.open("rb") as f:
                magic = f.read(13) == b"#ROSBAG V2.0\n"
            if magic:
                raise SourceError(
                    f"a name or field in the bag's records is not UTF-8 text ({err})",
                    path=self.path,
                    hint="the file is damaged or crafted: re-copy it from the recorder",
                ) from err
            raise SourceError(
                "not a ROS bag (its header is not text a bag starts with)",
                path=self.path,
                hint=_open_hint("File magic is invalid", self._is1),
            ) from err
        except (ReaderError1, ReaderError2) as err:
            raise SourceError(
                f"rosbags cannot open it: {err}",
                path=self.path,
                hint=_open_hint(str(err), self._is1),
            ) from err
        except Exception as err:  # sqlite3 / yaml / zstd errors surface here for damaged bags
            self._close_quietly()
            raise SourceError(
                f"cannot open the bag ({type(err).__name__}: {err})",
                path=self.path,
                hint="check that the file is a complete ROS bag",
            ) from err

    def _close_quietly(self) -> None:
        if self._reader is not None and getattr(self._reader, "bio", True) is not None:
            with contextlib.suppress(Exception):  # rosbags closes itself on its own errors
                self._reader.close()
        self._reader = None

    def _bound_chunks(self) -> None:
        """Each ROS1 chunk decompressed within the size its record header declares (and the
        limit; one declaring more fails when read): rosbags itself ignores the declared size."""
        from .ros1_scan import fields

        chunks = getattr(self._reader, "chunks", None)
        bio = getattr(self._reader, "bio", None)
        if not isinstance(chunks, dict) or bio is None:
            return
        for pos, chunk in list(chunks.items()):
            bio.seek(pos)
            hl = int.from_bytes(bio.read(4), "little")
            if hl > 1 << 20:
                raise SourceError(
                    f"a chunk record at byte {pos} has a header of {hl} bytes",
                    path=self.path,
                    hint="the bag is damaged or crafted: re-copy it",
                )
            hdr = fields(bio.read(hl))
            comp = hdr.get("compression", b"none").decode("latin-1")
            size = hdr.get("size")
            declared = int.from_bytes(size[:4], "little") if size else None
            fn = {"bz2": bounded.bz2, "lz4": bounded.lz4}.get(comp)
            if fn is not None and hasattr(chunk, "_replace"):
                d = functools.partial(_bounded_chunk, fn, self.max_chunk_bytes, declared)
                chunks[pos] = chunk._replace(decompressor=d)

    def message_count(self, topics: set[str]) -> int | None:
        """Messages on ``topics`` by the bag's index / metadata (counted by topic once: it is
        asked topic by topic)."""
        if not hasattr(self, "_counts"):
            self._counts: dict[str, int] | None = {}
            try:
                for c in self._reader.connections:
                    t = clean_name(c.topic)
                    self._counts[t] = self._counts.get(t, 0) + int(c.msgcount)
            except (AttributeError, TypeError, ValueError):
                self._counts = None
        counts = self._counts
        if counts is None:
            return None
        if 0 < len(topics) < len(counts):
            return sum(counts.get(t, 0) for t in topics)
        return sum(n for t, n in counts.items() if t in topics)

    def topics(self) -> dict[str, str]:
        return {clean_name(c.topic): clean_name(c.msgtype) for c in self._reader.connections}

    def log_span(self) -> tuple[int, int] | None:
        """(first, last) log time of the whole recording, from its index / metadata."""
        try:
            a, b = int(self._reader.start_time), int(self._reader.end_time)
        except Exception:
            return None
        return (a, b) if b >= a else None

    def definitions(self) -> dict[str, Definition]:
        out = {}
        for c in self._reader.connections:
            d = _definition(c)
            if d is not None:
                out[clean_name(c.topic)] = d
        return out

    def time_ranges(self) -> dict[str, tuple[int, int]] | None:
        """From the ROS1 index (first and last entry per connection); ``None`` for ROS2."""
        idx = getattr(self._reader, "indexes", None)
        if not self._is1 or not isinstance(idx, dict):
            return None
        out: dict[str, tuple[int, int]] = {}
        for c in self._reader.connections:
            entries = idx.get(c.id) or []
            if entries:
                a, b = int(entries[0].time), int(entries[-1].time)
                t = clean_name(c.topic)
                if t in out:
                    a, b = min(a, out[t][0]), max(b, out[t][1])
                out[clean_name(c.topic)] = (a, b)
        return out

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if clean_name(c.topic) in topics]
        if not conns:
            return
        enc = "ros1" if self._is1 else "cdr"
        defs = {c.id: _definition(c) for c in conns}
        names = {c.id: (clean_name(c.topic), clean_name(c.msgtype)) for c in conns}
        limit = self.max_chunk_bytes
        try:
            with rosbags_limits(limit):
                for conn, log_ns, data in self._reader.messages(connections=conns):
                    topic, msgtype = names[conn.id]
                    if len(data) > limit:
                        raise self._too_large(len(data), topic)
                    yield RawMessage(topic, msgtype, int(log_ns), data, enc, defs[conn.id])
        except RowTooLarge as err:  # refused by the storage before its data was fetched
            raise self._too_large(err.size, clean_name(err.topic)) from err
        except DecompressionLimitError as err:
            raise SourceError(
                f"damaged or hostile bag: {err}", path=self.path, hint=_LIMIT_HINT
            ) from err
        except RecursionError as err:
            raise SourceError(
                "damaged or hostile bag: its records nest too deeply to read",
                path=self.path,
                hint="the file is damaged or crafted: re-copy it from the recorder",
            ) from err
        except (ReaderError1, ReaderError2) as err:
            raise SourceError(
                f"reading messages failed: {err}",
                path=self.path,
                hint="the bag is damaged; re-copy it or reindex it",
            ) from err
        except Exception as err:
            if isinstance(err, SourceError):
                raise
            raise SourceError(
                f"reading messages failed ({type(err).__name__}: {err})",
                path=self.path,
                hint="the bag is damaged; re-copy it",
            ) from err

    def _too_large(self, size: int, topic: str) -> SourceError:
        return SourceError(
            f"damaged or hostile bag: a message of {size} bytes on topic {topic} is over the "
            f"limit of {self.max_chunk_bytes} bytes (max_chunk_bytes)",
            path=self.path,
            hint=_LIMIT_HINT,
        )

    def source_files(self) -> list[Path]:
        if self.path.is_dir():
            return sorted(p for p in self.path.iterdir() if p.is_file())
        return [self.path]

    @property
    def recovery(self) -> dict[str, Any] | None:
        return None

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None


def _definition(conn: Any) -> Definition | None:
    """The definition a rosbags connection carries (ROS1 header, rosbag2 message_definitions)."""
    md = getattr(conn, "msgdef", None)
    fmt = getattr(getattr(md, "format", None), "name", "NONE")
    if md is None or fmt == "NONE" or not getattr(md, "data", ""):
        return None
    return Definition(clean_name(conn.msgtype), fmt.lower(), str(md.data))


def _reader2(path: Path, limit: int) -> Reader2:
    """rosbags' ROS2 reader with its sqlite3 storage replaced by ``Checked`` (rows over
    ``limit`` bytes refused before they are fetched), for bare ``.db3`` files and bag folders."""
    storage = checked_storage(limit)

    class Folder(DirectoryReader):
        STORAGE_PLUGINS = {**DirectoryReader.STORAGE_PLUGINS, "sqlite3": storage}  # noqa: RUF012

    class Checked(Reader2):
        STORAGE_PLUGINS = {**Reader2.STORAGE_PLUGINS, "dir": Folder, ".db3": storage}  # noqa: RUF012

    return Checked(path)


def _bounded_chunk(
    fn: Callable[..., bytes], limit: int, declared: int | None, data: bytes
) -> bytes:
    return fn(data, limit, declared)
