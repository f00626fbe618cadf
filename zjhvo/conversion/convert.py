"""``zjhvo convert``: recordings and trajectory trees -> schema-1 sequences, on one road.

``plan`` asks the source registry (``zjhvo.sources.KINDS``) what each path holds, so a bad
argument fails before any work. Each planned source is then opened through its kind, its camera
images are synchronised into frames and stored, and its localisation and calibration are
written, the same way for every kind. A sequence is written under a temporary name and renamed
when complete (``layout.draft.SequenceDraft``); sources run one by one or in processes (``--jobs``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import multiprocessing as mp
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .. import layout, sources
from ..calibration import RigCalibration
from ..errors import (
    CalibrationError,
    LayoutError,
    OutputError,
    ProfileError,
    SchemaVersionError,
    SourceError,
    ZjhvoError,
)
from ..layout.documents import Counts, FileEntry, SequenceInfo, SourceInfo, TimeSpan, TimeWindow
from ..layout.draft import SequenceDraft, heal_root
from ..layout.images import ImageWriter, max_image_bytes
from ..layout.schema import SCHEMA_VERSION
from ..layout.tables import write_table
from ..poses import PoseStream, frame_poses
from ..profiles import Profile, load_profile
from ..read.codecs import image_size
from ..sources.base import CameraImage, OpenOptions, SourceKind, check_source_path
from ..sources.published import relpath
from ..sources.result import SourceResult
from .options import ConvertOptions
from .paths import Sources, source_paths
from .sync import CameraMsg, Frame, FrameSynchronizer

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Job:
    kind: str  # the name of a registered source kind
    path: str
    name: str
    profile: dict[str, Any]
    tree_root: str | None = None


@dataclass
class SequenceSummary:
    """What happened to one source. ``exception``: the error itself when it failed (not part of
    ``to_dict``)."""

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
    exception: BaseException | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(replace(self, exception=None))
        d.pop("exception")
        return d


# --------------------------------------------------------------------------------------- plan
@dataclass(frozen=True, slots=True)
class _KindProfile:
    """The profile a source kind finds and reads with; ``error``: the overrides did not fit it
    (raised only if this kind claims a path: ``--topic image_2.codec=jpeg`` is for KITTI, not
    for bags)."""

    profile: Profile
    error: ProfileError | None = None


def _resolve_profile(opt: ConvertOptions, kind: SourceKind) -> _KindProfile | None:
    """The profile of a source kind; ``None`` when the user's profile is for another kind."""
    if opt.profile is None:
        prof = load_profile(kind.default_profile)
    else:
        prof = load_profile(opt.profile)
        if prof.kind != kind.profile_kind:
            return None
    if not opt.overrides:
        return _KindProfile(prof)
    try:
        return _KindProfile(prof.with_overrides(dict(opt.overrides)))
    except ProfileError as err:
        if opt.profile is not None:
            raise
        return _KindProfile(prof, err)


def _find(p: Path, profiles: dict[str, _KindProfile | None], root: Path) -> list[Job]:
    """The jobs of the first registered kind that claims ``p`` (``profiles``: each kind's)."""
    for kind in sources.KINDS:
        resolved = profiles[kind.name]
        if resolved is None:
            continue
        prof = resolved.profile
        found = kind.find(p, prof)
        if not found:
            continue
        if resolved.error is not None:
            raise resolved.error
        jobs = []
        for f in found:
            if kind.name_of is not None:
                name = kind.name_of(f)
            elif kind.profile_kind == "release":  # trees: the path below the given root
                rel = f.relative_to(root) if f != root else Path(f.name)
                name = "_".join(rel.parts)
            else:
                name = f.stem if f.is_file() else f.name
            jobs.append(
                Job(
                    kind.name,
                    str(f),
                    layout.sanitise_name(name or f.name),
                    prof.to_dict(),
                    str(root) if kind.profile_kind != "bag" else None,
                )
            )
        return jobs
    return []


def _suggest_profile(p: Path, opt: ConvertOptions) -> None:
    """Raise the error that names the shipped profile which would read ``p``, if one would
    (an NCLT session with only the raw ``lb3`` images: ``--profile nclt-lb3``)."""
    found = [prof.name for prof, _ in sources.find_published(p) if prof.name != opt.profile]
    if found:
        raise SourceError(
            f"the folder holds data for profile {found[0]!r}, not for "
            f"{opt.profile or 'the default profiles'}",
            path=p,
            hint=f"pass --profile {found[0]}",
        )


def plan(paths: Sources, opt: ConvertOptions) -> list[Job]:
    """Expand paths (recordings, bag folders, trees, folders of recordings) into jobs; a single
    path (``str`` or ``Path``) is one source."""
    jobs: list[Job] = []
    profiles = {k.name: _resolve_profile(opt, k) for k in sources.KINDS}  # read once, not per path
    for src in source_paths(paths):
        p = Path(src).expanduser()
        check_source_path(p)
        found = _find(p, profiles, p)
        if not found and p.is_dir():
            for child in sorted(p.iterdir()):
                if child.name.startswith("."):
                    continue
                found += _find(child, profiles, child)
            if not found:
                if (p / layout.MANIFEST).is_file():
                    raise SourceError(
                        "is a zjhvo dataset root (converted already), not a source",
                        path=p,
                        hint="give the recordings or trees it was converted from; to read it: "
                        "zjhvo info, zjhvo validate, or zjhvo.Root in Python",
                    )
                _suggest_profile(p, opt)
                raise SourceError(
                    "folder holds no recordings and no trajectory folders",
                    path=p,
                    hint="give .bag/.db3/.mcap files, ROS2 bag folders, a release root "
                    "(Floor_XX/traj_N with tum_gt.txt and camera folders) or a KITTI, NCLT or "
                    "Oxford RobotCar tree as published; with renamed folders or files, name "
                    "them in a profile (`zjhvo inspect` proposes one)",
                )
        if not found:
            raise SourceError(
                f"unsupported file type {p.suffix!r}",
                path=p,
                hint="give a ROS1 .bag, ROS2 .db3/.mcap, a ROS2 bag folder or a release folder",
            )
        jobs += found
    names = Counter(j.name for j in jobs)
    clash = [n for n, c in names.items() if c > 1]
    if clash:
        srcs = [j.path for j in jobs if j.name in clash]
        raise SourceError(
            f"several sources map to the same sequence name {clash}: {srcs}",
            hint="rename the files or convert them into separate roots",
        )
    if opt.exclude_topics:
        _check_exclusions(jobs, opt)
    return jobs


def _check_exclusions(jobs: list[Job], opt: ConvertOptions) -> None:
    """``--exclude-topic`` is for recordings, and never for a topic a camera is read from."""
    for j in jobs:
        if sources.kind_named(j.kind).profile_kind != "bag":
            raise ProfileError(
                f"--exclude-topic is for recordings (.bag, .db3, .mcap); {j.path} is a "
                f"{j.kind} folder, which has no topics",
                hint="leave out --exclude-topic, or convert the recordings separately",
            )
        cams = {str(c.get("image_topic")): n for n, c in j.profile["cameras"].items()}
        for t in opt.exclude_topics:
            if t in cams:
                raise ProfileError(
                    f"--exclude-topic {t}: camera {cams[t]} is read from this topic",
                    path=j.path,
                    hint=f"keep the topic, or read the camera from another one (--topic "
                    f"{cams[t]}.image_topic=/other/topic) or a profile without it",
                )


@dataclass(frozen=True, slots=True)
class PlannedSequence:
    """What ``convert`` would do with one source (``dry_run``): the sequence ``name`` it would
    write from ``source`` (of ``kind``, read with ``profile``), the topics or files of each role
    (``cameras``: camera -> image topic or folder; ``camera_info``; ``localisation``;
    ``tf_static``), and ``exists``: a sequence of that name is in the root already (skipped if
    its source is unchanged, else refused without ``--overwrite``)."""

    name: str
    source: str
    kind: str
    profile: str
    cameras: dict[str, str]
    camera_info: dict[str, str]
    localisation: str
    tf_static: str | None
    excluded_topics: tuple[str, ...]
    start_s: float | None
    end_s: float | None
    exists: bool

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["excluded_topics"] = list(self.excluded_topics)
        return d


def dry_run(
    sources_: Sources,
    root: str | Path,
    options: ConvertOptions | None = None,
) -> list[PlannedSequence]:
    """What ``convert(sources_, root, options)`` would convert, from which topics (or folders)
    into which sequence names; reads the sources' names only and writes nothing (not even
    ``root``). Raises what ``convert`` would raise for a bad argument."""
    opt = options or ConvertOptions()
    from ..storage import is_url

    url = is_url(root)  # a bucket: nothing checked there (that needs a request), the plan alone
    root = Path("/nonexistent-zjhvo-url-root") if url else Path(root).expanduser()
    if root.exists() and not root.is_dir():
        raise OutputError(
            "output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)"
        )
    if opt.calibration and not Path(opt.calibration).is_file():
        raise CalibrationError("calibration file not found", path=opt.calibration)
    out = []
    for j in plan(sources_, opt):
        p = Profile.from_dict(j.profile)
        bag = sources.kind_named(j.kind).profile_kind == "bag"
        loc = p.localisation
        cal_file = bool(opt.calibration) or p.calibration.source == "file"
        if bag:
            cams = {c.name: str(c.image_topic) for c in p.cameras}
            infos = {} if cal_file else {c.name: str(c.info_topic) for c in p.cameras}
            where = loc.tf_topic if loc.type == "tf" else str(loc.topic)
            how = f"tf {loc.tf_parent} -> {loc.tf_child}" if loc.type == "tf" else loc.type
            if loc.type == "auto":
                how = f"auto, else tf {loc.tf_parent} -> {loc.tf_child} on {loc.tf_topic}"
            localisation = f"{where} ({how})"
            tf_static = None if cal_file else p.calibration.tf_static_topic
        else:
            cams = {c.name: f"{c.image_dir or c.name}/" for c in p.cameras}
            infos, tf_static = {}, None
            localisation = loc.file or f"the {j.kind} pose file"
        out.append(
            PlannedSequence(
                j.name,
                j.path,
                j.kind,
                p.name,
                cams,
                infos,
                localisation,
                tf_static,
                tuple(opt.exclude_topics),
                opt.start_s,
                opt.end_s,
                (root / j.name / layout.SEQUENCE_JSON).is_file(),
            )
        )
    return out


# ----------------------------------------------------------------------------- fingerprints
def _fingerprint(files: list[Path], base: Path) -> tuple[FileEntry, ...]:
    out = []
    for f in files:
        st = f.stat()
        out.append(FileEntry(relpath(f, base), st.st_size, st.st_mtime_ns))
    return tuple(out)


def _sha256_files(files: list[Path], base: Path) -> str:
    """One digest over several files: sha256 of the sorted ``<sha256>  <relpath>`` lines (or the
    plain file sha256 for a single file)."""
    if len(files) == 1 and files[0] == base:
        return layout.sha256_file(files[0])
    return _tree_digest({relpath(f, base): layout.sha256_file(f) for f in files})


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
) -> tuple[bool, SequenceInfo | None]:
    """(skip?, previous sequence.json): skipped when the source's sha256 is the one recorded."""
    seq = root / name / layout.SEQUENCE_JSON
    if not seq.is_file():
        return False, None
    try:
        prev = SequenceInfo.load(seq)
    except SchemaVersionError:
        raise
    except LayoutError:
        return False, None  # unreadable: converted again (the old copy is replaced)
    src = prev.source
    same_files = src.files == _fingerprint(files, base)
    if same_files and not src.sha256:
        return True, prev
    # size and mtime can be kept by a change (copies with -p, clock skew): the digest decides
    return _sha256_files(files, base) == src.sha256, prev


# ----------------------------------------------------------------------------------- frames
class _FrameSink:
    """Synchronises camera images, checks each one and appends kept frames to the store.

    A camera's codec is that of its first image; an image of another codec, an unknown codec, a
    structurally broken image or one of another size than the camera's first is kept out of
    frames (its frame is dropped, counted by reason), as is one of more bytes than any image of
    its size holds (``max_image_bytes``: validate would refuse the store)."""

    def __init__(
        self, profile: Profile, store: ImageWriter, keep: Callable[[int], bool] | None = None
    ) -> None:
        self.keep = keep  # of a frame's log time: whether it is in the time window
        self.cams = profile.camera_names
        self.sync = FrameSynchronizer(
            self.cams, profile.sync.tolerance_ns, profile.sync.reorder_window_ns
        )
        self.store = store
        self.first_size: dict[str, tuple[int, int]] = {}
        self.codec: dict[str, CameraImage] = {}  # camera -> its first image (codec, encoder)
        self.t_ns: list[int] = []
        self.log_ns: list[int] = []
        self.skew_ns: list[int] = []

    def push(self, im: CameraImage) -> None:
        first = self.codec.setdefault(im.cam, im)
        bad = None
        if im.codec != first.codec:
            bad = "codec_mismatch"
        elif im.codec not in ("jpeg", "png"):
            bad = "unsupported_codec"
        else:
            size = image_size(im.data, im.codec) if im.size is None else im.size
            if isinstance(size, str):
                bad = f"corrupt_{im.codec}"
            elif size != self.first_size.setdefault(im.cam, size):
                bad = "size_mismatch"
            elif len(im.data) > max_image_bytes(*size):
                bad = "oversized"  # padded past what any image of its size holds
        for fr in self.sync.push(CameraMsg(im.cam, im.stamp_ns, im.log_ns, im.data, bad)):
            self._emit(fr)

    def finish(self) -> None:
        for fr in self.sync.flush():
            self._emit(fr)
        for cam, im in self.codec.items():
            if cam in self.store.cameras:
                self.store.describe(cam, im.codec, im.encoded_by, **dict(im.extra))
        self.store.close()

    def _emit(self, fr: Frame) -> None:
        if self.keep is not None and not self.keep(fr.log_ns):
            return
        self.store.append(
            {c: fr.msgs[c].data for c in self.cams}, {c: fr.msgs[c].stamp_ns for c in self.cams}
        )
        self.t_ns.append(fr.stamp_ns)
        self.log_ns.append(fr.log_ns)
        self.skew_ns.append(fr.skew_ns)

    def drop_counts(self) -> dict[str, int]:
        return dict(sorted(Counter(self.sync.dropped).items()))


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
def _open_options(job: Job, opt: ConvertOptions) -> OpenOptions:
    return OpenOptions(
        calibration=opt.calibration,
        max_chunk_bytes=opt.max_chunk_mb << 20,
        tree_root=Path(job.tree_root) if job.tree_root else None,
        exclude_topics=frozenset(opt.exclude_topics),
    )


def _open(kind: SourceKind, job: Job, profile: Profile, opt: ConvertOptions) -> sources.Source:
    """Open the job's source; a recording with ``opt.exclude_topics`` never lists or reads them."""
    src = Path(job.path)
    if opt.exclude_topics and kind.profile_kind != "bag":
        raise ProfileError(
            f"--exclude-topic: the source kind {kind.name!r} cannot leave topics out",
            path=src,
            hint="leave out --exclude-topic for it",
        )
    return kind.open(src, profile, _open_options(job, opt))


def convert_job(
    job: Job, root: str | Path, opt: ConvertOptions, label: str | None = None
) -> SequenceSummary:
    """Convert one planned source into ``root/<job.name>``. Raises ``ZjhvoError`` on failure.
    ``label``: its progress bar's text (default: the sequence name).

    plan (done) -> stream the frames -> ``finish()`` -> the frame table -> ``SequenceInfo``
    from the typed parts -> write and publish."""
    t_start = time.perf_counter()
    root = Path(root)
    src = Path(job.path)
    profile = Profile.from_dict(job.profile)
    kind = sources.kind_named(job.kind)
    with _open(kind, job, profile, opt) as source:
        files = source.files()
        skip, prev = (False, None) if opt.overwrite else _already_done(root, job.name, files, src)
        if prev is not None:
            return _existing(prev, skip, job, root, opt)
        draft = SequenceDraft(root, job.name)
        hasher = None if source.hashes_files else _Hasher(files, src)
        try:
            if hasher:
                hasher.start()
            sink, window, result = _stream(source, job, profile, opt, draft, label)
            if hasher:
                hasher.join()
                if hasher.error:
                    raise SourceError(f"cannot hash the source: {hasher.error}", path=src)
            digest = hasher.digest if hasher else _digest_of(result, files, src)
            written = _write_sequence(draft, sink, result, profile, src)
            source_info = SourceInfo(
                kind=result.kind,
                path=str(src.resolve()),
                sha256=digest,
                files=(fp := _fingerprint(files, src)),
                size=sum(f.size for f in fp),
                calibration_file=_path_or_none(result.provenance.calibration_file),
                frames=result.provenance.frames,
                window=None if window is None else window.document(),
                excluded_topics=tuple(opt.exclude_topics),
            )
            info = _sequence_info(job, profile, source_info, sink, result, written)
            draft.write_info(info)
            draft.publish(overwrite=opt.overwrite)
        except BaseException:
            if hasher and hasher.is_alive():
                hasher.join()
            draft.discard()
            raise
    c = info.counts
    return SequenceSummary(
        job.name,
        job.path,
        "converted",
        frames=c.frames,
        frames_with_pose=c.frames_with_pose,
        dropped=dict(c.dropped_frames),
        duration_s=info.time_span.duration_s,
        path_length_m=info.path_length_m,
        seconds=time.perf_counter() - t_start,
        warnings=list(info.warnings),
    )


def _path_or_none(p: Path | None) -> str | None:
    return None if p is None else str(p)


def _existing(
    prev: SequenceInfo, skip: bool, job: Job, root: Path, opt: ConvertOptions
) -> SequenceSummary:
    """A sequence of the job's name is in the root: skipped when converted from this source
    with these options, else an error."""
    w = prev.source.window
    was = (
        {"start_s": None, "end_s": None} if w is None else {"start_s": w.start_s, "end_s": w.end_s}
    )
    if skip and (
        was != _window_of(opt) or prev.source.excluded_topics != tuple(opt.exclude_topics)
    ):
        raise ZjhvoError(
            "a sequence of this name exists, converted from this source with another "
            f"time window or excluded topics (then: {was}, excluded "
            f"{list(prev.source.excluded_topics)})",
            path=root / job.name,
            hint="pass --overwrite to replace it, or convert into another root",
        )
    if skip:
        return SequenceSummary(
            job.name,
            job.path,
            "skipped",
            frames=prev.counts.frames,
            frames_with_pose=prev.counts.frames_with_pose,
            duration_s=prev.time_span.duration_s,
            path_length_m=prev.path_length_m,
        )
    raise ZjhvoError(
        "a sequence of this name exists, converted from a different source",
        path=root / job.name,
        hint="pass --overwrite to replace it",
    )


def _digest_of(result: SourceResult, files: list[Path], src: Path) -> str:
    """The source's sha256 from the digests it took while reading, the rest hashed here."""
    taken = result.provenance.file_digests
    if taken is None:
        raise SourceError(
            f"the {result.kind} source says it hashes its files but gave no digests",
            path=src,
            hint="a bug in the source's finish(): report it",
        )
    digests = dict(taken)
    for f in files:
        rel = relpath(f, src)
        if rel not in digests:
            digests[rel] = layout.sha256_file(f)
    return _tree_digest(digests)


def _stream(
    source: sources.Source,
    job: Job,
    profile: Profile,
    opt: ConvertOptions,
    draft: SequenceDraft,
    label: str | None = None,
) -> tuple[_FrameSink, _Window | None, SourceResult]:
    """Stream the source's images into frames (those in the time window of ``opt``) stored in
    the draft, then ``finish`` the source."""
    src = Path(job.path)
    store = ImageWriter(draft.dir / layout.IMAGES, profile.camera_names)
    window = _Window(opt, source.log_start_ns()) if opt.crops else None
    sink = _FrameSink(profile, store, None if window is None else window.keeps)
    bar = tqdm(
        desc=label or job.name,
        total=source.progress_total(),
        unit="msg",
        disable=not opt.progress,
        leave=True,
        mininterval=0.5,
    )
    try:
        for im in source.images():
            bar.update()
            if window is not None and window.base_ns is None:
                window.base_ns = im.log_ns
            sink.push(im)
        sink.finish()
        if bar.total is not None and bar.n < bar.total:
            # the recording's count of image messages can exceed what is read (corrupt or
            # skipped records): the stream is read to its end, so the bar ends at 100 %
            bar.update(bar.total - bar.n)
    finally:
        bar.close()
        store.abandon()  # a no-op after finish; failed mid-stream: the draft is discarded
    if window is not None and not sink.t_ns and window.dropped:
        raise SourceError(
            f"no frame in the time window {_window_text(opt)} (its {window.dropped} frames lie "
            f"{window.first_s:.3f} s to {window.last_s:.3f} s after the recording's start)",
            path=src,
            hint="choose --start and --end inside that span",
        )
    result = source.finish(dict(sink.first_size))
    if window is not None:
        result = replace(result, poses=window.poses(result.poses, sink))
    return sink, window, result


def _window_text(opt: ConvertOptions) -> str:
    a = "the start" if opt.start_s is None else f"{opt.start_s:g} s"
    b = "the end" if opt.end_s is None else f"{opt.end_s:g} s"
    return f"{a} .. {b}"


def _window_of(opt: ConvertOptions) -> dict[str, float | None]:
    return {"start_s": opt.start_s, "end_s": opt.end_s}


class _Window:
    """The time window of ``--start`` / ``--end``: seconds after the recording's start (its
    first log time, else its first image's), on the frames' log (receive) times, as ``ros2 bag``
    and ``mcap`` tools count them. Frames are cut after synchronisation, so a window's edge
    never leaves an incomplete frame."""

    def __init__(self, opt: ConvertOptions, start_ns: int | None) -> None:
        self.opt = opt
        self.base_ns = start_ns
        self.dropped = 0
        self.first_s = math.inf  # the span of the frames seen, seconds after the start
        self.last_s = -math.inf

    def keeps(self, log_ns: int) -> bool:
        """Whether a frame of this log time is in the window (``dropped`` counts those not)."""
        t_s = (log_ns - (self.base_ns if self.base_ns is not None else log_ns)) / 1e9
        self.first_s, self.last_s = min(self.first_s, t_s), max(self.last_s, t_s)
        keep = (self.opt.start_s is None or t_s >= self.opt.start_s) and (
            self.opt.end_s is None or t_s <= self.opt.end_s
        )
        self.dropped += not keep
        return keep

    def document(self) -> TimeWindow:
        """The window as ``sequence.json`` records it."""
        return TimeWindow(self.opt.start_s, self.opt.end_s, self.base_ns, self.dropped)

    def poses(self, stream: PoseStream, sink: _FrameSink) -> PoseStream:
        """The samples that reach the kept frames: those inside their span, and one either
        side (so every kept frame interpolates as it would in the whole recording)."""
        if not sink.t_ns or not stream.t_ns:
            return stream
        t = np.asarray(stream.t_ns, np.int64)
        order = np.argsort(t, kind="stable")
        ts = t[order]
        lo = max(int(np.searchsorted(ts, min(sink.t_ns), "left")) - 1, 0)
        hi = min(int(np.searchsorted(ts, max(sink.t_ns), "right")) + 1, ts.size)
        keep = sorted(order[lo:hi].tolist())
        return replace(
            stream,
            t_ns=[stream.t_ns[k] for k in keep],
            xyz=[stream.xyz[k] for k in keep],
            q=[stream.q[k] for k in keep],
        )


@dataclass(frozen=True, slots=True)
class _Written:
    """What ``_write_sequence`` wrote: the frame table's columns, the cleaned localisation
    samples' count and the warnings it adds."""

    frames: dict[str, np.ndarray]
    poses: int
    warnings: tuple[str, ...]


def frame_table(
    t_src: np.ndarray,
    xyz: np.ndarray,
    q: np.ndarray,
    sink: _FrameSink,
    max_gap_s: float,
) -> dict[str, np.ndarray]:
    """The ``frames.parquet`` columns: each kept frame's index, stamp, interpolated pose
    (``frame_poses``: ``has_pose`` false beyond ``max_gap_s``), log time and camera skew.
    ``t_src (M,)``, ``xyz (M, 3)``, ``q (M, 4)``: the cleaned localisation samples."""
    t_frames = np.asarray(sink.t_ns, dtype=np.int64)
    cols = frame_poses(t_src, xyz, q, t_frames, max_gap_s)
    return {
        "frame": np.arange(t_frames.size, dtype=np.int32),
        "t_ns": t_frames,
        **cols,
        "log_t_ns": np.asarray(sink.log_ns, np.int64),
        "cam_skew_ns": np.asarray(sink.skew_ns, np.int64),
    }


def path_length_m(frames: dict[str, np.ndarray]) -> float:
    """The length of the frames' path: the steps between consecutive frames that both have
    a pose, summed (metres)."""
    has = frames["has_pose"]
    if has.size < 2:
        return 0.0
    p = np.stack([frames["x"], frames["y"], frames["z"]], 1)
    both = has[1:] & has[:-1]
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)[both]))


def _write_sequence(
    draft: SequenceDraft, sink: _FrameSink, result: SourceResult, profile: Profile, src: Path
) -> _Written:
    """Check that frames were formed and fit the calibration, clean the localisation, and
    write the frame table, the pose table and the calibration into the draft."""
    if not sink.t_ns:
        raise SourceError(
            f"no complete {len(sink.cams)}-camera frame could be formed (dropped: "
            f"{sink.drop_counts()}, "
            f"message events: {dict(sink.sync.messages)})",
            path=src,
            hint="check the camera topics, the sync tolerance (--topic sync.tolerance_ms=...) "
            "and the image data",
        )
    _check_sizes(result.calibration, sink, src)
    poses = result.poses
    t_src, xyz, q = poses.finish()
    warnings = []
    if t_src.size == 0 and poses.absent:
        warnings.append(f"no localisation: {poses.absent}; every frame has has_pose = false")
    elif t_src.size == 0:
        raise SourceError(
            f"no valid localisation sample (rejected: {dict(poses.rejected)})",
            path=src,
            where=f"localisation {poses.source}",
        )
    frames = frame_table(t_src, xyz, q, sink, profile.localisation.max_gap_s)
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
    result.calibration.save(draft.dir / layout.CALIBRATION)
    has = frames["has_pose"]
    if (~has).any() and t_src.size:
        warnings.append(
            f"{int((~has).sum())} of {has.size} frames have no pose (localisation gap > "
            f"{profile.localisation.max_gap_s} s or outside the localisation stream)"
        )
    return _Written(frames, int(t_src.size), tuple(warnings))


def _sequence_info(
    job: Job,
    profile: Profile,
    source: SourceInfo,
    sink: _FrameSink,
    result: SourceResult,
    written: _Written,
) -> SequenceInfo:
    """``sequence.json`` from the typed parts."""
    frames = written.frames
    t, has = frames["t_ns"], frames["has_pose"]
    poses = result.poses
    counts = Counts(
        frames=int(t.size),
        frames_with_pose=int(has.sum()),
        poses=written.poses,
        dropped_frames=sink.drop_counts(),
        other={
            "frames_without_pose": int((~has).sum()),
            "message_events": dict(sorted(sink.sync.messages.items())),
            "missing_by_camera": dict(sink.sync.missing_by_camera),
            "poses_rejected": dict(sorted(poses.rejected.items())),
            "poses_out_of_order": poses.out_of_order,
            **result.counts,
        },
    )
    return SequenceInfo(
        schema_version=SCHEMA_VERSION,
        name=job.name,
        writer=layout.writer_id(),
        source=source,
        profile=profile.to_dict(),
        topics=result.topics,
        stamp=profile.sync.stamp,
        cameras=tuple(profile.camera_names),
        counts=counts,
        time_span=TimeSpan(int(t[0]), int(t[-1]), float((t[-1] - t[0]) / 1e9)),
        path_length_m=path_length_m(frames),
        warnings=(*result.warnings, *written.warnings, *result.calibration.warnings),
        recovery=result.recovery,
        extra={
            "cam_skew_ns": {"max": int(max(sink.skew_ns)), "mean": float(np.mean(sink.skew_ns))}
        },
    )


# ------------------------------------------------------------------------------ all sources
def _run_job(
    args: tuple[Job, str, ConvertOptions] | tuple[Job, str, ConvertOptions, str | None],
) -> SequenceSummary:
    job, root, opt = args[:3]
    label = args[3] if len(args) > 3 else None
    try:
        return convert_job(job, root, opt, label)
    except ZjhvoError as err:
        return SequenceSummary(job.name, job.path, "failed", error=str(err), exception=err)
    except Exception as err:  # one bad recording never stops the others
        log.debug("converting %s failed", job.path, exc_info=True)
        wrapped = SourceError(
            f"unexpected {type(err).__name__}: {err}",
            path=job.path,
            hint="a damaged recording, or a bug in zjhvo: please report it with the output of "
            "zjhvo --debug convert ...",
        )
        wrapped.__cause__ = err
        return SequenceSummary(job.name, job.path, "failed", error=str(wrapped), exception=wrapped)


def convert(
    sources: Sources,
    root: str | Path,
    options: ConvertOptions | None = None,
    on_done: Callable[[SequenceSummary], None] | None = None,
    ray: str | None = None,
) -> list[SequenceSummary]:
    """Convert every source into ``root`` (one path, ``str`` or ``Path``, is one source; ``root``
    a folder, or an ``s3://`` URL: ``zjhvo.conversion.publish``);
    returns one summary per sequence (failures included, each with its ``exception``;
    ``options.strict`` raises the first instead).

    The root manifest lists every complete sequence and is rewritten atomically after each one,
    under a lock on the root, so concurrent converts into one root keep each other's sequences.
    With ``options.progress``, a bar per file (``file k/N name``, ending at 100 %) and, for
    several files, one over the files. ``ray``: the address of a Ray cluster to convert on, one
    task per source (``options.ray``; see ``zjhvo.conversion.cluster``).
    """
    opt = options or ConvertOptions()
    if ray is not None:
        opt = replace(opt, ray=ray)
    from ..storage import is_url

    if is_url(root):  # a bucket: staged here, published sequence by sequence (.publish)
        if opt.ray is not None:
            raise OutputError(
                "convert --ray writes to a folder every node sees, not to a URL",
                path=str(root),
                hint="convert here into the URL (no --ray), or --ray into a shared folder",
            )
        from .publish import convert_to_url

        return convert_to_url(sources, str(root), opt, on_done)
    if opt.ray is not None:  # before any work: a missing Ray is a clear error, nothing written
        from ..cluster import import_ray

        import_ray()
    root = Path(root).expanduser()
    jobs = plan(sources, opt)
    existed = root.exists()
    had_manifest = (root / layout.MANIFEST).exists() or (
        existed and root.is_dir() and bool(layout.sequence_dirs(root))
    )
    layout.check_writable_root(root)
    if opt.calibration and not Path(opt.calibration).is_file():
        raise CalibrationError("calibration file not found", path=opt.calibration)
    if (root / layout.MANIFEST).is_file():
        layout.read_manifest(root)  # an older root: the error names `zjhvo migrate`
    heal_root(root)
    results: list[SequenceSummary] = []

    def done(s: SequenceSummary) -> None:
        results.append(s)
        layout.refresh_manifest(root)
        if on_done:
            on_done(s)
        if opt.strict and s.exception is not None:
            raise s.exception

    n = len(jobs)
    try:
        if opt.ray is not None:
            from .cluster import run_on_ray

            run_on_ray(jobs, root, opt, done)
        elif opt.jobs <= 1 or n <= 1:
            files = tqdm(
                total=n, desc="files", unit="file", disable=not opt.progress or n < 2, leave=True
            )
            try:
                for k, j in enumerate(jobs, 1):
                    files.set_postfix_str(j.name, refresh=False)
                    done(_run_job((j, str(root), opt, f"file {k}/{n} {j.name}")))
                    files.update()
            finally:
                files.close()
        else:
            _run_parallel(jobs, root, opt, done)
    finally:
        if not had_manifest and not layout.sequence_dirs(root):
            _remove_new_root(root, existed)  # every source failed: leave nothing behind
        else:
            if not (root / layout.MANIFEST).exists():
                layout.write_manifest(root, [])
            # a worker that died in the run (a Ray node stopped, a process killed for memory)
            # left its draft: gone now when it was on this host (another host's is reported by
            # validate and removed by the next convert there)
            heal_root(root)
    order = {j.name: k for k, j in enumerate(jobs)}
    return sorted(results, key=lambda s: order.get(s.name, 0))


def _run_parallel(
    jobs: list[Job], root: Path, opt: ConvertOptions, done: Callable[[SequenceSummary], None]
) -> None:
    """Each job in its own process (spawned); ``done`` is called as each finishes."""
    sub = replace(opt, jobs=1, progress=False)
    with ProcessPoolExecutor(max_workers=opt.jobs, mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(_run_job, (j, str(root), sub)): j for j in jobs}
        try:
            for f in tqdm(
                as_completed(futs),
                total=len(futs),
                desc="files",
                unit="file",
                disable=not opt.progress,
            ):
                try:
                    s = f.result()
                except Exception as err:  # the worker process itself died (e.g. out of memory)
                    j = futs[f]
                    died = SourceError(f"the converting process died ({err})", path=j.path)
                    s = SequenceSummary(j.name, j.path, "failed", error=str(died), exception=died)
                done(s)
        except BaseException:
            ex.shutdown(wait=True, cancel_futures=True)
            raise


def _remove_new_root(root: Path, existed: bool) -> None:
    """Undo what a run that published nothing made of a root that was not a dataset before."""
    (root / layout.MANIFEST).unlink(missing_ok=True)
    (root / layout.LOCK).unlink(missing_ok=True)
    if not existed:
        with contextlib.suppress(OSError):  # someone else put something there meanwhile: keep it
            root.rmdir()
