"""Recordings of rigs unlike ZJH-VO's, for checking that any rig converts through one road.

``synthesize_other_rig`` writes, with the real rosbags and mcap writers: one to N cameras with
any names, topics and sizes, compressed (JPEG) or raw (``rgb8``, ``mono8``, ``bgr8``,
``bayer_rggb8``, ``mono16``) images, ``CameraInfo`` on topics of their own, a static tf tree in
which every camera hangs off a mount frame (``base_link -> <mount> -> <cam>_optical``), and a
localisation that is either a custom stamped 2D pose (``x, y, theta``) whose type exists only in
the recording (``acme_msgs/msg/Pose2DStamped`` by default), ROS1's ``tf/tfMessage`` on ``/tf``
(``map -> odom -> base_link``), or a standard pose type on any topic.
The truth returned is the same as ``synthesize``'s: frame stamps, poses, the written images.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..calibration import CameraCalibration, RigCalibration
from ..errors import OutputError
from ..geometry import make_T, rotmat_to_quat, se3_inverse
from .record import _WRITERS, T_MAP_ODOM, RigOptions, SyntheticTruth
from .rig import (
    GroundTexture,
    Trajectory,
    default_rig_calibration,
    ground_mask,
    ground_texture,
    make_trajectory,
    render_view,
)

POSE2D_DEF = "std_msgs/Header header\nfloat64 x\nfloat64 y\nfloat64 theta\n"
POSE2D_BARE_DEF = "float64 x\nfloat64 y\nfloat64 theta\n"  # no header: stamped by log time


@dataclass(frozen=True, slots=True)
class OtherCamera:
    """One camera: ``encoding`` ``None`` writes CompressedImage JPEG, ``"png"`` CompressedImage
    PNG, anything else raw Image pixels in that encoding."""

    name: str
    topic: str
    info_topic: str
    encoding: str | None = None
    width: int = 160
    height: int = 100


@dataclass(frozen=True, slots=True)
class OtherRig:
    cameras: tuple[OtherCamera, ...] = (
        OtherCamera("front", "/sensors/front/img/compressed", "/sensors/front/calib"),
    )
    localisation: str = "pose2d"  # pose2d | tfmessage | PoseStamped | Odometry | TransformStamped
    loc_topic: str = "/slam/robot_pose"
    pose2d_type: str = "acme_msgs/msg/Pose2DStamped"
    pose2d_header: bool = True  # False: x, y, theta only, logged at the pose's time
    mount_frame: str = "camera_mount"
    duration_s: float = 3.0
    camera_hz: float = 10.0
    loc_hz: float = 20.0
    seed: int = 7  # turns within the first seconds: yaw and the tf chains are exercised
    jpeg_quality: int = 92
    source_rig: tuple[str, ...] = ("cam_front_left", "cam_front_right", "cam_left", "cam_right")
    extra_topics: dict[str, str] = field(default_factory=dict)  # topic -> std_msgs/String


T_BASE_MOUNT = make_T(np.array([0.25, 0.0, 0.35]), np.array([0.0, 0.0, np.sin(0.05), np.cos(0.05)]))


def _typestore(ros1: bool, rig: OtherRig) -> Any:
    """A fresh store with the custom types registered (never the shared built-in ones)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ts.register(
        get_types_from_msg(POSE2D_DEF if rig.pose2d_header else POSE2D_BARE_DEF, rig.pose2d_type)
    )
    tf_name = "tf/msg/tfMessage" if ros1 else "tf2_msgs/msg/TFMessage"
    if tf_name not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", tf_name))
    return ts


def synthesize_other_rig(path: str | Path, fmt: str, rig: OtherRig | None = None) -> SyntheticTruth:
    """Write the recording (``fmt``: ``ros1``, ``ros2-db3``, ``ros2-mcap``, ``mcap-ros2``,
    ``mcap-ros1``) and return its truth; ``truth.raw`` holds the raw pixels written per camera."""
    rig = rig or OtherRig()
    path = Path(path)
    if path.exists():
        raise OutputError("exists already; choose a new path", path=path)
    ros1 = fmt in ("ros1", "mcap-ros1")
    ts = _typestore(ros1, rig)
    cams = _other_cameras(rig)
    calib = RigCalibration(tuple(cams), source="synthetic other rig")
    traj = make_trajectory(rig.duration_s + 1.0, seed=rig.seed, radius_m=8.0)
    tex = ground_texture(22.0, 0.02, rig.seed)
    period = round(1e9 / rig.camera_hz)
    n = int(rig.duration_s * rig.camera_hz)
    cam_t = traj.t0_ns + np.arange(n, dtype=np.int64) * period + 1_000_000
    T_true = traj.T_map_ego(cam_t)
    truth = SyntheticTruth(path, fmt, calib, traj, cam_t, T_true)
    truth.jpegs = {c.name: [] for c in cams}
    truth.jpeg_sha256 = {c.name: [] for c in cams}
    truth.raw = {c.name: [] for c in cams}  # type: ignore[attr-defined]
    truth.n_camera_frames = n
    tf_type = (
        "tf/msg/tfMessage" if ros1 and rig.localisation == "tfmessage" else "tf2_msgs/msg/TFMessage"
    )
    if ros1 and "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    lp = round(1e9 / rig.loc_hz)
    msgs = _OtherMessages(ts.types, ros1, rig, truth, tf_type, lp)
    loc_topic = "/tf" if rig.localisation == "tfmessage" else rig.loc_topic
    topics = _other_topics(rig, tf_type, loc_topic)
    events: list[tuple[int, str, Any]] = [
        (traj.t0_ns, "/tf_static", _static_tf(msgs, rig, cams, traj.t0_ns))
    ]
    events += _other_camera_events(rig, cams, tex, cam_t, T_true)
    loc_t = traj.t0_ns + np.arange(int(rig.duration_s * rig.loc_hz) + 1, dtype=np.int64) * lp
    events += _other_loc_events(rig, traj, loc_t, loc_topic)
    for t in rig.extra_topics:
        events.append((traj.t0_ns, t, ts.types["std_msgs/msg/String"](data=rig.extra_topics[t])))
    events.sort(key=lambda e: e[0])
    truth.loc_t_ns = loc_t

    def ser(topic: str, obj: Any) -> bytes:
        mt = topics[topic]
        return bytes(ts.serialize_ros1(obj, mt) if ros1 else ts.serialize_cdr(obj, mt))

    # the writers of ``record`` (rosbags for bags, mcap for .mcap), one event (log, topic, -, p) each
    written = RigOptions(compression="zstd" if fmt.startswith("mcap") else "none")
    _WRITERS[fmt](
        path,
        written,
        topics,
        [(log, t, None, p) for log, t, p in events],
        lambda t, _kind, p: ser(t, msgs.build(p)),
        ts,
    )
    return truth


def _other_cameras(rig: OtherRig) -> list[CameraCalibration]:
    """The rig's cameras: ZJH-VO's, resized and renamed, in turn."""
    base = default_rig_calibration(320, 200)
    cams = []
    for k, oc in enumerate(rig.cameras):
        src = base[rig.source_rig[k % len(rig.source_rig)]].resized(oc.width, oc.height)
        cams.append(replace(src, name=oc.name))
    return cams


def _other_topics(rig: OtherRig, tf_type: str, loc_topic: str) -> dict[str, str]:
    """The message type of every topic written, by topic, in the order of their connections."""
    topics: dict[str, str] = {"/tf_static": "tf2_msgs/msg/TFMessage"}
    for oc in rig.cameras:
        topics[oc.topic] = (
            "sensor_msgs/msg/CompressedImage"
            if oc.encoding in (None, "png")
            else "sensor_msgs/msg/Image"
        )
        topics[oc.info_topic] = "sensor_msgs/msg/CameraInfo"
    loc_types = {
        "pose2d": rig.pose2d_type,
        "tfmessage": tf_type,
        "PoseStamped": "geometry_msgs/msg/PoseStamped",
        "Odometry": "nav_msgs/msg/Odometry",
        "TransformStamped": "geometry_msgs/msg/TransformStamped",
    }
    topics[loc_topic] = loc_types[rig.localisation]
    for t in rig.extra_topics:
        topics[t] = "std_msgs/msg/String"
    return topics


def _static_tf(
    msgs: _OtherMessages, rig: OtherRig, cams: list[CameraCalibration], t0_ns: int
) -> Any:
    """The /tf_static message: ``base_link -> <mount>`` and ``<mount> -> <cam>_optical``."""
    statics = [msgs.transform(t0_ns, "base_link", rig.mount_frame, T_BASE_MOUNT)]
    for c in cams:
        T_mount_cam = se3_inverse(T_BASE_MOUNT) @ c.T_ego_cam
        statics.append(msgs.transform(t0_ns, rig.mount_frame, f"{c.name}_optical", T_mount_cam))
    return msgs.T["tf2_msgs/msg/TFMessage"](transforms=statics)


def _other_camera_events(
    rig: OtherRig,
    cams: list[CameraCalibration],
    tex: GroundTexture,
    cam_t: np.ndarray,
    T_true: np.ndarray,
) -> list[tuple[int, str, Any]]:
    """The (log_ns, topic, payload) of every image (rendered now) and every fifth CameraInfo."""
    events: list[tuple[int, str, Any]] = []
    masks = {c.name: ground_mask(c) for c in cams}
    for k in range(len(cam_t)):
        for oc, c in zip(rig.cameras, cams, strict=True):
            stamp = int(cam_t[k])
            log = stamp + 15_000_000
            bgr = render_view(tex, c, T_true[k], masks[c.name])
            events.append((log, oc.topic, (k, oc, c, stamp, bgr)))
            if k % 5 == 0:
                events.append((log, oc.info_topic, ("info", c, stamp)))
    return events


def _other_loc_events(
    rig: OtherRig, traj: Trajectory, loc_t: np.ndarray, loc_topic: str
) -> list[tuple[int, str, Any]]:
    """The (log_ns, topic, payload) of every localisation sample at ``loc_t``."""
    x, y, yaw = traj.planar_at(loc_t)
    delay = 5_000_000 if rig.pose2d_header or rig.localisation != "pose2d" else 0
    return [
        (int(tl) + delay, loc_topic, ("loc", int(tl), xi, yi, th))
        for tl, xi, yi, th in zip(loc_t, x, y, yaw, strict=True)
    ]


@dataclass(frozen=True, slots=True)
class _OtherMessages:
    """Builds the recording's messages from the payloads of its events (``T``: the store's types;
    images are encoded here, and noted in ``truth``)."""

    T: Any
    ros1: bool
    rig: OtherRig
    truth: SyntheticTruth
    tf_type: str
    lp: int  # the localisation period, ns

    def header(self, t_ns: int, frame: str) -> Any:
        """A ``std_msgs/Header`` at ``t_ns`` in ``frame``."""
        T = self.T
        stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if self.ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def transform(self, t_ns: int, parent: str, child: str, M: np.ndarray) -> Any:
        """A ``TransformStamped`` of ``child`` in ``parent`` (``M``: 4x4)."""
        T = self.T
        q = rotmat_to_quat(M[:3, :3])
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    def build(self, p: Any) -> Any:
        """The message of one event's payload (a message already built is returned as is)."""
        if not isinstance(p, tuple):
            return p
        if p[0] == "info":
            return self.camera_info(*p[1:])
        if p[0] == "loc":
            return self.localisation(*p[1:])
        return self.image(*p)

    def camera_info(self, c: CameraCalibration, stamp: int) -> Any:
        """Camera ``c``'s ``CameraInfo`` at ``stamp``."""
        T = self.T
        P = np.zeros((3, 4))
        P[:, :3] = c.K
        kw = dict(
            header=self.header(stamp, f"{c.name}_optical"),
            height=c.height,
            width=c.width,
            distortion_model=c.distortion_model,
            binning_x=0,
            binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )
        arrs = {
            "D": np.array(c.D, float),
            "K": c.K.reshape(-1).copy(),
            "R": np.eye(3).reshape(-1),
            "P": P.reshape(-1),
        }
        kw.update({(a if self.ros1 else a.lower()): v for a, v in arrs.items()})
        return T["sensor_msgs/msg/CameraInfo"](**kw)

    def localisation(self, t: int, xi: float, yi: float, th: float) -> Any:
        """The localisation message of the planar pose ``xi, yi, th`` at ``t`` (the rig's type)."""
        T, rig = self.T, self.rig
        if rig.localisation == "pose2d" and not rig.pose2d_header:
            return T[rig.pose2d_type](x=xi, y=yi, theta=th)
        if rig.localisation == "pose2d":
            return T[rig.pose2d_type](header=self.header(t, "map"), x=xi, y=yi, theta=th)
        q = np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)])
        M = make_T(np.array([xi, yi, 0.0]), q)
        if rig.localisation == "tfmessage":
            trs = [self.transform(t, "odom", "base_link", se3_inverse(T_MAP_ODOM) @ M)]
            if (t // self.lp) % 4 == 0:
                trs.append(self.transform(t, "map", "odom", T_MAP_ODOM))
            return T[self.tf_type](transforms=trs)
        if rig.localisation == "TransformStamped":
            return self.transform(t, "map", "base_link", M)
        return self.pose(t, xi, yi, q)

    def pose(self, t: int, xi: float, yi: float, q: np.ndarray) -> Any:
        """A ``PoseStamped`` or ``Odometry`` (the rig's localisation) in ``map`` at ``t``."""
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=xi, y=yi, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        if self.rig.localisation == "PoseStamped":
            return T["geometry_msgs/msg/PoseStamped"](header=self.header(t, "map"), pose=pose)
        cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        tw = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
            ),
            covariance=np.zeros(36),
        )
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, "map"), child_frame_id="base_link", pose=cov, twist=tw
        )

    def image(
        self, k: int, oc: OtherCamera, c: CameraCalibration, stamp: int, bgr: np.ndarray
    ) -> Any:
        """Frame ``k``'s image of camera ``oc``: JPEG or PNG compressed, else raw pixels."""
        T, truth = self.T, self.truth
        hdr = self.header(stamp, f"{c.name}_optical")
        if oc.encoding in (None, "png"):
            if oc.encoding == "png":
                ok, buf = cv2.imencode(".png", bgr)
            else:
                ok, buf = cv2.imencode(
                    ".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.rig.jpeg_quality]
                )
            data = buf.tobytes()
            truth.jpegs[c.name].append(data)
            truth.jpeg_sha256[c.name].append(hashlib.sha256(data).hexdigest())
            return T["sensor_msgs/msg/CompressedImage"](
                header=hdr,
                format="bgr8; png compressed" if oc.encoding == "png" else "jpeg",
                data=np.frombuffer(data, np.uint8),
            )
        px, step = _raw_pixels(bgr, oc.encoding)
        truth.raw[c.name].append(_reference_view(bgr, oc.encoding))  # type: ignore[attr-defined]
        return T["sensor_msgs/msg/Image"](
            header=hdr,
            height=c.height,
            width=c.width,
            encoding=oc.encoding,
            is_bigendian=0,
            step=step,
            data=px,
        )


def _raw_pixels(bgr: np.ndarray, encoding: str) -> tuple[np.ndarray, int]:
    """The bytes of an Image message in ``encoding`` (rows padded by 4 bytes, as some drivers do)."""
    h, w = bgr.shape[:2]
    if encoding == "rgb8":
        px = bgr[..., ::-1]
    elif encoding == "bgr8":
        px = bgr
    elif encoding == "mono8":
        px = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    elif encoding == "mono16":
        px = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.uint16) * 257
    elif encoding == "bayer_rggb8":
        px = np.zeros((h, w), np.uint8)
        px[0::2, 0::2] = bgr[0::2, 0::2, 2]
        px[0::2, 1::2] = bgr[0::2, 1::2, 1]
        px[1::2, 0::2] = bgr[1::2, 0::2, 1]
        px[1::2, 1::2] = bgr[1::2, 1::2, 0]
    else:
        raise ValueError(f"no writer for {encoding}")
    rows = np.ascontiguousarray(px).view(np.uint8).reshape(h, -1)
    pad = np.zeros((h, 4), np.uint8)
    out = np.concatenate([rows, pad], axis=1)
    return out.reshape(-1), out.shape[1]


def _reference_view(bgr: np.ndarray, encoding: str) -> np.ndarray:
    """What a reader should get back as BGR uint8 (mono as grey in three channels)."""
    if encoding in ("mono8", "mono16"):
        g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        return cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    return bgr.copy()
