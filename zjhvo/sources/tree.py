"""Trajectory trees as a Source: the published release and any image-folder tree of its shape.

One trajectory folder holds a folder of ``<sec>.<usec>.jpg`` (or ``.png``) images per camera (the
profile's ``image_dir``, default the camera's name), a TUM pose file (the profile's
``localisation.file``, else ``tum_gt.txt`` or ``poses.txt``) and finds its calibration file
(``--calibration``, the profile's ``calibration.file``, else ``calibration.yaml`` or
``calibration.txt``) in its folder or the nearest one above it, up to the tree's root.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from ..calibration import read_release_calibration
from ..errors import CalibrationError
from ..geometry import MAX_POSE_VALUE
from ..layout.documents import Topics
from ..poses import PoseStream
from ..profiles import Profile
from ..read.release import (
    CALIBRATION_FILES,
    MAX_POSE_FILE_BYTES,
    POSE_FILES,
    ReleaseTrajectory,
    check_regular,
    find_calibration,
    find_release_trajectories,
    finite_numbers,
    inside_tree,
    stamp_ns,
)
from ..textarrays import MAX_POSE_LINES, Block, decimal_stamps, decoded, file_blocks, floats
from .base import CameraImage, ClosingSource, OpenOptions
from .result import Provenance, SourceResult


def image_dirs(profile: Profile) -> dict[str, str]:
    return {c.name: c.image_dir or c.name for c in profile.cameras}


def pose_files(profile: Profile) -> tuple[str, ...]:
    own = profile.localisation.file
    return (own, *(f for f in POSE_FILES if f != own)) if own else POSE_FILES


def calibration_files(profile: Profile) -> tuple[str, ...]:
    own = profile.calibration.file
    return (own, *(f for f in CALIBRATION_FILES if f != own)) if own else CALIBRATION_FILES


def find(path: Path, profile: Profile) -> list[Path]:
    """Every trajectory folder at or under ``path``."""
    if not path.is_dir() or (path / "metadata.yaml").is_file():
        return []
    return find_release_trajectories(path, tuple(image_dirs(profile).values()), pose_files(profile))


def open_source(path: Path, profile: Profile, options: OpenOptions) -> TreeSource:
    return TreeSource(path, profile, options)


def read_tum_into(path: Path, stream: PoseStream) -> int:
    """The TUM pose file ``path`` read streaming into ``stream`` (``zjhvo.textarrays``) by the
    rules of ``read.release.read_tum``: lines of another field count, or with a field that is
    no number, are malformed (skipped; their count is returned); NaN, infinities, numbers
    beyond ``MAX_POSE_VALUE`` and stamps that are no time are refused naming their line."""
    malformed = 0
    for b in file_blocks(path, MAX_POSE_FILE_BYTES, "pose file", max_lines=MAX_POSE_LINES):
        done = _tum_fast(b, stream) if b.plain else None
        malformed += done if done is not None else _tum_slow(b, path, stream)
    return malformed


def _tum_fast(b: Block, stream: PoseStream) -> int | None:
    """A block of plain text parsed with numpy into ``stream``: its malformed lines, or
    ``None`` (nothing added) when any line needs ``_tum_slow``."""
    texts, malformed = [], 0
    for ln in b.lines:
        s = ln.strip()
        if s and s[0] != 35:  # not '#'
            t = s.replace(b",", b" ")
            if len(t.split()) == 8:
                texts.append(t)
            else:
                malformed += 1
    x = floats(b"\n".join(texts), 8 * len(texts))
    if x is None:
        return None
    x = x.reshape(-1, 8)
    with np.errstate(invalid="ignore"):
        if not (np.isfinite(x).all() and (np.abs(x[:, 1:]) <= MAX_POSE_VALUE).all()):
            return None
    st = decimal_stamps([t.split(None, 1)[0] for t in texts])
    if st is None or not st.fits.all() or (st.ns < 0).any():
        return None
    stream.extend(st.ns, x[:, 1:4], x[:, 4:])
    return malformed


def _tum_slow(b: Block, path: Path, stream: PoseStream) -> int:
    """A block read line by line, as ``read.release.read_tum`` reads."""
    malformed = 0
    t_ns, rows = [], []
    for n, line in decoded(b, path, "pose file"):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            malformed += 1
            continue
        try:
            vals = finite_numbers(path, n, parts[1:])
            finite_numbers(path, n, parts[:1], None)
        except ValueError:
            malformed += 1
            continue
        t_ns.append(stamp_ns(parts[0], path, n))
        rows.append(vals)
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    stream.extend(np.asarray(t_ns, dtype=np.int64), a[:, :3], a[:, 3:])
    return malformed


def _within(p: Path, tree: Path) -> bool:
    try:
        p.resolve(strict=True).relative_to(tree)
        return True
    except (OSError, RuntimeError, ValueError):
        return False


class TreeSource(ClosingSource):
    """One trajectory folder opened for conversion with ``profile``."""

    kind = "release"
    hashes_files = True  # images are hashed as they are read (Provenance.file_digests)

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        self.path = Path(path)
        self.profile = profile
        self.traj = ReleaseTrajectory(
            self.path, profile.camera_names, image_dirs(profile), pose_files(profile)
        )
        stop = options.tree_root or self.path
        calib = options.calibration or find_calibration(self.path, stop, calibration_files(profile))
        if calib is None:
            raise CalibrationError(
                f"no calibration file ({list(calibration_files(profile))}) in the trajectory "
                "folder or above it",
                path=self.path,
                hint="pass --calibration FILE, or name it in the profile (calibration: {file: NAME})",
            )
        self.calib_file = Path(calib)
        if not options.calibration:  # found in the tree (a file given by the user is trusted)
            inside_tree(self.calib_file, stop, "calibration file")
            check_regular(self.calib_file, None, "calibration file")

    def files(self) -> list[Path]:
        """The tree's regular files, less links that lead out of it (never read)."""
        return sorted(
            x for x in self.path.rglob("*") if x.is_file() and _within(x, self.path.resolve())
        )

    def progress_total(self) -> int | None:
        return self.traj.n_images

    def images(self) -> Iterator[CameraImage]:
        for rec, data in self.traj.images():
            yield CameraImage(rec.cam, rec.stamp_ns, rec.stamp_ns, data, rec.codec)

    def finish(self, sizes: Mapping[str, tuple[int, int]]) -> SourceResult:
        poses = PoseStream(source=self.traj.pose_file.name)
        malformed = read_tum_into(self.traj.pose_file, poses)
        rig = read_release_calibration(
            self.calib_file, self.profile.camera_names, dict(sizes) or (1152, 720)
        )
        warnings = []
        if malformed:
            warnings.append(f"{malformed} malformed lines in {self.traj.pose_file.name} skipped")
        if self.traj.bad_names:
            warnings.append(
                f"images with names that are not <sec>.<usec>.jpg skipped: {dict(self.traj.bad_names)}"
            )
        return SourceResult(
            kind="release",
            poses=poses,
            calibration=rig,
            topics=Topics(
                cameras=image_dirs(self.profile),
                localisation={"file": self.traj.pose_file.name, "type": "tum"},
            ),
            counts={
                "camera_messages": self.traj.n_images,
                "malformed_pose_lines": malformed,
            },
            warnings=tuple(warnings),
            provenance=Provenance(
                file_digests=dict(self.traj.file_digests),
                calibration_file=self.calib_file.resolve(),
            ),
        )
