"""Message recordings as a Source: ROS1 ``.bag``, ROS2 ``.db3``/``.mcap`` and bag folders (rosbags),
single ``.mcap`` files (our bounded walker).

The profile routes topics to roles: camera images (``CompressedImage`` kept as recorded, raw
``Image`` encoded once), camera models (``CameraInfo``), the static tf tree, and the localisation
(a pose type, tf between two frames through the tree, or any message through field paths).
Every message is decoded with the definition its own recording stores (``read.types``).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator, Mapping
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import CameraCalibration, RigCalibration, read_release_calibration
from ..errors import (
    CalibrationError,
    MissingTopicsError,
    ProfileError,
    SourceError,
    TopicError,
)
from ..geometry import make_T
from ..layout.documents import Recovery, Topics
from ..poses import PoseStream, TfChain
from ..profiles import CameraSource, Profile
from ..read import decode, open_recording, pixels, split_parts
from ..read.base import RawMessage, RecordingReader
from ..read.chain import ChainReader
from ..read.decode import (
    IMAGE_TYPES,
    INFO_TYPE,
    POSE_PRESETS,
    TF_TYPES,
    PoseFields,
    require_type,
)
from ..read.types import TypeRegistry
from .base import CameraImage, ClosingSource, OpenOptions
from .result import Provenance, SourceResult

SUFFIXES = (".bag", ".db3", ".mcap")
log = logging.getLogger(__name__)
_KIND_NAMES = {"mcap": "MCAP", "ros1-bag": "ROS1 bag", "ros2-bag": "ROS2 bag"}


def find(path: Path, profile: Profile) -> list[Path]:
    """A recording file, a ROS2 bag folder (with ``metadata.yaml``), or a folder holding nothing
    but the numbered parts of one split ROS2 bag whose ``metadata.yaml`` is gone."""
    if path.is_file() and path.suffix in SUFFIXES:
        return [path]
    if path.is_dir() and ((path / "metadata.yaml").is_file() or split_parts(path)):
        return [path]
    return []


def open_source(path: Path, profile: Profile, options: OpenOptions) -> RecordingSource:
    return RecordingSource(path, profile, options)


def pose_fields(spec: dict[str, str] | None) -> PoseFields:
    """Profile ``localisation.fields`` as ``PoseFields`` (a ``ProfileError`` when malformed)."""
    try:
        return PoseFields(**(spec or {}))
    except SourceError as err:
        raise ProfileError(f"localisation.fields: {err.problem}", hint=err.hint) from err


class LocalisationMode(Enum):
    """How the localisation is read: ``AUTO`` until the type its topic carries decides between
    the other two; ``POSE`` through ``PoseFields`` (a pose type or the profile's fields); ``TF``
    between two frames of the tf tree."""

    AUTO = "auto"
    POSE = "pose"
    TF = "tf"


class _Localisation:
    """The localisation collector: which topic and how (``mode``), its samples and, in ``TF``
    mode, the dynamic edges of the shared tf tree. ``label`` names the type in
    ``sequence.json`` (``PoseStamped``, ``fields``, ``tf``)."""

    def __init__(self, profile: Profile, path: Path, tf: TfChain) -> None:
        loc = profile.localisation
        self.settings = loc
        self.path = path
        self.tf = tf
        self.topic = loc.topic or ""
        self.mode = LocalisationMode.AUTO
        self.label = loc.type
        self.fields: PoseFields | None = None
        if loc.fields:
            self.mode, self.label, self.fields = (
                LocalisationMode.POSE,
                "fields",
                pose_fields(loc.fields),
            )
        elif loc.type == "tf":
            self.mode, self.topic = LocalisationMode.TF, loc.tf_topic
        elif loc.type != "auto":
            self.mode = LocalisationMode.POSE
            self.fields = next(f for t, f in POSE_PRESETS.items() if t.endswith("/" + loc.type))
        self.poses = PoseStream(source=self.topic)

    @property
    def reads_tf(self) -> bool:
        """Whether the tf topic may carry it (``TF``, or ``AUTO`` not yet decided)."""
        return self.mode in (LocalisationMode.AUTO, LocalisationMode.TF)

    def topics(self) -> set[str]:
        """The topics it reads."""
        return {self.topic, self.settings.tf_topic} if self.reads_tf else {self.topic}

    def accepts(self, topic: str) -> bool:
        return topic == self.topic or (topic == self.settings.tf_topic and self.reads_tf)

    def plan(self, topics: dict[str, str], avail: list[str]) -> None:
        """With the recording's topics known up front: its topic is there, and an ``AUTO``
        mode is decided (an ``AUTO`` topic that is missing falls back to the tf topic)."""
        tf_topic = self.settings.tf_topic
        if self.mode is LocalisationMode.AUTO and self.topic not in topics and tf_topic in topics:
            self.topic = tf_topic
        if self.topic not in topics:
            raise TopicError(
                f"localisation topic is missing (topics: {avail})",
                path=self.path,
                topic=self.topic,
                hint="override it: --topic localisation.topic=/your/topic; `zjhvo inspect` "
                "lists localisation candidates",
            )
        self.settle(topics[self.topic])

    def settle(self, msgtype: str) -> None:
        """Decide an ``AUTO`` localisation from the type its topic carries."""
        if self.mode is not LocalisationMode.AUTO:
            return
        if msgtype in TF_TYPES:
            self.mode, self.label = LocalisationMode.TF, "tf"
        elif msgtype in POSE_PRESETS:
            self.mode, self.label, self.fields = (
                LocalisationMode.POSE,
                msgtype.rsplit("/", 1)[1],
                POSE_PRESETS[msgtype],
            )
        else:
            raise TopicError(
                f"localisation topic carries {msgtype or 'an unknown type'}, which is not a pose "
                f"type zjhvo knows ({sorted(POSE_PRESETS)} or tf)",
                path=self.path,
                topic=self.topic,
                hint="point the profile at the pose topic (--topic localisation.topic=/your/topic) "
                "or name its fields (localisation.fields: {x: x, y: y, yaw: theta, stamp: "
                "header.stamp}); `zjhvo inspect FILE --write-profile P.yaml` proposes them",
            )

    def settle_on(self, m: RawMessage) -> None:
        """An ``AUTO`` localisation is read from the first of its topics to carry a message,
        decided by that message's type."""
        if self.mode is LocalisationMode.AUTO:
            self.topic = m.topic
            self.settle(m.msgtype)
            self.poses.source = m.topic

    def push(self, m: RawMessage, msg: Any) -> None:
        """One message of its topic (``msg``: decoded), after ``settle_on`` and ``check_type``."""
        log_stamp = self.settings.stamp == "log"
        if self.mode is LocalisationMode.TF:
            for parent, child, stamp, xyz, q in decode.transforms(msg):
                self.tf.add(parent, child, m.log_ns if log_stamp else stamp, xyz, q)
            return
        if self.fields is None:  # settle() gives every pose mode its fields
            raise RuntimeError(f"localisation {self.mode} on {self.topic} has no fields")
        try:
            s = decode.pose(msg, self.fields)
        except SourceError as err:
            raise SourceError(err.problem, path=self.path, topic=m.topic, hint=err.hint) from err
        except (TypeError, ValueError, AttributeError) as err:
            raise SourceError(
                f"localisation field is not a number or a time ({err})",
                path=self.path,
                topic=m.topic,
                hint="fix localisation.fields in the profile",
            ) from err
        t = m.log_ns if log_stamp or s.stamp_ns is None else s.stamp_ns
        self.poses.add(t, s.xyz, s.q_xyzw)

    def check_type(self, m: RawMessage) -> None:
        """A ``TF`` localisation's messages are tf messages."""
        if self.mode is LocalisationMode.TF and m.msgtype not in TF_TYPES:
            require_type(
                m.topic, m.msgtype, TF_TYPES, "localisation (tf)", self.path, "localisation.topic"
            )

    def result(self, warnings: list[str]) -> PoseStream:
        """The samples (a tf chain composed, with a warning naming it)."""
        lp = self.settings
        if self.mode is LocalisationMode.TF:
            poses, chain = self.tf.resolve(lp.max_gap_s)
            poses.source = lp.tf_topic
            if chain:
                warnings.append(f"localisation composed from tf chain {chain}")
            elif (lp.tf_parent, lp.tf_child) not in self.tf.edges:
                raise TopicError(
                    f"no transform {lp.tf_parent} -> {lp.tf_child} in the tf tree "
                    f"(tf edges: {sorted(self.tf.edges)}, static: {sorted(self.tf.static)})",
                    path=self.path,
                    topic=lp.tf_topic,
                    hint="set --topic localisation.tf_parent=... --topic localisation.tf_child=...",
                )
            return poses
        if len(self.poses) == 0 and not self.poses.rejected:
            raise TopicError(
                "no localisation messages",
                path=self.path,
                topic=self.topic,
                hint="override it: --topic localisation.topic=/your/topic (or .type=tf)",
            )
        return self.poses


class _Cameras:
    """The camera collector: image messages as ``CameraImage`` (compressed ones as recorded,
    raw ones encoded once), counted, with each camera's first frame id."""

    def __init__(self, profile: Profile, path: Path) -> None:
        self.path = path
        self.by_topic = {str(c.image_topic): c for c in profile.cameras}
        self.use_log = profile.sync.stamp == "log"
        self.counts: Counter[str] = Counter()
        self.frame_ids: dict[str, str] = {}

    def image(self, m: RawMessage, cam: CameraSource, msg: Any) -> CameraImage:
        img = decode.image(msg, m.msgtype)
        self.counts["camera_messages"] += 1
        self.frame_ids.setdefault(cam.name, img.frame_id.lstrip("/"))
        stamp = m.log_ns if self.use_log else img.stamp_ns
        if img.data is not None:
            return CameraImage(cam.name, stamp, m.log_ns, img.data, img.codec)
        px = pixels.to_array(img.raw, m.topic)
        data, codec = pixels.encode(px, cam.codec, cam.quality)
        extra: tuple[tuple[str, Any], ...] = (("raw_encoding", str(img.raw.encoding)),)
        if codec == "jpeg":
            extra += (("quality", int(cam.quality)),)
        self.counts["raw_images_encoded"] += 1
        return CameraImage(
            cam.name, stamp, m.log_ns, data, codec, "zjhvo", (px.shape[1], px.shape[0]), extra
        )

    def check_type(self, m: RawMessage, cam: CameraSource) -> None:
        if m.msgtype not in IMAGE_TYPES:
            require_type(
                m.topic,
                m.msgtype,
                IMAGE_TYPES,
                f"camera {cam.name} image",
                self.path,
                f"{cam.name}.image_topic",
            )

    def result_counts(self) -> dict[str, int]:
        out = {"camera_messages": self.counts["camera_messages"]}
        if self.counts["raw_images_encoded"]:
            out["raw_images_encoded"] = self.counts["raw_images_encoded"]
        return out


class _Calibration:
    """The calibration collector: each camera's first ``CameraInfo`` and the static tf tree
    (shared with the localisation), or the calibration file that replaces both."""

    def __init__(self, profile: Profile, options: OpenOptions, path: Path, tf: TfChain) -> None:
        cal = profile.calibration
        self.profile = profile
        self.path = path
        self.tf = tf
        self.file = options.calibration or (cal.file if cal.source == "file" else None)
        self.tf_static_topic = cal.tf_static_topic
        self.info_topic = {c.info_topic: c.name for c in profile.cameras if c.info_topic}
        self.infos: dict[str, dict[str, Any]] = {}

    def topics(self) -> set[str]:
        return {self.tf_static_topic} | (set(self.info_topic) if self.file is None else set())

    def camera_info(self, m: RawMessage, name: str, decode_: Any) -> None:
        require_type(
            m.topic, m.msgtype, {INFO_TYPE}, f"camera {name} info", self.path, f"{name}.info_topic"
        )
        self.infos[name] = decode.camera_info(decode_(m))

    def static(self, m: RawMessage, msg: Any) -> None:
        for parent, child, _, xyz, q in decode.transforms(msg):
            self.tf.add_static(parent, child, make_T(np.array(xyz), np.array(q)))

    def check_static_type(self, m: RawMessage) -> None:
        require_type(
            m.topic, m.msgtype, TF_TYPES, "static tf", self.path, "calibration.tf_static_topic"
        )

    def result(
        self, sizes: Mapping[str, tuple[int, int]], frame_ids: dict[str, str]
    ) -> RigCalibration:
        names = self.profile.camera_names
        if self.file is not None:
            return read_release_calibration(self.file, names, dict(sizes) or (1152, 720))
        cams = [self._camera(cs, frame_ids) for cs in self.profile.cameras]
        return RigCalibration(
            tuple(cams), source=f"{self.path.name}: CameraInfo + {self.tf_static_topic}"
        )

    def _camera(self, cs: CameraSource, frame_ids: dict[str, str]) -> CameraCalibration:
        info = self.infos.get(cs.name)
        if info is None:
            raise CalibrationError(
                f"no CameraInfo message for camera {cs.name}",
                path=self.path,
                topic=cs.info_topic,
                hint=f"override the topic (--topic {cs.name}.info_topic=/your/camera_info) "
                "or pass --calibration FILE",
            )
        frame = info["frame_id"].lstrip("/") or frame_ids.get(cs.name, "")
        T = self.tf.static_transform(self.profile.calibration.ego_frame, frame)
        if T is None:
            frames = sorted({f for e in self.tf.static for f in e})
            raise CalibrationError(
                f"no static transform from {self.profile.calibration.ego_frame!r} to camera "
                f"frame {frame!r}",
                path=self.path,
                topic=self.tf_static_topic,
                hint=f"frames in tf_static: {frames}; or pass --calibration FILE",
            )
        try:
            return CameraCalibration(
                cs.name,
                info["width"],
                info["height"],
                info["K"],
                info["D"],
                info["distortion_model"] or "plumb_bob",
                T,
            )
        except CalibrationError as err:
            raise CalibrationError(err.problem, path=self.path, topic=cs.info_topic) from err


class RecordingSource(ClosingSource):
    """One recording opened for conversion with ``profile`` (see the module docstring): a
    router that hands each message to one of three collectors (cameras, localisation,
    calibration), and ``finish`` that gathers their parts into a ``SourceResult``."""

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        self.path = Path(path)
        self.profile = profile
        self.options = options
        self.reader: RecordingReader = open_recording(self.path, options.max_chunk_bytes)
        self.kind = self.reader.kind
        self._registries: dict[str, TypeRegistry] = {}
        no_topic = [c.name for c in profile.cameras if not c.image_topic]
        if no_topic:
            raise ProfileError(
                f"cameras {no_topic} have no image_topic in profile {profile.name!r}",
                path=self.path,
                hint=" ".join(f"--topic {c}.image_topic=/your/topic" for c in no_topic),
            )
        tf = TfChain(profile.localisation.tf_parent, profile.localisation.tf_child, "")
        self.cameras = _Cameras(profile, self.path)
        self.loc = _Localisation(profile, self.path, tf)
        self.cal = _Calibration(profile, options, self.path, tf)
        self.seen_types: dict[str, str] = {}
        self.seen_enc: dict[str, str] = {}
        self.warnings: list[str] = []
        if isinstance(self.reader, ChainReader):
            names = [p.path.name for p in self.reader.parts]
            self.warnings.append(
                f"no metadata.yaml: read the {len(names)} parts of a split bag in order, as one "
                f"sequence: {names}"
            )
            log.warning("%s: %s", self.path, self.warnings[-1])
        topics = self.reader.topics()
        if topics is not None and options.exclude_topics:
            topics = {t: v for t, v in topics.items() if t not in options.exclude_topics}
        self._check_topics(topics)

    def close(self) -> None:
        self.reader.close()

    def files(self) -> list[Path]:
        return self.reader.source_files()

    def log_start_ns(self) -> int | None:
        span = self.reader.log_span()
        return None if span is None else int(span[0])

    # ---------------------------------------------------------------------------- plan
    def _check_topics(self, topics: dict[str, str] | None) -> None:
        """With the topics known up front (indexed files), fail before any work."""
        if topics is None:
            return
        avail = sorted(topics)
        missing = [(t, c.name) for t, c in self.cameras.by_topic.items() if t not in topics]
        if missing:
            raise missing_cameras(missing, self.path, avail)
        for t, c in self.cameras.by_topic.items():
            require_type(
                t,
                topics[t],
                IMAGE_TYPES,
                f"camera {c.name} image",
                self.path,
                f"{c.name}.image_topic",
            )
        self.loc.plan(topics, avail)

    def _wanted(self) -> set[str]:
        want = set(self.cameras.by_topic) | self.loc.topics() | self.cal.topics()
        return want - self.options.exclude_topics

    def _registry(self, encoding: str) -> TypeRegistry:
        reg = self._registries.get(encoding)
        if reg is None:
            reg = self._registries[encoding] = TypeRegistry(encoding)
        return reg

    def _decode(self, m: RawMessage) -> Any:
        reg = self._registry(m.encoding)
        reg.learn(m.definition)
        return reg.deserialize(m.data, m.msgtype, m.topic)

    # -------------------------------------------------------------------------- stream
    def progress_total(self) -> int | None:
        """How many items ``images`` will yield (the image messages), when the recording says
        (for progress bars)."""
        return self.reader.message_count(set(self.cameras.by_topic))

    def images(self) -> Iterator[CameraImage]:
        try:
            yield from self._route()
        except SourceError as err:  # name the recording in errors raised below it
            if err.path is not None:
                raise
            raise err.with_context(path=self.path) from err

    def _route(self) -> Iterator[CameraImage]:
        """Each message to its collector; the camera images are yielded."""
        for m in self.reader.messages(self._wanted()):
            if m.topic not in self.seen_types:
                self.seen_types[m.topic], self.seen_enc[m.topic] = m.msgtype, m.encoding
            cam = self.cameras.by_topic.get(m.topic)
            if cam is not None:
                self.cameras.check_type(m, cam)
                yield self.cameras.image(m, cam, self._decode(m))
                continue
            name = self.cal.info_topic.get(m.topic)
            if name is not None and self.cal.file is None:
                if name not in self.cal.infos:  # each camera's first CameraInfo
                    self.cal.camera_info(m, name, self._decode)
                continue
            if m.topic == self.cal.tf_static_topic:
                self.cal.check_static_type(m)
                self.cal.static(m, self._decode(m))
                if m.topic != self.loc.topic:
                    continue
            if self.loc.accepts(m.topic):
                self.loc.settle_on(m)
                self.loc.check_type(m)
                self.loc.push(m, self._decode(m))
        self._check_seen()

    def _check_seen(self) -> None:
        by_topic = self.cameras.by_topic
        missing = [(t, c.name) for t, c in by_topic.items() if t not in self.seen_types]
        if missing:
            topics = self.reader.topics()
            available = sorted(self.seen_types) if topics is None else sorted(topics)
            bad = (self.reader.recovery or {}).get("corrupt_records") or []
            damaged = None
            if bad:  # say that the recording is damaged, as that may be why
                damaged = (
                    f"{len(bad)} corrupt records skipped (the first at byte "
                    f"{bad[0].get('at_byte')}: {bad[0].get('error')})"
                )
            raise MissingTopicsError(missing, available, path=self.path, damaged=damaged)

    # ------------------------------------------------------------------------ results
    def finish(self, sizes: Mapping[str, tuple[int, int]]) -> SourceResult:
        warnings = list(self.warnings)
        poses = self.loc.result(warnings)
        rig = self.cal.result(sizes, self.cameras.frame_ids)
        rec = self.reader.recovery
        warnings += self._recovery_warnings(rec)
        origins = {
            t: self._registry(self.seen_enc[t]).origin(mt) for t, mt in self.seen_types.items()
        }
        for enc, reg in sorted(self._registries.items()):
            for name, why in sorted(reg.problems.items()):
                warnings.append(
                    f"the recording's definition of {name} was not used ({why}); its messages "
                    f"were decoded with the built-in {enc} definition"
                )
        cal_file = self.cal.file
        cams = self.profile.cameras
        return SourceResult(
            kind=self.kind,
            poses=poses,
            calibration=rig,
            topics=Topics(
                cameras={c.name: c.image_topic for c in cams},
                camera_info={} if cal_file else {c.name: c.info_topic for c in cams},
                tf_static=self.cal.tf_static_topic,
                localisation={"topic": self.loc.topic, "type": self.loc.label},
                types=dict(self.seen_types),
                definitions=origins,
            ),
            counts=self.cameras.result_counts(),
            warnings=tuple(warnings),
            recovery=None if rec is None else Recovery.from_dict(rec),
            provenance=Provenance(
                calibration_file=None if cal_file is None else Path(cal_file).resolve()
            ),
        )

    def _recovery_warnings(self, rec: dict[str, Any] | None) -> list[str]:
        """What a damaged or unindexed recording's recovery says, as a warning."""
        kind = _KIND_NAMES.get(self.kind, self.kind)
        if rec and rec.get("complete"):
            why = (
                f"whose index could not be read ({rec['reason']})"
                if rec.get("reason")
                else "without an index"
            )
            return [
                f"{kind} {why}: read by scanning its {rec.get('chunks_recovered')} chunks; "
                "nothing was lost"
            ]
        if not rec:
            return []
        lost = rec.get("truncated")
        return [
            f"damaged {kind}: recovered messages up to log time "
            f"{rec['recovered_log_range_ns'][1]}"
            + (f"; lost {lost['bytes_lost']} bytes from byte {lost['at_byte']}" if lost else "")
            + (
                f"; {len(rec['corrupt_records'])} corrupt records skipped"
                if rec.get("corrupt_records")
                else ""
            )
        ]


def missing_cameras(
    missing: list[tuple[str, str]], src: Path, topics: list[str]
) -> MissingTopicsError:
    """One error for every camera whose image topic the recording lacks."""
    return MissingTopicsError(missing, topics, path=src)
