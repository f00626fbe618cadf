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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import CameraCalibration, RigCalibration, read_release_calibration
from ..errors import CalibrationError, ProfileError, SourceError, TopicError
from ..geometry import make_T
from ..poses import PoseStream, TfChain
from ..profiles import Profile
from ..read import decode, open_recording, pixels, split_parts
from ..read.base import RawMessage
from ..read.decode import (
    IMAGE_TYPES,
    INFO_TYPE,
    POSE_PRESETS,
    TF_TYPES,
    PoseFields,
    require_type,
)
from ..read.types import TypeRegistry
from .base import CameraImage, ClosingSource, OpenOptions, SourceReport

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


class _Localisation:
    """Which topic and how: ``kind`` is ``pose`` (read through ``fields``) or ``tf``."""

    def __init__(self, profile: Profile) -> None:
        loc = profile.localisation
        self.topic = loc.topic or ""
        self.kind = "auto"
        self.label = loc.type
        self.fields: PoseFields | None = None
        if loc.fields:
            self.kind, self.label, self.fields = "pose", "fields", pose_fields(loc.fields)
        elif loc.type == "tf":
            self.kind, self.topic = "tf", loc.tf_topic
        elif loc.type != "auto":
            self.kind = "pose"
            self.fields = next(f for t, f in POSE_PRESETS.items() if t.endswith("/" + loc.type))

    def settle(self, msgtype: str, path: Path, tf_topic: str) -> None:
        """Decide an ``auto`` localisation from the type its topic carries."""
        if self.kind != "auto":
            return
        if msgtype in TF_TYPES:
            self.kind, self.label = "tf", "tf"
        elif msgtype in POSE_PRESETS:
            self.kind, self.label, self.fields = (
                "pose",
                msgtype.rsplit("/", 1)[1],
                POSE_PRESETS[msgtype],
            )
        else:
            raise TopicError(
                f"localisation topic carries {msgtype or 'an unknown type'}, which is not a pose "
                f"type zjhvo knows ({sorted(POSE_PRESETS)} or tf)",
                path=path,
                topic=self.topic,
                hint="point the profile at the pose topic (--topic localisation.topic=/your/topic) "
                "or name its fields (localisation.fields: {x: x, y: y, yaw: theta, stamp: "
                "header.stamp}); `zjhvo inspect FILE --write-profile P.yaml` proposes them",
            )


class RecordingSource(ClosingSource):
    """One recording opened for conversion with ``profile`` (see the module docstring)."""

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        self.path = Path(path)
        self.profile = profile
        self.options = options
        self.reader = open_recording(self.path, options.max_chunk_bytes)
        self.kind = self.reader.kind
        self._registries: dict[str, TypeRegistry] = {}
        cams = profile.cameras
        no_topic = [c.name for c in cams if not c.image_topic]
        if no_topic:
            raise ProfileError(
                f"cameras {no_topic} have no image_topic in profile {profile.name!r}",
                path=self.path,
                hint=" ".join(f"--topic {c}.image_topic=/your/topic" for c in no_topic),
            )
        self.img_topic = {str(c.image_topic): c for c in cams}
        self.info_topic = {c.info_topic: c.name for c in cams if c.info_topic}
        self.loc = _Localisation(profile)
        cal = profile.calibration
        self.calib_file = options.calibration or (cal.file if cal.source == "file" else None)
        self.tf_static_topic = cal.tf_static_topic
        self.seen_types: dict[str, str] = {}
        self.seen_enc: dict[str, str] = {}
        self.counts: Counter[str] = Counter()
        self.infos: dict[str, dict[str, Any]] = {}
        self.image_frames: dict[str, str] = {}
        self.poses = PoseStream(source=self.loc.topic)
        self.tf = TfChain(profile.localisation.tf_parent, profile.localisation.tf_child, "")
        self.warnings: list[str] = []
        parts = getattr(self.reader, "parts", None)
        if parts:
            names = [p.path.name for p in parts]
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
        if hasattr(self.reader, "close"):
            self.reader.close()

    def files(self) -> list[Path]:
        return self.reader.source_files()

    # ---------------------------------------------------------------------------- plan
    def _check_topics(self, topics: dict[str, str] | None) -> None:
        """With the topics known up front (indexed files), fail before any work."""
        if topics is None:
            return
        avail = sorted(topics)
        missing = [(t, c.name) for t, c in self.img_topic.items() if t not in topics]
        if missing:
            raise missing_cameras(missing, self.path, avail)
        for t, c in self.img_topic.items():
            require_type(
                t,
                topics[t],
                IMAGE_TYPES,
                f"camera {c.name} image",
                self.path,
                f"{c.name}.image_topic",
            )
        loc, tf_topic = self.loc, self.profile.localisation.tf_topic
        if loc.kind == "auto" and loc.topic not in topics and tf_topic in topics:
            loc.topic = tf_topic
        if loc.topic not in topics:
            raise TopicError(
                f"localisation topic is missing (topics: {avail})",
                path=self.path,
                topic=loc.topic,
                hint="override it: --topic localisation.topic=/your/topic; `zjhvo inspect` "
                "lists localisation candidates",
            )
        loc.settle(topics[loc.topic], self.path, tf_topic)

    def _wanted(self) -> set[str]:
        want = set(self.img_topic) | {self.loc.topic, self.tf_static_topic}
        if self.loc.kind in ("auto", "tf"):
            want.add(self.profile.localisation.tf_topic)
        if self.calib_file is None:
            want |= set(self.info_topic)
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
        return self.reader.message_count(set(self.img_topic))

    def images(self) -> Iterator[CameraImage]:
        try:
            yield from self._stream()
        except SourceError as err:  # name the recording in errors raised below it
            if err.path is not None:
                raise
            raise type(err)(
                err.problem, path=self.path, where=err.where, hint=err.hint, topic=err.topic
            ) from err

    def _stream(self) -> Iterator[CameraImage]:
        tf_topic = self.profile.localisation.tf_topic
        use_log = self.profile.sync.stamp == "log"
        for m in self.reader.messages(self._wanted()):
            if m.topic not in self.seen_types:
                self.seen_types[m.topic], self.seen_enc[m.topic] = m.msgtype, m.encoding
            cam = self.img_topic.get(m.topic)
            if cam is not None:
                yield self._image(m, cam, use_log)
                continue
            name = self.info_topic.get(m.topic)
            if name is not None and self.calib_file is None:
                if name not in self.infos:
                    require_type(
                        m.topic,
                        m.msgtype,
                        {INFO_TYPE},
                        f"camera {name} info",
                        self.path,
                        f"{name}.info_topic",
                    )
                    self.infos[name] = decode.camera_info(self._decode(m))
                continue
            if m.topic == self.tf_static_topic:
                self._static(m)
                if m.topic != self.loc.topic:
                    continue
            if m.topic == self.loc.topic or (
                m.topic == tf_topic and self.loc.kind in ("auto", "tf")
            ):
                self._localisation(m, tf_topic)
        self._check_seen()

    def _image(self, m: RawMessage, cam: Any, use_log: bool) -> CameraImage:
        if m.msgtype not in IMAGE_TYPES:
            require_type(
                m.topic,
                m.msgtype,
                IMAGE_TYPES,
                f"camera {cam.name} image",
                self.path,
                f"{cam.name}.image_topic",
            )
        img = decode.image(self._decode(m), m.msgtype)
        self.counts["camera_messages"] += 1
        self.image_frames.setdefault(cam.name, img.frame_id.lstrip("/"))
        stamp = m.log_ns if use_log else img.stamp_ns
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

    def _static(self, m: RawMessage) -> None:
        require_type(
            m.topic, m.msgtype, TF_TYPES, "static tf", self.path, "calibration.tf_static_topic"
        )
        for parent, child, _, xyz, q in decode.transforms(self._decode(m)):
            self.tf.add_static(parent, child, make_T(np.array(xyz), np.array(q)))

    def _localisation(self, m: RawMessage, tf_topic: str) -> None:
        loc = self.loc
        if loc.kind == "auto":
            loc.topic = m.topic
            loc.settle(m.msgtype, self.path, tf_topic)
            self.poses.source = m.topic
        log_stamp = self.profile.localisation.stamp == "log"
        if loc.kind == "tf":
            if m.msgtype not in TF_TYPES:
                require_type(
                    m.topic,
                    m.msgtype,
                    TF_TYPES,
                    "localisation (tf)",
                    self.path,
                    "localisation.topic",
                )
            for parent, child, stamp, xyz, q in decode.transforms(self._decode(m)):
                self.tf.add(parent, child, m.log_ns if log_stamp else stamp, xyz, q)
            return
        if loc.fields is None:  # settle() gives every pose kind its fields
            raise RuntimeError(f"localisation {loc.kind!r} on {loc.topic} has no fields")
        try:
            s = decode.pose(self._decode(m), loc.fields)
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

    def _check_seen(self) -> None:
        missing = [(t, c.name) for t, c in self.img_topic.items() if t not in self.seen_types]
        if missing:
            topics = self.reader.topics()
            err = missing_cameras(
                missing, self.path, sorted(self.seen_types) if topics is None else sorted(topics)
            )
            bad = (self.reader.recovery or {}).get("corrupt_records") or []
            if bad:  # say that the recording is damaged, as that may be why
                err = TopicError(
                    f"{err.problem}; the recording is damaged: {len(bad)} corrupt records "
                    f"skipped (the first at byte {bad[0].get('at_byte')}: {bad[0].get('error')})",
                    path=self.path,
                    where=err.where,
                    hint=err.hint,
                    topic=err.topic,
                )
            raise err

    # ------------------------------------------------------------------------ results
    def localisation(self) -> PoseStream:
        loc, lp = self.loc, self.profile.localisation
        if loc.kind == "tf":
            poses, chain = self.tf.resolve(lp.max_gap_s)
            poses.source = lp.tf_topic
            if chain:
                self.warnings.append(f"localisation composed from tf chain {chain}")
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
                topic=loc.topic,
                hint="override it: --topic localisation.topic=/your/topic (or .type=tf)",
            )
        return self.poses

    def calibration(self, sizes: dict[str, tuple[int, int]] | None = None) -> RigCalibration:
        names = self.profile.camera_names
        if self.calib_file is not None:
            return read_release_calibration(self.calib_file, names, sizes or (1152, 720))
        cams = []
        for cs in self.profile.cameras:
            info = self.infos.get(cs.name)
            if info is None:
                raise CalibrationError(
                    f"no CameraInfo message for camera {cs.name}",
                    path=self.path,
                    topic=cs.info_topic,
                    hint=f"override the topic (--topic {cs.name}.info_topic=/your/camera_info) "
                    "or pass --calibration FILE",
                )
            frame = info["frame_id"].lstrip("/") or self.image_frames.get(cs.name, "")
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
                cams.append(
                    CameraCalibration(
                        cs.name,
                        info["width"],
                        info["height"],
                        info["K"],
                        info["D"],
                        info["distortion_model"] or "plumb_bob",
                        T,
                    )
                )
            except CalibrationError as err:
                raise CalibrationError(err.problem, path=self.path, topic=cs.info_topic) from err
        return RigCalibration(
            tuple(cams), source=f"{self.path.name}: CameraInfo + {self.tf_static_topic}"
        )

    def report(self) -> SourceReport:
        rec = self.reader.recovery
        warnings = list(self.warnings)
        if rec and rec.get("complete"):
            why = (
                f"whose index could not be read ({rec['reason']})"
                if rec.get("reason")
                else "without an index"
            )
            warnings.append(
                f"{_KIND_NAMES.get(self.kind, self.kind)} {why}: read by scanning "
                f"its {rec.get('chunks_recovered')} chunks; nothing was lost"
            )
        elif rec:
            lost = rec.get("truncated")
            warnings.append(
                f"damaged {_KIND_NAMES.get(self.kind, self.kind)}: recovered messages up to log time "
                f"{rec['recovered_log_range_ns'][1]}"
                + (f"; lost {lost['bytes_lost']} bytes from byte {lost['at_byte']}" if lost else "")
                + (
                    f"; {len(rec['corrupt_records'])} corrupt records skipped"
                    if rec.get("corrupt_records")
                    else ""
                )
            )
        origins = {
            t: self._registry(self.seen_enc[t]).origin(mt) for t, mt in self.seen_types.items()
        }
        for enc, reg in sorted(self._registries.items()):
            for name, why in sorted(reg.problems.items()):
                warnings.append(
                    f"the recording's definition of {name} was not used ({why}); its messages "
                    f"were decoded with the built-in {enc} definition"
                )
        cal_file = self.calib_file is not None
        return SourceReport(
            kind=self.kind,
            topics={
                "cameras": {c.name: c.image_topic for c in self.profile.cameras},
                "camera_info": {}
                if cal_file
                else {c.name: c.info_topic for c in self.profile.cameras},
                "tf_static": self.tf_static_topic,
                "localisation": {"topic": self.loc.topic, "type": self.loc.label},
                "types": dict(self.seen_types),
                "definitions": origins,
            },
            counts={
                "camera_messages": self.counts["camera_messages"],
                **(
                    {"raw_images_encoded": self.counts["raw_images_encoded"]}
                    if self.counts["raw_images_encoded"]
                    else {}
                ),
            },
            warnings=warnings,
            recovery=rec,
            extra={"calibration_file": str(Path(self.calib_file).resolve())}
            if self.calib_file is not None
            else {},
        )


def missing_cameras(missing: list[tuple[str, str]], src: Path, topics: list[str]) -> TopicError:
    """One error for every camera whose image topic the recording lacks."""
    cams = ", ".join(f"{cam} ({t})" for t, cam in missing)
    fix = " ".join(f"--topic {cam}.image_topic=/your/topic" for t, cam in missing)
    return TopicError(
        f"{len(missing)} camera image topic(s) missing: {cams}; topics here: {topics}",
        path=src,
        where="topics",
        hint=f"override them: {fix}; `zjhvo inspect FILE` proposes a profile",
    )
