"""What ``inspect`` reports: one ``TopicInfo`` per topic (or camera folder), one ``Inspection``
per source."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

from ..profiles import Profile

RAW_IMAGE_TYPE = "sensor_msgs/msg/Image"
#: stamps before 2000-01-01 are taken as relative (KITTI's times.txt), not as dates
_EPOCH_2000_NS = 946_684_800 * 10**9


def iso_utc(t_ns: int) -> str | None:
    """A stamp as an ISO 8601 UTC date to the nanosecond (``2023-11-14T22:13:20.000000000Z``),
    as ``mcap info`` shows it; ``None`` for stamps before 2000 (relative times, not dates)."""
    if t_ns < _EPOCH_2000_NS:
        return None
    sec, ns = divmod(int(t_ns), 10**9)
    return (
        datetime.fromtimestamp(sec, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S") + f".{ns:09d}Z"
    )


def applicable_profile(profile: Profile, topics: tuple[TopicInfo, ...] = ()) -> dict[str, Any]:
    """``profile.to_dict()`` with only the keys that apply to its kind of source: a recording's
    cameras have no ``image_dir`` (and no ``codec``/``quality`` unless recorded raw, as only raw
    images are encoded), its localisation ``tf_*`` keys only for ``tf``/``auto``; a folder's
    (release, KITTI, NCLT, Oxford) has no topics, ``camera_info`` or tf keys. Reading the result
    back (``Profile.from_dict``) converts the same way: a key left out is one not used."""
    d = profile.to_dict()
    raw = {t.topic for t in topics if t.msgtype == RAW_IMAGE_TYPE}
    bag = profile.kind == "bag"
    cal = d.get("calibration", {})
    cal_file = cal.get("source") == "file"
    cams: dict[str, Any] = {}
    for c in profile.cameras:
        keys = dict(d["cameras"][c.name])
        if bag:
            keys.pop("image_dir", None)
            if cal_file:
                keys.pop("info_topic", None)
            encoded = c.image_topic in raw
        else:
            for k in ("image_topic", "info_topic"):
                keys.pop(k, None)
            src = next(
                (t.sample.get("codec") for t in topics if t.topic.rstrip("/") == c.image_dir),
                None,
            )
            encoded = src != c.codec or c.codec != "jpeg"
        if bag and not encoded:
            keys.pop("codec", None)
        if not encoded or keys.get("codec", c.codec) != "jpeg":
            keys.pop("quality", None)
        cams[c.name] = keys
    d["cameras"] = cams
    loc = d.get("localisation", {})
    if bag:
        loc.pop("file", None)
        if loc.get("type") not in ("tf", "auto"):
            for k in ("tf_parent", "tf_child", "tf_topic"):
                loc.pop(k, None)
    else:
        loc = {k: v for k, v in loc.items() if k in ("file", "max_gap_s")}
    d["localisation"] = loc
    if bag:
        if cal_file:
            cal = {k: v for k, v in cal.items() if k in ("source", "file")}
        else:
            cal.pop("file", None)
    else:
        cal = {k: v for k, v in cal.items() if k in ("source", "file")} if cal_file else {}
    d["calibration"] = cal
    return {k: v for k, v in d.items() if v != {}}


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

    @property
    def messages(self) -> int | None:
        """Messages (or image files) of every topic; ``None`` when a count is not known."""
        counts = [t.count for t in self.topics]
        return None if any(c is None for c in counts) else sum(c or 0 for c in counts)

    @property
    def duration_s(self) -> float | None:
        return None if self.span_ns is None else (self.span_ns[1] - self.span_ns[0]) / 1e9

    def profile_dict(self) -> dict[str, Any]:
        """The proposed profile, with only the keys that apply to this source."""
        return applicable_profile(self.profile, self.topics)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "kind": self.kind,
            "size_bytes": self.size_bytes,
            "span_ns": list(self.span_ns) if self.span_ns else None,
            "start": iso_utc(self.span_ns[0]) if self.span_ns else None,
            "end": iso_utc(self.span_ns[1]) if self.span_ns else None,
            "duration_s": self.duration_s,
            "messages": self.messages,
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
            "profile": self.profile_dict(),
            "notes": list(self.notes),
        }
