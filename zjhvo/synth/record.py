"""Write synthetic recordings with the real writers of rosbags and mcap, plus a release tree.

``synthesize`` returns the ground truth of what it wrote (frame stamps, true poses, the exact
JPEG bytes) so tests can compare a conversion against it, and can inject the faults users meet in
practice (``Faults``).
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from ..calibration import RigCalibration
from ..errors import OutputError
from ..geometry import rotmat_to_quat
from .rig import (
    GroundTexture,
    Trajectory,
    default_rig_calibration,
    ground_mask,
    ground_texture,
    make_trajectory,
    render_view,
)

FORMATS = ("ros1", "ros2-db3", "ros2-mcap", "mcap-ros2", "mcap-ros1")

IMAGE_T = "sensor_msgs/msg/CompressedImage"
INFO_T = "sensor_msgs/msg/CameraInfo"
TF_T = "tf2_msgs/msg/TFMessage"
LOC_TYPES = {
    "PoseStamped": "geometry_msgs/msg/PoseStamped",
    "PoseWithCovarianceStamped": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "Odometry": "nav_msgs/msg/Odometry",
    "tf": TF_T,
    "tf_odom": TF_T,  # map -> odom (constant, 2 Hz) and odom -> base_link (every sample)
}
T_MAP_ODOM = np.array(
    [
        [np.cos(0.3), -np.sin(0.3), 0, 1.0],
        [np.sin(0.3), np.cos(0.3), 0, -2.0],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
    ]
)


@dataclass(frozen=True, slots=True)
class RigOptions:
    """Size and rates of a synthetic recording."""

    duration_s: float = 20.0
    width: int = 384
    height: int = 240
    camera_hz: float = 15.0
    loc_hz: float = 20.0
    jpeg_quality: int = 90
    seed: int = 0
    camera_skew_ns: int = 200_000  # hardware sync jitter between the four cameras
    radius_m: float = 12.0
    compression: str = "none"  # ros1: none|bz2|lz4; ros2: none|file|message; mcap: zstd|lz4|none
    mcap_index: bool = True
    chunk_kb: int = 1024  # ROS1 chunk size (rosbags' default: 1 MiB)
    keep_images: bool = True


@dataclass(frozen=True, slots=True)
class Faults:
    """Damage to inject. Frame indices refer to the camera frame grid (0..)."""

    corrupt_jpeg: tuple[int, ...] = ()  # frames whose cam_left JPEG is cut in half
    # frames whose cam_left JPEG is followed by more zero bytes than any image of its size holds
    padded_jpeg: tuple[int, ...] = ()
    duplicate_frames: tuple[int, ...] = ()  # frames whose cam_front_left message is written twice
    missing_camera: str | None = None  # a camera whose topic is never written
    no_localisation: bool = False
    loc_gap_s: tuple[float, float] | None = None  # (start offset s, length s) without localisation
    loc_shuffle: int = 0  # adjacent localisation messages swapped (header stamps out of order)
    nan_pose: tuple[int, ...] = ()  # localisation sample indices with a NaN x
    zero_quat: tuple[int, ...] = ()  # localisation sample indices with q = 0
    # localisation samples written a second time right after, with the same header stamp and a
    # pose 1 m to the side (a converter keeps the first of a stamp)
    loc_repeat: tuple[int, ...] = ()
    loc_type: str = (
        "PoseStamped"  # PoseStamped | PoseWithCovarianceStamped | Odometry | tf | tf_odom
    )
    loc_msgtype_override: str | None = (
        None  # write this (unsupported) type on the localisation topic
    )
    drop_frames: tuple[int, ...] = ()  # frames whose cam_right message is missing (incomplete)
    no_camera_info: bool = False  # no CameraInfo topics at all
    no_tf_static: bool = False  # no /tf_static


def _damaged(jpeg: bytes, k: int, faults: Faults, cam: Any) -> bytes:
    """Frame ``k``'s JPEG as ``faults`` damage it: padded past ``8 w h + 1 MiB`` bytes (a sound
    header, more bytes than any image of its size), else cut in half."""
    if k in faults.padded_jpeg:
        return jpeg + bytes(8 * cam.width * cam.height + (2 << 20))
    return jpeg[: len(jpeg) // 2]


@dataclass
class SyntheticTruth:
    """What was written: the frames a correct converter must keep, with their true poses."""

    path: Path
    fmt: str
    calibration: RigCalibration
    trajectory: Trajectory
    frame_t_ns: np.ndarray  # (N,) reference camera stamps of the frames a converter must keep
    T_map_ego: np.ndarray  # (N, 4, 4) true poses at those stamps
    jpegs: dict[str, list[bytes]] = field(default_factory=dict)  # per camera, per kept frame
    jpeg_sha256: dict[str, list[str]] = field(default_factory=dict)
    n_camera_frames: int = 0
    loc_t_ns: np.ndarray | None = None
    expected_drops: dict[str, int] = field(default_factory=dict)
    bytes_written: int = 0


def _stores() -> tuple[Any, Any]:
    from ..read.types import builtin_store

    return builtin_store("ros1"), builtin_store("cdr")


class _MsgFactory:
    """Builds rosbags message objects for one ROS version."""

    def __init__(self, ts: Any, ros1: bool) -> None:
        self.ts, self.ros1 = ts, ros1
        T = ts.types
        self.Time, self.Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(self, t_ns: int, frame_id: str) -> Any:
        stamp = self.Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if self.ros1:
            return self.Header(seq=0, stamp=stamp, frame_id=frame_id)
        return self.Header(stamp=stamp, frame_id=frame_id)

    def image(self, t_ns: int, frame_id: str, data: bytes) -> Any:
        return self.ts.types[IMAGE_T](
            header=self.header(t_ns, frame_id),
            format="jpeg",
            data=np.frombuffer(data, dtype=np.uint8),
        )

    def camera_info(self, t_ns: int, frame_id: str, cam: Any) -> Any:
        T = self.ts.types
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        p = np.zeros((3, 4))
        p[:, :3] = cam.K
        kw = dict(
            header=self.header(t_ns, frame_id),
            height=cam.height,
            width=cam.width,
            distortion_model=cam.distortion_model,
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        arrs = {
            "D": np.array(cam.D, float),
            "K": cam.K.reshape(-1).copy(),
            "R": np.eye(3).reshape(-1),
            "P": p.reshape(-1),
        }
        kw.update({(k if self.ros1 else k.lower()): v for k, v in arrs.items()})
        return T[INFO_T](**kw)

    def transform(self, t_ns: int, parent: str, child: str, T44: np.ndarray) -> Any:
        T = self.ts.types
        q = rotmat_to_quat(T44[:3, :3])
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=T44[0, 3], y=T44[1, 3], z=T44[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent), child_frame_id=child, transform=tr
        )

    def tf(self, transforms: list[Any]) -> Any:
        return self.ts.types[TF_T](transforms=transforms)

    def pose(self, kind: str, t_ns: int, xyz: np.ndarray, q: np.ndarray) -> Any:
        T = self.ts.types
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        hdr = self.header(t_ns, "map")
        if kind == "PoseStamped":
            return T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose)
        cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        if kind == "PoseWithCovarianceStamped":
            return T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=hdr, pose=cov)
        tw = T["geometry_msgs/msg/Twist"](
            linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
            angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
        )
        twc = T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=np.zeros(36))
        return T["nav_msgs/msg/Odometry"](
            header=hdr, child_frame_id="base_link", pose=cov, twist=twc
        )

    def string(self, text: str) -> Any:
        return self.ts.types["std_msgs/msg/String"](data=text)


def _events(
    opts: RigOptions,
    faults: Faults,
    rig: RigCalibration,
    traj: Trajectory,
    tex: GroundTexture,
    truth: SyntheticTruth,
) -> list[tuple[int, str, str, Any]]:
    """Build the (log_ns, topic, kind, payload) list of everything to write, in log order.

    Images are rendered lazily at write time (payload is a callable), so memory stays small.
    """
    period = round(1e9 / opts.camera_hz)
    n = int(opts.duration_s * opts.camera_hz)
    t0 = traj.t0_ns
    masks = {c.name: ground_mask(c) for c in rig.cameras}
    cam_t = t0 + np.arange(n, dtype=np.int64) * period + 1_000_000  # start 1 ms after the path
    T_true = traj.T_map_ego(cam_t)
    ev, kept = _camera_events(opts, faults, rig, cam_t, T_true)
    # tf_static once, at the start
    ev.append((t0, "/tf_static", "tf_static", None))
    # localisation
    loc_ev, loc_t_ns = _localisation_events(opts, faults, traj)
    ev += loc_ev
    if loc_t_ns is not None:
        truth.loc_t_ns = loc_t_ns
    ev.sort(key=lambda e: e[0])
    truth.frame_t_ns = cam_t[kept]
    truth.T_map_ego = T_true[kept]
    truth.n_camera_frames = n
    truth._kept = set(kept)  # type: ignore[attr-defined]
    truth._masks = masks  # type: ignore[attr-defined]
    return ev


def _camera_events(
    opts: RigOptions,
    faults: Faults,
    rig: RigCalibration,
    cam_t: np.ndarray,
    T_true: np.ndarray,
) -> tuple[list[tuple[int, str, str, Any]], list[int]]:
    """The image and CameraInfo events of every frame, and the frames a converter must keep."""
    rng = np.random.default_rng(opts.seed + 7)
    ev: list[tuple[int, str, str, Any]] = []
    kept = []
    for k in range(len(cam_t)):
        skip_frame = False
        for ci, cam in enumerate(rig.cameras):
            name = cam.name
            if faults.missing_camera == name or (name == "cam_right" and k in faults.drop_frames):
                skip_frame = True
                continue
            stamp = int(cam_t[k]) + (
                0 if ci == 0 else int(rng.integers(-opts.camera_skew_ns, opts.camera_skew_ns + 1))
            )
            log = stamp + 20_000_000 + int(rng.integers(0, 15_000_000))
            corrupt = name == "cam_left" and (k in faults.corrupt_jpeg or k in faults.padded_jpeg)
            if corrupt:
                skip_frame = True
            ev += _frame_events(opts, faults, name, (k, ci, stamp, corrupt, T_true[k]), log)
        if not skip_frame:
            kept.append(k)
    return ev, kept


def _frame_events(
    opts: RigOptions, faults: Faults, name: str, image: tuple, log: int
) -> list[tuple[int, str, str, Any]]:
    """One camera's events of one frame: its image (twice if duplicated), maybe its CameraInfo."""
    k, ci, stamp, _, T = image
    ev: list[tuple[int, str, str, Any]] = [(log, f"/{name}/image_raw/compressed", "image", image)]
    if name == "cam_front_left" and k in faults.duplicate_frames:
        ev.append(
            (
                log + 1000,
                f"/{name}/image_raw/compressed",
                "image",
                (k, ci, stamp, False, T),
            )
        )
    if k % max(1, round(opts.camera_hz)) == 0:
        ev.append((log, f"/{name}/camera_info", "info", (stamp, ci)))
    return ev


def _localisation_events(
    opts: RigOptions, faults: Faults, traj: Trajectory
) -> tuple[list[tuple[int, str, str, Any]], np.ndarray | None]:
    """The localisation events and the stamps of the samples written (``None``: none written)."""
    if faults.no_localisation:
        return [], None
    t0 = traj.t0_ns
    lp = round(1e9 / opts.loc_hz)
    m = int(opts.duration_s * opts.loc_hz) + 1
    loc_t = t0 + np.arange(m, dtype=np.int64) * lp
    keep = np.ones(m, bool)
    if faults.loc_gap_s is not None:
        a, b = faults.loc_gap_s
        rel = (loc_t - t0) / 1e9
        keep &= ~((rel >= a) & (rel < a + b))
    loc_idx = np.nonzero(keep)[0]
    x, y, yaw = traj.planar_at(loc_t)
    order = list(loc_idx)
    stamps = [int(loc_t[i]) for i in order]
    logs = [s + 30_000_000 for s in stamps]
    for s in range(faults.loc_shuffle):  # swap header stamps' write order of adjacent samples
        p = 5 + 7 * s
        if p + 1 < len(order):
            order[p], order[p + 1] = order[p + 1], order[p]
    ev: list[tuple[int, str, str, Any]] = []
    for w, i in enumerate(order):
        xyz = np.array([x[i], y[i], 0.0])
        q = np.array([0.0, 0.0, np.sin(yaw[i] / 2), np.cos(yaw[i] / 2)])
        if i in faults.nan_pose:
            xyz[0] = np.nan
        if i in faults.zero_quat:
            q = np.zeros(4)
        topic = "/tf" if faults.loc_type.startswith("tf") else "/localization"
        ev.append((logs[w], topic, "loc", (int(loc_t[i]), xyz, q)))
        if i in faults.loc_repeat:
            ev.append((logs[w] + 1, topic, "loc", (int(loc_t[i]), xyz + [0.0, 1.0, 0.0], q)))
    return ev, loc_t[loc_idx]


def _encode(tex: GroundTexture, cam: Any, T: np.ndarray, mask: np.ndarray, quality: int) -> bytes:
    img = render_view(tex, cam, T, mask)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    return buf.tobytes()


def synthesize(
    path: str | Path,
    fmt: str,
    options: RigOptions | None = None,
    faults: Faults | None = None,
    rig: RigCalibration | None = None,
) -> SyntheticTruth:
    """Write a synthetic recording at ``path`` in ``fmt`` (one of ``FORMATS``) and return its truth.

    ``ros1`` writes a ``.bag``; ``ros2-db3`` and ``ros2-mcap`` write ROS2 bag folders (rosbags);
    ``mcap-ros2`` and ``mcap-ros1`` write single ``.mcap`` files with the ``mcap`` writer.
    """
    opts = options or RigOptions()
    faults = faults or Faults()
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    path = Path(path)
    if path.exists():
        raise OutputError("exists already; choose a new path", path=path)
    rig = rig or default_rig_calibration(opts.width, opts.height)
    traj = make_trajectory(opts.duration_s + 1.0, seed=opts.seed, radius_m=opts.radius_m)
    tex = ground_texture(opts.radius_m + 15.0, 0.02, opts.seed)
    truth = SyntheticTruth(path, fmt, rig, traj, np.zeros(0, np.int64), np.zeros((0, 4, 4)))
    truth.jpegs = {c: [] for c in rig.names}
    truth.jpeg_sha256 = {c: [] for c in rig.names}
    events = _events(opts, faults, rig, traj, tex, truth)
    ros1 = fmt in ("ros1", "mcap-ros1")
    ts1, ts2 = _stores()
    fac = _MsgFactory(ts1 if ros1 else ts2, ros1)
    topics = _topics(rig, faults)
    kept = truth._kept  # type: ignore[attr-defined]
    masks = truth._masks  # type: ignore[attr-defined]
    payload = _Payloads(opts, faults, rig, traj, tex, truth, fac, kept, masks)
    writer = _WRITERS[fmt]
    writer(path, opts, topics, events, payload, fac.ts)
    return truth


def _topics(rig: RigCalibration, faults: Faults) -> dict[str, str]:
    """The message type of every topic written, by topic, in the order of their connections."""
    loc_type = LOC_TYPES[faults.loc_type]
    loc_topic = "/tf" if faults.loc_type.startswith("tf") else "/localization"
    topics: dict[str, str] = {} if faults.no_tf_static else {"/tf_static": TF_T}
    for cam in rig.names:
        if cam != faults.missing_camera:
            topics[f"/{cam}/image_raw/compressed"] = IMAGE_T
            if not faults.no_camera_info:
                topics[f"/{cam}/camera_info"] = INFO_T
    if not faults.no_localisation:
        topics[loc_topic] = faults.loc_msgtype_override or loc_type
    return topics


@dataclass(frozen=True, slots=True)
class _Payloads:
    """Serializes the events of ``_events``, noting the kept frames' JPEGs in ``truth``."""

    opts: RigOptions
    faults: Faults
    rig: RigCalibration
    traj: Trajectory
    tex: GroundTexture
    truth: SyntheticTruth
    fac: _MsgFactory
    kept: set[int]
    masks: dict[str, np.ndarray]
    written_first: set[tuple[int, int]] = field(default_factory=set)

    def __call__(self, topic: str, kind: str, p: Any) -> bytes:
        """The serialized message of one event."""
        if kind == "image":
            return self._image(*p)
        if kind == "info":
            return self._info(*p)
        if kind == "tf_static":
            return self._tf_static()
        return self._localisation(*p)

    def _serialize(self, obj: Any, msgtype: str) -> bytes:
        """``obj`` serialized for the recording's ROS version."""
        ts = self.fac.ts
        return bytes(
            ts.serialize_ros1(obj, msgtype) if self.fac.ros1 else ts.serialize_cdr(obj, msgtype)
        )

    def _image(self, k: int, ci: int, stamp: int, corrupt: bool, T: np.ndarray) -> bytes:
        """Frame ``k``'s CompressedImage of camera ``ci`` (damaged if ``corrupt``)."""
        opts, truth = self.opts, self.truth
        cam = self.rig.cameras[ci]
        data = _encode(self.tex, cam, T, self.masks[cam.name], opts.jpeg_quality)
        if corrupt:
            data = _damaged(data, k, self.faults, cam)
        elif k in self.kept and (k, ci) not in self.written_first:
            self.written_first.add((k, ci))
            truth.jpeg_sha256[cam.name].append(hashlib.sha256(data).hexdigest())
            if opts.keep_images:
                truth.jpegs[cam.name].append(data)
        truth.bytes_written += len(data)
        return self._serialize(self.fac.image(stamp, f"{cam.name}_optical_frame", data), IMAGE_T)

    def _info(self, stamp: int, ci: int) -> bytes:
        """Camera ``ci``'s CameraInfo."""
        cam = self.rig.cameras[ci]
        return self._serialize(
            self.fac.camera_info(stamp, f"{cam.name}_optical_frame", cam), INFO_T
        )

    def _tf_static(self) -> bytes:
        """The /tf_static message: ``base_link`` to every camera's optical frame."""
        trs = [
            self.fac.transform(self.traj.t0_ns, "base_link", f"{c.name}_optical_frame", c.T_ego_cam)
            for c in self.rig.cameras
        ]
        return self._serialize(self.fac.tf(trs), TF_T)

    def _localisation(self, stamp: int, xyz: np.ndarray, q: np.ndarray) -> bytes:
        """One localisation sample in the message type that ``faults`` asks for."""
        faults, fac = self.faults, self.fac
        if faults.loc_msgtype_override:
            return self._serialize(fac.string("not a pose"), faults.loc_msgtype_override)
        if faults.loc_type == "tf_odom":
            from ..geometry import make_T, se3_inverse

            T_ob = se3_inverse(T_MAP_ODOM) @ make_T(xyz, q)
            trs = [fac.transform(stamp, "odom", "base_link", T_ob)]
            if (stamp // 50_000_000) % 10 == 0:
                trs.append(fac.transform(stamp, "map", "odom", T_MAP_ODOM))
            return self._serialize(fac.tf(trs), TF_T)
        if faults.loc_type == "tf":
            tr = fac.transform(stamp, "map", "base_link", np.eye(4))
            tv, rv = tr.transform.translation, tr.transform.rotation
            tv.x, tv.y, tv.z = (float(v) for v in xyz)
            rv.x, rv.y, rv.z, rv.w = (float(v) for v in q)  # written as given, zero or not
            return self._serialize(fac.tf([tr]), TF_T)
        return self._serialize(fac.pose(faults.loc_type, stamp, xyz, q), LOC_TYPES[faults.loc_type])


def _write_ros1(
    path: Path, opts: RigOptions, topics: dict[str, str], events: list, payload: Callable, ts: Any
) -> None:
    from rosbags.rosbag1 import Writer

    w = Writer(path)
    w.chunk_threshold = opts.chunk_kb << 10
    if opts.compression in ("bz2", "lz4"):
        w.set_compression(Writer.CompressionFormat[opts.compression.upper()])
    _write_rosbags(w, topics, events, payload, ts)


def _write_rosbags(
    w: Any, topics: dict[str, str], events: list, payload: Callable, ts: Any
) -> None:
    """Open a rosbags writer, add the connections and write every event in log order."""
    with w:
        conns = {t: w.add_connection(t, mt, typestore=ts) for t, mt in topics.items()}
        for log, topic, kind, p in events:
            if topic in conns:
                w.write(conns[topic], log, payload(topic, kind, p))


def _write_ros2(
    path: Path,
    opts: RigOptions,
    topics: dict[str, str],
    events: list,
    payload: Callable,
    ts: Any,
    storage: str,
) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    w = Writer(path, version=9, storage_plugin=StoragePlugin[storage])
    if opts.compression in ("file", "message"):
        w.set_compression(CompressionMode[opts.compression.upper()], CompressionFormat.ZSTD)
    _write_rosbags(w, topics, events, payload, ts)


def _write_mcap(
    path: Path,
    opts: RigOptions,
    topics: dict[str, str],
    events: list,
    payload: Callable,
    ts: Any,
    ros1: bool,
) -> None:
    from mcap.writer import CompressionType, IndexType, Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    with path.open("wb") as f:
        w = Writer(
            f,
            chunk_size=1 << 20,
            compression=comp.get(opts.compression, CompressionType.ZSTD),
            index_types=IndexType.ALL if opts.mcap_index else IndexType.NONE,
            use_summary_offsets=opts.mcap_index,
            use_statistics=opts.mcap_index,
        )
        w.start(profile="ros1" if ros1 else "ros2", library="zjhvo-synth")
        chans = {}
        for t, mt in topics.items():
            if ros1:
                text, _ = ts.generate_msgdef(mt)
                name = mt.replace("/msg/", "/")
                sid = w.register_schema(name=name, encoding="ros1msg", data=text.encode())
                chans[t] = w.register_channel(topic=t, message_encoding="ros1", schema_id=sid)
            else:
                text, _ = ts.generate_msgdef(mt, ros_version=2)
                sid = w.register_schema(name=mt, encoding="ros2msg", data=text.encode())
                chans[t] = w.register_channel(topic=t, message_encoding="cdr", schema_id=sid)
        for seq, (log, topic, kind, p) in enumerate(events):
            if topic in chans:
                w.add_message(
                    chans[topic],
                    log_time=log,
                    data=payload(topic, kind, p),
                    publish_time=log,
                    sequence=seq,
                )
        w.finish()


_WRITERS: dict[str, Callable] = {
    "ros1": _write_ros1,
    "ros2-db3": functools.partial(_write_ros2, storage="SQLITE3"),
    "ros2-mcap": functools.partial(_write_ros2, storage="MCAP"),
    "mcap-ros2": functools.partial(_write_mcap, ros1=False),
    "mcap-ros1": functools.partial(_write_mcap, ros1=True),
}


def synthesize_release(
    root: str | Path,
    trajectories: dict[str, RigOptions] | None = None,
    faults: Faults | None = None,
) -> dict[str, SyntheticTruth]:
    """Write a release-style tree ``root/Floor_XX/traj_N/<cam>/<sec>.<usec>.jpg`` + ``tum_gt.txt``
    and ``root/calibration.yaml``; returns the truth per sequence name ``Floor_XX_traj_N``.

    Camera stamps are whole microseconds (the file names carry microseconds).
    """
    root = Path(root)
    faults = faults or Faults()
    trajectories = trajectories or {"Floor_00/traj_1": RigOptions(duration_s=8.0)}
    root.mkdir(parents=True, exist_ok=True)
    out: dict[str, SyntheticTruth] = {}
    rig = None
    for rel, opts in trajectories.items():
        rig = rig or default_rig_calibration(opts.width, opts.height)
        tdir = root / rel
        traj = make_trajectory(opts.duration_s + 1.0, seed=opts.seed, radius_m=opts.radius_m)
        tex = ground_texture(opts.radius_m + 15.0, 0.02, opts.seed)
        period = round(1e9 / opts.camera_hz)
        n = int(opts.duration_s * opts.camera_hz)
        cam_t = traj.t0_ns + np.arange(n, dtype=np.int64) * period + 1_000_000
        cam_t = (cam_t // 1000) * 1000
        T = traj.T_map_ego(cam_t)
        truth = SyntheticTruth(tdir, "release", rig, traj, cam_t, T)
        truth.jpegs = {c: [] for c in rig.names}
        truth.jpeg_sha256 = {c: [] for c in rig.names}
        keep = np.ones(n, bool)
        for cam in rig.cameras:
            (tdir / cam.name).mkdir(parents=True, exist_ok=True)
            mask = ground_mask(cam)
            for k in range(n):
                data = _encode(tex, cam, T[k], mask, opts.jpeg_quality)
                if cam.name == "cam_left" and (k in faults.corrupt_jpeg or k in faults.padded_jpeg):
                    data = _damaged(data, k, faults, cam)
                    keep[k] = False
                sec, usec = divmod(int(cam_t[k]) // 1000, 1_000_000)
                (tdir / cam.name / f"{sec}.{usec:06d}.jpg").write_bytes(data)
                truth.bytes_written += len(data)
                truth.jpeg_sha256[cam.name].append(hashlib.sha256(data).hexdigest())
                if opts.keep_images:
                    truth.jpegs[cam.name].append(data)
        for name in rig.names:
            truth.jpegs[name] = (
                [b for b, k in zip(truth.jpegs[name], keep, strict=False) if k]
                if opts.keep_images
                else []
            )
            truth.jpeg_sha256[name] = [
                h for h, k in zip(truth.jpeg_sha256[name], keep, strict=True) if k
            ]
        truth.frame_t_ns, truth.T_map_ego = cam_t[keep], T[keep]
        lp = round(1e9 / opts.loc_hz)
        loc_t = traj.t0_ns + np.arange(int(opts.duration_s * opts.loc_hz) + 1, dtype=np.int64) * lp
        x, y, yaw = traj.planar_at(loc_t)
        lines = ["# timestamp x y z qx qy qz qw"]
        for t, xi, yi, th in zip(loc_t, x, y, yaw, strict=True):
            sec, nsec = divmod(int(t), 1_000_000_000)
            lines.append(
                f"{sec}.{nsec:09d} {xi:.9f} {yi:.9f} 0.0 0.0 0.0 {np.sin(th / 2):.12f} {np.cos(th / 2):.12f}"
            )
        (tdir / "tum_gt.txt").write_text("\n".join(lines) + "\n")
        truth.loc_t_ns = loc_t
        truth.n_camera_frames = n
        out[rel.replace("/", "_")] = truth
    if rig is None:  # set by the first trajectory; a release has at least one
        raise ValueError("synthesize_release needs at least one trajectory")
    cal: dict[str, Any] = {"image_size": [rig.cameras[0].width, rig.cameras[0].height]}
    for c in rig.cameras:
        q = rotmat_to_quat(c.T_ego_cam[:3, :3])
        cal[c.name] = {
            "camera_matrix": {"rows": 3, "cols": 3, "data": c.K.reshape(-1).tolist()},
            "distortion_coefficients": c.D.tolist(),
            "distortion_model": c.distortion_model,
            "T_base_cam": c.T_ego_cam.tolist(),
            "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
            "translation": c.T_ego_cam[:3, 3].tolist(),
        }
    (root / "calibration.yaml").write_text(yaml.safe_dump(cal, sort_keys=False))
    return out
