"""Trajectory trees: the published release ``ZJH-VO/Floor_XX/traj_N/<cam>/<sec>.<usec>.jpg``, a TUM
pose file per trajectory (``tum_gt.txt``, ``poses.txt`` or the profile's name) and a calibration
file (``calibration.yaml``, ``calibration.txt`` or the profile's name) in the trajectory folder or
above it; any image folder tree of that shape, with the camera folders the profile names."""

from __future__ import annotations

import hashlib
import heapq
import math
import os
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import SourceError
from ..geometry import MAX_POSE_VALUE
from ..inputs import UnreadableInput, open_regular, read_bytes, require_regular
from .codecs import image_size

POSE_FILES = ("tum_gt.txt", "poses.txt")
CALIBRATION_FILES = ("calibration.yaml", "calibration.txt")
IMAGE_SUFFIXES = {".jpg": "jpeg", ".jpeg": "jpeg", ".png": "png"}
_STAMP_RE = re.compile(r"^(\d+)(?:\.(\d{1,9}))?$")

# ---------------------------------------------------------------------------- hostile files
# Trees come from other labs: a file is read only when it is a regular file (a FIFO, device or
# folder in its place is refused, never waited on), of at most the bytes its format can have,
# line by line with a bounded line length, its numbers finite and of sane magnitude.

#: The longest line of a text file of a tree: a KITTI pose line of 12 numbers at full precision
#: is ~300 characters, an Oxford ins.csv row ~250, an NCLT undistortion map line ~40.
MAX_LINE_CHARS = 4096
#: Calibration-like files (KITTI calib.txt, NCLT K_cam/x_lb3, RobotCar models and extrinsics):
#: a few hundred bytes each.
MAX_CALIBRATION_BYTES = 1 << 20
#: Frame lists (KITTI times.txt ~60 KB for 4,500 frames, RobotCar .timestamps ~1 MB an hour).
MAX_STAMPS_BYTES = 16 << 20
#: Pose files: KITTI's are < 1 MB, a TUM file of an hour at 100 Hz ~30 MB, RobotCar's ins.csv
#: ~50 MB an hour, NCLT's ground truth up to ~100 MB (2.5 h sessions): 4x the largest.
MAX_POSE_FILE_BYTES = 512 << 20
#: One image file: the published images are 0.1-6 MB (NCLT's raw Ladybug3 TIFFs the largest).
MAX_IMAGE_BYTES = 64 << 20
#: The most pixels an image may declare (width x height) before it is decoded: 16x the largest
#: camera of these datasets (the Ladybug3's 1616 x 1232 = 2 Mpx), so that decoding, demosaicing,
#: undistorting and turning one (a few copies of 3 bytes a pixel) stays in a few hundred MB. A
#: 50 KB PNG can declare 50000 x 50000 pixels (7.5 GB decoded).
MAX_IMAGE_PIXELS = 1 << 25
INT64_MAX = (1 << 63) - 1


def _os_reason(err: OSError) -> str:
    if isinstance(err, UnreadableInput):
        return str(err)
    if isinstance(err, IsADirectoryError):
        return "a folder, not a regular file"
    return err.strerror or str(err)


def file_bytes(path: Path, max_bytes: int, what: str = "file") -> bytes:
    """The bytes of the regular file ``path`` (at most ``max_bytes``), else a ``SourceError``."""
    try:
        return read_bytes(path, max_bytes)
    except OSError as err:
        raise SourceError(f"cannot read the {what}: {_os_reason(err)}", path=path) from err


def check_regular(path: Path, max_bytes: int | None = None, what: str = "file") -> None:
    """A ``SourceError`` unless ``path`` is a regular file (of at most ``max_bytes``)."""
    try:
        st = require_regular(path)
    except UnreadableInput as err:
        raise SourceError(
            f"the {what} is {err}", path=path, hint="replace it with the file itself"
        ) from err
    except OSError as err:
        raise SourceError(f"cannot read the {what}: {_os_reason(err)}", path=path) from err
    if max_bytes is not None and st.st_size > max_bytes:
        raise SourceError(
            f"the {what} has {st.st_size} bytes, more than the {max_bytes} such a file may have",
            path=path,
        )


def text_lines(
    path: Path, max_bytes: int, what: str = "file", max_line: int = MAX_LINE_CHARS
) -> Iterator[tuple[int, str]]:
    """``(line number, line)`` of the UTF-8 text file ``path``, read line by line: a
    ``SourceError`` when it is no regular file, has more than ``max_bytes`` or a line longer
    than ``max_line`` characters (so a 100 MB line costs 4 KB, not 100 MB)."""
    try:
        f = open_regular(path, max_bytes)
    except OSError as err:
        raise SourceError(f"cannot read the {what}: {_os_reason(err)}", path=path) from err
    total = 0
    with f:
        n = 0
        while True:
            try:
                raw = f.readline(max_line + 2)
            except OSError as err:
                raise SourceError(f"cannot read the {what}: {_os_reason(err)}", path=path) from err
            if not raw:
                return
            n += 1
            total += len(raw)
            if total > max_bytes:  # grew while read
                raise SourceError(f"the {what} grew past {max_bytes} bytes", path=path)
            line = raw.rstrip(b"\r\n")
            if len(line) > max_line:
                raise SourceError(
                    f"line {n} is longer than {max_line} characters (no {what} has such lines)",
                    path=path,
                    hint="the file is damaged or not the file its name says",
                )
            try:
                yield n, line.decode("utf-8")
            except UnicodeDecodeError:
                raise SourceError(
                    f"line {n} is not UTF-8 text (the {what} is damaged)", path=path
                ) from None


def finite_numbers(
    path: Path,
    lineno: int,
    tokens: list[str],
    limit: float | None = MAX_POSE_VALUE,
) -> list[float]:
    """``tokens`` as floats, a ``SourceError`` naming the line for NaN, infinities and, with
    ``limit``, magnitudes beyond it (``ValueError`` for a token that is no number)."""
    vals = [float(v) for v in tokens]
    for v, t in zip(vals, tokens, strict=True):
        if not math.isfinite(v):
            raise SourceError(
                f"line {lineno}: {t[:40]!r} is not a finite number",
                path=path,
                hint="NaN and infinities are not read: the file is damaged",
            )
        if limit is not None and abs(v) > limit:
            raise SourceError(
                f"line {lineno}: {v:g} is beyond {limit:g} in magnitude (no such file holds "
                "such numbers)",
                path=path,
            )
    return vals


def stamp_ns(text: str, path: Path, lineno: int, what: str = "stamp") -> int:
    """Decimal seconds -> ns (``parse_stamp_ns``), a ``SourceError`` naming the line when it is
    no number, not finite, negative or beyond int64 nanoseconds (the year 2262)."""
    try:
        t = parse_stamp_ns(text)
    except (ValueError, OverflowError):
        raise SourceError(
            f"line {lineno}: {what} {text[:40]!r} is not a finite number of seconds", path=path
        ) from None
    if not 0 <= t <= INT64_MAX:
        raise SourceError(f"line {lineno}: {what} {text[:40]!r} is outside 0 .. 9.2e9 s", path=path)
    return t


def integer_stamp(text: str, path: Path, lineno: int, what: str = "stamp") -> int:
    """A non-negative integer stamp (microseconds) that fits int64 nanoseconds, else a
    ``SourceError`` naming the line."""
    s = text.strip()
    if not s.isascii() or not s.isdigit() or len(s) > 19:
        raise SourceError(
            f"line {lineno}: {what} {s[:40]!r} is not a non-negative integer", path=path
        )
    v = int(s)
    if v * 1000 > INT64_MAX:
        raise SourceError(f"line {lineno}: {what} {v} is too large", path=path)
    return v


def increasing(stamps: list[int], path: Path, what: str = "stamp", first_line: int = 1) -> None:
    """A ``SourceError`` naming the first stamp that repeats or goes back (``stamps[k]`` is on
    line ``first_line + k`` unless the caller says otherwise)."""
    for k in range(1, len(stamps)):
        if stamps[k] <= stamps[k - 1]:
            how = "repeats" if stamps[k] == stamps[k - 1] else "goes back from"
            raise SourceError(
                f"line {first_line + k}: {what} {how} the one before ({stamps[k - 1]})",
                path=path,
                hint="frame stamps must increase: the file is damaged",
            )


def increasing_lines(stamps: Any, line_no: Any, path: Path, what: str = "the stamp") -> None:
    """``increasing`` for an array of stamps ``(n,)`` read from lines ``line_no`` ``(n,)``
    (vectorised: only the first stamp that repeats or goes back is looked at)."""
    import numpy as np

    bad = np.flatnonzero(stamps[1:] <= stamps[:-1])
    if bad.size:
        k = int(bad[0])
        increasing([int(stamps[k]), int(stamps[k + 1])], path, what, int(line_no[k + 1]) - 1)


def image_bytes(path: Path, suffix_codec: str | None) -> bytes:
    """An image file's bytes, checked before anything decodes them: a regular file of at most
    ``MAX_IMAGE_BYTES``; for PNG and JPEG whose header is sound, at most ``MAX_IMAGE_PIXELS``
    (a damaged header passes: conversion drops that frame and counts it, as for recordings)."""
    data = file_bytes(path, MAX_IMAGE_BYTES, "image")
    if suffix_codec in ("png", "jpeg"):
        size = image_size(data, suffix_codec)
        if isinstance(size, str):  # damaged: conversion drops its frame and counts it
            return data
        if size[0] * size[1] > MAX_IMAGE_PIXELS:
            raise SourceError(
                f"the image declares {size[0]}x{size[1]} pixels, more than the "
                f"{MAX_IMAGE_PIXELS} an image of these datasets may have (a decompression bomb?)",
                path=path,
            )
    return data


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
        and any(os.path.lexists(path / f) for f in pose_files)  # a FIFO too: refused on open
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
            if os.path.lexists(cand):  # a FIFO or folder too: refused when read, naming it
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
    """A TUM pose file, line by line (``text_lines``): lines of another field count or with a
    field that is no number are counted as malformed (and skipped); NaN, infinities, numbers
    beyond ``MAX_POSE_VALUE`` and stamps that are no time are refused naming their line."""
    out = TumPoses()
    for n, line in text_lines(path, MAX_POSE_FILE_BYTES, "pose file"):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            out.malformed += 1
            continue
        try:
            vals = tuple(finite_numbers(path, n, parts[1:]))
            finite_numbers(path, n, parts[:1], None)
        except ValueError:
            out.malformed += 1
            continue
        out.t_ns.append(stamp_ns(parts[0], path, n))
        out.rows.append(vals)
    return out


def inside_tree(p: Path, tree: Path, what: str = "file") -> Path:
    """``p``, refused (``SourceError``) when it, its links resolved, lies outside ``tree``."""
    if _inside(p, tree):
        return p
    if not p.is_symlink() and not p.exists():
        raise SourceError(f"the {what} is missing", path=p)
    raise SourceError(
        f"the {what} is a link that leads out of the dataset folder {tree}",
        path=p,
        hint="copy the file (or folder) into the tree instead of linking it",
    )


@dataclass
class ReleaseImage:
    cam: str
    stamp_ns: int
    path: Path
    codec: str = "jpeg"


def _inside(p: Path, tree: Path) -> bool:
    """Whether ``p``, links resolved, lies inside ``tree`` (a link loop: no)."""
    try:
        p.resolve(strict=True).relative_to(tree.resolve())
        return True
    except (OSError, RuntimeError, ValueError):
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
            inside_tree(d, path, "camera folder")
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
            for a, b in zip(items, items[1:], strict=False):
                if a.stamp_ns == b.stamp_ns:
                    raise SourceError(
                        f"images {a.path.name} and {b.path.name} name the same stamp",
                        path=d,
                        hint="remove one of them",
                    )
            self._lists[cam] = items
        pf = next((path / f for f in pose_files if os.path.lexists(path / f)), None)
        if pf is None:
            raise SourceError(
                f"no pose file (looked for {list(pose_files)})",
                path=path,
                hint="name it in the profile: localisation: {file: NAME}",
            )
        inside_tree(pf, path, "pose file")
        check_regular(pf, MAX_POSE_FILE_BYTES, "pose file")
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
            data = image_bytes(rec.path, rec.codec)
            self.file_digests[str(rec.path.relative_to(self.path))] = hashlib.sha256(
                data
            ).hexdigest()
            yield rec, data
