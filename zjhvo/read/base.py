"""The interface every recording reader implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ..errors import SourceError

if TYPE_CHECKING:
    from .types import Definition


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One serialised message as stored: ``encoding`` is ``"ros1"`` or ``"cdr"``; ``definition``
    is the type's definition as the recording stores it (``None`` where it stores none)."""

    topic: str
    msgtype: str  # normalised "pkg/msg/Name"
    log_ns: int
    data: bytes | memoryview
    encoding: str
    definition: Definition | None = None


class RecordingReader(Protocol):
    path: Path
    kind: str

    def topics(self) -> dict[str, str] | None:
        """Topic -> message type, when known before reading (``None`` for unindexed files)."""

    def message_count(self, topics: set[str]) -> int | None:
        """How many messages ``messages(topics)`` will yield, when the recording says (for progress)."""

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        """Stream the messages of ``topics`` in storage order (roughly log time); bounded memory."""

    def source_files(self) -> list[Path]:
        """The files this recording consists of (for size and sha256)."""

    def definitions(self) -> dict[str, Definition]:
        """Topic -> the definition the recording stores for its type, where known before
        reading (the rest arrive on ``RawMessage.definition``)."""

    def time_ranges(self) -> dict[str, tuple[int, int]] | None:
        """Topic -> (first, last) log time from the index, where the format has one cheaply."""

    def log_span(self) -> tuple[int, int] | None:
        """(first, last) log time of the whole recording, from its index or summary."""

    @property
    def recovery(self) -> dict[str, Any] | None:
        """After ``messages`` is exhausted: what was lost in a damaged file, else ``None``."""

    def close(self) -> None:
        """Release the files it holds open (reading again afterwards is an error)."""


MAX_NAME = 1000  # characters of a topic or type name shown as they are
# topics, connections or channels of one recording: real rigs record tens to a few thousand
MAX_TOPICS = 10_000


def too_many_topics(path: Path | None, n: int, what: str = "topics") -> SourceError:
    """The ``SourceError`` for a recording of ``n`` > ``MAX_TOPICS`` topics (connections,
    channels)."""
    return SourceError(
        f"damaged or hostile recording: it holds {n} {what}, over the limit of {MAX_TOPICS}",
        path=path,
        hint="real recordings hold a few thousand at most: the file is damaged or crafted",
    )


def clean_name(name: str | bytes, max_chars: int = MAX_NAME) -> str:
    """A topic or type name from a recording, safe to print and to match: bytes that are not
    UTF-8 and characters that are not printable (newlines, terminal escapes) are written as
    backslash escapes, and a name over ``max_chars`` characters is cut, with its length and
    hash. A sound name is returned as it is."""
    if isinstance(name, (bytes, bytearray, memoryview)):
        name = bytes(name).decode("utf-8", "backslashreplace")
    if len(name) <= max_chars and name.isprintable():
        return name
    if not name.isprintable():
        name = "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in name)
    if len(name) > max_chars:
        import hashlib

        digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:16]
        name = f"{name[:200]}...[{len(name)} characters, sha256 {digest}]"
    return name


def normalise_msgtype(name: str) -> str:
    """``sensor_msgs/CompressedImage`` -> ``sensor_msgs/msg/CompressedImage``."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name
