"""Conversion windows (``--start`` / ``--end``) and tf localisation stamps, against a computation
of their own.

The recordings are written here, message by message, with the real writers (``mcap``,
rosbags' ROS1 and ROS2 writers), so every stamp is known: a topic nobody reads logs the very
first message, the localisation starts 0.6 s later (with some samples written out of stamp
order) and the first image 1.5 s after the first message. The rules, as README.md and the
docstrings give them:

- ``--start S`` / ``--end E`` count seconds from the recording's first log time (its first
  message, of any topic) and cut the frames on their (reference camera's) log times, both edges
  inclusive, after synchronisation;
- the localisation samples kept are those inside the kept frames' span of stamps and one either
  side, so that every kept frame interpolates as in the whole recording (linear in position,
  SLERP in rotation, no pose past ``max_gap_s`` or outside the stream);
- ``localisation.stamp: log`` stamps each sample (each transform of a tf message) at its
  message's log time, ``header`` at its own header stamp, and tf localisation reads the
  transform ``tf_parent -> tf_child`` of each message, whatever else the message carries.

Each test reads the recording back with the ``mcap`` / rosbags readers for the first log time,
selects the frames by brute force and interpolates the poses in plain numpy, never through
zjhvo's helpers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zjhvo.conversion.convert import ConvertOptions, convert

T0 = 1_700_000_100_000_000_000  # log time of the recording's first message (/diagnostics)
MS = 1_000_000
LOC_START_NS = 600 * MS  # the first localisation sample's stamp, after T0
LOC_PERIOD_NS = 50 * MS
LOC_LATENCY_NS = 25 * MS  # log time - header stamp of a localisation message
N_LOC = 80
SWAPPED = (9, 17, 23, 37, 45, 51)  # slots whose sample is written after the next one's
CAM_START_NS = 1_500 * MS  # the first image's stamp, after T0
CAM_PERIOD_NS = 100 * MS
CAM_LATENCY_NS = 60 * MS  # the reference camera's log time - stamp, + up to 20 ms of jitter
CAM_B_LOG_NS = 15 * MS  # the second camera logs this much after the reference camera
N_FRAMES = 25
WIDTH, HEIGHT = 32, 16
MAX_GAP_NS = 500 * MS  # the profile's max_gap_s
TF = "tf2_msgs/msg/TFMessage"
LASER_NS = 3 * MS  # base_link -> laser: stamped this much after map -> base_link
LASER_XYZ = (0.2, 0.0, 0.3)
FORMATS = {"mcap": "rec.mcap", "db3": "rec_db3", "bag": "rec.bag"}


def truth_pose(t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``xyz (N, 3)`` and ``yaw (N,)`` of the robot at stamps ``t_ns`` (curved, so that an
    interpolation between other samples gives other values)."""
    t = (np.asarray(t_ns, np.int64) - T0) / 1e9
    xyz = np.stack([0.5 * t + 0.3 * np.sin(1.3 * t), 0.2 * np.cos(0.9 * t) + 0.1 * t, 0 * t], 1)
    return xyz, 0.8 * np.sin(0.7 * t) + 0.2 * t


@dataclass(frozen=True)
class Recording:
    """What was written. Localisation, per write slot ``w`` (in log order): ``loc_header_ns``,
    ``loc_log_ns``, ``loc_xyz``, ``loc_yaw`` (the pose of the sample it carries). Frames: the
    reference camera's stamps and log times, the second camera's log times."""

    path: Path
    fmt: str
    loc: str  # pose | tf
    first_log_ns: int  # read back from the file
    first_image_log_ns: int
    frame_t_ns: np.ndarray
    frame_log_ns: np.ndarray
    cam_b_log_ns: np.ndarray
    loc_header_ns: np.ndarray
    loc_log_ns: np.ndarray
    loc_xyz: np.ndarray
    loc_yaw: np.ndarray
    laser_yaw: np.ndarray  # tf only: base_link -> laser, stamped 3 ms after map -> base_link


class _Messages:
    """Message objects and their bytes for one ROS version (rosbags' built-in stores)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if TF not in self.ts.types:
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
        self.T = self.ts.types

    def serialize(self, msg: object, msgtype: str) -> bytes:
        ser = self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr
        return bytes(ser(msg, msgtype))

    def header(self, t_ns: int, frame: str) -> object:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        kw = {"seq": 0} if self.ros1 else {}
        return self.T["std_msgs/msg/Header"](**kw, stamp=stamp, frame_id=frame)

    def image(self, t_ns: int, frame: str, jpeg: bytes) -> object:
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t_ns, frame), format="jpeg", data=np.frombuffer(jpeg, np.uint8)
        )

    def info(self, t_ns: int, frame: str) -> object:
        k = np.array([20.0, 0, (WIDTH - 1) / 2, 0, 20.0, (HEIGHT - 1) / 2, 0, 0, 1])
        p = np.zeros((3, 4))
        p[:, :3] = k.reshape(3, 3)
        arrs = {"D": np.zeros(5), "K": k, "R": np.eye(3).reshape(-1), "P": p.reshape(-1)}
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_ns, frame),
            height=HEIGHT,
            width=WIDTH,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **{(n if self.ros1 else n.lower()): v for n, v in arrs.items()},
        )

    def transform(self, t_ns: int, parent: str, child: str, xyz, yaw: float) -> object:
        T = self.T
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](
                    x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])
                ),
                rotation=self.quaternion(yaw),
            ),
        )

    def quaternion(self, yaw: float) -> object:
        return self.T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        )

    def pose(self, t_ns: int, xyz, yaw: float) -> object:
        T = self.T
        return T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t_ns, "map"),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](
                    x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])
                ),
                orientation=self.quaternion(yaw),
            ),
        )


def _jpeg(k: int, cam: int) -> bytes:
    img = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    img[:, :, 0] = np.arange(WIDTH, dtype=np.uint8)[None, :] * 7
    img[:, :, 1] = (k * 9 + cam * 40) % 256
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def write_recording(path: Path, fmt: str, loc: str = "pose") -> Recording:
    """Write the recording (see the module docstring) in ``fmt`` (``mcap``: a ROS2 MCAP file,
    ``db3``: a ROS2 bag folder, ``bag``: a ROS1 bag) with its localisation as ``PoseStamped`` on
    /localization (``loc="pose"``) or as tf on /tf (``loc="tf"``)."""
    m = _Messages(ros1=fmt == "bag")
    rng = np.random.default_rng(33)
    ev: list[tuple[int, str, str, object]] = []  # (log_ns, topic, type, message)
    ev.append((T0, "/diagnostics", "std_msgs/msg/String", m.T["std_msgs/msg/String"](data="up")))
    static = [
        m.transform(T0, "base_link", f"cam_{c}_optical", (0.3, 0.05 * s, 0.5), 0.0)
        for c, s in (("a", 1), ("b", -1))
    ]
    ev.append((T0 + 300 * MS, "/tf_static", TF, m.T[TF](transforms=static)))
    # cameras: the reference cam_a, cam_b 1 ms later (within the sync tolerance), logged 15 ms
    # later; every third frame exactly on a localisation sample's stamp, the others 3 ms after
    grid = np.arange(N_FRAMES, dtype=np.int64)
    t_a = T0 + CAM_START_NS + grid * CAM_PERIOD_NS + np.where(grid % 3 == 0, 0, 3 * MS)
    log_a = t_a + CAM_LATENCY_NS + rng.integers(0, 20 * MS, N_FRAMES)
    log_b = log_a + CAM_B_LOG_NS
    for ci, (c, stamps, cam_logs) in enumerate((("a", t_a, log_a), ("b", t_a + MS, log_b))):
        frame = f"cam_{c}_optical"
        ev.append((int(cam_logs[0]) - MS, f"/cam_{c}/camera_info", "sensor_msgs/msg/CameraInfo",
                   m.info(int(stamps[0]), frame)))  # fmt: skip
        for k in range(N_FRAMES):
            msg = m.image(int(stamps[k]), frame, _jpeg(k, ci))
            ev.append(
                (int(cam_logs[k]), f"/cam_{c}/compressed", "sensor_msgs/msg/CompressedImage", msg)
            )
    # localisation: slot w logged at its nominal stamp + latency, carrying sample perm[w]
    nominal = T0 + LOC_START_NS + np.arange(N_LOC, dtype=np.int64) * LOC_PERIOD_NS
    perm = np.arange(N_LOC)
    for w in SWAPPED:
        perm[w], perm[w + 1] = perm[w + 1], perm[w]
    hdr, logs = nominal[perm], nominal + LOC_LATENCY_NS
    xyz, yaw = truth_pose(hdr)
    laser_yaw = 0.3 * np.sin(0.4 * perm)  # a turning mount, by the sample it goes with
    for w in range(N_LOC):
        h, lg = int(hdr[w]), int(logs[w])
        if loc == "pose":
            ev.append((lg, "/localization", "geometry_msgs/msg/PoseStamped",
                       m.pose(h, xyz[w], yaw[w])))  # fmt: skip
            continue
        # the wanted map -> base_link among other transforms, at other places in the message,
        # with other stamps; and now and then a message without it
        trs = [
            m.transform(h, "map", "base_link", xyz[w], yaw[w]),
            m.transform(h + LASER_NS, "base_link", "laser", LASER_XYZ, laser_yaw[w]),
            m.transform(h - 2 * MS, "base_link", "wheel_left", (0.0, 0.15, 0.0), -0.2 * w),
        ]
        trs = trs[w % 3 :] + trs[: w % 3]
        ev.append((lg, "/tf", TF, m.T[TF](transforms=trs)))
        if w % 4 == 1:
            odom = m.transform(h - 7 * MS, "map", "odom", (1.0 + 0.01 * w, -2.0, 0.0), 0.3)
            ev.append((lg + 10 * MS, "/tf", TF, m.T[TF](transforms=[odom])))
    first = ev[0]
    ev = sorted(ev[1:], key=lambda e: e[0])
    # the first message in log time is written last in an MCAP file (files need not be in log
    # order; the recording's start is its earliest log time, not its first record)
    ev = [*ev, first] if fmt == "mcap" else [first, *ev]
    _WRITERS[fmt](path, m, ev)
    return Recording(
        path,
        fmt,
        loc,
        first_log_time(path, fmt),
        int(log_a[0]),
        t_a,
        log_a,
        log_b,
        hdr,
        logs,
        xyz,
        yaw,
        laser_yaw,
    )


def _write_mcap(path: Path, m: _Messages, ev: list) -> None:
    from mcap.writer import CompressionType, Writer

    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test_unplanted_conversion")
        chans: dict[str, int] = {}
        for seq, (log, topic, mt, msg) in enumerate(ev):
            if topic not in chans:
                text, _ = m.ts.generate_msgdef(mt, ros_version=2)
                sid = w.register_schema(name=mt, encoding="ros2msg", data=text.encode())
                chans[topic] = w.register_channel(
                    topic=topic, message_encoding="cdr", schema_id=sid
                )
            w.add_message(
                chans[topic],
                log_time=log,
                data=m.serialize(msg, mt),
                publish_time=log,
                sequence=seq,
            )
        w.finish()


def _write_rosbags(writer: object, m: _Messages, ev: list) -> None:
    with writer:  # type: ignore[attr-defined]
        conns: dict[str, object] = {}
        for log, topic, mt, msg in ev:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, mt, typestore=m.ts)  # type: ignore[attr-defined]
            writer.write(conns[topic], log, m.serialize(msg, mt))  # type: ignore[attr-defined]


def _write_db3(path: Path, m: _Messages, ev: list) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    _write_rosbags(Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3), m, ev)


def _write_bag(path: Path, m: _Messages, ev: list) -> None:
    from rosbags.rosbag1 import Writer

    _write_rosbags(Writer(path), m, ev)


_WRITERS = {"mcap": _write_mcap, "db3": _write_db3, "bag": _write_bag}


def first_log_time(path: Path, fmt: str) -> int:
    """The earliest log time of any message of the recording, read with the ``mcap`` reader or
    rosbags' (every message, not a summary)."""
    if fmt == "mcap":
        from mcap.reader import make_reader

        with path.open("rb") as f:
            return min(msg.log_time for _, _, msg in make_reader(f).iter_messages())
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as r:
        return min(t for _, t, _ in r.messages())


def write_profile(path: Path, loc: str, stamp: str, child: str = "base_link") -> Path:
    """A two-camera profile for these recordings; localisation from ``loc`` (``pose``: the
    /localization topic, ``tf``: ``map -> base_link`` on /tf, or ``base_link -> laser`` for
    ``child="laser"``) stamped by ``stamp``."""
    if loc == "pose":
        lp = {"topic": "/localization", "type": "PoseStamped"}
    else:
        lp = {"topic": "/tf", "type": "tf", "tf_topic": "/tf"}
        lp.update(tf_parent="base_link" if child == "laser" else "map", tf_child=child)
    prof = {
        "name": "unplanted",
        "kind": "bag",
        "cameras": {
            c: {"image_topic": f"/{c}/compressed", "info_topic": f"/{c}/camera_info"}
            for c in ("cam_a", "cam_b")
        },
        "localisation": {**lp, "stamp": stamp, "max_gap_s": MAX_GAP_NS / 1e9},
        "calibration": {"source": "camera_info", "tf_static_topic": "/tf_static"},
        "sync": {"stamp": "header", "tolerance_ms": 10.0, "reorder_window_s": 2.0},
    }
    path.write_text(yaml.safe_dump(prof, sort_keys=False))
    return path


# ---------------------------------------------------------------------- independent computation
def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def interpolate(
    t_src: np.ndarray, xyz: np.ndarray, yaw: np.ndarray, t_query: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(xyz (N, 3), yaw (N,), has (N,))`` at each query, one by one: a sample at the stamp
    itself, else linear / shortest-arc between the nearest samples either side when they lie at
    most ``MAX_GAP_NS`` apart, else none."""
    out_xyz = np.full((len(t_query), 3), np.nan)
    out_yaw = np.full(len(t_query), np.nan)
    has = np.zeros(len(t_query), bool)
    t_src = np.asarray(t_src, np.int64)
    for n, q in enumerate(int(v) for v in t_query):
        same = np.nonzero(t_src == q)[0]
        if same.size:
            out_xyz[n], out_yaw[n], has[n] = xyz[same[0]], yaw[same[0]], True
            continue
        before, after = np.nonzero(t_src < q)[0], np.nonzero(t_src > q)[0]
        if not before.size or not after.size:
            continue
        a = before[np.argmax(t_src[before])]
        b = after[np.argmin(t_src[after])]
        if t_src[b] - t_src[a] > MAX_GAP_NS:
            continue
        f = (q - int(t_src[a])) / (int(t_src[b]) - int(t_src[a]))
        out_xyz[n] = xyz[a] + f * (xyz[b] - xyz[a])
        out_yaw[n] = yaw[a] + f * wrap(yaw[b] - yaw[a])
        has[n] = True
    return out_xyz, out_yaw, has


def in_window(rec: Recording, start_ns: int | None, end_ns: int | None) -> np.ndarray:
    """Brute force: the frames whose reference log time lies in ``[start, end]`` after the
    recording's first log time (a missing edge: no limit)."""
    keep = []
    for k, lg in enumerate(int(v) for v in rec.frame_log_ns):
        after = lg - rec.first_log_ns
        if (start_ns is None or after >= start_ns) and (end_ns is None or after <= end_ns):
            keep.append(k)
    return np.asarray(keep, np.int64)


def samples_kept(t_src: np.ndarray, t_frames: np.ndarray) -> list[int]:
    """The stamps of the samples a window keeps: inside the frames' span, and the nearest one
    before and after it."""
    lo, hi = int(min(t_frames)), int(max(t_frames))
    stamps = sorted(int(t) for t in t_src)
    keep = [t for t in stamps if lo <= t <= hi]
    before = [t for t in stamps if t < lo]
    after = [t for t in stamps if t > hi]
    return sorted(keep + before[-1:] + after[:1])


def stream(
    rec: Recording, stamp: str, child: str = "base_link"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The localisation samples as a converter must read them: each at its header stamp or
    at its message's log time (``child="laser"``: the base_link -> laser transforms)."""
    if child == "laser":
        t = rec.loc_header_ns + LASER_NS if stamp == "header" else rec.loc_log_ns
        return t, np.tile(LASER_XYZ, (t.size, 1)), rec.laser_yaw
    t = rec.loc_header_ns if stamp == "header" else rec.loc_log_ns
    return t, rec.loc_xyz, rec.loc_yaw


# ------------------------------------------------------------------------------------- helpers
def run(
    rec: Recording, out: Path, stamp: str = "header", child: str = "base_link", **window
) -> Path:
    """Convert ``rec`` into ``out`` with the profile for its localisation; the sequence's path."""
    prof = write_profile(out.parent / f"{out.name}.yaml", rec.loc, stamp, child)
    (res,) = convert([rec.path], out, ConvertOptions(profile=str(prof), progress=False, **window))
    assert res.status == "converted", res.error
    return out / (rec.path.stem if rec.path.suffix else rec.path.name)


def frames_of(seq: Path) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in pq.read_table(seq / "frames.parquet").to_pydict().items()}


def assert_poses(fr: dict[str, np.ndarray], t_src, xyz, yaw) -> None:
    """The frames' poses are the interpolation of the samples ``(t_src, xyz, yaw)`` at their
    stamps (every frame has one)."""
    want_xyz, want_yaw, has = interpolate(t_src, xyz, yaw, fr["t_ns"])
    assert has.all(), "the test's recording gives every frame a pose"
    assert fr["has_pose"].tolist() == has.tolist()
    got_xyz = np.stack([fr["x"], fr["y"], fr["z"]], 1)
    err = np.abs(got_xyz - want_xyz).max(axis=1)
    assert err.max() < 1e-7, (
        f"frames {np.nonzero(err >= 1e-7)[0].tolist()} off by up to {err.max():.3g} m"
    )
    assert np.abs(wrap(fr["yaw"] - want_yaw)).max() < 1e-7
    half = want_yaw / 2  # the quaternion, up to its sign
    dot = np.abs(fr["qz"] * np.sin(half) + fr["qw"] * np.cos(half))
    assert np.abs(dot - 1).max() < 1e-9 and np.abs(fr["qx"]).max() < 1e-9


@pytest.fixture(scope="module")
def recs(tmp_path_factory) -> dict[str, Recording]:
    base = tmp_path_factory.mktemp("unplanted_recordings")
    out = {fmt: write_recording(base / name, fmt) for fmt, name in FORMATS.items()}
    out["tf"] = write_recording(base / "rec_tf.mcap", "mcap", "tf")
    return out


def test_the_recordings_are_what_the_tests_need(recs):
    """The premises: the first message is none of the topics read and comes well before the
    first localisation sample and the first image; swapped samples lie near the edges."""
    for rec in recs.values():
        assert rec.first_log_ns == T0
        assert rec.first_image_log_ns - T0 > CAM_START_NS
        assert rec.loc_log_ns[0] - T0 == LOC_START_NS + LOC_LATENCY_NS
        assert np.any(np.diff(rec.loc_header_ns) < 0)


def window_options(start_ns: int | None, end_ns: int | None) -> dict[str, float | None]:
    """``start_s`` / ``end_s`` of edges given in whole nanoseconds after the start."""
    return {
        "start_s": None if start_ns is None else start_ns / 1e9,
        "end_s": None if end_ns is None else end_ns / 1e9,
    }


def check_window(rec: Recording, seq: Path, start_ns: int | None, end_ns: int | None) -> None:
    """The sequence holds exactly the frames of the window (brute force), each with the pose
    the whole localisation gives it, and the samples the rule keeps."""
    kept = in_window(rec, start_ns, end_ns)
    fr = frames_of(seq)
    assert fr["t_ns"].tolist() == rec.frame_t_ns[kept].tolist(), (
        f"kept frames {[int(np.searchsorted(rec.frame_t_ns, t)) for t in fr['t_ns']]}, "
        f"the window [{start_ns}, {end_ns}] ns after the first log time holds {kept.tolist()}"
    )
    assert fr["log_t_ns"].tolist() == rec.frame_log_ns[kept].tolist()
    t_src, xyz, yaw = stream(rec, "header")
    assert_poses(fr, t_src, xyz, yaw)
    poses = np.asarray(pq.read_table(seq / "poses.parquet")["t_ns"]).tolist()
    assert sorted(poses) == samples_kept(t_src, rec.frame_t_ns[kept])
    window = json.loads((seq / "sequence.json").read_text())["source"]["window"]
    assert window["start_ns"] == rec.first_log_ns
    assert window["frames_outside"] == N_FRAMES - kept.size


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_window_counts_from_the_first_log_time_of_any_topic(recs, tmp_path, fmt):
    """Edges exactly on the log times of frames 6 and 17 (counted from the first message, a
    topic nobody reads, 1.5 s before the first image): frames 6..17 are kept, both edges
    inclusive, in each recording format (each reader has its own start)."""
    rec = recs[fmt]
    start_ns = int(rec.frame_log_ns[6]) - rec.first_log_ns
    end_ns = int(rec.frame_log_ns[17]) - rec.first_log_ns
    assert in_window(rec, start_ns, end_ns).tolist() == list(range(6, 18))
    seq = run(rec, tmp_path / "out", **window_options(start_ns, end_ns))
    check_window(rec, seq, start_ns, end_ns)


def test_the_command_line_window_is_the_same(recs, tmp_path):
    """``zjhvo convert REC --start S --end E``: the same frames (S on frame 2's log time, E
    between frames 20 and 21)."""
    from click.testing import CliRunner

    from zjhvo.cli import main

    rec = recs["bag"]
    start_ns = int(rec.frame_log_ns[2]) - rec.first_log_ns
    end_ns = int(rec.frame_log_ns[20] + rec.frame_log_ns[21]) // 2 - rec.first_log_ns
    prof = write_profile(tmp_path / "p.yaml", rec.loc, "header")
    args = ["convert", str(rec.path), "-o", str(tmp_path / "root"), "--profile", str(prof)]
    args += ["--start", repr(start_ns / 1e9), "--end", repr(end_ns / 1e9), "-q"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    check_window(rec, tmp_path / "root" / rec.path.stem, start_ns, end_ns)


def _edge(rec: Recording, spec: tuple[str, int, int] | None) -> int | None:
    """An edge as ``(which log time, frame, ns after it)``: ``a`` the reference camera's, ``b``
    the second camera's, ``s`` plain nanoseconds after the start; ``None``: no edge."""
    if spec is None:
        return None
    which, k, d = spec
    logs = {"a": rec.frame_log_ns, "b": rec.cam_b_log_ns}
    base = 0 if which == "s" else int(logs[which][k]) - rec.first_log_ns
    return base + d


@pytest.mark.parametrize(
    ("start", "end"),
    [
        # frames 3..9: the end between frame 9's two cameras' log times (cut after sync)
        (("a", 3, 0), ("a", 9, 7 * MS)),
        # 10..13: the start halfway after frame 9, the end 1 ns before frame 14
        (("a", 9, 50 * MS), ("a", 14, -1)),
        # 14..16: the start on frame 13's second camera (after its reference camera)
        (("b", 13, 0), ("a", 16, 0)),
        (("a", 17, 0), None),  # 17 to the end
        (None, ("a", 10, -1)),  # the start to 9
        (("s", 0, 0), ("s", 0, 10**10)),  # from 0 s to past the end: every frame
    ],
)
def test_window_edges_keep_the_samples_the_edge_frames_interpolate_between(
    recs, tmp_path, start, end
):
    """The first and last kept frames lie just after / before a localisation sample that was
    written out of stamp order: the samples kept are those inside the frames' span and the
    nearest either side, and every frame's pose is what the whole recording gives it."""
    rec = recs["mcap"]
    start_ns, end_ns = _edge(rec, start), _edge(rec, end)
    seq = run(rec, tmp_path / "out", **window_options(start_ns, end_ns))
    check_window(rec, seq, start_ns, end_ns)


def _edges(rec: Recording) -> st.SearchStrategy[int]:
    """Window edges (ns after the start) on a frame's log time (either camera's) or its stamp,
    or 1 ns around one, before the first frame, past the last, or anywhere."""
    marks = np.concatenate([rec.frame_log_ns, rec.cam_b_log_ns, rec.frame_t_ns])
    logs = sorted(int(v) - rec.first_log_ns for v in marks)
    on = st.sampled_from(logs)
    return st.one_of(
        on,
        st.builds(lambda t, d: max(t + d, 0), on, st.sampled_from([-1, 1])),
        st.integers(0, logs[0]),
        st.integers(logs[-1], logs[-1] + 2 * 10**9),
        st.integers(0, logs[-1] + 10**9),
    )


@pytest.fixture(scope="module")
def window_rec(recs) -> Recording:
    return recs["mcap"]


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_window_edges_match_a_brute_force_selection(window_rec, tmp_path_factory, data):
    """Random windows (edges on frame log times or stamps, 1 ns beside them, before the first
    frame, after the last, missing): the frames kept, their poses and the samples kept are the brute
    force's; a window with no frame is refused, naming the window."""
    rec = window_rec
    edges = _edges(rec)
    start_ns = data.draw(st.none() | edges, "start_ns")
    end_ns = data.draw(st.none() | edges, "end_ns")
    if start_ns is None and end_ns is None:
        start_ns = 0
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        start_ns, end_ns = end_ns, start_ns + (start_ns == end_ns)
    out = tmp_path_factory.mktemp("window")
    prof = write_profile(out / "p.yaml", rec.loc, "header")
    opt = ConvertOptions(profile=str(prof), progress=False, **window_options(start_ns, end_ns))
    (res,) = convert([rec.path], out / "root", opt)
    if in_window(rec, start_ns, end_ns).size == 0:
        assert res.status == "failed" and "no frame in the time window" in str(res.error)
        return
    assert res.status == "converted", res.error
    check_window(rec, out / "root" / rec.path.stem, start_ns, end_ns)


# ---------------------------------------------------------------------- localisation stamps
@pytest.mark.parametrize(
    ("loc", "child", "stamp", "window"),
    [
        ("tf", "base_link", "log", None),
        ("tf", "base_link", "header", None),
        ("tf", "base_link", "log", (("a", 4, 0), ("a", 12, 0))),
        ("tf", "laser", "header", None),
        ("pose", "base_link", "log", None),
    ],
)
def test_localisation_is_stamped_as_the_profile_says(recs, tmp_path, loc, child, stamp, window):
    """tf localisation (map -> base_link among other transforms, in every place of the
    message, with other stamps, and messages without it) stamped at the messages' log times
    (``stamp: log``, 25 ms after the headers, and out of order where the headers are not) or
    at the transforms' own header stamps: the frames' poses are the interpolation of the
    map -> base_link samples at those stamps; with ``tf_parent: base_link``, ``tf_child:
    laser`` the laser's; and a pose topic's with ``stamp: log``."""
    rec = recs["tf"] if loc == "tf" else recs["mcap"]
    t_src, xyz, yaw = stream(rec, stamp, child)
    start_ns = end_ns = None
    if window is not None:
        start_ns, end_ns = _edge(rec, window[0]), _edge(rec, window[1])
    seq = run(rec, tmp_path / "out", stamp, child, **window_options(start_ns, end_ns))
    fr = frames_of(seq)
    kept = in_window(rec, start_ns, end_ns)
    assert fr["t_ns"].tolist() == rec.frame_t_ns[kept].tolist()
    assert_poses(fr, t_src, xyz, yaw)
    poses = pq.read_table(seq / "poses.parquet").to_pydict()
    want = samples_kept(t_src, rec.frame_t_ns[kept]) if window else sorted(t_src.tolist())
    assert sorted(poses["t_ns"]) == want
    # each stored sample is the wanted transform of its stamp
    by_t = {int(t): k for k, t in enumerate(t_src)}
    rows = [by_t[int(t)] for t in poses["t_ns"]]
    got = np.stack([poses["x"], poses["y"], poses["z"]], 1)
    assert np.abs(got - xyz[rows]).max() < 1e-12
    assert np.abs(np.abs(np.asarray(poses["qz"])) - np.abs(np.sin(yaw[rows] / 2))).max() < 1e-12


@pytest.mark.parametrize("comment_bytes", [0, 4096])
def test_the_recordings_definition_budget_counts_each_definitions_whole_cost(comment_bytes):
    """Each stored definition costs its fields, DEFINITION_COST more and one per COMMENT_BYTES
    of its text, against MAX_RECORDING_FIELDS for the recording: the definitions past it (counted
    here) are noted as problems, not parsed."""
    from zjhvo.read.types import (
        COMMENT_BYTES,
        DEFINITION_COST,
        MAX_RECORDING_FIELDS,
        Definition,
        TypeRegistry,
    )

    reg = TypeRegistry("ros1")
    comment = "# " + "x" * max(comment_bytes - 3, 0) + "\n" if comment_bytes else ""
    n = 600
    defs = [Definition(f"zz_test/msg/Small{k}", "msg", comment + "int32 a\n") for k in range(n)]
    for d in defs:
        reg.learn(d)
    cost = 1 + DEFINITION_COST + len(defs[0].text) // COMMENT_BYTES  # one field each
    fits = MAX_RECORDING_FIELDS // cost
    assert fits < n  # the budget, not the count of definitions, stops them
    refused = sorted(int(name.rsplit("Small", 1)[1]) for name in reg.problems)
    assert refused == list(range(fits, n)), (fits, refused[:3])
