"""NCLT (University of Michigan North Campus Long-Term) as a Source.

A session folder ``<date>/`` holds the Ladybug3 images of one camera folder (the profile's
``image_dir``): the published ``lb3/Cam{0..5}/<utime>.tiff`` (distorted, sideways) or the
undistorted, scaled ``lb3_u_s_384/Cam{n}/<utime>.jpg`` that BEV-ODOM2 reads; the ground truth
``ground_truth/groundtruth_<date>.csv`` (or beside the images); and, in the session folder or
above it, ``cam_params/`` with ``K_cam{n}.csv``, ``x_lb3_c{n}.csv`` and, for the raw images, the
undistortion map ``U2D_Cam{n}_1616X1232.txt``.

Conventions (NCLT's paper and its ``project_vel_to_cam.py`` / ``undistort.py``):

- ground truth rows ``utime, x, y, z, roll, pitch, yaw``: the body (x forward, y right, z down)
  in a world frame with z down, R = Rz(yaw) Ry(pitch) Rx(roll), radians, microseconds;
- ``x_lb3_c{n}.csv``: camera n in the Ladybug3 frame, ``x y z roll pitch yaw`` in degrees, the
  same Euler order; the Ladybug3 in the body: ``[0.035, 0.002, -1.23, -179.93, -0.23, 0.50]``;
- ``K_cam{n}.csv``: the intrinsics of the undistorted 1616 x 1232 image as stored (sideways),
  applied to the ``x_lb3_c`` frame itself (``project_vel_to_cam.py``: ``K @ T_c_body @ p``);
- ``U2D``: per undistorted pixel (``row col``), the distorted one (``v u``): a ``cv2.remap``.

What zjhvo stores: **ego** = the body turned into REP-103 (x forward, y left, z up) and the map
= the world turned likewise (both a half turn about x, done once); images **undistorted** (the
raw ones through U2D: distortion *applied*, ``D`` empty) and **upright** (turned 90 degrees
clockwise, as BEV-ODOM2 turns them), with K and ``T_ego_cam`` of the stored image. For
``lb3_u_s_384`` the scale is measured from the images (their width over 1616, checked against
1232) and the pixel-centre convention of OpenCV's resize is assumed; a folder cropped as well
needs its own calibration (``--calibration``).
"""

from __future__ import annotations

import io
import os
import re
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calibration import CameraCalibration, RigCalibration, read_release_calibration
from ..errors import CalibrationError, SourceError
from ..geometry import MAX_POSE_VALUE
from ..poses import PoseStream
from ..profiles import Profile
from ..read.codecs import image_size
from ..read.release import (
    INT64_MAX,
    MAX_IMAGE_PIXELS,
    MAX_POSE_FILE_BYTES,
    inside_tree,
    text_lines,
)
from ..textarrays import MAX_POSE_LINES, Block, decoded, file_blocks
from .base import OpenOptions
from .published import (
    FLIP_X,
    ROT_CW_OLD_NEW,
    SOURCE_CODECS,
    ImageFile,
    ImagePlan,
    K_turned_cw,
    PublishedSource,
    add_poses,
    camera_dir,
    find_folders,
    numbers,
    read_lines,
    relpath,
    se3_xyzrpy,
    search_up,
)

#: The Ladybug3 in NCLT's body frame (x y z metres, roll pitch yaw degrees), from NCLT's tools.
X_BODY_LB3 = (0.035, 0.002, -1.23, -179.93, -0.23, 0.50)
LB3_SIZE = (1616, 1232)  # the undistorted image K_cam describes (width, height)
_UTIME_RE = re.compile(r"^(\d+)$")


@dataclass(frozen=True, slots=True, eq=False)
class Lb3Camera:
    """One Ladybug3 camera: its number, parameter files, the undistorted image size ``full``
    that ``K_cam`` describes, the scale of the stored images, and the undistortion maps
    (raw images only)."""

    n: int
    k_file: Path | None = None
    x_file: Path | None = None
    full: tuple[int, int] = LB3_SIZE
    scale: float = 1.0
    remap: tuple[np.ndarray, np.ndarray] | None = None


def _ssc(vals: list[float] | tuple[float, ...]) -> np.ndarray:
    """NCLT's ``ssc_to_homo``: x y z and roll pitch yaw in degrees."""
    return se3_xyzrpy(vals[:3], np.radians(vals[3:6]))


def ground_truth_file(path: Path) -> Path | None:
    for p in (
        path / "ground_truth" / f"groundtruth_{path.name}.csv",
        path / f"groundtruth_{path.name}.csv",
    ):
        if os.path.lexists(p):  # a FIFO or folder too: refused when read, naming it
            return p
    return None


def is_session(path: Path, profile: Profile) -> bool:
    return (
        path.is_dir()
        and ground_truth_file(path) is not None
        and all((path / camera_dir(c)).is_dir() for c in profile.cameras)
    )


def find(path: Path, profile: Profile) -> list[Path]:
    """A session folder ``<date>/``, or a folder of them."""
    return find_folders(path, lambda p: is_session(p, profile))


def name_of(path: Path) -> str:
    return f"nclt_{path.name}"


def open_source(path: Path, profile: Profile, options: OpenOptions) -> NcltSource:
    return NcltSource(path, profile, options)


_U2D_FORMAT = "an NCLT undistortion map is a header 'width,height', then 'row col v u' lines"


def u2d_size(head: str, path: Path) -> tuple[int, int]:
    """``(width, height)`` from the header line of an NCLT undistortion map."""
    size = re.sub(r"[^0-9,]", "", head).split(",")
    try:
        w, h = int(size[0]), int(size[1])
    except (ValueError, IndexError):
        raise SourceError(f"{_U2D_FORMAT}; the header is {head[:40]!r}", path=path) from None
    if not (w > 0 and h > 0 and w * h <= MAX_IMAGE_PIXELS):
        raise SourceError(f"the header gives a map of {w}x{h} pixels", path=path)
    return w, h


#: An undistortion map's line ``row col v u``: ~40 characters; more a pixel is no such map.
_U2D_BYTES_PER_PIXEL = 96


def read_u2d(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """An NCLT undistortion map -> ``(map_x, map_y)`` float32 ``(H, W)`` for ``cv2.remap``."""
    lines = text_lines(path, MAX_IMAGE_PIXELS * _U2D_BYTES_PER_PIXEL, "undistortion map")
    head = next(lines, (1, ""))[1]
    w, h = u2d_size(head, path)
    if path.stat().st_size > len(head) + 1 + w * h * _U2D_BYTES_PER_PIXEL:
        raise SourceError(f"the file is too large for a map of {w}x{h} pixels", path=path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rows = np.loadtxt(
                (ln for _, ln in lines), dtype=np.float64, ndmin=2, max_rows=w * h + 1
            )
    except ValueError:
        raise SourceError(f"{_U2D_FORMAT}: a line is not numbers", path=path) from None
    if rows.shape != (w * h, 4):
        raise SourceError(
            f"the map holds {rows.shape[0]} lines of {rows.shape[1]} numbers, its header says "
            f"{w}x{h} pixels of 4",
            path=path,
        )
    if not np.isfinite(rows).all():
        k = int(np.nonzero(~np.isfinite(rows).all(1))[0][0])
        raise SourceError(f"line {k + 2} holds a number that is not finite", path=path)
    r, c = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
    if r.min() < 0 or c.min() < 0 or r.max() >= h or c.max() >= w:
        raise SourceError(f"the map names pixels outside {w}x{h}", path=path)
    mx = np.zeros((h, w), np.float32)
    my = np.zeros((h, w), np.float32)
    mx[r, c] = rows[:, 3]
    my[r, c] = rows[:, 2]
    return mx, my


_GT_COLUMNS = "utime, x, y, z, roll, pitch, yaw"


def read_ground_truth(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """NCLT's ground truth ``utime, x, y, z, roll, pitch, yaw`` -> ``(utime int64 (M,),
    values (M, 6), rows without a solution skipped)`` (``ground_truth_blocks``, joined)."""
    parts = list(ground_truth_blocks(path))
    if not parts:
        return np.zeros(0, np.int64), np.zeros((0, 6)), 0
    return (
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        sum(p[2] for p in parts),
    )


def ground_truth_blocks(path: Path) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
    """NCLT's ground truth ``utime, x, y, z, roll, pitch, yaw``, read streaming
    (``zjhvo.textarrays``), a block at a time: ``(utime int64 (m,), values (m, 6), rows without
    a solution skipped)``. NCLT's files hold rows whose six pose values are all NaN (no solution
    at that time; the first row is one, NaN throughout, and more stand among the others with a
    valid utime; published loaders keep ``~np.isnan(poses).any(axis=1)``): these are skipped and
    counted, and the gap guard decides what to interpolate across. Blank lines and ``#``
    comments are skipped (as ``np.loadtxt`` skips them); a row of another field count (checked
    from the first), a field that is no number, any other NaN (among numbers, or a NaN utime
    with numbers), an infinity, a number beyond ``MAX_POSE_VALUE`` or a utime that is no
    integer is refused naming its line."""
    for b in file_blocks(path, MAX_POSE_FILE_BYTES, "ground-truth file", max_lines=MAX_POSE_LINES):
        got = _gt_fast(b, path) if b.plain else None
        nums, rows = got if got is not None else _gt_slow(b, path)
        if rows.size:
            yield _gt_rows(rows, nums, path)


def _gt_columns(path: Path, n: int, fields: int) -> SourceError:
    return SourceError(
        f"line {n}: ground-truth rows have {fields} columns, expected 7 ({_GT_COLUMNS})",
        path=path,
    )


def _gt_fast(b: Block, path: Path) -> tuple[Sequence[int], np.ndarray] | None:
    """The rows of a plain block parsed by ``np.loadtxt`` (as the reader before this one read
    the whole file); ``None`` when it needs ``_gt_slow`` (a comment, a field count off 7, a
    field that is no number: the slow path names the line)."""
    text = b"\n".join(b.lines)
    if b"#" in text:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": a block of blanks
            x = np.loadtxt(
                io.StringIO(text.decode("ascii")),
                delimiter=",",
                dtype=np.float64,
                comments=None,
                ndmin=2,
            )
    except ValueError:
        return None
    nums: Sequence[int] = b.numbers()
    if len(x) != len(nums):  # blank lines among them (np.loadtxt skips them)
        nums = [n for n, ln in zip(nums, b.lines, strict=True) if ln.strip()]
    if len(x) != len(nums) or (len(x) and x.shape[1] != 7):
        return None
    return nums, x.reshape(-1, 7)


def _gt_slow(b: Block, path: Path) -> tuple[Sequence[int], np.ndarray]:
    """The rows of a block read line by line (``#`` starts a comment, as for ``np.loadtxt``)."""
    nums, rows = [], []
    for n, line in decoded(b, path, "ground-truth file"):
        text = line.split("#", 1)[0]
        if not text.strip():
            continue
        fields = text.split(",")
        if len(fields) != 7:
            raise _gt_columns(path, n, len(fields))
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            raise SourceError(
                f"not an NCLT ground-truth CSV: line {n}: {bad.strip()[:40]!r} is not a number",
                path=path,
            ) from None
        nums.append(n)
    return nums, np.asarray(rows, dtype=np.float64).reshape(-1, 7)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _gt_rows(
    rows: np.ndarray, nums: Sequence[int], path: Path
) -> tuple[np.ndarray, np.ndarray, int]:
    """The rows with a solution, checked (see ``ground_truth_blocks``)."""
    t = rows[:, 0]
    with np.errstate(invalid="ignore", over="ignore"):
        t_ok = np.isfinite(t) & (t >= 0) & (t == np.floor(t)) & (t * 1000 <= INT64_MAX)
        in_range = (np.abs(rows[:, 1:]) <= MAX_POSE_VALUE).all(axis=1)
    no_solution = np.isnan(rows[:, 1:]).all(axis=1) & (t_ok | np.isnan(t))
    good = t_ok & np.isfinite(rows[:, 1:]).all(axis=1) & in_range
    bad = ~good & ~no_solution
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise SourceError(
            f"line {nums[k]}: {', '.join(f'{v:.17g}' for v in rows[k])} is not a ground-truth "
            f"row (a utime that is no integer, NaN among numbers, an infinity or a number "
            f"beyond {MAX_POSE_VALUE:g})",
            path=path,
        )
    return rows[good, 0].astype(np.int64), rows[good, 1:], int(no_solution.sum())


class NcltSource(PublishedSource):
    """One NCLT session."""

    kind = "nclt"

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        super().__init__(path, profile, options)
        gt = ground_truth_file(self.path)
        if gt is None:
            raise SourceError(
                f"no groundtruth_{self.path.name}.csv in the session (or its ground_truth/)",
                path=self.path,
            )
        self.gt_file = self.add_file(gt, MAX_POSE_FILE_BYTES, "ground-truth file")
        stop = options.tree_root or self.path
        params = search_up(self.path, stop, ["cam_params"])
        self.params = params if params is not None and params.is_dir() else None
        if self.params is not None:
            inside_tree(self.params, self.tree, "cam_params folder")
        self.cams: dict[str, Lb3Camera] = {}
        for cam in profile.cameras:
            d = self.camera_folder(cam)
            m = re.search(r"Cam(\d)", d.name)
            if m is None:
                raise SourceError(
                    f"camera folder {d.name!r} is not a Ladybug3 camera folder Cam0..Cam5",
                    path=d,
                )
            n = int(m.group(1))
            items = []
            for p in d.iterdir():
                sm = _UTIME_RE.match(p.stem)
                if sm and p.suffix.lower() in SOURCE_CODECS:
                    items.append(ImageFile(cam.name, int(sm.group(1)) * 1000, p))
            items.sort(key=lambda r: r.stamp_ns)
            if not items:
                raise SourceError(f"camera folder {d.name} holds no <utime>.jpg/.tiff", path=d)
            self.lists[cam.name] = items
            raw = items[0].path.suffix.lower() in (".tif", ".tiff")
            self.cams[cam.name] = self._camera(cam.name, n, raw, items[0].path)
            self.plans[cam.name] = ImagePlan(cam, remap=self.cams[cam.name].remap, turn_cw=True)
        self.topics = {"localisation": {"file": relpath(gt, self.path), "type": "nclt"}}
        self.frames = {
            "ego": "NCLT's body (x forward, y right, z down) turned half a turn about x",
            "map": "NCLT's ground-truth world (z down) turned half a turn about x",
            "T_map_ego": "F @ T_world_body @ F, F = diag(1, -1, -1)",
            "T_ego_cam": "F @ T_body_lb3 @ T_lb3_c, turned upright (90 degrees clockwise)",
            "x_body_lb3": list(X_BODY_LB3),
            "T_ego_gt": FLIP_X.tolist(),
        }

    def _param(self, name: str) -> Path:
        p = self.params / name if self.params else None
        if p is None or not os.path.lexists(p):
            raise CalibrationError(
                f"NCLT camera parameter file {name} not found (looked for cam_params/ in the "
                "session folder and above it)",
                path=self.path,
                hint="unpack NCLT's cam_params beside the sessions, or pass --calibration FILE",
            )
        return self.add_file(p, what="camera parameter file")

    def _camera(self, cam: str, n: int, raw: bool, first: Path) -> Lb3Camera:
        if self.options.calibration:
            if raw:
                raise CalibrationError(
                    "the raw lb3 images are undistorted with NCLT's own map, so their "
                    "calibration comes from cam_params/, not --calibration",
                    path=self.options.calibration,
                )
            return Lb3Camera(n)
        k_file, x_file = self._param(f"K_cam{n}.csv"), self._param(f"x_lb3_c{n}.csv")
        u2d = None
        if self.params is not None:
            found = sorted(self.params.glob(f"U2D_Cam{n}_*.txt"))
            u2d = found[0] if found else None
        if raw:
            if u2d is None:
                raise CalibrationError(
                    f"the raw lb3 images need NCLT's undistortion map U2D_Cam{n}_1616X1232.txt "
                    "in cam_params/",
                    path=self.path,
                    hint="unpack NCLT's cam_params, or convert lb3_u_s_384 instead (profile nclt)",
                )
            self.add_file(u2d, what="undistortion map")
            remap = read_u2d(u2d)
            h, w = remap[0].shape
            return Lb3Camera(n, k_file, x_file, (w, h), 1.0, remap)
        if u2d is not None:
            self.add_file(u2d, what="undistortion map")
            head = next(text_lines(u2d, _U2D_BYTES_PER_PIXEL << 25, "undistortion map"), (1, ""))
            full = u2d_size(head[1], u2d)
        else:
            full = LB3_SIZE
        size = image_size(self.image(first), SOURCE_CODECS.get(first.suffix.lower(), ""))
        if isinstance(size, str):
            raise SourceError(f"cannot read the image's size: {size}", path=first)
        s = size[0] / full[0]
        if abs(full[1] * s - size[1]) > 1.0:
            raise CalibrationError(
                f"images of {size[0]}x{size[1]} are not the {full[0]}x{full[1]} camera scaled "
                "(cropped as well?)",
                path=first.parent,
                hint="pass their calibration with --calibration FILE",
            )
        return Lb3Camera(n, k_file, x_file, full, s)

    def localisation(self) -> PoseStream:
        stream = PoseStream(source=self.gt_file.name)
        rows = empty = 0
        for utime, vals, skipped in ground_truth_blocks(self.gt_file):  # a block at a time
            W = se3_xyzrpy(vals[:, 0:3], vals[:, 3:6])  # world (z down) <- body (z down)
            T_map_ego = FLIP_X @ W @ FLIP_X
            add_poses(stream, utime * 1000, T_map_ego)
            rows += utime.size
            empty += skipped
        stream.rejected["nan"] += empty
        self.counts["ground_truth_rows"] = int(rows)
        return stream

    def calibration(self, sizes: Mapping[str, tuple[int, int]] | None = None) -> RigCalibration:
        if self.options.calibration:
            return read_release_calibration(
                Path(self.options.calibration), self.profile.camera_names, sizes or (0, 0)
            )
        cams = []
        for cam in self.profile.camera_names:
            info = self.cams[cam]
            kfile, xfile = info.k_file, info.x_file
            if kfile is None or xfile is None:  # found with cam_params when opened
                raise RuntimeError(f"camera {cam}: its K and x files were not found on open")
            K = np.array(
                [
                    numbers(kfile, ln, k, 3)
                    for k, ln in read_lines(kfile, what="camera parameter file")
                ]
            )
            if K.shape != (3, 3):
                raise CalibrationError(f"K is {K.shape}, expected 3x3", path=kfile)
            x = [
                v
                for k, ln in read_lines(xfile, what="camera parameter file")
                for v in numbers(xfile, ln, k)
            ]
            if len(x) != 6:
                raise CalibrationError(
                    f"{len(x)} numbers, expected 6 (x y z roll pitch yaw)", path=xfile
                )
            s = info.scale
            Ks = K.copy()
            if s != 1.0:  # resized: pixel centres map c -> (c + 0.5) s - 0.5
                Ks[0, 0] *= s
                Ks[1, 1] *= s
                Ks[0, 2] = (K[0, 2] + 0.5) * s - 0.5
                Ks[1, 2] = (K[1, 2] + 0.5) * s - 0.5
            side_h = round(info.full[1] * s)
            T = FLIP_X @ _ssc(X_BODY_LB3) @ _ssc(x)  # ego <- camera (as stored: sideways)
            T[:3, :3] = T[:3, :3] @ ROT_CW_OLD_NEW
            w, h = (sizes or {}).get(cam, (side_h, round(info.full[0] * s)))
            try:
                cams.append(
                    CameraCalibration(cam, w, h, K_turned_cw(Ks, side_h), np.zeros(0), "none", T)
                )
            except CalibrationError as err:
                raise CalibrationError(err.problem, path=kfile) from err
        return RigCalibration(tuple(cams), source="nclt cam_params")
