"""What zjhvo takes from a message, by role: an image, a camera model, transforms, a pose.

Messages arrive deserialised (``types.TypeRegistry``) with the field names of their own
definition, so ROS1 (``K``, ``D``) and ROS2 (``k``, ``d``) spellings are both read. Poses are
read through field paths (``PoseFields``): the standard types have presets, any other message
(a 2D-LiDAR localisation's stamped ``x, y, theta``) is read through the paths a profile gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SourceError, TopicError
from .types import ALIASES, TF_TYPE

COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_TYPE = "sensor_msgs/msg/Image"
IMAGE_TYPES = {COMPRESSED_TYPE, RAW_TYPE}
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPES = {TF_TYPE, *ALIASES}


@dataclass(frozen=True, slots=True)
class PoseFields:
    """Where a message keeps its pose. Either ``position``/``orientation`` (paths to an
    ``x, y, z`` and an ``x, y, z, w`` object) or planar ``x``, ``y`` (+ optional ``z``) and
    ``yaw`` (radians) scalars; ``stamp`` is a path to a time (``sec``/``nanosec`` object, int ns
    or float seconds), or ``None`` to use the log time."""

    position: str | None = None
    orientation: str | None = None
    x: str | None = None
    y: str | None = None
    z: str | None = None
    yaw: str | None = None
    stamp: str | None = "header.stamp"

    def __post_init__(self) -> None:
        full = self.position is not None
        planar = self.x is not None or self.y is not None or self.yaw is not None
        if full == planar:
            raise SourceError(
                "a pose is read either through position/orientation or through x, y, yaw",
                hint="e.g. fields: {x: x, y: y, yaw: theta, stamp: header.stamp}",
            )
        if planar and (self.x is None or self.y is None or self.yaw is None):
            raise SourceError("planar pose fields need x, y and yaw", hint="e.g. yaw: theta")

    def paths(self) -> dict[str, str]:
        return {k: getattr(self, k) for k in self.__slots__ if getattr(self, k) is not None}


POSE_PRESETS: dict[str, PoseFields] = {
    "geometry_msgs/msg/PoseStamped": PoseFields("pose.position", "pose.orientation"),
    "geometry_msgs/msg/PoseWithCovarianceStamped": PoseFields(
        "pose.pose.position", "pose.pose.orientation"
    ),
    "nav_msgs/msg/Odometry": PoseFields("pose.pose.position", "pose.pose.orientation"),
    "geometry_msgs/msg/TransformStamped": PoseFields("transform.translation", "transform.rotation"),
}
POSE_TYPES = {t: t.rsplit("/", 1)[1] for t in POSE_PRESETS}


def stamp_ns(header: Any) -> int:
    return time_ns(header.stamp)


def time_ns(t: Any) -> int:
    """A ROS time (``sec``/``nanosec``), an int (ns) or a float (s) as integer ns."""
    if hasattr(t, "sec"):
        return int(t.sec) * 1_000_000_000 + int(getattr(t, "nanosec", getattr(t, "nsec", 0)))
    if isinstance(t, (int, np.integer)):
        return int(t)
    if isinstance(t, (float, np.floating)) and math.isfinite(t):
        return round(float(t) * 1e9)
    raise ValueError(f"not a time: {t!r}")


def field(msg: Any, path: str) -> Any:
    """``msg.a.b.c`` for ``path = "a.b.c"``; a missing field names what there is."""
    cur = msg
    for part in path.split("."):
        if not hasattr(cur, part):
            have = sorted(k for k in getattr(cur, "__dataclass_fields__", {}))
            raise SourceError(
                f"message has no field {path!r} (at {part!r}; fields there: {have})",
                hint="fix the field path in the profile's localisation.fields (zjhvo inspect "
                "lists the fields)",
            )
        cur = getattr(cur, part)
    return cur


def _arr(msg: Any, *names: str) -> np.ndarray:
    for n in names:
        if hasattr(msg, n):
            return np.asarray(getattr(msg, n), dtype=np.float64)
    raise SourceError(f"CameraInfo has none of the fields {names}")


@dataclass(frozen=True, slots=True)
class ImageMsg:
    """``data``: the encoded bytes (``codec`` ``"jpeg"``/``"png"``), or ``None`` for raw pixels,
    which are in ``raw`` (the deserialised ``sensor_msgs/Image``)."""

    stamp_ns: int
    frame_id: str
    codec: str
    data: bytes | None
    raw: Any = None


def compressed_codec(fmt: str) -> str:
    """The codec a CompressedImage's ``format`` names (``"jpeg"``, ``"bgr8; png compressed"``...)."""
    f = fmt.lower()
    if "png" in f:
        return "png"
    if "jpeg" in f or "jpg" in f or not f.strip():
        return "jpeg"
    return f.strip()


def image(msg: Any, msgtype: str) -> ImageMsg:
    hdr = msg.header
    if msgtype == RAW_TYPE or hasattr(msg, "encoding") and hasattr(msg, "step"):
        return ImageMsg(stamp_ns(hdr), hdr.frame_id, "raw", None, msg)
    return ImageMsg(stamp_ns(hdr), hdr.frame_id, compressed_codec(msg.format), bytes(msg.data))


def camera_info(msg: Any) -> dict[str, Any]:
    return {
        "frame_id": msg.header.frame_id,
        "width": int(msg.width),
        "height": int(msg.height),
        "K": _arr(msg, "K", "k").reshape(3, 3),
        "D": _arr(msg, "D", "d"),
        "distortion_model": msg.distortion_model,
    }


def transforms(msg: Any) -> list[tuple[str, str, int, tuple, tuple]]:
    """``(parent, child, stamp_ns, xyz, q_xyzw)`` of each transform of a TF message."""
    out = []
    for tr in msg.transforms:
        t, r = tr.transform.translation, tr.transform.rotation
        out.append(
            (
                tr.header.frame_id.lstrip("/"),
                tr.child_frame_id.lstrip("/"),
                stamp_ns(tr.header),
                (t.x, t.y, t.z),
                (r.x, r.y, r.z, r.w),
            )
        )
    return out


@dataclass(frozen=True, slots=True)
class PoseSample:
    stamp_ns: int | None  # None: the message has no stamp field (use the log time)
    xyz: tuple[float, float, float]
    q_xyzw: tuple[float, float, float, float]


def pose(msg: Any, spec: PoseFields) -> PoseSample:
    """The pose a message holds, read through ``spec`` (a 2D pose gives z = 0, roll = pitch = 0).
    The default stamp ``header.stamp`` of a message without a header is its log time (``None``)."""
    if spec.stamp is None or (spec.stamp == "header.stamp" and not hasattr(msg, "header")):
        t = None
    else:
        t = time_ns(field(msg, spec.stamp))
    if spec.position is not None:
        p = field(msg, spec.position)
        o = field(msg, spec.orientation) if spec.orientation else None
        q = (o.x, o.y, o.z, o.w) if o is not None else (0.0, 0.0, 0.0, 1.0)
        return PoseSample(t, (float(p.x), float(p.y), float(p.z)), tuple(map(float, q)))  # type: ignore[arg-type]
    if not (spec.x and spec.y and spec.yaw):  # PoseFields refuses any other set
        raise RuntimeError(f"pose fields without position or x, y, yaw: {spec}")
    yaw = float(field(msg, spec.yaw))
    z = float(field(msg, spec.z)) if spec.z else 0.0
    xyz = (float(field(msg, spec.x)), float(field(msg, spec.y)), z)
    return PoseSample(t, xyz, (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))


def require_type(
    topic: str,
    msgtype: str,
    allowed: set[str] | dict[str, str],
    role: str,
    path: str | Path | None = None,
    override: str | None = None,
) -> None:
    """Raise ``TopicError`` (naming the file, the topic and the override to try) unless ``msgtype``
    is allowed. ``override``: the profile key that points at this topic, e.g. ``cam_left.image_topic``."""
    if msgtype not in allowed:
        hint = (
            f"point the profile at the right topic: --topic {override}=/your/topic"
            if override
            else "point the profile at the right topic"
        )
        hint += "; `zjhvo inspect FILE` lists the topics and proposes a profile"
        raise TopicError(
            f"{role} topic carries {msgtype or 'an unknown type'}, expected one of {sorted(allowed)}",
            path=path,
            topic=topic,
            hint=hint,
        )
