"""``zjhvo validate``: prove a converted root is intact, and list every finding."""

from __future__ import annotations

import functools
import hashlib
import logging
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import layout
from .calibration import RigCalibration
from .errors import LayoutError, NotARootError, ZjhvoError
from .geometry import MAX_POSE_VALUE
from .layout.documents import SequenceInfo
from .layout.outdated import outdated_calibration, reconvert_hint
from .layout.pairs_table import check_pairs, count_pairs
from .layout.schema import READABLE as READS
from .layout.schema import SCHEMA_VERSION, check_table
from .layout.tables import read_schema, read_table, undeclared_columns
from .read.codecs import has_codec

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Finding:
    sequence: str
    file: str
    problem: str

    def __str__(self) -> str:
        where = "/".join(x for x in (self.sequence, self.file) if x)
        return f"{where}: {self.problem}"

    def to_dict(self) -> dict[str, str]:
        return {"sequence": self.sequence, "file": self.file, "problem": self.problem}


def validate(
    root: str | Path,
    decode: bool = False,
    jobs: int | None = None,
    sequences: list[str] | None = None,
    progress: bool = False,
) -> list[Finding]:
    """All findings for ``root`` (empty when intact). ``decode`` fully decodes every JPEG
    (``progress``: with a progress bar over the images)."""
    from .storage import is_url

    if is_url(root):
        return validate_remote(str(root), decode=decode, sequences=sequences, progress=progress)
    root = Path(root)
    out: list[Finding] = []
    if not (root / layout.MANIFEST).is_file():
        layout.read_manifest(root)  # not a dataset at all: the LayoutError that says so
    try:
        manifest = layout.read_manifest(root, versions=READS)
    except ZjhvoError as err:
        # another program's zjhvo.json is no dataset: an error, as info and Root say (through
        # a link, a finding of the root, as before)
        if isinstance(err, NotARootError) and not (root / layout.MANIFEST).is_symlink():
            raise
        return [Finding("", layout.MANIFEST, str(err))]
    root_version = manifest.schema_version
    listed = list(manifest.sequences)
    on_disk = [p.name for p in layout.sequence_dirs(root)]
    for name in listed:
        if name not in on_disk:
            doc = root / name / layout.SEQUENCE_JSON
            if doc.exists() and not doc.is_file() and not doc.is_symlink():
                out.append(
                    Finding(name, layout.SEQUENCE_JSON, "not a regular file (a FIFO or device)")
                )
                continue
            out.append(
                Finding(name, "", "listed in zjhvo.json but missing (or without sequence.json)")
            )
    for name in on_disk:
        if name not in listed:
            out.append(Finding(name, "", "on disk but not listed in zjhvo.json"))
    for p in root.iterdir():
        if p.is_symlink():
            out.append(
                Finding(
                    p.name, "", f"is a symbolic link (to {os.readlink(p)}): roots hold real folders"
                )
            )
        if p.name.startswith(layout.TMP_PREFIX):
            out.append(
                Finding(p.name, "", "unfinished draft (a crashed or running convert or migrate)")
            )
        if p.name.startswith(layout.OLD_PREFIX):
            out.append(
                Finding(
                    p.name,
                    "",
                    "a copy moved aside by a killed --overwrite or migrate: the next convert or "
                    "migrate restores or removes it",
                )
            )
    names = [n for n in listed if n in on_disk and (sequences is None or n in sequences)]
    for name in names:
        out += validate_sequence(
            root / name, decode=decode, jobs=jobs, progress=progress, root_version=root_version
        )
    return out


def validate_remote(
    url: str,
    decode: bool = False,
    sequences: list[str] | None = None,
    progress: bool = False,
) -> list[Finding]:
    """``validate`` of a root on object storage: the same checks of each listed sequence, its
    documents and tables from the cache (fetched), ``images.h5`` through ranged reads and every
    checksum streamed from the store. A sequence whose objects are there but which zjhvo.json
    does not list is no finding: the manifest is written last, so that is an upload still
    running or killed (readers never see it; the same convert again completes it)."""
    from .layout.root import Root

    root = Root(url)
    remote = root.remote
    if remote is None:  # pragma: no cover (is_url decided)
        raise LayoutError("not a URL root", path=url)
    stored = remote.storage.names()
    on_store = {
        n.split("/")[0]
        for n in stored
        if n.count("/") == 1 and n.endswith(f"/{layout.SEQUENCE_JSON}")
    }
    out = [
        Finding(name, "", "listed in zjhvo.json but missing (or without sequence.json)")
        for name in root.names
        if name not in on_store
    ]
    unlisted = sorted(on_store - set(root.names))
    if unlisted:
        log.info("objects of sequences not (yet) in zjhvo.json: %s", ", ".join(unlisted))
    for name in root.names:
        if name not in on_store or (sequences is not None and name not in sequences):
            continue
        try:
            folder = remote.sequence_dir(name)
        except ZjhvoError as err:
            out.append(Finding(name, "", remote.shown(err).problem))
            continue
        objects = [n.split("/", 1)[1] for n in stored if n.startswith(f"{name}/")]
        out += validate_sequence(
            folder,
            root_version=root.manifest.schema_version,
            remote=(remote, objects),
        )
        if decode and not any(f.sequence == name for f in out):
            out += _decode_remote(root, name, progress)
    return out


def _decode_remote(root: Any, name: str, progress: bool) -> list[Finding]:
    """``--decode`` of a URL root's sequence in this process (images fetched ahead, a block of
    frames at a time)."""
    from tqdm import tqdm

    seq = root[name]
    rig = seq.calibration
    n = len(seq)
    out = []
    with tqdm(
        total=n * len(rig.cameras), unit="img", desc=f"decode {name}", disable=not progress
    ) as bar:
        for a in range(0, n, 64):
            block = range(a, min(n, a + 64))
            seq.prefetch([(c.name, k) for c in rig.cameras for k in block])
            for c in rig.cameras:
                codec = seq.codec(c.name)
                for k in block:
                    why = image_problem(seq.encoded(c.name, k), codec, c.name, c.width, c.height)
                    if why:
                        out.append(
                            Finding(name, layout.IMAGES, f"camera {c.name} frame {k}: {why}")
                        )
                bar.update(len(block))
    return out


def validate_sequence(
    seq: Path,
    decode: bool = False,
    jobs: int | None = None,
    progress: bool = False,
    root_version: int = SCHEMA_VERSION,
    remote: tuple[Any, list[str]] | None = None,
) -> list[Finding]:
    """Every finding for one sequence folder (schema version 1 or 2): links, checksums (first:
    a damaged file explains everything after it), the documents, the tables, the image store,
    the pairs; with ``decode``, every image decoded. ``remote``: ``(RemoteRoot, object names)``
    of a sequence on object storage, ``seq`` its documents and tables in the cache; the other
    objects (``images.h5``) are hashed as they stream and read by range."""
    from .layout.images import check_store  # h5py: only once there is a sequence to read

    name = seq.name
    f: list[Finding] = []

    def add(file: str, problem: str) -> None:
        f.append(Finding(name, file, problem))

    _check_links(seq, add)
    elsewhere: dict[str, Callable[[], str]] = {}
    if remote is not None:
        rr, objects = remote
        for obj in objects:
            if not (seq / obj).exists() and "/" not in obj:
                elsewhere[obj] = functools.partial(_streamed_sha256, rr.storage, f"{name}/{obj}")
    _check_checksums(seq, add, elsewhere)
    try:
        info = SequenceInfo.load(seq / layout.SEQUENCE_JSON, versions=READS)
    except ZjhvoError as err:
        add(layout.SEQUENCE_JSON, err.problem)
        return f
    version = info.schema_version
    if version != root_version:
        add(
            layout.SEQUENCE_JSON,
            f"schema version {version} in a root of version {root_version} (an unfinished "
            f"migration: run zjhvo migrate {seq.parent})",
        )
    cams = list(info.cameras)
    rig = _check_calibration(seq, info, add)
    n = _check_frames(seq, info, add)
    _check_poses(seq, info, add)
    sizes = {c.name: (c.width, c.height) for c in rig.cameras} if rig is not None else None
    if remote is None:
        store = check_store(seq / layout.IMAGES, cams, n, version, sizes)
    elif layout.IMAGES not in elsewhere:
        store = ["listed in checksums.sha256 but missing"]
    else:
        store = check_store(
            remote[0].storage.where(f"{name}/{layout.IMAGES}"),
            cams,
            n,
            version,
            sizes,
            remote=_range_file(remote[0].storage, f"{name}/{layout.IMAGES}"),
        )
    for problem in store:
        add(layout.IMAGES, problem)
    _check_pairs(seq, n, version, add)
    # decode only a store whose structure checked out, with a calibration of its cameras (the
    # findings above say what is wrong with the others; reading them would raise)
    if (
        decode
        and remote is None
        and rig is not None
        and n
        and not store
        and list(rig.names) == cams
    ):
        f += _decode_all(seq, rig, n, jobs, progress, version)
    return f


#: ``add(file, problem)``: how the checks below report a finding
Add = Callable[[str, str], None]


def _check_links(seq: Path, add: Add) -> None:
    """Links inside a root: data from, or writes to, elsewhere."""
    for p in sorted(seq.rglob("*")):
        if p.is_symlink():
            add(
                str(p.relative_to(seq)),
                f"is a symbolic link (to {os.readlink(p)}): roots hold real files",
            )


def _streamed_sha256(storage: Any, name: str) -> str:
    h = hashlib.sha256()
    for piece in storage.stream(name):
        h.update(piece)
    return h.hexdigest()


def _range_file(storage: Any, name: str) -> tuple[Callable[[], Any], int]:
    from .storage.rangefile import RangeFile

    meta = storage.head(name)
    size = 0 if meta is None else meta.size
    return (lambda: RangeFile(storage, name, size, meta.etag if meta else None)), size


def _check_object(fname: str, digest: str, sha256: Callable[[], str], add: Add) -> None:
    try:
        if sha256() != digest:
            add(fname, "sha256 does not match checksums.sha256 (file changed or damaged)")
    except ZjhvoError as err:
        add(fname, f"unreadable: {err.problem}")


def _check_checksums(
    seq: Path, add: Add, elsewhere: dict[str, Callable[[], str]] | None = None
) -> None:
    """Every file listed is there and matches; every file there is listed. ``elsewhere``: files
    not in ``seq`` (objects of a URL root), by name, with what computes their SHA-256."""
    elsewhere = elsewhere or {}
    try:
        sums = layout.read_checksums(seq)
        for fname, digest in sums.items():
            p = seq / fname
            if fname in elsewhere:
                _check_object(fname, digest, elsewhere[fname], add)
                continue
            if p.is_symlink():
                continue  # reported by _check_links; never followed
            if p.exists() and not p.is_file():
                add(fname, "not a regular file (a folder, FIFO or device): roots hold files")
            elif not p.is_file():
                add(fname, "listed in checksums.sha256 but missing")
            elif layout.sha256_file(p) != digest:
                add(fname, "sha256 does not match checksums.sha256 (file changed or damaged)")
        for extra in sorted(set(elsewhere) - set(sums)):
            add(extra, "not covered by checksums.sha256")
        for p in seq.iterdir():
            if p.name in sums or p.name == layout.CHECKSUMS or p.name.startswith("."):
                continue
            if p.is_symlink():
                continue  # reported by _check_links
            if p.is_file():
                add(p.name, "not covered by checksums.sha256")
            elif not p.is_dir():
                add(p.name, "not a regular file (a FIFO or device): roots hold files")
    except ZjhvoError as err:
        add(layout.CHECKSUMS, str(err))


def _check_calibration(seq: Path, info: SequenceInfo, add: Add) -> RigCalibration | None:
    """``calibration.yaml``: readable, of the sequence's cameras, not outdated; the rig or None."""
    cams = list(info.cameras)
    rig = None
    try:
        rig = RigCalibration.load(seq / layout.CALIBRATION, versions=READS, follow=False)
        if list(rig.names) != cams:
            add(layout.CALIBRATION, f"cameras {list(rig.names)} differ from sequence.json {cams}")
    except (ZjhvoError, yaml.YAMLError) as err:
        add(layout.CALIBRATION, str(err))
    except Exception as err:  # damage the loader does not name yet: reported, never raised
        add(layout.CALIBRATION, f"unreadable: {err}")
    outdated = outdated_calibration(info, rig.source) if rig is not None else None
    if outdated is not None:
        add(layout.CALIBRATION, f"{outdated} -> {reconvert_hint(info, seq)}")
    return rig


def _check_frames(seq: Path, info: SequenceInfo, add: Add) -> int | None:
    """``frames.parquet`` against its schema and ``sequence.json``; its row count, or None."""
    n = None
    try:
        t = read_table(seq / layout.FRAMES, max_rows=info.counts.frames)
        for problem in check_table("frames", t.schema, info.schema_version):
            add(layout.FRAMES, problem)
        if extra := undeclared_columns(seq / layout.FRAMES, "frames"):
            add(layout.FRAMES, extra)
        n = t.num_rows
        fr = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
        if not np.array_equal(fr["frame"], np.arange(n)):
            add(layout.FRAMES, "column 'frame' is not 0..N-1")
        if n > 1 and not np.all(np.diff(fr["t_ns"]) > 0):
            add(layout.FRAMES, "t_ns is not strictly increasing")
        _check_frame_poses(fr, add)
        if info.counts.frames != n:
            add(layout.FRAMES, f"{n} rows but sequence.json counts {info.counts.frames} frames")
        _check_time_span(info, fr["t_ns"], add)
    except ZjhvoError as err:
        add(layout.FRAMES, err.problem)
    except Exception as err:
        add(layout.FRAMES, f"unreadable: {err}")
    return n


def _check_frame_poses(fr: dict[str, np.ndarray], add: Add) -> None:
    """The poses of the rows with ``has_pose``: finite, unit quaternions, sane positions."""
    hp = fr["has_pose"].astype(bool)
    q = np.stack([fr[k] for k in ("qx", "qy", "qz", "qw")], 1)[hp]
    xyz = np.stack([fr[k] for k in ("x", "y", "z")], 1)[hp]
    if not np.all(np.isfinite(q)) or not np.all(np.isfinite(xyz)):
        add(layout.FRAMES, "rows with has_pose hold NaN")
    elif q.size and np.max(np.abs(np.linalg.norm(q, axis=1) - 1)) > 1e-6:
        add(layout.FRAMES, "rows with has_pose hold non-unit quaternions")
    elif xyz.size and np.max(np.abs(xyz)) > MAX_POSE_VALUE:
        add(layout.FRAMES, f"rows with has_pose hold positions beyond {MAX_POSE_VALUE:g} m")


def _check_time_span(info: SequenceInfo, t_ns: np.ndarray, add: Add) -> None:
    """``sequence.json``'s time span: the frames' first and last stamps, and its duration."""
    span = info.time_span
    if t_ns.size and (span.start_ns, span.end_ns) != (int(t_ns[0]), int(t_ns[-1])):
        add(
            layout.SEQUENCE_JSON,
            f"time_span {span.start_ns}..{span.end_ns} ns is not the frames' "
            f"{int(t_ns[0])}..{int(t_ns[-1])}",
        )
    if abs(span.duration_s - (span.end_ns - span.start_ns) / 1e9) > 1e-6:
        add(
            layout.SEQUENCE_JSON,
            f"time_span.duration_s {span.duration_s:g} is not end_ns - start_ns "
            f"({(span.end_ns - span.start_ns) / 1e9:g} s)",
        )


def _check_poses(seq: Path, info: SequenceInfo, add: Add) -> None:
    """``poses.parquet`` against its schema and ``sequence.json``."""
    try:
        t = read_table(seq / layout.POSES, max_rows=info.counts.poses)
        for problem in check_table("poses", t.schema, info.schema_version):
            add(layout.POSES, problem)
        if extra := undeclared_columns(seq / layout.POSES, "poses"):
            add(layout.POSES, extra)
        pt = t.column("t_ns").to_numpy()
        if pt.size > 1 and not np.all(np.diff(pt) > 0):
            add(layout.POSES, "t_ns is not strictly increasing")
        if t.num_rows != info.counts.poses:
            add(
                layout.POSES,
                f"{t.num_rows} rows but sequence.json counts {info.counts.poses} poses",
            )
    except ZjhvoError as err:
        add(layout.POSES, err.problem)
    except Exception as err:
        add(layout.POSES, f"unreadable: {err}")


def _check_pairs(seq: Path, n: int | None, version: int, add: Add) -> None:
    """``pairs.parquet``, when built: its schema, and no more pairs than ``n`` frames make."""
    if not (seq / layout.PAIRS).is_file():
        return
    try:
        for problem in check_table("pairs", read_schema(seq / layout.PAIRS), version):
            add(layout.PAIRS, problem)
        if extra := undeclared_columns(seq / layout.PAIRS, "pairs"):
            add(layout.PAIRS, extra)
        rows = count_pairs(seq / layout.PAIRS)  # from the footer
        if n is not None and rows > n * (n - 1):
            add(
                layout.PAIRS,
                f"declares {rows} pairs, more than the {n * (n - 1)} that {n} frames can make",
            )
        elif n is not None:
            check_pairs(seq / layout.PAIRS, n)  # i and j are frames (a row group at a time)
    except ZjhvoError as err:
        add(layout.PAIRS, err.problem)
    except Exception as err:
        add(layout.PAIRS, f"unreadable: {err}")


def image_problem(buf: np.ndarray, codec: str, cam: str, w: int, h: int) -> str | None:
    """What is wrong with one stored image of camera ``cam`` (``w`` x ``h`` by its
    calibration, stored as ``codec``), or None: not of its codec, not decodable, another size."""
    import cv2

    if not has_codec(buf, codec):
        return f"is not a {codec.upper()} (the codec named for {cam})"
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        return "does not decode"
    if img.shape[1] != w or img.shape[0] != h:
        return f"decodes to {img.shape[1]}x{img.shape[0]}, calibration says {w}x{h}"
    return None


def _decode_range(
    args: tuple[str, str, int, int, int, int, int],
) -> list[tuple[str, int, str]]:
    from .layout.images import camera_images

    path, cam, a, b, w, h, version = args
    bad = []
    with camera_images(Path(path), cam, version) as (read, codec):
        for k in range(a, b):
            why = image_problem(read(k), codec, cam, w, h)
            if why:
                bad.append((cam, k, why))
    return bad


def _decode_all(
    seq: Path,
    rig: RigCalibration,
    n: int,
    jobs: int | None,
    progress: bool = False,
    version: int = SCHEMA_VERSION,
) -> list[Finding]:
    jobs = jobs or os.cpu_count() or 1
    step = max(1, min(256, n // jobs + 1))
    tasks = [
        (str(seq / layout.IMAGES), c.name, a, min(n, a + step), c.width, c.height, version)
        for c in rig.cameras
        for a in range(0, n, step)
    ]
    out = []
    from tqdm import tqdm

    with (
        ProcessPoolExecutor(max_workers=jobs) as ex,
        tqdm(
            total=n * len(rig.cameras), unit="img", desc=f"decode {seq.name}", disable=not progress
        ) as bar,
    ):
        for task, bad in zip(tasks, ex.map(_decode_range, tasks), strict=True):
            bar.update(task[3] - task[2])
            out += [
                Finding(seq.name, layout.IMAGES, f"camera {c} frame {k}: {why}")
                for c, k, why in bad
            ]
    return out
