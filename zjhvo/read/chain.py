"""Several recording files read as one, in order: a ROS2 bag split into ``<base>_0.db3``,
``<base>_1.db3``, ... whose ``metadata.yaml`` is gone."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .base import RawMessage, RecordingReader
from .types import Definition


class ChainReader:
    """The readers of ``parts`` one after the other (``kind`` of the first, ``+split``)."""

    def __init__(self, path: Path, parts: list[RecordingReader]) -> None:
        self.path = Path(path)
        self.parts = parts
        self.kind = f"{parts[0].kind}+split"
        self._recovery: dict[str, Any] | None = None

    def topics(self) -> dict[str, str] | None:
        out: dict[str, str] = {}
        for r in self.parts:
            t = r.topics()
            if t is None:
                return None
            out.update(t)
        return out

    def message_count(self, topics: set[str]) -> int | None:
        counts = [r.message_count(topics) for r in self.parts]
        return None if any(c is None for c in counts) else sum(c or 0 for c in counts)

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        damaged = {}
        for r in self.parts:
            yield from r.messages(topics)
            if r.recovery:
                damaged[str(r.path.name)] = r.recovery
        self._recovery = {"parts": damaged} if damaged else None

    def source_files(self) -> list[Path]:
        return [f for r in self.parts for f in r.source_files()]

    def definitions(self) -> dict[str, Definition]:
        out: dict[str, Definition] = {}
        for r in self.parts:
            out.update(r.definitions())
        return out

    def time_ranges(self) -> dict[str, tuple[int, int]] | None:
        return None

    def log_span(self) -> tuple[int, int] | None:
        spans = [r.log_span() for r in self.parts]
        if any(s is None for s in spans):
            return None
        return min(s[0] for s in spans if s), max(s[1] for s in spans if s)

    @property
    def recovery(self) -> dict[str, Any] | None:
        return self._recovery

    def close(self) -> None:
        for r in self.parts:
            r.close()
