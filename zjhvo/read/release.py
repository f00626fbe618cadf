"""Trajectory trees: the published release ``ZJH-VO/Floor_XX/traj_N/<cam>/<sec>.<usec>.jpg``, a TUM
pose file per trajectory (``tum_gt.txt``, ``poses.txt`` or the profile's name) and a calibration
file (``calibration.yaml``, ``calibration.txt`` or the profile's name) in the trajectory folder or
above it; any image folder tree of that shape, with the camera folders the profile names."""

from __future__ import annotations

import hashlib
import heapq
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SourceError

POSE_FILES = ("tum_gt.txt", "poses.txt")
CALIBRATION_FILES = ("calibration.yaml", "calibration.txt")
IMAGE_SUFFIXES = {".jpg": "jpeg", ".jpeg": "jpeg", ".png": "png"}
_STAMP_RE = re.compile(r"^(\d+)(?:\.(\d{1,9}))?$")


def parse_stamp_ns(text: str) -> int:
    """Decimal seconds (``1700000000.123456``) -> integer ns, exactly (no float rounding)."""
    m = _STAMP_RE.match(text)
    if m:
        sec, frac = m.group(1), (m.group(2) or "")
        return int(sec) * 1_000_000_000 + int(frac.ljust(9, "0"))
    return round(float(text) * 1e9)  # exponent notation: best effort


def is_release_trajectory(
    path: Path, image_dirs: tuple[str, ...], pose_files: tuple[str, ...] = POSE_FILES
) -> bool:
    """A folder with a pose file and at least one of the camera folders."""
    return (
        path.is_dir()
        and any((path / f).is_file() for f in pose_files)
        and any((path / c).is_dir() for c in image_dirs)
    )


def find_release_trajectories(
    root: Path, image_dirs: tuple[str, ...], pose_files: tuple[str, ...] = POSE_FILES
) -> list[Path]:
    """Every trajectory folder under ``root`` (or ``root`` itself), sorted."""
    if is_release_trajectory(root, image_dirs, pose_files):
        return [root]
    found = []
    for pose_file in pose_files:
        for p in root.rglob(pose_file):
            if is_release_trajectory(p.parent, image_dirs, pose_files) and p.parent not in found:
                found.append(p.parent)
    return sorted(found)


def find_calibration(
    traj: Path, stop: Path, names: tuple[str, ...] = CALIBRATION_FILES
) -> Path | None:
    """The first of ``names`` in the trajectory folder or the nearest parent up to ``stop``."""
    cur = traj
    while True:
        for name in names:
            cand = cur / name
            if cand.is_file():
                return cand
        if cur == stop or cur.parent == cur:
            return None
        cur = cur.parent


@dataclass
class TumPoses:
    t_ns: list[int] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)
    malformed: int = 0


def read_tum(path: Path) -> TumPoses:
    out = TumPoses()
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise SourceError(f"cannot read pose file: {err}", path=path) from err
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            out.malformed += 1
            continue
        try:
            t = parse_stamp_ns(parts[0])
            vals = tuple(float(v) for v in parts[1:])
        except ValueError:
            out.malformed += 1
            continue
        out.t_ns.append(t)
        out.rows.append(vals)
    return out


@dataclass
class ReleaseImage:
    cam: str
    stamp_ns: int
    path: Path
    codec: str = "jpeg"


def _inside(p: Path, tree: Path) -> bool:
    """Whether ``p``, links resolved, lies inside ``tree``."""
    try:
        p.resolve(strict=True).relative_to(tree.resolve())
        return True
    except (OSError, ValueError):
        return False


class ReleaseTrajectory:
    """One trajectory folder of the release, read as a stamp-ordered stream of camera images."""

    def __init__(
        self,
        path: Path,
        cameras: tuple[str, ...],
        image_dirs: dict[str, str],
        pose_files: tuple[str, ...] = POSE_FILES,
    ) -> None:
        self.path = path
        self.cameras = cameras
        self.image_dirs = image_dirs
        self.bad_names: Counter[str] = Counter()
        self._lists: dict[str, list[ReleaseImage]] = {}
        for cam in cameras:
            d = path / image_dirs.get(cam, cam)
            if not d.is_dir():
                raise SourceError(
                    f"camera folder {d.name!r} (camera {cam}) is missing",
                    path=path,
                    hint=f"a trajectory needs folders {[image_dirs.get(c, c) for c in cameras]}; "
                    f"name renamed folders in the profile (cameras: {cam}: {{image_dir: ...}})",
                )
            items = []
            for p in d.iterdir():
                codec = IMAGE_SUFFIXES.get(p.suffix.lower())
                if codec is None:
                    continue
                if p.is_symlink() and not _inside(p, path):
                    raise SourceError(
                        f"image is a link to {p.resolve()}, outside the trajectory folder",
                        path=p,
                        hint="copy the image into the tree instead of linking it",
                    )
                m = _STAMP_RE.match(p.stem)
                if not m:
                    self.bad_names[cam] += 1
                    continue
                items.append(ReleaseImage(cam, parse_stamp_ns(p.stem), p, codec))
            items.sort(key=lambda r: r.stamp_ns)
            if not items:
                raise SourceError(
                    f"camera folder {d.name!r} holds no <sec>.<usec>.jpg (or .png) images", path=d
                )
            self._lists[cam] = items
        pf = next((path / f for f in pose_files if (path / f).is_file()), None)
        if pf is None:
            raise SourceError(
                f"no pose file (looked for {list(pose_files)})",
                path=path,
                hint="name it in the profile: localisation: {file: NAME}",
            )
        self.pose_file = pf
        self.file_digests: dict[str, str] = {}

    @property
    def n_images(self) -> int:
        return sum(len(v) for v in self._lists.values())

    def files(self) -> list[Path]:
        return [r.path for v in self._lists.values() for r in v] + [self.pose_file]

    def images(self) -> Iterator[tuple[ReleaseImage, bytes]]:
        """All images of all cameras in stamp order, with their bytes (hashed on the way)."""
        for rec in heapq.merge(*self._lists.values(), key=lambda r: r.stamp_ns):
            if rec.path.is_symlink() and not _inside(rec.path, self.path):  # changed meanwhile
                raise SourceError("image is a link outside the trajectory folder", path=rec.path)
            try:
                data = rec.path.read_bytes()
            except OSError as err:
                raise SourceError(f"cannot read image: {err}", path=rec.path) from err
            self.file_digests[str(rec.path.relative_to(self.path))] = hashlib.sha256(
                data
            ).hexdigest()
            yield rec, data
