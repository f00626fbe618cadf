"""``sequence.json`` as one typed document: ``SequenceInfo`` (``from_dict``/``to_dict``, validated).

Every key of ``schema/sequence.json`` is a typed field; keys this version does not know are kept
in ``extra`` (written back as they were), so a document survives a round trip unchanged.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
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


@dataclass(frozen=True, slots=True)
class SequenceInfo:
    """One sequence's ``sequence.json``: what it was made from and what conversion did.

    ``source`` (kind, path, files, size, sha256, ...), ``profile`` (the profile used, as a
    mapping) and ``topics`` stay mappings: their keys depend on the kind of source.
    """

    schema_version: int
    name: str
    writer: str
    source: Mapping[str, Any]
    profile: Mapping[str, Any]
    topics: Mapping[str, Any]
    stamp: str
    cameras: tuple[str, ...]
    counts: Counts
    time_span: TimeSpan
    path_length_m: float
    warnings: tuple[str, ...] = ()
    recovery: Mapping[str, Any] | None = None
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
            source=_frozen(d["source"]),
            profile=_frozen(d["profile"]),
            topics=_frozen(d["topics"]),
            stamp=str(d["stamp"]),
            cameras=tuple(d["cameras"]),
            counts=counts,
            time_span=span,
            path_length_m=float(d["path_length_m"]),
            warnings=tuple(str(w) for w in d["warnings"]),
            recovery=None if d.get("recovery") is None else _frozen(d["recovery"]),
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
            "source": _thaw(self.source),
            "profile": _thaw(self.profile),
            "topics": _thaw(self.topics),
            "stamp": self.stamp,
            "cameras": list(self.cameras),
            "counts": self.counts.to_dict(),
            "time_span": self.time_span.to_dict(),
            "path_length_m": self.path_length_m,
            "warnings": list(self.warnings),
        }
        out["recovery"] = None if self.recovery is None else _thaw(self.recovery)
        out.update(_thaw(self.extra))
        return out

    def with_version(self, version: int) -> SequenceInfo:
        import dataclasses

        return dataclasses.replace(self, schema_version=version)

    @classmethod
    def load(cls, path: str | Path, versions: tuple[int, ...] | None = None) -> SequenceInfo:
        path = Path(path)
        try:
            doc = load_json(path)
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
