"""What the published datasets' sources (KITTI odometry, NCLT, Oxford Radar RobotCar) share.

Each of them is a folder of image files per camera, named (or listed) by stamp, beside a pose
file and calibration files in the dataset's own conventions. ``PublishedSource`` streams the
images in stamp order, hashing each file as it is read, and turns each into the stored image
through the camera's ``ImagePlan``: the original bytes when nothing has to change (a PNG kept as
PNG), else decoded, demosaiced, undistorted through a lookup map, turned upright, and encoded
once as the profile's codec (``png`` lossless, or ``jpeg`` at its quality).

Frames helpers: ``rot_zyx`` (R = Rz(yaw) Ry(pitch) Rx(roll), the convention of NCLT and of the
RobotCar SDK), ``FLIP_X`` (x forward, y right, z down -> REP-103 x forward, y left, z up; also
NED -> a z-up map with x north, y west), ``ROT_CW_OLD_NEW`` (the optical frame of an image turned
90 degrees clockwise).
"""

from __future__ import annotations

import hashlib
import heapq
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..calibration import RigCalibration
from ..errors import SourceError
from ..geometry import MAX_POSE_VALUE, rotmat_to_quat
from ..layout.documents import Topics
from ..poses import PoseStream
from ..profiles import CameraSource, Profile
from ..read import pixels
from ..read.release import (
    MAX_CALIBRATION_BYTES,
    MAX_IMAGE_BYTES,
    check_regular,
    finite_numbers,
    image_bytes,
    inside_tree,
    text_lines,
)
from .base import CameraImage, ClosingSource, OpenOptions
from .result import Provenance, SourceResult

#: x forward, y right, z down (NCLT's and RobotCar's body frames, NED) <-> REP-103 (x forward,
#: y left, z up): a half turn about x, its own inverse.
FLIP_X = np.diag([1.0, -1.0, -1.0, 1.0])
FLIP_X.setflags(write=False)

#: ``R_old_new`` of an image turned 90 degrees clockwise: new pixel ``(u', v') = (H - 1 - v, u)``,
#: so the new optical axes are ``x' = -y``, ``y' = x`` of the old (``z`` unchanged).
ROT_CW_OLD_NEW = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

SOURCE_CODECS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".tif": "tiff", ".tiff": "tiff"}


def rot_zyx(roll: Any, pitch: Any, yaw: Any) -> np.ndarray:
    """``(..., 3, 3)`` R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians (scalars or arrays)."""
    r, p, y = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty((*r.shape, 3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def se3_xyzrpy(xyz: Any, rpy: Any) -> np.ndarray:
    """``(..., 4, 4)`` from translations ``(..., 3)`` and ZYX Euler angles ``(..., 3)``
    (roll, pitch, yaw; radians)."""
    xyz, rpy = np.asarray(xyz, np.float64), np.asarray(rpy, np.float64)
    t = np.zeros((*xyz.shape[:-1], 4, 4))
    t[..., :3, :3] = rot_zyx(rpy[..., 0], rpy[..., 1], rpy[..., 2])
    t[..., :3, 3] = xyz
    t[..., 3, 3] = 1.0
    return t


def K_turned_cw(K: np.ndarray, height: int) -> np.ndarray:
    """The intrinsics of an image of ``height`` rows turned 90 degrees clockwise."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.array([[fy, 0.0, height - 1 - cy], [0.0, fx, cx], [0.0, 0.0, 1.0]])


def add_poses(stream: PoseStream, t_ns: Iterable[int], T: np.ndarray) -> PoseStream:
    """Append ``T`` ``(M, 4, 4)`` (``T_map_ego``) at ``t_ns`` to ``stream``."""
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    q = rotmat_to_quat(T[:, :3, :3]) if len(T) else np.zeros((0, 4))
    stream.extend(np.asarray(t_ns, dtype=np.int64), T[:, :3, 3], q)
    return stream


def camera_dir(cam: CameraSource) -> str:
    """The folder of a camera's images (the profile's ``image_dir``, default its name)."""
    return cam.image_dir or cam.name


def find_folders(
    path: Path, is_one: Callable[[Path], bool], bases: Iterable[Path] | None = None
) -> list[Path]:
    """``[path]`` when it is one dataset folder, else the ones among the children of the first of
    ``bases`` (default: ``path``) that holds any, sorted."""
    if not path.is_dir():
        return []
    if is_one(path):
        return [path]
    for base in bases or (path,):
        if base.is_dir():
            found = sorted(p for p in base.iterdir() if is_one(p))
            if found:
                return found
    return []


def relpath(f: Path, base: Path) -> str:
    """``f`` relative to ``base`` (``..`` steps for files beside it: KITTI's poses, SDK models)."""
    return os.path.relpath(f, base) if f != base else f.name


def search_up(start: Path, stop: Path | None, names: Iterable[str]) -> Path | None:
    """The first of ``names`` in ``start`` or the nearest folder above it, up to ``stop`` (a
    FIFO or folder of the name too: the reader refuses it, naming it)."""
    names = tuple(names)
    cur = start
    while True:
        for n in names:
            if os.path.lexists(cur / n):
                return cur / n
        if cur == stop or cur.parent == cur or stop is None:
            return None
        cur = cur.parent


def read_lines(
    path: Path, max_bytes: int = MAX_CALIBRATION_BYTES, what: str = "file"
) -> list[tuple[int, str]]:
    """``(line number, line)`` of the non-empty lines of a small text file (``text_lines``: a
    regular file of at most ``max_bytes``, lines of at most 4096 characters)."""
    return [(k, ln) for k, ln in text_lines(path, max_bytes, what) if ln.strip()]


def numbers(
    path: Path,
    line: str,
    lineno: int,
    count: int | None = None,
    limit: float | None = MAX_POSE_VALUE,
) -> list[float]:
    """The numbers of one line (spaces or commas), ``count`` of them when given; NaN,
    infinities and (with ``limit``) magnitudes beyond it are refused naming the line."""
    tokens = line.replace(",", " ").split()
    if count is not None and len(tokens) != count:
        raise SourceError(f"line {lineno} has {len(tokens)} numbers, expected {count}", path=path)
    try:
        return finite_numbers(path, lineno, tokens, limit)
    except ValueError:
        raise SourceError(
            f"line {lineno} is not numbers: {line.strip()[:80]!r}", path=path
        ) from None


@dataclass(frozen=True, slots=True)
class ImageFile:
    """One image file of a camera at its stamp."""

    cam: str
    stamp_ns: int
    path: Path


@dataclass
class ImagePlan:
    """How one camera's files become stored images (see the module text)."""

    camera: CameraSource
    bayer: str | None = None  # demosaic with this pattern (rggb, gbrg, ...) first
    remap: tuple[np.ndarray, np.ndarray] | None = None  # undistortion maps (x, y), cv2.remap
    turn_cw: bool = False  # turn 90 degrees clockwise (upright)
    applied: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.bayer:
            self.applied.append(f"demosaiced ({self.bayer})")
        if self.remap is not None:
            self.applied.append("undistorted")
        if self.turn_cw:
            self.applied.append("turned 90 degrees clockwise")

    def stored(self, im: ImageFile, data: bytes) -> CameraImage:
        src = SOURCE_CODECS.get(im.path.suffix.lower())
        cam = self.camera
        if (
            src == cam.codec
            and not (self.bayer or self.turn_cw or self.remap is not None)
            and src is not None
        ):
            return CameraImage(im.cam, im.stamp_ns, im.stamp_ns, data, src)
        flags = cv2.IMREAD_UNCHANGED if self.bayer else cv2.IMREAD_COLOR
        px = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        if px is None:
            raise SourceError("the image cannot be decoded", path=im.path)
        if self.bayer:
            if px.ndim != 2:
                raise SourceError(
                    f"a Bayer ({self.bayer}) image must have one channel, this has {px.shape[2]}",
                    path=im.path,
                    hint="for already demosaiced folders (e.g. *_rect) choose them in the profile",
                )
            px = pixels.demosaic(px, self.bayer)
        if self.remap is not None:
            mx, my = self.remap
            if mx.shape != px.shape[:2]:
                raise SourceError(
                    f"the image is {px.shape[1]}x{px.shape[0]} but the undistortion map is "
                    f"{mx.shape[1]}x{mx.shape[0]}",
                    path=im.path,
                )
            px = cv2.remap(px, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if self.turn_cw:
            px = cv2.rotate(px, cv2.ROTATE_90_CLOCKWISE)
        out, codec = pixels.encode(px, cam.codec, cam.quality)
        extra: tuple[tuple[str, Any], ...] = (("source_format", src or im.path.suffix),)
        if codec == "jpeg":
            extra += (("quality", int(cam.quality)),)
        if self.applied:
            extra += (("processing", ", ".join(self.applied)),)
        return CameraImage(
            im.cam, im.stamp_ns, im.stamp_ns, out, codec, "zjhvo", (px.shape[1], px.shape[0]), extra
        )


class PublishedSource(ClosingSource):
    """The common half of the published datasets' sources. A subclass fills ``self.lists``
    (camera -> its ``ImageFile`` list, sorted), ``self.plans`` (camera -> ``ImagePlan``),
    ``self.extra_files`` (pose and calibration files read) and implements ``localisation``
    and ``calibration``."""

    kind = "published"
    hashes_files = True  # images are hashed as they are read (Provenance.file_digests)

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        self.path = Path(path)
        self.profile = profile
        self.options = options
        self.lists: dict[str, list[ImageFile]] = {}
        self.plans: dict[str, ImagePlan] = {}
        self.extra_files: list[Path] = []
        self.warnings: list[str] = []
        self.counts: dict[str, Any] = {}
        self.topics: dict[str, Any] = {}
        self.digests: dict[str, str] = {}
        # how the dataset's frames map into REP-103 (sequence.json ``source.frames``); with
        # ``T_ego_gt``, the ground truth's body in the ego frame: a relative motion of the ground
        # truth maps as T_ego_gt @ T_rel_gt @ inv(T_ego_gt)
        self.frames: dict[str, Any] = {}

    # ------------------------------------------------------------------ for subclasses
    def camera_folder(self, cam: CameraSource) -> Path:
        d = self.path / camera_dir(cam)
        if not d.is_dir():
            raise SourceError(
                f"camera folder {relpath(d, self.path)!r} (camera {cam.name}) is missing",
                path=self.path,
                hint=f"name the folder in the profile: cameras: {cam.name}: {{image_dir: ...}}",
            )
        inside_tree(d, self.path, "camera folder")
        return d

    @property
    def tree(self) -> Path:
        """The folder the source was found under (files searched above the dataset folder, such
        as KITTI's poses or the SDK's models, must lie in it); for a dataset folder given itself,
        the folder that holds it and the files found above it (``widen_tree``)."""
        return getattr(self, "_wide_tree", None) or self.options.tree_root or self.path

    @property
    def given_itself(self) -> bool:
        """Whether the dataset folder was named itself, not found under a folder named."""
        return self.options.tree_root is None or Path(self.options.tree_root) == self.path

    def widen_tree(self, found: Iterable[Path | None]) -> None:
        """For a dataset folder given itself: the files ``found`` above it (searched in its
        parents) belong to the tree read, which becomes the folder holding them and it."""
        near = [Path(f).absolute() for f in found if f is not None]
        if self.given_itself and near:
            self._wide_tree = Path(os.path.commonpath([self.path.absolute(), *near]))

    def inside(self, p: Path) -> Path:
        """``p`` itself, refused when it is a link that leads out of the dataset folder."""
        if p.is_symlink():
            inside_tree(p, self.path, "image")
        return p

    def add_file(self, p: Path, max_bytes: int | None = None, what: str = "file") -> Path:
        """``p`` checked (inside the tree, links resolved; a regular file of at most
        ``max_bytes``) and listed among the files read."""
        inside_tree(p, self.tree, what)
        check_regular(p, max_bytes, what)
        if p not in self.extra_files:
            self.extra_files.append(p)
        return p

    def image(self, p: Path) -> bytes:
        """An image file's bytes (``image_bytes``: regular, bounded, its header sound and of a
        sane size), refused when it links out of the dataset folder."""
        return image_bytes(self.inside(p), SOURCE_CODECS.get(p.suffix.lower()))

    # ------------------------------------------------------------------ Source protocol
    def files(self) -> list[Path]:
        """Every file read; each checked first (a link out of the tree, a FIFO or an oversized
        image is refused here, before anything hashes or reads it)."""
        images = {im.path for v in self.lists.values() for im in v}
        for f in sorted(images):
            self.inside(f)
            check_regular(f, MAX_IMAGE_BYTES, "image")
        for f in self.extra_files:
            inside_tree(f, self.tree)
            check_regular(f)
        return sorted(images | set(self.extra_files))

    def progress_total(self) -> int | None:
        return sum(len(v) for v in self.lists.values())

    def images(self) -> Iterator[CameraImage]:
        for im in heapq.merge(*self.lists.values(), key=lambda r: r.stamp_ns):
            data = self.image(im.path)
            self.digests[relpath(im.path, self.path)] = hashlib.sha256(data).hexdigest()
            yield self.plans[im.cam].stored(im, data)

    def localisation(self) -> PoseStream:
        """After ``images``: the dataset's ground truth as ``T_map_ego`` samples."""
        raise NotImplementedError

    def calibration(self, sizes: Mapping[str, tuple[int, int]]) -> RigCalibration:
        """The rig, from the dataset's own files (``sizes``: each camera's stored size)."""
        raise NotImplementedError

    def finish(self, sizes: Mapping[str, tuple[int, int]]) -> SourceResult:
        poses = self.localisation()
        rig = self.calibration(sizes)
        cams = {
            c: {
                "folder": relpath(v[0].path.parent, self.path) if v else None,
                "files": len(v),
                "processing": self.plans[c].applied,
            }
            for c, v in self.lists.items()
        }
        return SourceResult(
            kind=self.kind,
            poses=poses,
            calibration=rig,
            topics=Topics.from_dict({"cameras": cams, **self.topics}),
            counts={"camera_messages": self.progress_total() or 0, **self.counts},
            warnings=tuple(self.warnings),
            provenance=Provenance(file_digests=dict(self.digests), frames=dict(self.frames)),
        )
