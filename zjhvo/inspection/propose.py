"""The profile ``inspect`` proposes for a recording: cameras by message type, named after
their topics; the localisation by type, by field names or by a tf chain; the calibration from
CameraInfo and tf_static where they reach every camera."""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..profiles import CalibrationSource, CameraSource, LocalisationSource, Profile
from ..read.decode import COMPRESSED_TYPE, INFO_TYPE, RAW_TYPE, TF_TYPES
from .model import Inspection, TopicInfo

_CAMERA_WORDS = {
    "compressed",
    "image_raw",
    "image",
    "image_rect",
    "image_color",
    "image_rect_color",
    "image_mono",
    "img",
    "raw",
    "rgb",
    "color",
}


_LOC_WORDS = ("loc", "pose", "slam", "amcl", "gt", "ground_truth", "groundtruth")


PLACEHOLDER = CameraSource("camera")


ANY_BAG = Profile("probe", "bag", (PLACEHOLDER,))


def camera_name(topic: str) -> str:
    """A camera name from its image topic: ``/cam_front_left/image_raw/compressed`` ->
    ``cam_front_left``, ``/sensors/front/img/compressed`` -> ``sensors_front``."""
    parts = [p for p in topic.strip("/").split("/") if p]
    while parts and parts[-1].lower() in _CAMERA_WORDS:
        parts.pop()
    name = "_".join(parts) or "camera"
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


def _match_info(image_topic: str, infos: list[str]) -> str | None:
    """The CameraInfo topic sharing the longest namespace with the image topic."""
    img = image_topic.strip("/").split("/")
    best, score = None, 0
    for t in infos:
        parts = t.strip("/").split("/")
        k = 0
        while k < min(len(img), len(parts) - 1) and img[k] == parts[k]:
            k += 1
        if k > score:
            best, score = t, k
    return best


def propose(insp: Inspection, static: dict[tuple[str, str], tuple] | None = None) -> Inspection:
    """The inspection with its proposed profile, localisation candidates and notes filled in."""
    notes: list[str] = []
    by_type: dict[str, list[TopicInfo]] = {}
    for t in insp.topics:
        by_type.setdefault(t.sample.get("kind") or _kind_of(t.msgtype), []).append(t)
    images = by_type.get("image", [])
    # a camera recorded both raw and compressed: keep the compressed stream
    keep: dict[str, TopicInfo] = {}
    for t in sorted(images, key=lambda t: (t.msgtype != COMPRESSED_TYPE, t.topic)):
        keep.setdefault(camera_name(t.topic), t)
    if len(keep) < len(images):
        notes.append("cameras recorded both raw and compressed: the compressed topics are used")
    info_topics = [t.topic for t in by_type.get("camera_info", [])]
    cams = []
    used_info: set[str] = set()
    for name in sorted(keep, key=lambda n: keep[n].topic):
        t = keep[name]
        info = _match_info(t.topic, [i for i in info_topics if i not in used_info])
        if info:
            used_info.add(info)
        cams.append(CameraSource(name, image_topic=t.topic, info_topic=info))
    if not cams:
        notes.append("no image topics (sensor_msgs/CompressedImage or Image): nothing to convert")
        cams = [PLACEHOLDER]
    cands = _candidates(insp, static or {})
    if cands:
        loc = LocalisationSource(**cands[0]["profile"])
    else:
        loc = LocalisationSource()
        notes.append("no localisation candidate: set localisation.topic and fields by hand")
    ego = "base_link"
    frames = {f for e in insp.tf_static for f in e} | {f for e in insp.tf_dynamic for f in e}
    if ego not in frames:
        for alt in ("base_footprint", "base", "body", "robot"):
            if alt in frames:
                ego = alt
                break
    if loc.type == "tf":
        ego = loc.tf_child
    cam_frames = {
        i.topic: i.sample.get("frame_id", "") for i in by_type.get("camera_info", []) if i.sample
    }
    reach = _reachable(insp.tf_static, ego)
    unreached = [
        c.name for c in cams if c.info_topic and cam_frames.get(c.info_topic, "") not in reach
    ]
    no_info = [c.name for c in cams if not c.info_topic and c is not PLACEHOLDER]
    if no_info or unreached or not insp.tf_static:
        notes.append(
            "calibration: CameraInfo + tf_static do not reach every camera "
            f"(no info: {no_info}, no static path from {ego}: {unreached}); pass --calibration FILE"
        )
    tf_static_topic = next(
        (t.topic for t in insp.topics if t.msgtype in TF_TYPES and "static" in t.topic),
        "/tf_static",
    )
    stem = Path(insp.path).stem or Path(insp.path).name
    prof = Profile(
        f"inspected-{re.sub(r'[^A-Za-z0-9_.-]', '_', stem)}",
        "bag",
        tuple(cams),
        loc,
        CalibrationSource("camera_info", tf_static_topic, ego),
    )
    return replace(insp, candidates=tuple(cands), profile=prof, notes=tuple(notes))


def _kind_of(msgtype: str) -> str:
    if msgtype in (COMPRESSED_TYPE, RAW_TYPE):
        return "image"
    if msgtype == INFO_TYPE:
        return "camera_info"
    return "message"


def _reachable(edges: Iterable[tuple[str, str]], start: str) -> set[str]:
    adj: dict[str, set[str]] = {}
    for a, b in edges:
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    seen, todo = {start}, [start]
    while todo:
        for n in adj.get(todo.pop(), ()):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def _candidates(insp: Inspection, static: dict) -> list[dict[str, Any]]:
    """Localisation candidates, best first: standard pose types, pose-like custom messages (by
    field names), then tf chains; a topic named like a localisation ranks higher."""
    out = []
    for t in insp.topics:
        s = t.sample
        named = any(w in t.topic.lower() for w in _LOC_WORDS)
        if s.get("kind") == "pose":
            kind = t.msgtype.rsplit("/", 1)[1]
            score = 3.0 + (0.5 if named else 0) - (0.8 if kind == "Odometry" and not named else 0)
            out.append(
                {
                    "topic": t.topic,
                    "type": t.msgtype,
                    "how": kind,
                    "score": score,
                    "profile": {"topic": t.topic, "type": kind},
                }
            )
        elif s.get("kind") == "pose-like":
            fields = dict(s["pose_fields"])
            out.append(
                {
                    "topic": t.topic,
                    "type": t.msgtype,
                    "how": "fields",
                    "fields": fields,
                    "score": 2.0 + (0.5 if named else 0),
                    "profile": {"topic": t.topic, "type": "fields", "fields": fields},
                }
            )
    dyn = insp.tf_dynamic
    if dyn:
        tf_topic = next(
            (t.topic for t in insp.topics if t.msgtype in TF_TYPES and "static" not in t.topic),
            "/tf",
        )
        frames = {f for e in dyn for f in e}
        parent = next((f for f in ("map", "world", "odom") if f in frames), None)
        children = {b for _, b in dyn}
        leaves = sorted(children - {a for a, _ in dyn})
        child: str | None = next(
            (f for f in ("base_link", "base_footprint") if f in children), None
        )
        if child is None and leaves:
            child = leaves[0]
        if parent and child:
            out.append(
                {
                    "topic": tf_topic,
                    "type": "tf",
                    "how": f"tf {parent} -> {child}",
                    "score": 1.0 + (0.5 if parent == "map" else 0),
                    "profile": {
                        "topic": tf_topic,
                        "type": "tf",
                        "tf_topic": tf_topic,
                        "tf_parent": parent,
                        "tf_child": child,
                    },
                }
            )
    return sorted(out, key=lambda c: -c["score"])
