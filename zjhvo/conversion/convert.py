"""``zjhvo convert``: recordings and release folders -> schema-1 sequences.

Each source becomes one sequence, written under a temporary name and renamed when complete
(``writer.SequenceDraft``). Sources are planned first (``plan``), so a bad argument fails before
any work; then converted one by one or in parallel processes (``--jobs``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import multiprocessing as mp
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .. import layout
from ..calibration import CameraCalibration, RigCalibration, read_release_calibration
from ..errors import CalibrationError, ProfileError, SourceError, TopicError, ZjhvoError
from ..geometry import make_T, se3_inverse
from ..profiles import Profile, load_profile
from ..read import open_recording
from ..read.decode import (
    IMAGE_TYPE,
    INFO_TYPE,
    POSE_TYPES,
    TF_TYPE,
    decode_camera_info,
    decode_image,
    decode_pose,
    decode_tf,
    require_type,
)
from ..read.jpeg import jpeg_size
from ..read.release import ReleaseTrajectory, find_calibration, find_release_trajectories, read_tum
from ..schema import SCHEMA_VERSION
from .poses import PoseStream, TfChain, frame_poses
from .sync import CameraMsg, Frame, FrameSynchronizer
from .writer import ImageStore, SequenceDraft, write_table

log = logging.getLogger(__name__)

BAG_SUFFIXES = (".bag", ".db3", ".mcap")


@dataclass(frozen=True, slots=True)
class ConvertOptions:
    """Options of ``convert``. ``profile=None`` picks ``zjhvo-release`` for release folders and
    ``zjhvo-robot`` for bags. ``overrides`` are ``("SECTION.KEY", "VALUE")`` profile overrides."""

    profile: str | None = None
    calibration: str | None = None
    overrides: tuple[tuple[str, str], ...] = ()
    overwrite: bool = False
    jobs: int = 1
    progress: bool = True
    max_chunk_mb: int = 256  # memory ceiling of one record / decompressed chunk (untrusted files)

    def __post_init__(self) -> None:
        if int(self.jobs) < 1:
            raise ProfileError(f"jobs must be >= 1, got {self.jobs}")
        if int(self.max_chunk_mb) < 1:
            raise ProfileError(f"max_chunk_mb must be >= 1, got {self.max_chunk_mb}")


@dataclass(frozen=True, slots=True)
class Job:
    kind: str  # "bag" or "release"
    path: str
    name: str
    profile: dict[str, Any]
    release_root: str | None = None


@dataclass
class SequenceSummary:
    """What happened to one source."""

    name: str
    source: str
    status: str  # converted | skipped | failed
    frames: int = 0
    frames_with_pose: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    path_length_m: float = 0.0
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------------------- plan
def _resolve_profile(opt: ConvertOptions, kind: str) -> Profile:
    prof = load_profile(opt.profile or ("zjhvo-release" if kind == "release" else "zjhvo-robot"))
    return prof.with_overrides(dict(opt.overrides)) if opt.overrides else prof


def plan(sources: Sequence[str | Path], opt: ConvertOptions) -> list[Job]:
    """Expand sources (files, ROS2 bag folders, release roots, folders of bags) into jobs."""
    jobs: list[Job] = []
    rel_prof = None
    for src in sources:
        p = Path(src).expanduser()
        if not p.exists():
            raise SourceError("no such file or folder", path=p)
        if p.is_dir() and not (p / "metadata.yaml").is_file():
            rel_prof = rel_prof or _resolve_profile(opt, "release")
            if opt.profile is None or rel_prof.kind == "release":
                trajs = find_release_trajectories(p, rel_prof.camera_names)
                if trajs:
                    for t in trajs:
                        rel = t.relative_to(p) if t != p else Path(t.name)
                        name = layout.sanitise_name("_".join(rel.parts) or t.name)
                        jobs.append(Job("release", str(t), name, rel_prof.to_dict(), str(p)))
                    continue
            bags = sorted(
                x
                for x in p.iterdir()
                if (x.is_file() and x.suffix in BAG_SUFFIXES)
                or (x.is_dir() and (x / "metadata.yaml").is_file())
            )
            if not bags:
                raise SourceError(
                    "folder holds no recordings and no release trajectories",
                    path=p,
                    hint="give .bag/.db3/.mcap files, ROS2 bag folders, or a release root "
                    "(Floor_XX/traj_N with tum_gt.txt and camera folders)",
                )
            for b in bags:
                jobs.append(_bag_job(b, opt))
            continue
        if p.is_file() and p.suffix not in BAG_SUFFIXES:
            raise SourceError(
                f"unsupported file type {p.suffix!r}",
                path=p,
                hint="give a ROS1 .bag, ROS2 .db3/.mcap, a ROS2 bag folder or a release folder",
            )
        jobs.append(_bag_job(p, opt))
    names = Counter(j.name for j in jobs)
    clash = [n for n, c in names.items() if c > 1]
    if clash:
        srcs = [j.path for j in jobs if j.name in clash]
        raise SourceError(
            f"several sources map to the same sequence name {clash}: {srcs}",
            hint="rename the files or convert them into separate roots",
        )
    return jobs


def _bag_job(p: Path, opt: ConvertOptions) -> Job:
    prof = _resolve_profile(opt, "bag")
    return Job(
        "bag", str(p), layout.sanitise_name(p.stem if p.is_file() else p.name), prof.to_dict()
    )


# ----------------------------------------------------------------------------- fingerprints
def _fingerprint(files: list[Path], base: Path) -> list[dict[str, Any]]:
    out = []
    for f in files:
        st = f.stat()
        out.append(
            {
                "path": str(f.relative_to(base)) if f != base else f.name,
                "size": st.st_size,
                "mtime_ns": st.st_mtime_ns,
            }
        )
    return out


def _sha256_files(files: list[Path], base: Path) -> str:
    """One digest over several files: sha256 of the sorted ``<sha256>  <relpath>`` lines (or the
    plain file sha256 for a single file)."""
    if len(files) == 1 and files[0] == base:
        return layout.sha256_file(files[0])
    return _tree_digest({str(f.relative_to(base)): layout.sha256_file(f) for f in files})


def _tree_digest(digests: dict[str, str]) -> str:
    """sha256 of the ``<sha256>  <relpath>`` lines, sorted by path."""
    return hashlib.sha256(
        "\n".join(f"{d}  {r}" for r, d in sorted(digests.items())).encode()
    ).hexdigest()


class _Hasher(threading.Thread):
    """Hashes the source in the background while it is being converted (hashlib drops the GIL)."""

    def __init__(self, files: list[Path], base: Path) -> None:
        super().__init__(daemon=True)
        self.files, self.base = files, base
        self.digest: str | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.digest = _sha256_files(self.files, self.base)
        except BaseException as err:  # reported when joined
            self.error = err


def _already_done(
    root: Path, name: str, files: list[Path], base: Path
) -> tuple[bool, dict[str, Any] | None]:
    """(skip?, previous sequence.json): skipped when the source's sha256 is the one recorded."""
    seq = root / name / layout.SEQUENCE_JSON
    if not seq.is_file():
        return False, None
    try:
        prev = json.loads(seq.read_text())
    except json.JSONDecodeError:
        return False, None
    src = prev.get("source", {})
    same_files = src.get("files") == _fingerprint(files, base)
    if same_files and not src.get("sha256"):
        return True, prev
    # size and mtime can be kept by a change (copies with -p, clock skew): the digest decides
    return _sha256_files(files, base) == src.get("sha256"), prev


# ----------------------------------------------------------------------------------- frames
class _FrameSink:
    """Synchronises camera messages, checks each image and appends kept frames to the store."""

    def __init__(
        self, profile: Profile, store: ImageStore, expected: dict[str, tuple[int, int]]
    ) -> None:
        self.cams = profile.camera_names
        self.sync = FrameSynchronizer(
            self.cams, profile.sync.tolerance_ns, profile.sync.reorder_window_ns
        )
        self.store = store
        self.expected = expected  # camera -> (w, h) from calibration when known
        self.first_size: dict[str, tuple[int, int]] = {}
        self.dropped: Counter[str] = Counter()
        self.t_ns: list[int] = []
        self.log_ns: list[int] = []
        self.skew_ns: list[int] = []
        self.per_cam_t: dict[str, list[int]] = {c: [] for c in self.cams}

    def push(self, cam: str, stamp_ns: int, log_ns: int, data: bytes) -> None:
        size = jpeg_size(data)
        bad = "corrupt_jpeg" if isinstance(size, str) else None
        if not bad:
            exp = self.expected.get(cam) or self.first_size.setdefault(cam, size)  # type: ignore[arg-type]
            if size != exp:
                bad = "size_mismatch"
        for fr in self.sync.push(CameraMsg(cam, stamp_ns, log_ns, data, bad)):
            self._emit(fr)

    def finish(self) -> None:
        for fr in self.sync.flush():
            self._emit(fr)
        self.store.close()

    def _emit(self, fr: Frame) -> None:
        self.store.append(
            {c: fr.msgs[c].data for c in self.cams}, {c: fr.msgs[c].stamp_ns for c in self.cams}
        )
        self.t_ns.append(fr.stamp_ns)
        self.log_ns.append(fr.log_ns)
        self.skew_ns.append(fr.skew_ns)

    def drop_counts(self) -> dict[str, int]:
        c = Counter(self.sync.dropped) + self.dropped
        return dict(sorted(c.items()))


# ------------------------------------------------------------------------------ calibration
def _tf_chain(
    edges: dict[tuple[str, str], np.ndarray], parent: str, child: str
) -> np.ndarray | None:
    """``T_parent_child`` through the static tf tree (edges parent->child, walked both ways)."""
    adj: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (a, b), T in edges.items():
        adj.setdefault(a, []).append((b, T))
        adj.setdefault(b, []).append((a, se3_inverse(T)))
    seen = {parent: np.eye(4)}
    todo = [parent]
    while todo:
        cur = todo.pop()
        for nxt, T in adj.get(cur, []):
            if nxt not in seen:
                seen[nxt] = seen[cur] @ T
                todo.append(nxt)
    return seen.get(child)


def _calibration_from_messages(
    profile: Profile,
    infos: dict[str, dict[str, Any]],
    image_frames: dict[str, str],
    edges: dict[tuple[str, str], np.ndarray],
    src: Path,
) -> RigCalibration:
    cams = []
    for cs in profile.cameras:
        info = infos.get(cs.name)
        if info is None:
            raise CalibrationError(
                f"no CameraInfo message for camera {cs.name}",
                path=src,
                where=f"topic {cs.info_topic}",
                hint=f"override the topic (--topic {cs.name}.info_topic=/your/camera_info) "
                "or pass --calibration FILE",
            )
        frame = info["frame_id"].lstrip("/") or image_frames.get(cs.name, "")
        T = _tf_chain(edges, profile.calibration.ego_frame, frame)
        if T is None:
            raise CalibrationError(
                f"no static transform from {profile.calibration.ego_frame!r} to camera frame {frame!r}",
                path=src,
                where=f"topic {profile.calibration.tf_static_topic}",
                hint=f"frames in tf_static: {sorted({f for e in edges for f in e})}; or pass --calibration FILE",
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
            raise CalibrationError(err.problem, path=src, where=f"topic {cs.info_topic}") from err
    return RigCalibration(
        tuple(cams), source=f"{src.name}: CameraInfo + {profile.calibration.tf_static_topic}"
    )


def _check_sizes(rig: RigCalibration, sink: _FrameSink, src: Path) -> None:
    for cam, size in sink.first_size.items():
        c = rig[cam]
        if size != (c.width, c.height):
            raise CalibrationError(
                f"images of {cam} are {size[0]}x{size[1]} but the calibration says {c.width}x{c.height}",
                path=src,
                hint="pass the calibration that belongs to this recording (--calibration FILE)",
            )


# --------------------------------------------------------------------------------- one job
def convert_job(job: Job, root: str | Path, opt: ConvertOptions) -> SequenceSummary:
    """Convert one planned source into ``root/<job.name>``. Raises ``ZjhvoError`` on failure."""
    t_start = time.perf_counter()
    root = Path(root)
    src = Path(job.path)
    profile = Profile.from_dict(job.profile)
    files = _source_files(job)
    base = src if src.is_dir() else src
    skip, prev = (False, None) if opt.overwrite else _already_done(root, job.name, files, base)
    if prev is not None:
        if skip:
            c = prev.get("counts", {})
            return SequenceSummary(
                job.name,
                job.path,
                "skipped",
                frames=c.get("frames", 0),
                frames_with_pose=c.get("frames_with_pose", 0),
                duration_s=prev.get("time_span", {}).get("duration_s", 0.0),
                path_length_m=prev.get("path_length_m", 0.0),
            )
        raise ZjhvoError(
            "a sequence of this name exists, converted from a different source",
            path=root / job.name,
            hint="pass --overwrite to replace it",
        )
    draft = SequenceDraft(root, job.name)
    hasher = _Hasher(files, base) if job.kind == "bag" else None
    try:
        if hasher:
            hasher.start()
        if job.kind == "bag":
            doc = _convert_bag(job, profile, opt, draft)
        else:
            doc = _convert_release(job, profile, opt, draft, files)
        if hasher:
            hasher.join()
            if hasher.error:
                raise SourceError(f"cannot hash the source: {hasher.error}", path=src)
            doc["source"]["sha256"] = hasher.digest
        doc["source"]["files"] = _fingerprint(files, base)
        doc["source"]["size"] = sum(f["size"] for f in doc["source"]["files"])
        draft.write_json(layout.SEQUENCE_JSON, doc)
        draft.publish(overwrite=opt.overwrite)
    except BaseException:
        if hasher and hasher.is_alive():
            hasher.join()
        draft.discard()
        raise
    c = doc["counts"]
    return SequenceSummary(
        job.name,
        job.path,
        "converted",
        frames=c["frames"],
        frames_with_pose=c["frames_with_pose"],
        dropped=c["dropped_frames"],
        duration_s=doc["time_span"]["duration_s"],
        path_length_m=doc["path_length_m"],
        seconds=time.perf_counter() - t_start,
        warnings=doc["warnings"],
    )


def _source_files(job: Job) -> list[Path]:
    p = Path(job.path)
    if job.kind == "release":
        out = sorted(x for x in p.rglob("*") if x.is_file())
        return out
    if p.is_dir():
        return sorted(x for x in p.iterdir() if x.is_file())
    return [p]


def _base_doc(job: Job, profile: Profile, kind: str) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "name": job.name,
        "writer": layout.writer_id(),
        "source": {"kind": kind, "path": str(Path(job.path).resolve())},
        "profile": profile.to_dict(),
        "stamp": profile.sync.stamp,
        "cameras": list(profile.camera_names),
    }


def _finish(
    doc: dict[str, Any],
    draft: SequenceDraft,
    sink: _FrameSink,
    poses: PoseStream,
    rig: RigCalibration,
    profile: Profile,
    src: Path,
    extra_counts: dict[str, Any],
    warnings: list[str],
) -> dict[str, Any]:
    if not sink.t_ns:
        raise SourceError(
            f"no complete four-camera frame could be formed (dropped: {sink.drop_counts()}, "
            f"message events: {dict(sink.sync.messages)})",
            path=src,
            hint="check the camera topics, the sync tolerance (--topic sync.tolerance_ms=...) "
            "and the image data",
        )
    _check_sizes(rig, sink, src)
    t_src, xyz, q = poses.finish()
    if t_src.size == 0:
        raise SourceError(
            f"no valid localisation sample (rejected: {dict(poses.rejected)})",
            path=src,
            where=f"localisation {poses.source}",
        )
    t_frames = np.asarray(sink.t_ns, dtype=np.int64)
    cols = frame_poses(t_src, xyz, q, t_frames, profile.localisation.max_gap_s)
    n = t_frames.size
    frames = {
        "frame": np.arange(n, dtype=np.int32),
        "t_ns": t_frames,
        **cols,
        "log_t_ns": np.asarray(sink.log_ns, np.int64),
        "cam_skew_ns": np.asarray(sink.skew_ns, np.int64),
    }
    write_table(draft.dir / layout.FRAMES, "frames", frames)
    write_table(
        draft.dir / layout.POSES,
        "poses",
        {
            "t_ns": t_src,
            "x": xyz[:, 0],
            "y": xyz[:, 1],
            "z": xyz[:, 2],
            "qx": q[:, 0],
            "qy": q[:, 1],
            "qz": q[:, 2],
            "qw": q[:, 3],
            "source": [poses.source] * t_src.size,
        },
    )
    rig.save(draft.dir / layout.CALIBRATION)
    has = cols["has_pose"]
    p = np.stack([cols["x"], cols["y"], cols["z"]], 1)
    both = has[1:] & has[:-1]
    length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)[both])) if n > 1 else 0.0
    if (~has).any():
        warnings.append(
            f"{int((~has).sum())} of {n} frames have no pose (localisation gap > "
            f"{profile.localisation.max_gap_s} s or outside the localisation stream)"
        )
    doc.update(
        {
            "counts": {
                "frames": n,
                "frames_with_pose": int(has.sum()),
                "frames_without_pose": int((~has).sum()),
                "poses": int(t_src.size),
                "dropped_frames": sink.drop_counts(),
                "message_events": dict(sorted(sink.sync.messages.items())),
                "missing_by_camera": dict(sink.sync.missing_by_camera),
                "poses_rejected": dict(sorted(poses.rejected.items())),
                "poses_out_of_order": poses.out_of_order,
                **extra_counts,
            },
            "time_span": {
                "start_ns": int(t_frames[0]),
                "end_ns": int(t_frames[-1]),
                "duration_s": float((t_frames[-1] - t_frames[0]) / 1e9),
            },
            "cam_skew_ns": {"max": int(max(sink.skew_ns)), "mean": float(np.mean(sink.skew_ns))},
            "path_length_m": length,
            "warnings": warnings + list(rig.warnings),
        }
    )
    return doc


def _convert_bag(
    job: Job, profile: Profile, opt: ConvertOptions, draft: SequenceDraft
) -> dict[str, Any]:
    src = Path(job.path)
    reader = open_recording(src, opt.max_chunk_mb << 20)
    topics = reader.topics()
    no_topic = [c.name for c in profile.cameras if not c.image_topic]
    if no_topic:
        raise ProfileError(
            f"cameras {no_topic} have no image_topic in profile {profile.name!r}",
            path=src,
            hint=" ".join(f"--topic {c}.image_topic=/your/topic" for c in no_topic),
        )
    img_topic: dict[str, str] = {str(c.image_topic): c.name for c in profile.cameras}
    info_topic: dict[str, str] = {c.info_topic: c.name for c in profile.cameras if c.info_topic}
    loc = profile.localisation
    loc_topic = loc.topic or ""
    loc_kind = loc.type
    warnings: list[str] = []
    if topics is not None:
        avail = sorted(topics)
        missing = [(t, cam) for t, cam in img_topic.items() if t not in topics]
        if missing:
            raise _missing_cameras(missing, src, avail)
        for t, cname in img_topic.items():
            require_type(
                t, topics[t], {IMAGE_TYPE}, f"camera {cname} image", src, f"{cname}.image_topic"
            )
        if loc_kind == "auto" and loc_topic not in topics and "/tf" in topics:
            loc_topic, loc_kind = "/tf", "tf"
        if loc_topic not in topics:
            raise TopicError(
                f"localisation topic is missing (topics: {avail})",
                path=src,
                where=f"topic {loc_topic}",
                hint="override it: --topic localisation.topic=/your/topic",
            )
        if loc_kind == "auto":
            require_type(
                loc_topic,
                topics[loc_topic],
                {**POSE_TYPES, TF_TYPE: "tf"},
                "localisation",
                src,
                "localisation.topic",
            )
            loc_kind = "tf" if topics[loc_topic] == TF_TYPE else POSE_TYPES[topics[loc_topic]]
    calib_file = opt.calibration or (
        profile.calibration.file if profile.calibration.source == "file" else None
    )
    rig_file = read_release_calibration(calib_file, profile.camera_names) if calib_file else None
    want = set(img_topic) | {loc_topic}
    if loc_kind in ("auto", "tf"):
        want.add("/tf")
    if rig_file is None:
        want |= set(info_topic) | {profile.calibration.tf_static_topic}
    expected = {c.name: (c.width, c.height) for c in rig_file.cameras} if rig_file else {}
    store = ImageStore(draft.dir / layout.IMAGES, profile.camera_names)
    sink = _FrameSink(profile, store, expected)
    poses = PoseStream(source=loc_topic)
    tf_chain = TfChain(loc.tf_parent, loc.tf_child, "/tf")
    infos: dict[str, dict[str, Any]] = {}
    image_frames: dict[str, str] = {}
    edges: dict[tuple[str, str], np.ndarray] = {}
    seen_types: dict[str, str] = {}
    use_log = profile.sync.stamp == "log"
    counts: Counter[str] = Counter()
    total = reader.message_count(want) if hasattr(reader, "message_count") else None
    bar = tqdm(
        desc=job.name,
        total=total,
        unit="msg",
        disable=not opt.progress,
        leave=False,
        mininterval=0.5,
    )
    try:
        for m in reader.messages(want):
            bar.update()
            if m.topic not in seen_types:
                seen_types[m.topic] = m.msgtype
            cam = img_topic.get(m.topic)
            if cam is not None:
                if m.msgtype != IMAGE_TYPE:
                    require_type(
                        m.topic,
                        m.msgtype,
                        {IMAGE_TYPE},
                        f"camera {cam} image",
                        src,
                        f"{cam}.image_topic",
                    )
                img = decode_image(m.data, m.encoding, m.topic)
                counts["camera_messages"] += 1
                image_frames.setdefault(cam, img.frame_id.lstrip("/"))
                sink.push(cam, m.log_ns if use_log else img.stamp_ns, m.log_ns, img.data)
                continue
            cam = info_topic.get(m.topic)
            if cam is not None and rig_file is None:
                if cam not in infos:
                    require_type(
                        m.topic,
                        m.msgtype,
                        {INFO_TYPE},
                        f"camera {cam} info",
                        src,
                        f"{cam}.info_topic",
                    )
                    infos[cam] = decode_camera_info(m.data, m.encoding, m.topic)
                    expected.setdefault(cam, (infos[cam]["width"], infos[cam]["height"]))
                continue
            if m.topic == profile.calibration.tf_static_topic and rig_file is None:
                for parent, child, _, xyz, q in decode_tf(m.data, m.encoding, m.topic):
                    edges[(parent, child)] = make_T(np.array(xyz), np.array(q))
                continue
            if m.topic == loc_topic or (m.topic == "/tf" and loc_kind in ("auto", "tf")):
                if loc_kind == "auto":
                    require_type(
                        m.topic,
                        m.msgtype,
                        {**POSE_TYPES, TF_TYPE: "tf"},
                        "localisation",
                        src,
                        "localisation.topic",
                    )
                    loc_kind = "tf" if m.msgtype == TF_TYPE else POSE_TYPES[m.msgtype]
                    loc_topic = m.topic
                    poses.source = m.topic
                if loc_kind == "tf":
                    if m.msgtype != TF_TYPE:
                        require_type(
                            m.topic,
                            m.msgtype,
                            {TF_TYPE},
                            "localisation (tf)",
                            src,
                            "localisation.topic",
                        )
                    for parent, child, stamp, xyz, q in decode_tf(m.data, m.encoding, m.topic):
                        tf_chain.add(
                            parent, child, m.log_ns if loc.stamp == "log" else stamp, xyz, q
                        )
                else:
                    require_type(
                        m.topic, m.msgtype, POSE_TYPES, "localisation", src, "localisation.topic"
                    )
                    s = decode_pose(m.data, m.msgtype, m.encoding, m.topic)
                    poses.add(m.log_ns if loc.stamp == "log" else s.stamp_ns, s.xyz, s.q_xyzw)
        sink.finish()
    finally:
        bar.close()
        if hasattr(reader, "close"):
            reader.close()
    missing = [(t, cam) for t, cam in img_topic.items() if t not in seen_types]
    if missing:
        raise _missing_cameras(
            missing, src, sorted(seen_types) if topics is None else sorted(topics)
        )
    if loc_kind == "tf":
        poses, chain = tf_chain.resolve(loc.max_gap_s)
        if chain:
            warnings.append(f"localisation composed from tf chain {chain}")
        elif (loc.tf_parent, loc.tf_child) not in tf_chain.edges:
            raise TopicError(
                f"no transform {loc.tf_parent} -> {loc.tf_child} (directly or through one frame) in tf; "
                f"edges seen: {sorted(tf_chain.edges)}",
                path=src,
                where=f"topic {loc_topic}",
                hint="set --topic localisation.tf_parent=... --topic localisation.tf_child=...",
            )
    if len(poses) == 0 and not poses.rejected:
        raise TopicError(
            "no localisation messages",
            path=src,
            where=f"topic {loc_topic}",
            hint="override it: --topic localisation.topic=/your/topic (or .type=tf)",
        )
    rig = rig_file or _calibration_from_messages(profile, infos, image_frames, edges, src)
    recovery = reader.recovery
    if recovery:
        lost = recovery.get("truncated")
        warnings.append(
            f"damaged MCAP: recovered messages up to log time {recovery['recovered_log_range_ns'][1]}; "
            + (f"lost {lost['bytes_lost']} bytes from byte {lost['at_byte']}" if lost else "")
            + (
                f"; {len(recovery['corrupt_records'])} corrupt records skipped"
                if recovery["corrupt_records"]
                else ""
            )
        )
    doc = _base_doc(job, profile, reader.kind)
    doc["topics"] = {
        "cameras": {c.name: c.image_topic for c in profile.cameras},
        "camera_info": {c.name: c.info_topic for c in profile.cameras} if rig_file is None else {},
        "tf_static": profile.calibration.tf_static_topic if rig_file is None else None,
        "localisation": {"topic": loc_topic, "type": loc_kind},
        "types": seen_types,
    }
    doc["recovery"] = recovery
    return _finish(doc, draft, sink, poses, rig, profile, src, dict(counts), warnings)


def _missing_cameras(missing: list[tuple[str, str]], src: Path, topics: list[str]) -> TopicError:
    """One error for every camera whose image topic the recording lacks."""
    cams = ", ".join(f"{cam} ({t})" for t, cam in missing)
    fix = " ".join(f"--topic {cam}.image_topic=/your/topic" for t, cam in missing)
    return TopicError(
        f"{len(missing)} camera image topic(s) missing: {cams}; topics here: {topics}",
        path=src,
        where="topics",
        hint=f"override them: {fix}",
    )


def _convert_release(
    job: Job, profile: Profile, opt: ConvertOptions, draft: SequenceDraft, files: list[Path]
) -> dict[str, Any]:
    src = Path(job.path)
    cams = profile.camera_names
    traj = ReleaseTrajectory(src, cams, {c.name: c.image_dir or c.name for c in profile.cameras})
    stop = Path(job.release_root) if job.release_root else src
    calib = opt.calibration or find_calibration(src, stop)
    if calib is None:
        raise CalibrationError(
            "no calibration.yaml in the trajectory folder or above it",
            path=src,
            hint="pass --calibration FILE",
        )
    rig = read_release_calibration(calib, cams)
    warnings: list[str] = []
    store = ImageStore(draft.dir / layout.IMAGES, cams)
    sink = _FrameSink(profile, store, {c.name: (c.width, c.height) for c in rig.cameras})
    for rec, data in tqdm(
        traj.images(),
        total=traj.n_images,
        desc=job.name,
        unit="img",
        disable=not opt.progress,
        leave=False,
        mininterval=0.5,
    ):
        sink.push(rec.cam, rec.stamp_ns, rec.stamp_ns, data)
    sink.finish()
    tum = read_tum(traj.pose_file)
    poses = PoseStream(source=traj.pose_file.name)
    for t, row in zip(tum.t_ns, tum.rows, strict=True):
        poses.add(t, (row[0], row[1], row[2]), (row[3], row[4], row[5], row[6]))
    if tum.malformed:
        warnings.append(f"{tum.malformed} malformed lines in {traj.pose_file.name} skipped")
    if traj.bad_names:
        warnings.append(
            f"images with names that are not <sec>.<usec>.jpg skipped: {dict(traj.bad_names)}"
        )
    doc = _base_doc(job, profile, "release")
    # the same digest as _sha256_files over every file of the trajectory; images were hashed while read
    digests = dict(traj.file_digests)
    for f in files:
        rel = str(f.relative_to(src))
        if rel not in digests:
            digests[rel] = layout.sha256_file(f)
    doc["source"]["sha256"] = _tree_digest(digests)
    doc["source"]["calibration_file"] = str(Path(calib).resolve())
    doc["topics"] = {
        "cameras": {c.name: c.image_dir or c.name for c in profile.cameras},
        "localisation": {"file": traj.pose_file.name, "type": "tum"},
    }
    doc["recovery"] = None
    return _finish(
        doc,
        draft,
        sink,
        poses,
        rig,
        profile,
        src,
        {"camera_messages": traj.n_images, "malformed_pose_lines": tum.malformed},
        warnings,
    )


# ------------------------------------------------------------------------------ all sources
def _run_job(args: tuple[Job, str, ConvertOptions]) -> SequenceSummary:
    job, root, opt = args
    try:
        return convert_job(job, root, opt)
    except ZjhvoError as err:
        return SequenceSummary(job.name, job.path, "failed", error=str(err))
    except Exception as err:  # one bad recording never stops the others
        log.debug("converting %s failed", job.path, exc_info=True)
        return SequenceSummary(
            job.name,
            job.path,
            "failed",
            error=f"{job.path}: unexpected {type(err).__name__}: {err} (a damaged recording, or a "
            "bug in zjhvo: please report it with the output of zjhvo --debug convert ...)",
        )


def convert(
    sources: Iterable[str | Path],
    root: str | Path,
    options: ConvertOptions | None = None,
    on_done: Callable[[SequenceSummary], None] | None = None,
) -> list[SequenceSummary]:
    """Convert every source into ``root``; returns one summary per sequence (failures included).

    The root manifest lists every complete sequence and is rewritten atomically after each one.
    """
    opt = options or ConvertOptions()
    root = Path(root).expanduser()
    jobs = plan(list(sources), opt)
    existed = root.exists()
    had_manifest = (root / layout.MANIFEST).exists() or (
        existed and root.is_dir() and bool(layout.sequence_dirs(root))
    )
    layout.check_writable_root(root)
    if opt.calibration and not Path(opt.calibration).is_file():
        raise CalibrationError("calibration file not found", path=opt.calibration)
    layout.remove_partial_files(root, [layout.MANIFEST])
    for stale in root.glob(f"{layout.TMP_PREFIX}*"):
        _remove_stale(stale)
    for old in root.glob(f"{layout.OLD_PREFIX}*"):
        _restore_or_remove_old(root, old)
    results: list[SequenceSummary] = []

    def done(s: SequenceSummary) -> None:
        results.append(s)
        layout.write_manifest(root, [p.name for p in layout.sequence_dirs(root)])
        if on_done:
            on_done(s)

    if opt.jobs <= 1 or len(jobs) <= 1:
        for j in jobs:
            done(_run_job((j, str(root), opt)))
    else:
        sub = replace(opt, jobs=1, progress=False)
        with ProcessPoolExecutor(max_workers=opt.jobs, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_run_job, (j, str(root), sub)): j for j in jobs}
            for f in tqdm(
                as_completed(futs), total=len(futs), desc="sequences", disable=not opt.progress
            ):
                try:
                    done(f.result())
                except Exception as err:  # the worker process itself died (e.g. out of memory)
                    j = futs[f]
                    done(
                        SequenceSummary(
                            j.name,
                            j.path,
                            "failed",
                            error=f"{j.path}: the converting process died ({err})",
                        )
                    )
    if not had_manifest and not layout.sequence_dirs(root):
        _remove_new_root(root, existed)  # every source failed: leave nothing behind
    elif not (root / layout.MANIFEST).exists():
        layout.write_manifest(root, [])
    order = {j.name: k for k, j in enumerate(jobs)}
    return sorted(results, key=lambda s: order.get(s.name, 0))


def _remove_new_root(root: Path, existed: bool) -> None:
    """Undo what a run that published nothing made of a root that was not a dataset before."""
    (root / layout.MANIFEST).unlink(missing_ok=True)
    if not existed:
        with contextlib.suppress(OSError):  # someone else put something there meanwhile: keep it
            root.rmdir()


def _restore_or_remove_old(root: Path, old: Path) -> None:
    """A run killed while replacing a sequence (``--overwrite``) leaves its previous copy as
    ``.old-<name>-<id>``: put it back when the sequence is missing, else remove it."""
    import shutil

    name = old.name[len(layout.OLD_PREFIX) :].rsplit("-", 1)[0]
    final = root / name
    if (
        old.is_dir()
        and not old.is_symlink()
        and not final.exists()
        and (old / layout.SEQUENCE_JSON).is_file()
    ):
        try:
            os.rename(old, final)
            log.warning("%s: restored the copy a killed --overwrite run had moved aside", final)
            return
        except OSError:
            pass
    if old.is_dir() and not old.is_symlink():
        shutil.rmtree(old, ignore_errors=True)


def _remove_stale(path: Path) -> None:
    """Drafts left by a crashed run on *this* host (its process is gone) are removed; live ones,
    and every draft of another host (whose processes this host cannot see), are left alone.
    Drafts are named ``.tmp-<name>-<host>-<pid>-<id>``."""
    import shutil

    parts = path.name[len(layout.TMP_PREFIX) :].rsplit("-", 3)
    if len(parts) != 4 or parts[1] != layout.host_id() or path.is_symlink():
        return
    try:
        pid = int(parts[2])
    except ValueError:
        return
    try:
        os.kill(pid, 0)
        alive = pid != os.getpid()
    except ProcessLookupError:
        alive = False
    except PermissionError:
        alive = True
    if not alive:
        shutil.rmtree(path, ignore_errors=True)
