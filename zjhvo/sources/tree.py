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
from ..layout.documents import Topics
from ..poses import PoseStream
from ..profiles import Profile
from ..read.release import (
    CALIBRATION_FILES,
    POSE_FILES,
    ReleaseTrajectory,
    check_regular,
    find_calibration,
    find_release_trajectories,
    inside_tree,
    read_tum,
)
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
        tum = read_tum(self.traj.pose_file)
        poses = PoseStream(source=self.traj.pose_file.name)
        rows = np.asarray(tum.rows, dtype=np.float64).reshape(-1, 7)
        poses.extend(np.asarray(tum.t_ns, dtype=np.int64), rows[:, :3], rows[:, 3:])
        rig = read_release_calibration(
            self.calib_file, self.profile.camera_names, dict(sizes) or (1152, 720)
        )
        warnings = []
        if tum.malformed:
            warnings.append(
                f"{tum.malformed} malformed lines in {self.traj.pose_file.name} skipped"
            )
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
                "malformed_pose_lines": tum.malformed,
            },
            warnings=tuple(warnings),
            provenance=Provenance(
                file_digests=dict(self.traj.file_digests),
                calibration_file=self.calib_file.resolve(),
            ),
        )
