"""``sequence.json`` as one typed document: ``SequenceInfo`` (``from_dict``/``to_dict``, validated).

Every key of ``schema/sequence.json`` is a typed field; keys this version does not know are kept
in ``extra`` (written back as they were), so a document survives a round trip unchanged.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from ..errors import LayoutError
from ..inputs import DocumentError, load_json
from .files import atomic_write_text
from .names import CAMERA_NAME_RULE, is_camera_name, shown
from .schema import check_document, check_version


def _frozen(d: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(d or {}))


def _thaw(v: Any) -> Any:
    """Plain JSON values from mappings and tuples (for ``to_dict``)."""
    if isinstance(v, Mapping):
        return {k: _thaw(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_thaw(x) for x in v]
    return v


@dataclass(frozen=True, slots=True)
class Manifest:
    """The root's ``zjhvo.json``: the schema version, the complete sequences (sorted), who wrote
    it and when; other keys in ``extra``."""

    schema_version: int
    sequences: tuple[str, ...]
    writer: str | None = None
    updated: str | None = None
    extra: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Manifest:
        """From a document already checked against ``schema/zjhvo.json`` (``read_manifest``)."""
        known = {"format", "schema_version", "sequences", "writer", "updated"}
        return cls(
            int(d["schema_version"]),
            tuple(d["sequences"]),
            d.get("writer"),
            d.get("updated"),
            _frozen({k: v for k, v in d.items() if k not in known}),
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "format": "zjhvo",
            "schema_version": self.schema_version,
            "sequences": list(self.sequences),
        }
        if self.writer is not None:
            out["writer"] = self.writer
        if self.updated is not None:
            out["updated"] = self.updated
        out.update(_thaw(self.extra))
        return out


@dataclass(frozen=True, slots=True)
class TimeSpan:
    """First and last frame stamp (ns) and the duration in seconds."""

    start_ns: int
    end_ns: int
    duration_s: float

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TimeSpan:
        return cls(int(d["start_ns"]), int(d["end_ns"]), float(d["duration_s"]))

    def to_dict(self) -> dict[str, Any]:
        return {"start_ns": self.start_ns, "end_ns": self.end_ns, "duration_s": self.duration_s}


_COUNT_KEYS = ("frames", "frames_with_pose", "poses")


@dataclass(frozen=True, slots=True)
class Counts:
    """What conversion counted: frames (with and without a pose), localisation samples, frames
    dropped per reason; the other counts (message events, per-camera misses, ...) in ``other``."""

    frames: int
    frames_with_pose: int
    poses: int
    dropped_frames: Mapping[str, int] = field(default_factory=lambda: _frozen({}))
    other: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))

    @property
    def frames_without_pose(self) -> int:
        return self.frames - self.frames_with_pose

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Counts:
        rest = {k: v for k, v in d.items() if k not in (*_COUNT_KEYS, "dropped_frames")}
        return cls(
            int(d["frames"]),
            int(d.get("frames_with_pose", 0)),
            int(d.get("poses", 0)),
            _frozen(d.get("dropped_frames")),
            _frozen(rest),
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "frames": self.frames,
            "frames_with_pose": self.frames_with_pose,
            "poses": self.poses,
            "dropped_frames": dict(self.dropped_frames),
        }
        out.update(_thaw(self.other))
        return out


class _JsonView(Mapping[str, Any]):
    """A typed document that reads as its JSON object too (``doc["key"]``, ``doc.get``, ``in``,
    ``dict(doc)``), as the plain mappings it replaces did."""

    __slots__ = ()

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())


@dataclass(frozen=True, slots=True)
class FileEntry:
    """One file a sequence was made from: its path relative to the source, size and mtime."""

    path: str
    size: int
    mtime_ns: int

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FileEntry:
        return cls(str(d["path"]), int(d["size"]), int(d["mtime_ns"]))

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "size": self.size, "mtime_ns": self.mtime_ns}


@dataclass(frozen=True, slots=True)
class TimeWindow:
    """``--start`` / ``--end`` as given (seconds after the recording's start), the start
    (``start_ns``, a log time) they count from, and the frames left outside."""

    start_s: float | None
    end_s: float | None
    start_ns: int | None = None
    frames_outside: int = 0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TimeWindow:
        return cls(
            d.get("start_s"), d.get("end_s"), d.get("start_ns"), int(d.get("frames_outside", 0))
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "start_s": self.start_s,
            "end_s": self.end_s,
            "start_ns": self.start_ns,
            "frames_outside": self.frames_outside,
        }


_SOURCE_KEYS = (
    "kind",
    "path",
    "sha256",
    "calibration_file",
    "frames",
    "window",
    "excluded_topics",
    "files",
    "size",
)


@dataclass(frozen=True, slots=True)
class SourceInfo(_JsonView):
    """``sequence.json``'s ``source``: the kind of source and its path (absolute); ``sha256``
    over its files (one file: that file's digest; several: of the sorted ``<sha256>  <path>``
    lines), the files with ``size`` their total; the calibration file read, if a file was;
    ``frames``: how a published dataset's frames map into REP-103 (``T_ego_gt``, ...);
    ``window``: the time window converted; ``excluded_topics``: the topics never read. Keys
    this version does not know are kept in ``extra``. Reads as its JSON object too."""

    kind: str
    path: str
    sha256: str | None = None
    files: tuple[FileEntry, ...] = ()
    size: int | None = None
    calibration_file: str | None = None
    frames: Mapping[str, Any] | None = None
    window: TimeWindow | None = None
    excluded_topics: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SourceInfo:
        if isinstance(d, SourceInfo):
            return d
        w = d.get("window")
        return cls(
            kind=str(d.get("kind", "")),
            path=str(d.get("path", "")),
            sha256=d.get("sha256"),
            files=tuple(FileEntry.from_dict(f) for f in d.get("files", ())),
            size=None if d.get("size") is None else int(d["size"]),
            calibration_file=d.get("calibration_file"),
            frames=None if d.get("frames") is None else _frozen(d["frames"]),
            window=None if w is None else TimeWindow.from_dict(w),
            excluded_topics=tuple(d.get("excluded_topics", ())),
            extra=_frozen({k: v for k, v in d.items() if k not in _SOURCE_KEYS}),
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "path": self.path}
        if self.sha256 is not None:
            out["sha256"] = self.sha256
        if self.calibration_file is not None:
            out["calibration_file"] = self.calibration_file
        if self.frames is not None:
            out["frames"] = _thaw(self.frames)
        if self.window is not None:
            out["window"] = self.window.to_dict()
        if self.excluded_topics:
            out["excluded_topics"] = list(self.excluded_topics)
        if self.files:
            out["files"] = [f.to_dict() for f in self.files]
        if self.size is not None:
            out["size"] = self.size
        out.update(_thaw(self.extra))
        return out


_TOPIC_KEYS = ("cameras", "camera_info", "tf_static", "localisation", "types", "definitions")


@dataclass(frozen=True, slots=True)
class Topics(_JsonView):
    """``sequence.json``'s ``topics``: where each role was read from. ``cameras``: camera ->
    its image topic (recordings), its folder (trees) or ``{folder, files, processing}``
    (published datasets); ``camera_info``: camera -> its CameraInfo topic (none when a
    calibration file was read); ``tf_static``: the static tf topic; ``localisation``:
    ``{topic, type}`` or ``{file, type}``; ``types``: topic -> message type as read;
    ``definitions``: topic -> where its type's definition came from (``recording`` or
    ``builtin``). A source's own roles are kept in ``extra``. Reads as its JSON object too."""

    cameras: Mapping[str, Any] | None = None
    localisation: Mapping[str, Any] | None = None
    camera_info: Mapping[str, str | None] | None = None
    tf_static: str | None = None
    types: Mapping[str, str] | None = None
    definitions: Mapping[str, str] | None = None
    extra: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Topics:
        if isinstance(d, Topics):
            return d

        def part(key: str) -> Any:
            v = d.get(key)
            return _frozen(v) if isinstance(v, Mapping) else v

        return cls(
            cameras=part("cameras"),
            localisation=part("localisation"),
            camera_info=part("camera_info"),
            tf_static=d.get("tf_static"),
            types=part("types"),
            definitions=part("definitions"),
            extra=_frozen({k: v for k, v in d.items() if k not in _TOPIC_KEYS}),
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key in _TOPIC_KEYS:
            v = getattr(self, key)
            if v is not None:
                out[key] = _thaw(v)
        out.update(_thaw(self.extra))
        return out


_RECOVERY_KEYS = (
    "complete",
    "file_size",
    "truncated",
    "corrupt_records",
    "recovered_log_range_ns",
    "chunks_recovered",
    "method",
    "reason",
    "parts",
)


@dataclass(frozen=True, slots=True)
class Recovery(_JsonView):
    """``sequence.json``'s ``recovery``: what a damaged or unindexed recording gave. ``complete``:
    nothing was lost; ``file_size`` in bytes; ``truncated``: where the file was cut
    (``at_byte``, ``bytes_lost``, the cut part's times) or ``None``; ``corrupt_records``:
    ``{at_byte, error}`` of each record skipped; ``recovered_log_range_ns``: the first and
    last log time read; ``chunks_recovered``, ``method`` and ``reason``: a ROS1 bag read by
    scanning its chunks, and why; ``parts``: for a split bag, each damaged part's own recovery
    (then the only key). Reads as its JSON object too."""

    complete: bool | None = None
    file_size: int | None = None
    truncated: Mapping[str, Any] | None = None
    corrupt_records: tuple[Mapping[str, Any], ...] | None = None
    recovered_log_range_ns: tuple[int | None, int | None] | None = None
    chunks_recovered: int | None = None
    method: str | None = None
    reason: str | None = None
    parts: Mapping[str, Recovery] | None = None
    extra: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Recovery:
        if isinstance(d, Recovery):
            return d
        span = d.get("recovered_log_range_ns")
        bad = d.get("corrupt_records")
        parts = d.get("parts")
        return cls(
            complete=d.get("complete"),
            file_size=d.get("file_size"),
            truncated=None if d.get("truncated") is None else _frozen(d["truncated"]),
            corrupt_records=None if bad is None else tuple(_frozen(b) for b in bad),
            recovered_log_range_ns=None if span is None else (span[0], span[1]),
            chunks_recovered=d.get("chunks_recovered"),
            method=d.get("method"),
            reason=d.get("reason"),
            parts=None
            if parts is None
            else _frozen({k: Recovery.from_dict(v) for k, v in parts.items()}),
            extra=_frozen({k: v for k, v in d.items() if k not in _RECOVERY_KEYS}),
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key in _RECOVERY_KEYS:
            v = getattr(self, key)
            if key == "parts" and v is not None:
                out[key] = {k: r.to_dict() for k, r in v.items()}
            elif v is not None or (key == "truncated" and self.complete is not None):
                out[key] = _thaw(v)  # a reader's recovery says "truncated": null when none was
        out.update(_thaw(self.extra))
        return out


@dataclass(frozen=True, slots=True)
class SequenceInfo:
    """One sequence's ``sequence.json``: what it was made from and what conversion did.

    ``source`` (``SourceInfo``), ``topics`` (``Topics``) and ``recovery`` (``Recovery``) are
    typed documents that also read as the JSON objects they are; ``profile`` is the profile
    used, as ``Profile.to_dict`` wrote it (a mapping, so that a document whose profile an older
    or newer zjhvo wrote still reads).
    """

    schema_version: int
    name: str
    writer: str
    source: SourceInfo
    profile: Mapping[str, Any]
    topics: Topics
    stamp: str
    cameras: tuple[str, ...]
    counts: Counts
    time_span: TimeSpan
    path_length_m: float
    warnings: tuple[str, ...] = ()
    recovery: Recovery | None = None
    extra: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))

    @classmethod
    def from_dict(
        cls, d: Any, path: str | Path = "sequence.json", versions: tuple[int, ...] | None = None
    ) -> SequenceInfo:
        """Validate ``d`` against ``schema/sequence.json`` and type it; ``LayoutError`` naming the
        file and every problem otherwise. ``versions``: the schema versions accepted (default:
        this zjhvo's only; an older one is refused with the migration to run)."""
        if not isinstance(d, Mapping):
            raise LayoutError(f"expected a JSON object, found {type(d).__name__}", path=path)
        v = d.get("schema_version")
        if versions is None or v not in versions:
            check_version(v, path)
        problems = check_document("sequence", d)
        cams = d.get("cameras", [])
        if isinstance(cams, list) and not all(is_camera_name(c) for c in cams):
            bad = next(c for c in cams if not is_camera_name(c))
            problems.append(
                f"key 'cameras' should list camera names ({CAMERA_NAME_RULE}), not {shown(bad)}"
            )
        try:
            counts = Counts.from_dict(d["counts"]) if not problems else None
            span = TimeSpan.from_dict(d["time_span"]) if not problems else None
        except (KeyError, TypeError, ValueError) as err:
            problems.append(f"counts or time_span incomplete: {err}")
        if problems:
            raise LayoutError(
                "sequence.json does not match its schema: " + "; ".join(problems),
                path=path,
                hint="re-convert the sequence; run zjhvo validate",
            )
        known = set(cls.__dataclass_fields__) - {"extra"}
        if counts is None or span is None:  # set whenever there are no problems
            raise RuntimeError("sequence.json was checked but its counts were not read")
        return cls(
            schema_version=int(d["schema_version"]),
            name=str(d["name"]),
            writer=str(d["writer"]),
            source=SourceInfo.from_dict(d["source"]),
            profile=_frozen(d["profile"]),
            topics=Topics.from_dict(d["topics"]),
            stamp=str(d["stamp"]),
            cameras=tuple(d["cameras"]),
            counts=counts,
            time_span=span,
            path_length_m=float(d["path_length_m"]),
            warnings=tuple(str(w) for w in d["warnings"]),
            recovery=None if d.get("recovery") is None else Recovery.from_dict(d["recovery"]),
            extra=_frozen({k: x for k, x in d.items() if k not in known}),
        )

    def __repr__(self) -> str:
        c, span = self.counts, self.time_span
        return (
            f"SequenceInfo(name={self.name!r}, frames={c.frames}, "
            f"frames_with_pose={c.frames_with_pose}, cameras={self.cameras}, "
            f"duration_s={span.duration_s:.3f}, path_length_m={self.path_length_m:.2f}, "
            f"schema_version={self.schema_version})"
        )

    def __str__(self) -> str:
        """The whole document, as ``sequence.json`` holds it (indented JSON)."""
        return json.dumps(self.to_dict(), indent=2, default=str)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "schema_version": self.schema_version,
            "name": self.name,
            "writer": self.writer,
            "source": self.source.to_dict(),
            "profile": _thaw(self.profile),
            "topics": self.topics.to_dict(),
            "stamp": self.stamp,
            "cameras": list(self.cameras),
            "counts": self.counts.to_dict(),
            "time_span": self.time_span.to_dict(),
            "path_length_m": self.path_length_m,
            "warnings": list(self.warnings),
        }
        out["recovery"] = None if self.recovery is None else self.recovery.to_dict()
        out.update(_thaw(self.extra))
        return out

    def with_version(self, version: int) -> SequenceInfo:
        import dataclasses

        return dataclasses.replace(self, schema_version=version)

    @classmethod
    def load(cls, path: str | Path, versions: tuple[int, ...] | None = None) -> SequenceInfo:
        path = Path(path)
        try:
            doc = load_json(path, follow=False)  # a file of a root: never through a link
        except OSError as err:
            raise LayoutError(f"cannot read sequence.json: {err.strerror}", path=path) from err
        except DocumentError as err:
            raise LayoutError(f"sequence.json {err}", path=path) from err
        return cls.from_dict(doc, path, versions)

    def save(self, path: str | Path) -> None:
        """Write atomically (validated: a document this class cannot read is never written)."""
        doc = self.to_dict()
        SequenceInfo.from_dict(doc, path, versions=(self.schema_version,))
        text = json.dumps(doc, indent=2, default=json_default, allow_nan=False)  # as load reads
        atomic_write_text(path, text + "\n")


def json_default(o: Any) -> Any:
    """numpy scalars and arrays, paths and mappings as JSON values."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, Mapping):
        return dict(o)
    raise TypeError(f"cannot write {type(o).__name__} to JSON")
