"""``zjhvo inspect``: what a recording or tree holds, and a profile that converts it.

Like ``rosbag info`` and ``mcap info``: topics, types and where their definitions come from,
counts, rates and time ranges (from the index or summary where the format has one), plus what
one sample of each topic shows: image sizes and encodings, camera frames, the static tf tree, the
dynamic tf edges and the fields of every message that could be a pose. From that it proposes a
profile (``propose``): cameras by message type, named after their topics; localisation by type
(a standard pose type), by field names (``x``/``y``/``theta|yaw|heading``, ``pose.position``) or
by a tf chain; calibration from ``CameraInfo`` and ``/tf_static`` when they reach every camera.

Only the first messages of each topic are read (one walk that stops when every topic has been
sampled), so inspecting an indexed recording of any size reads its index and a few chunks.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import SourceError
from .profiles import CalibrationSource, CameraSource, LocalisationSource, Profile
from .read import decode, open_recording
from .read.codecs import image_size
from .read.decode import COMPRESSED_TYPE, INFO_TYPE, POSE_PRESETS, RAW_TYPE, TF_TYPES
from .read.release import IMAGE_SUFFIXES
from .read.types import TypeRegistry
from .sources import recording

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
_YAW_NAMES = ("theta", "yaw", "heading", "th", "psi")
_LOC_WORDS = ("loc", "pose", "slam", "amcl", "gt", "ground_truth", "groundtruth")
_TF_SAMPLES = 400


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


def inspect(paths: Iterable[str | Path], max_chunk_mb: int = 256) -> list[Inspection]:
    """Inspect every source under ``paths`` (recordings, bag folders, trees, folders of them)."""
    out = []
    for src in paths:
        p = Path(src).expanduser()
        if not p.exists():
            raise SourceError("no such file or folder", path=p)
        found = _sources(p)
        if not found:
            raise SourceError(
                "holds no recordings and no trajectory folders",
                path=p,
                hint="give .bag/.db3/.mcap files, ROS2 bag folders or a folder of camera folders",
            )
        for kind, f in found:
            if kind == "tree":
                out.append(_inspect_tree(f, p))
            else:
                out.append(_inspect_recording(f, max_chunk_mb << 20))
    return out


def _sources(p: Path) -> list[tuple[str, Path]]:
    """Recordings (by the registry's rule) and trees (any folder of camera image folders)."""
    rec = recording.find(p, _ANY_BAG)
    if rec:
        return [("recording", r) for r in rec]
    if p.is_dir():
        trees = _find_image_trees(p)
        if trees:
            return [("tree", t) for t in trees]
        out: list[tuple[str, Path]] = []
        for child in sorted(p.iterdir()):
            if not child.name.startswith("."):
                out += [("recording", r) for r in recording.find(child, _ANY_BAG)]
        return out
    return []


# ------------------------------------------------------------------------------ recordings
def _inspect_recording(path: Path, max_chunk_bytes: int) -> Inspection:
    reader = open_recording(path, max_chunk_bytes)
    try:
        return _inspect_reader(path, reader)
    finally:
        if hasattr(reader, "close"):
            reader.close()


def _inspect_reader(path: Path, reader: Any) -> Inspection:
    topics = reader.topics()
    indexed = topics is not None
    defs = reader.definitions()
    regs: dict[str, TypeRegistry] = {}
    samples: dict[str, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    static: dict[tuple[str, str], tuple] = {}
    dynamic: dict[tuple[str, str], int] = {}
    seen_types: dict[str, str] = dict(topics or {})
    enc_of: dict[str, str] = {}
    if indexed:
        known = {t: reader.message_count({t}) for t in topics}
        indexed = all(c is not None for c in known.values())
        if indexed:
            counts = {t: int(c or 0) for t, c in known.items()}
    want = {t for t in topics if counts.get(t, 1) != 0} if indexed and topics else None
    tf_left = _TF_SAMPLES
    stream = reader.messages(want if want is not None else _AllTopics())
    try:
        for m in stream:
            seen_types.setdefault(m.topic, m.msgtype)
            enc_of.setdefault(m.topic, m.encoding)
            if not indexed:  # unindexed: the walk is the only count there is
                counts[m.topic] = counts.get(m.topic, 0) + 1
                first.setdefault(m.topic, m.log_ns)
                last[m.topic] = m.log_ns
            reg = regs.get(m.encoding)
            if reg is None:
                reg = regs[m.encoding] = TypeRegistry(m.encoding)
            reg.learn(m.definition or defs.get(m.topic))
            is_tf = m.msgtype in TF_TYPES
            if m.topic in samples and not is_tf:
                if indexed and _done(samples, want, tf_left):
                    break
                continue
            try:
                msg = reg.deserialize(m.data, m.msgtype, m.topic)
            except SourceError as err:
                samples[m.topic] = {"error": err.problem}
                continue
            if is_tf:
                for parent, child, _, xyz, q in decode.transforms(msg):
                    if "static" in m.topic:
                        static[(parent, child)] = (xyz, q)
                    else:
                        dynamic[(parent, child)] = dynamic.get((parent, child), 0) + 1
                if "static" not in m.topic:
                    tf_left -= 1
                samples.setdefault(m.topic, {"kind": "tf"})
            else:
                samples[m.topic] = _sample(msg, m.msgtype)
            if indexed and _done(samples, want, tf_left):
                break
    finally:
        close = getattr(stream, "close", None)
        if close:
            close()
    ranges = reader.time_ranges() or {}
    span = getattr(reader, "log_span", lambda: None)()
    if not indexed and first:
        span = (min(first.values()), max(last.values()))
    infos = []
    for t in sorted(seen_types):
        mt = seen_types[t]
        reg = regs.get(enc_of.get(t, "cdr")) or TypeRegistry("cdr")
        if t in defs:
            reg.learn(defs[t])
        a, b = ranges.get(t, (first.get(t), last.get(t)))
        exact = a is not None
        if a is None and span:
            a, b = span
        infos.append(
            TopicInfo(t, mt, counts.get(t), reg.origin(mt), a, b, samples.get(t, {}), exact)
        )
    size = sum(f.stat().st_size for f in reader.source_files())
    insp = Inspection(
        str(path),
        reader.kind,
        size,
        span,
        tuple(infos),
        tuple(sorted(static)),
        tuple(sorted(dynamic)),
        (),
        Profile("probe", "bag", (_PLACEHOLDER,)),
    )
    out = propose(insp, dict(static))
    rec = reader.recovery
    if rec:
        lost = rec.get("truncated") or {}
        what = (
            f"damaged: {lost.get('bytes_lost')} bytes lost from byte {lost.get('at_byte')}"
            if not rec.get("complete")
            else "no index"
        )
        out = replace(
            out, notes=(*out.notes, f"{what}; read by scanning, convert recovers the rest")
        )
    return out


class _AllTopics(set):
    """Every topic (for unindexed files, whose topics are learnt by walking)."""

    def __contains__(self, item: object) -> bool:
        return True


def _done(samples: dict[str, Any], want: set[str] | None, tf_left: int) -> bool:
    """Every topic sampled, and enough of the dynamic tf stream seen to know its edges."""
    if want is None or any(t not in samples for t in want):
        return False
    dynamic_tf = [t for t, s in samples.items() if s.get("kind") == "tf" and "static" not in t]
    return not dynamic_tf or tf_left <= 0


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


# ------------------------------------------------------------------------------- proposal
_PLACEHOLDER = CameraSource("camera")
_ANY_BAG = Profile("probe", "bag", (_PLACEHOLDER,))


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
        cams = [_PLACEHOLDER]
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
    no_info = [c.name for c in cams if not c.info_topic and c is not _PLACEHOLDER]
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


# ----------------------------------------------------------------------------------- trees
def _find_image_trees(root: Path) -> list[Path]:
    """Trajectory folders under ``root``: a pose file (``*.txt`` of 8 columns) beside folders of
    stamped images."""
    found = []
    for d in [root, *sorted(x for x in root.rglob("*") if x.is_dir())]:
        if _camera_dirs(d) and _pose_file(d) is not None:
            found.append(d)
    return found


def _camera_dirs(d: Path) -> list[Path]:
    out = []
    for c in sorted(x for x in d.iterdir() if x.is_dir() and not x.name.startswith(".")):
        if any(_stamped_image(f) for f in _first(c.iterdir(), 20)):
            out.append(c)
    return out


def _first(it: Iterator[Path], n: int) -> list[Path]:
    out = []
    for x in it:
        out.append(x)
        if len(out) >= n:
            break
    return out


def _stamped_image(f: Path) -> bool:
    return (
        f.suffix.lower() in IMAGE_SUFFIXES and re.fullmatch(r"\d+(\.\d{1,9})?", f.stem) is not None
    )


def _pose_file(d: Path) -> Path | None:
    """The TUM pose file of a trajectory folder: a known name, else the one ``*.txt`` whose
    first data line has eight numbers."""
    for name in ("tum_gt.txt", "poses.txt"):
        if (d / name).is_file():
            return d / name
    for f in sorted(d.glob("*.txt")):
        if f.name.startswith("calibration"):
            continue
        try:
            with f.open() as fh:
                for line in _first(iter(fh), 50):  # type: ignore[arg-type]
                    s = str(line).strip()
                    if s and not s.startswith("#"):
                        parts = s.replace(",", " ").split()
                        if len(parts) == 8 and all(_float(p) for p in parts):
                            return f
                        break
        except (OSError, UnicodeDecodeError):
            continue
    return None


def _float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _inspect_tree(traj: Path, root: Path) -> Inspection:
    from .read.release import CALIBRATION_FILES, find_calibration

    cams = _camera_dirs(traj)
    infos = []
    profile_cams = []
    calib = find_calibration(traj, root, CALIBRATION_FILES)
    entries = _calibration_entries(calib) if calib else []
    notes = []
    for c in cams:
        files = sorted(f for f in c.iterdir() if _stamped_image(f))
        stamps = sorted(tree_stamp(f) for f in files)
        codec = IMAGE_SUFFIXES[files[0].suffix.lower()]
        size = image_size(files[0].read_bytes(), codec)
        sample: dict[str, Any] = {"kind": "image", "codec": codec}
        if not isinstance(size, str):
            sample.update(width=size[0], height=size[1])
        infos.append(
            TopicInfo(
                c.name + "/", f"images/{codec}", len(files), "file", stamps[0], stamps[-1], sample
            )
        )
        name = _entry_for(c.name, entries) or re.sub(r"[^A-Za-z0-9_]", "_", c.name)
        profile_cams.append(CameraSource(name, image_dir=c.name))
    unmatched = [c.image_dir for c in profile_cams if entries and c.name not in entries]
    if unmatched:
        notes.append(
            f"camera folders {unmatched} match no camera of the calibration file ({entries}): "
            "set each camera's name to its calibration entry in the profile (cameras: NAME: "
            "{image_dir: FOLDER})"
        )
    pose = _pose_file(traj)
    assert pose is not None
    cal_name = None
    if calib is None:
        others = sorted(f.name for d in (traj, root) for f in d.glob("*calib*") if f.is_file())
        if others:
            cal_name = others[0]
            notes.append(f"calibration: using {cal_name} (not a standard name)")
        else:
            notes.append("no calibration file found: pass --calibration FILE")
    else:
        cal_name = calib.name
    infos.append(TopicInfo(pose.name, "tum", sum(1 for _ in pose.open()), "file"))
    prof = Profile(
        f"inspected-{re.sub(r'[^A-Za-z0-9_.-]', '_', traj.name)}",
        "release",
        tuple(profile_cams),
        LocalisationSource(topic=None, file=pose.name),
        CalibrationSource("file", file=cal_name),
    )
    nbytes = sum(f.stat().st_size for f in traj.rglob("*") if f.is_file())
    span = (
        min(i.first_ns for i in infos if i.first_ns),
        max(i.last_ns for i in infos if i.last_ns),
    )
    return Inspection(str(traj), "tree", nbytes, span, tuple(infos), (), (), (), prof, tuple(notes))


def _calibration_entries(path: Path) -> list[str]:
    """The camera names a release calibration file has entries for."""
    import yaml

    try:
        text = path.read_text()
        if text.lstrip().startswith("%YAML:1.0"):
            text = text.split("\n", 1)[1].replace("!!opencv-matrix", "")
        doc = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return []
    if not isinstance(doc, dict):
        return []
    root = doc.get("cameras", doc)
    return (
        [str(k) for k, v in root.items() if isinstance(v, dict)] if isinstance(root, dict) else []
    )


def _entry_for(folder: str, entries: list[str]) -> str | None:
    """The calibration entry that names the same camera as a folder (``front_left`` for
    ``cam_front_left``), if exactly one does."""

    def norm(x: str) -> str:
        return re.sub(r"^(camera|cam)", "", re.sub(r"[^a-z0-9]", "", x.lower()))

    hits = [e for e in entries if norm(e) == norm(folder)]
    return hits[0] if len(hits) == 1 else None


def tree_stamp(f: Path) -> int:
    from .read.release import parse_stamp_ns

    return parse_stamp_ns(f.stem)


# ---------------------------------------------------------------------------------- output
def format_text(insp: Inspection) -> str:
    """A human-readable report, ``rosbag info`` style, ending with the proposed profile."""
    import yaml

    lines = [
        f"path:      {insp.path}",
        f"kind:      {insp.kind}",
        f"size:      {_mb(insp.size_bytes)}",
    ]
    if insp.span_ns:
        a, b = insp.span_ns
        lines.append(f"duration:  {(b - a) / 1e9:.3f} s  ({a} .. {b} ns)")
    lines.append("topics:")
    w = max((len(t.topic) for t in insp.topics), default=5)
    tw = max((len(t.msgtype) for t in insp.topics), default=4)
    for t in insp.topics:
        approx = " " if t.range_exact else "~"
        rate = f"{approx}{t.rate_hz:6.2f} Hz" if t.rate_hz else " " * 10
        count = "?" if t.count is None else str(t.count)
        lines.append(
            f"  {t.topic:<{w}}  {t.msgtype:<{tw}}  {count:>7} msgs  {rate}  def: {t.definition:<9}"
            f"  {_sample_text(t.sample)}".rstrip()
        )
    if insp.tf_static:
        lines.append("tf_static: " + ", ".join(f"{a} -> {b}" for a, b in insp.tf_static))
    if insp.tf_dynamic:
        lines.append("tf:        " + ", ".join(f"{a} -> {b}" for a, b in insp.tf_dynamic))
    if insp.candidates:
        lines.append("localisation candidates (best first):")
        for c in insp.candidates:
            lines.append(f"  {c['topic']}  {c['type']}  ({c['how']})")
    for n in insp.notes:
        lines.append(f"note: {n}")
    lines.append("proposed profile:")
    text = yaml.safe_dump(insp.profile.to_dict(), sort_keys=False)
    lines += ["  " + ln for ln in text.splitlines()]
    return "\n".join(lines)


def _sample_text(s: dict[str, Any]) -> str:
    if not s:
        return ""
    if "error" in s:
        return f"[undecodable: {s['error']}]"
    if s.get("kind") == "image":
        size = f"{s.get('width', '?')}x{s.get('height', '?')}"
        return f"[image {size} {s.get('encoding', s.get('codec', ''))}]"
    if s.get("kind") == "camera_info":
        return f"[camera {s['width']}x{s['height']} frame {s['frame_id']}]"
    if s.get("kind") in ("pose", "pose-like"):
        return "[pose: " + ", ".join(f"{k}={v}" for k, v in s["pose_fields"].items()) + "]"
    return ""


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def write_profile(insp: Inspection, path: str | Path) -> Path:
    """Write the proposed profile as YAML (atomically), with a header saying where it came from."""
    import yaml

    from .layout import atomic_write_text

    p = Path(path)
    head = f"# proposed by zjhvo inspect from {insp.path}\n"
    head += "".join(f"# note: {n}\n" for n in insp.notes)
    atomic_write_text(p, head + yaml.safe_dump(insp.profile.to_dict(), sort_keys=False))
    return p


__all__ = ["Inspection", "TopicInfo", "inspect", "propose", "format_text", "write_profile"]
