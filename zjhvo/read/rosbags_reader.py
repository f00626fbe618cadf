"""ROS1 ``.bag`` and ROS2 bags (``.db3`` file, or a bag folder with sqlite3 or mcap storage) via
``rosbags``. Compression (ROS1 bz2/lz4 chunks, ROS2 zstd file/message mode) is handled by rosbags.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1 import ReaderError as ReaderError1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.rosbag2 import ReaderError as ReaderError2

from ..errors import SourceError
from .base import RawMessage
from .bounded import DEFAULT_MAX_CHUNK_BYTES, DecompressionLimitError, rosbags_limits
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
                self._reader = Reader1(self.path) if self._is1 else Reader2(self.path)
                self._reader.open()
        except DecompressionLimitError as err:
            raise SourceError(
                f"damaged or hostile bag: {err}", path=self.path, hint=_LIMIT_HINT
            ) from err
        except (ReaderError1, ReaderError2) as err:
            raise SourceError(
                f"rosbags cannot open it: {err}",
                path=self.path,
                hint=_open_hint(str(err), self._is1),
            ) from err
        except UnicodeDecodeError as err:
            raise SourceError(
                "not a ROS bag (its header is not text a bag starts with)",
                path=self.path,
                hint=_open_hint("File magic is invalid", self._is1),
            ) from err
        except Exception as err:  # sqlite3 / yaml / zstd errors surface here for damaged bags
            raise SourceError(
                f"cannot open the bag ({type(err).__name__}: {err})",
                path=self.path,
                hint="check that the file is a complete ROS bag",
            ) from err

    def message_count(self, topics: set[str]) -> int | None:
        """Messages on ``topics`` by the bag's index / metadata."""
        try:
            return sum(int(c.msgcount) for c in self._reader.connections if c.topic in topics)
        except (AttributeError, TypeError, ValueError):
            return None

    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self._reader.connections}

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
                out[c.topic] = d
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
                if c.topic in out:
                    a, b = min(a, out[c.topic][0]), max(b, out[c.topic][1])
                out[c.topic] = (a, b)
        return out

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if c.topic in topics]
        if not conns:
            return
        enc = "ros1" if self._is1 else "cdr"
        defs = {c.id: _definition(c) for c in conns}
        try:
            with rosbags_limits(self.max_chunk_bytes):
                for conn, log_ns, data in self._reader.messages(connections=conns):
                    yield RawMessage(
                        conn.topic, conn.msgtype, int(log_ns), data, enc, defs[conn.id]
                    )
        except DecompressionLimitError as err:
            raise SourceError(
                f"damaged or hostile bag: {err}", path=self.path, hint=_LIMIT_HINT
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
    return Definition(conn.msgtype, fmt.lower(), str(md.data))
