"""Inspecting a message recording: one walk over its first messages (it stops once every
topic has been sampled), what each sample shows, and where a message keeps a pose."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import SourceError
from ..profiles import Profile
from ..read import decode, open_recording
from ..read.codecs import image_size
from ..read.decode import COMPRESSED_TYPE, INFO_TYPE, POSE_PRESETS, RAW_TYPE, TF_TYPES
from ..read.types import TypeRegistry
from .model import Inspection, TopicInfo
from .propose import PLACEHOLDER, propose

_TF_SAMPLES = 400


def inspect_recording(path: Path, max_chunk_bytes: int) -> Inspection:
    reader = open_recording(path, max_chunk_bytes)
    try:
        return _inspect_reader(path, reader)
    finally:
        if hasattr(reader, "close"):
            reader.close()


@dataclass(frozen=True, slots=True)
class _Walk:
    """What the walk over a recording's first messages gathers, by topic (``static``, ``dynamic``:
    by tf edge)."""

    seen_types: dict[str, str]
    counts: dict[str, int]
    regs: dict[str, TypeRegistry] = field(default_factory=dict)
    samples: dict[str, dict[str, Any]] = field(default_factory=dict)
    first: dict[str, int] = field(default_factory=dict)
    last: dict[str, int] = field(default_factory=dict)
    static: dict[tuple[str, str], tuple] = field(default_factory=dict)
    dynamic: dict[tuple[str, str], int] = field(default_factory=dict)
    enc_of: dict[str, str] = field(default_factory=dict)


def _inspect_reader(path: Path, reader: Any) -> Inspection:
    topics = reader.topics()
    defs = reader.definitions()
    counts = _indexed_counts(reader, topics)
    indexed = counts is not None
    walk = _Walk(dict(topics or {}), counts if counts is not None else {})
    want = {t for t in topics if walk.counts.get(t, 1) != 0} if indexed and topics else None
    _walk(reader, walk, defs, indexed, want)
    ranges = reader.time_ranges() or {}
    span = reader.log_span()
    if not indexed and walk.first:
        span = (min(walk.first.values()), max(walk.last.values()))
    infos = _topic_infos(walk, defs, ranges, span)
    size = sum(f.stat().st_size for f in reader.source_files())
    insp = Inspection(
        str(path),
        reader.kind,
        size,
        span,
        infos,
        tuple(sorted(walk.static)),
        tuple(sorted(walk.dynamic)),
        (),
        Profile("probe", "bag", (PLACEHOLDER,)),
    )
    return _with_recovery_note(propose(insp, dict(walk.static)), reader.recovery)


def _indexed_counts(reader: Any, topics: dict[str, str] | None) -> dict[str, int] | None:
    """Every topic's message count from the index; ``None`` where the index lacks any."""
    if topics is None:
        return None
    known = {t: reader.message_count({t}) for t in topics}
    if not all(c is not None for c in known.values()):
        return None
    return {t: int(c or 0) for t, c in known.items()}


def _walk(
    reader: Any, walk: _Walk, defs: dict[str, Any], indexed: bool, want: set[str] | None
) -> None:
    """Walk the messages into ``walk``; returns once ``want`` is sampled (indexed) or at the end.
    What is left to sample is kept up to date message by message (``_Progress``), never
    recounted: a recording of thousands of topics costs its messages, not topics x messages."""
    progress = _Progress(set(want) if indexed and want is not None else None)
    stream = reader.messages(want if want is not None else _AllTopics())
    try:
        for m in stream:
            reg = _note(walk, m, defs, indexed)
            is_tf = m.msgtype in TF_TYPES
            if m.topic in walk.samples and not is_tf:
                if progress.done():
                    break
                continue
            try:
                msg = reg.deserialize(m.data, m.msgtype, m.topic)
            except SourceError as err:
                walk.samples[m.topic] = {"error": err.problem}
                progress.sampled(m.topic)
                continue
            if is_tf:
                progress.tf(m.topic, _take_tf(walk, m.topic, msg))
            else:
                walk.samples[m.topic] = _sample(msg, m.msgtype)
            progress.sampled(m.topic)
            if progress.done():
                break
    finally:
        close = getattr(stream, "close", None)
        if close:
            close()


class _Progress:
    """When the walk of an indexed recording may stop: every wanted topic sampled (``left``
    empty; ``None``: unindexed, never), and, once a dynamic tf topic is seen, ``_TF_SAMPLES``
    of its messages taken to learn its edges."""

    __slots__ = ("dynamic_tf", "left", "tf_left")

    def __init__(self, left: set[str] | None) -> None:
        self.left = left
        self.tf_left = _TF_SAMPLES
        self.dynamic_tf = False

    def sampled(self, topic: str) -> None:
        if self.left is not None:
            self.left.discard(topic)

    def tf(self, topic: str, dynamic: int) -> None:
        self.tf_left -= dynamic
        self.dynamic_tf = self.dynamic_tf or "static" not in topic

    def done(self) -> bool:
        if self.left is None or self.left:
            return False
        return not self.dynamic_tf or self.tf_left <= 0


def _note(walk: _Walk, m: Any, defs: dict[str, Any], indexed: bool) -> TypeRegistry:
    """The registry of ``m``'s encoding, having noted ``m`` (counted too, when unindexed)."""
    walk.seen_types.setdefault(m.topic, m.msgtype)
    walk.enc_of.setdefault(m.topic, m.encoding)
    if not indexed:  # unindexed: the walk is the only count there is
        walk.counts[m.topic] = walk.counts.get(m.topic, 0) + 1
        walk.first.setdefault(m.topic, m.log_ns)
        walk.last[m.topic] = m.log_ns
    reg = walk.regs.get(m.encoding)
    if reg is None:
        reg = walk.regs[m.encoding] = TypeRegistry(m.encoding)
    reg.learn(m.definition or defs.get(m.topic))
    return reg


def _take_tf(walk: _Walk, topic: str, msg: Any) -> int:
    """Note a tf message's edges; returns 1 for a dynamic one (of ``_TF_SAMPLES``), else 0."""
    for parent, child, _, xyz, q in decode.transforms(msg):
        if "static" in topic:
            walk.static[(parent, child)] = (xyz, q)
        else:
            walk.dynamic[(parent, child)] = walk.dynamic.get((parent, child), 0) + 1
    walk.samples.setdefault(topic, {"kind": "tf"})
    return 0 if "static" in topic else 1


def _topic_infos(
    walk: _Walk,
    defs: dict[str, Any],
    ranges: dict[str, tuple[int, int]],
    span: tuple[int, int] | None,
) -> tuple[TopicInfo, ...]:
    """What the walk learnt of every topic seen, by topic name."""
    infos = []
    for t in sorted(walk.seen_types):
        mt = walk.seen_types[t]
        reg = walk.regs.get(walk.enc_of.get(t, "cdr")) or TypeRegistry("cdr")
        if t in defs:
            reg.learn(defs[t])
        a, b = ranges.get(t, (walk.first.get(t), walk.last.get(t)))
        exact = a is not None
        if a is None and span:
            a, b = span
        infos.append(
            TopicInfo(
                t, mt, walk.counts.get(t), reg.origin(mt), a, b, walk.samples.get(t, {}), exact
            )
        )
    return tuple(infos)


def _with_recovery_note(out: Inspection, rec: dict[str, Any] | None) -> Inspection:
    """``out``, with a note saying how a damaged or unindexed file was read (``rec``: the reader's
    recovery)."""
    if not rec:
        return out
    lost = rec.get("truncated") or {}
    what = (
        f"damaged: {lost.get('bytes_lost')} bytes lost from byte {lost.get('at_byte')}"
        if not rec.get("complete")
        else "no index"
    )
    return replace(out, notes=(*out.notes, f"{what}; read by scanning, convert recovers the rest"))


class _AllTopics(set):
    """Every topic (for unindexed files, whose topics are learnt by walking)."""

    def __contains__(self, item: object) -> bool:
        return True


def _sample(msg: Any, msgtype: str) -> dict[str, Any]:
    """What one message shows, by role."""
    if msgtype in (COMPRESSED_TYPE, RAW_TYPE) or hasattr(msg, "format") and hasattr(msg, "data"):
        img = decode.image(msg, msgtype)
        out: dict[str, Any] = {"kind": "image", "frame_id": img.frame_id}
        if img.data is None:
            out.update(
                codec="raw",
                encoding=str(img.raw.encoding),
                width=int(img.raw.width),
                height=int(img.raw.height),
            )
        else:
            size = image_size(img.data, img.codec)
            out["codec"] = img.codec
            if not isinstance(size, str):
                out.update(width=size[0], height=size[1])
        return out
    if msgtype == INFO_TYPE:
        info = decode.camera_info(msg)
        return {
            "kind": "camera_info",
            "frame_id": info["frame_id"].lstrip("/"),
            "width": info["width"],
            "height": info["height"],
        }
    fields = pose_fields_of(msg)
    out = {"kind": "message", "fields": _leaf_names(msg)}
    if msgtype in POSE_PRESETS:
        out.update(kind="pose", pose_fields=POSE_PRESETS[msgtype].paths())
    elif fields is not None:
        out.update(kind="pose-like", pose_fields=fields)
    return out


def _children(obj: Any) -> list[tuple[str, Any]]:
    names = getattr(obj, "__dataclass_fields__", None)
    if not names:
        return []
    return [(n, getattr(obj, n)) for n in names]


def _is_time(v: Any) -> bool:
    return hasattr(v, "sec") and (hasattr(v, "nanosec") or hasattr(v, "nsec"))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _leaf_names(obj: Any, prefix: str = "", depth: int = 0) -> list[str]:
    out = []
    for n, v in _children(obj):
        path = f"{prefix}{n}"
        if _is_time(v) or not _children(v) or depth >= 3:
            out.append(path)
        else:
            out += _leaf_names(v, path + ".", depth + 1)
    return out


_YAW_NAMES = ("theta", "yaw", "heading", "th", "psi")


def pose_fields_of(msg: Any) -> dict[str, str] | None:
    """Field paths of a pose in any message: ``position``/``orientation`` objects, or planar
    ``x``, ``y`` and a yaw-like name (``theta``, ``yaw``, ``heading``) side by side; with the
    stamp (``header.stamp`` or a time field named stamp/time/t) when there is one."""

    def walk(obj: Any, prefix: str, depth: int) -> dict[str, str] | None:
        kids = dict(_children(obj))
        lower = {k.lower(): k for k in kids}
        pos, ori = kids.get("position"), kids.get("orientation")
        if (
            pos is not None
            and ori is not None
            and all(hasattr(pos, a) for a in "xyz")
            and all(hasattr(ori, a) for a in "xyzw")
        ):
            return {"position": f"{prefix}position", "orientation": f"{prefix}orientation"}
        yaw = next((lower[n] for n in _YAW_NAMES if n in lower), None)
        if "x" in lower and "y" in lower and yaw is not None:
            x, y = kids[lower["x"]], kids[lower["y"]]
            if _is_number(x) and _is_number(y) and _is_number(kids[yaw]):
                out = {"x": f"{prefix}{lower['x']}", "y": f"{prefix}{lower['y']}"}
                if "z" in lower and _is_number(kids[lower["z"]]):
                    out["z"] = f"{prefix}{lower['z']}"
                out["yaw"] = f"{prefix}{yaw}"
                return out
        if depth >= 3:
            return None
        for n, v in kids.items():
            if _children(v) and not _is_time(v):
                got = walk(v, f"{prefix}{n}.", depth + 1)
                if got:
                    return got
        return None

    found = walk(msg, "", 0)
    if found is None:
        return None
    hdr = getattr(msg, "header", None)
    if hdr is not None and _is_time(getattr(hdr, "stamp", None)):
        found["stamp"] = "header.stamp"
    else:
        for n, v in _children(msg):
            if n.lower() in ("stamp", "time", "t", "timestamp") and (_is_time(v) or _is_number(v)):
                found["stamp"] = n
                break
    return found
