"""What ``inspect`` reports: one ``TopicInfo`` per topic (or camera folder), one ``Inspection``
per source."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..profiles import Profile


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic: ``definition`` is ``recording``, ``built-in`` or ``unknown``; ``sample`` what
    its first message shows (image size and codec, frame, pose fields)."""

    topic: str
    msgtype: str
    count: int | None
    definition: str
    first_ns: int | None = None
    last_ns: int | None = None
    sample: dict[str, Any] = field(default_factory=dict)
    range_exact: bool = True  # False: first/last are the recording's, the topic's are not indexed

    @property
    def rate_hz(self) -> float | None:
        if not self.count or self.count < 2 or self.first_ns is None or self.last_ns is None:
            return None
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if span > 0 else None


@dataclass(frozen=True, slots=True)
class Inspection:
    """What ``inspect`` found in one source, and the profile it proposes."""

    path: str
    kind: str
    size_bytes: int
    span_ns: tuple[int, int] | None
    topics: tuple[TopicInfo, ...]
    tf_static: tuple[tuple[str, str], ...]
    tf_dynamic: tuple[tuple[str, str], ...]
    candidates: tuple[dict[str, Any], ...]  # localisation candidates, best first
    profile: Profile
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "kind": self.kind,
            "size_bytes": self.size_bytes,
            "span_ns": list(self.span_ns) if self.span_ns else None,
            "topics": [
                {
                    "topic": t.topic,
                    "type": t.msgtype,
                    "count": t.count,
                    "rate_hz": t.rate_hz,
                    "range_exact": t.range_exact,
                    "definition": t.definition,
                    "first_ns": t.first_ns,
                    "last_ns": t.last_ns,
                    "sample": t.sample,
                }
                for t in self.topics
            ],
            "tf_static": [list(e) for e in self.tf_static],
            "tf_dynamic": [list(e) for e in self.tf_dynamic],
            "localisation_candidates": list(self.candidates),
            "profile": self.profile.to_dict(),
            "notes": list(self.notes),
        }
