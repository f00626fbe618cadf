"""Deserialise the few message types zjhvo uses, from ROS1 or CDR bytes, with rosbags' typestores.

Supported: ``sensor_msgs/msg/CompressedImage``, ``sensor_msgs/msg/CameraInfo``,
``tf2_msgs/msg/TFMessage``, ``geometry_msgs/msg/PoseStamped``,
``geometry_msgs/msg/PoseWithCovarianceStamped``, ``nav_msgs/msg/Odometry``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from ..errors import SourceError, TopicError

IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = {
    "geometry_msgs/msg/PoseStamped": "PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry": "Odometry",
}


@cache
def _store(encoding: str) -> Any:
    """The typestore for ``encoding``; ROS1 Noetic's store lacks tf2_msgs, so we add it."""
    ts = get_typestore(Stores.ROS1_NOETIC if encoding == "ros1" else Stores.ROS2_HUMBLE)
    if TF_TYPE not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_TYPE))
    return ts


def typestore(encoding: str) -> Any:
    """Public access to the typestores used for ``"ros1"`` and ``"cdr"`` messages."""
    return _store(encoding)


def deserialize(data: bytes | memoryview, msgtype: str, encoding: str, topic: str = "") -> Any:
    ts = _store(encoding)
    try:
        if encoding == "ros1":
            return ts.deserialize_ros1(data, msgtype)
        return ts.deserialize_cdr(data, msgtype)
    except Exception as err:
        raise SourceError(
            f"cannot deserialise a {msgtype} message ({type(err).__name__}: {err})",
            where=f"topic {topic}",
            hint="the message bytes are damaged or the type definition differs from the standard one",
        ) from err


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass(frozen=True, slots=True)
class ImageMsg:
    stamp_ns: int
    frame_id: str
    format: str
    data: bytes


@dataclass(frozen=True, slots=True)
class PoseSample:
    stamp_ns: int
    xyz: tuple[float, float, float]
    q_xyzw: tuple[float, float, float, float]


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
        if role.startswith("camera") and "image" in role and msgtype == "sensor_msgs/msg/Image":
            hint += (
                "; raw sensor_msgs/Image is not read yet: record sensor_msgs/CompressedImage (JPEG)"
            )
        raise TopicError(
            f"{role} topic carries {msgtype or 'an unknown type'}, expected one of {sorted(allowed)}",
            path=path,
            where=f"topic {topic}",
            hint=hint,
        )


def decode_image(data: bytes | memoryview, encoding: str, topic: str) -> ImageMsg:
    m = deserialize(data, IMAGE_TYPE, encoding, topic)
    return ImageMsg(stamp_ns(m.header), m.header.frame_id, m.format, m.data.tobytes())


def decode_camera_info(data: bytes | memoryview, encoding: str, topic: str) -> dict[str, Any]:
    m = deserialize(data, INFO_TYPE, encoding, topic)
    k = m.K if encoding == "ros1" else m.k
    d = m.D if encoding == "ros1" else m.d
    return {
        "frame_id": m.header.frame_id,
        "width": int(m.width),
        "height": int(m.height),
        "K": np.asarray(k, dtype=np.float64).reshape(3, 3),
        "D": np.asarray(d, dtype=np.float64),
        "distortion_model": m.distortion_model,
    }


def decode_tf(
    data: bytes | memoryview, encoding: str, topic: str
) -> list[tuple[str, str, int, tuple, tuple]]:
    m = deserialize(data, TF_TYPE, encoding, topic)
    out = []
    for tr in m.transforms:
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


def decode_pose(data: bytes | memoryview, msgtype: str, encoding: str, topic: str) -> PoseSample:
    m = deserialize(data, msgtype, encoding, topic)
    kind = POSE_TYPES[msgtype]
    pose = m.pose if kind == "PoseStamped" else m.pose.pose
    p, o = pose.position, pose.orientation
    return PoseSample(stamp_ns(m.header), (p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
