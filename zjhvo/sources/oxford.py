"""Oxford Radar RobotCar as a Source.

A run folder ``<run>/`` (``2019-01-11-12-26-55``) holds the camera folders (the profile's
``image_dir``: ``mono_rear`` with ``<us>.png`` Bayer images, or already rectified colour folders
such as BEV-ODOM2's ``mono_rear_rect``), ``<camera>.timestamps`` (``<us> <chunk>`` per line, the
frames), and ``gps/ins.csv``. The SDK's ``models/`` and ``extrinsics/`` folders are looked for in
the run folder and above it.

Conventions (the RobotCar SDK):

- ``gps/ins.csv``: ``timestamp`` (us), ``northing, easting, down`` (a NED map) and ``roll,
  pitch, yaw`` of the INS (x forward, y right, z down), R = Rz(yaw) Ry(pitch) Rx(roll);
- ``extrinsics/<sensor>.txt``: ``x y z roll pitch yaw``, built as in ``build_se3_transform``,
  read two ways as the SDK reads them:

  - ``ins.txt`` (and the lasers'): the sensor's pose in the vehicle frame,
    ``p_vehicle = T_vehicle_ins p_ins`` (``build_pointcloud.py``);
  - a camera's (``mono_left.txt``, ``stereo.txt``, ...): vehicle to camera,
    ``G_camera_vehicle``, ``p_camera = G p_vehicle`` (``project_laser_into_camera.py``:
    ``G_camera_posesource = G_camera_vehicle * build_se3_transform(ins)``), so the camera's pose
    is ``T_vehicle_camera = inv(G_camera_vehicle)``. The published numbers settle it: inverted,
    mono_left sits 1.54 m back and 0.60 m left looking left, mono_right mirrors it, mono_rear
    sits 2.09 m back looking back and 14 degrees down (read as poses, mono_left would sit on
    the right looking right; robotcar-dataset-sdk#22 found the same). ``stereo.txt`` is the
    vehicle frame's origin, the same either way. Roots converted before this reading (no
    ``source.frames.camera_extrinsics``) have their calibration refused (``layout.outdated``);
- ``models/<camera>.txt``: ``fx fy cx cy``, then ``G_camera_image`` (4x4: image axes -> camera
  axes); ``models/<camera>_distortion_lut.bin``: per undistorted pixel, the distorted x and y
  (float64, all x then all y);
- Bayer patterns (``image.py``): ``gbrg`` for the stereo cameras, ``rggb`` for the mono ones.

What zjhvo stores: map = NED turned z up (x north, y west, z up), **ego** = the vehicle frame
turned into REP-103 (both a half turn about x, ``F = diag(1, -1, -1)``), ``T_ego_cam = F @
T_vehicle_camera @ G_camera_image``; frames at the image stamps, poses interpolated
between the INS samples with the true fraction (the SDK's Python ``interpolate_poses.py`` floors
it); images demosaiced and undistorted with the LUT (distortion *applied*), stored as PNG.
"""

from __future__ import annotations

import array
import os
import re
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calibration import CameraCalibration, RigCalibration, read_release_calibration
from ..errors import CalibrationError, SourceError
from ..geometry import MAX_POSE_VALUE, se3_inverse
from ..layout.outdated import (
    OXFORD_CAMERA_EXTRINSICS,
    OXFORD_CAMERA_EXTRINSICS_KEY,
    OXFORD_SDK_CALIBRATION,
)
from ..poses import PoseStream
from ..profiles import Profile
from ..read.codecs import image_size
from ..read.release import (
    MAX_IMAGE_PIXELS,
    MAX_POSE_FILE_BYTES,
    MAX_STAMPS_BYTES,
    file_bytes,
    finite_numbers,
    increasing_lines,
    integer_stamp,
)
from ..textarrays import (
    INT64_MAX,
    MAX_POSE_LINES,
    Block,
    Growing,
    decoded,
    file_blocks,
    floats,
    integer_tokens,
)
from .base import OpenOptions
from .published import (
    FLIP_X,
    ImageFile,
    ImagePlan,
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

GOOD_STATUS = "INS_SOLUTION_GOOD"
_STATUS = re.compile(r"[A-Z0-9_]{1,40}")  # what a status looks like; other text is counted apart
INS_COLUMNS = ("timestamp", "northing", "easting", "down", "roll", "pitch", "yaw")
_US_RE = re.compile(r"^(\d+)$")


def is_run(path: Path, profile: Profile) -> bool:
    return (
        path.is_dir()
        and os.path.lexists(path / "gps" / "ins.csv")  # a FIFO too: refused when read
        and all((path / camera_dir(c)).is_dir() for c in profile.cameras)
    )


def find(path: Path, profile: Profile) -> list[Path]:
    """A run folder, or a folder of them."""
    return find_folders(path, lambda p: is_run(p, profile))


def name_of(path: Path) -> str:
    return f"oxford_{path.name}"


def open_source(path: Path, profile: Profile, options: OpenOptions) -> OxfordSource:
    return OxfordSource(path, profile, options)


#: The SDK's camera model of each stereo image folder (``camera_model.py``).
STEREO_MODELS = {
    "left": "stereo_wide_left",
    "right": "stereo_wide_right",
    "centre": "stereo_narrow_left",
}


@dataclass(frozen=True, slots=True)
class Sensor:
    """A camera folder's names in the SDK: its ``.timestamps`` file, camera model, extrinsics
    and Bayer pattern; ``rect``: an already rectified colour folder (``*_rect``)."""

    timestamps: str
    model: str
    extrinsics: str
    bayer: str
    rect: bool


def sensor_of(folder: str) -> Sensor:
    """``mono_rear`` -> mono_rear everywhere (RGGB); ``mono_rear_rect`` -> rectified;
    ``stereo/centre`` -> ``stereo.timestamps``, model ``stereo_narrow_left``, ``stereo.txt``,
    GBRG."""
    parts = Path(folder).parts
    base = re.sub(r"_rect(ified)?$", "", parts[0])
    rect = base != parts[0]
    if base == "stereo":
        side = parts[1] if len(parts) > 1 else "centre"
        model = STEREO_MODELS.get(re.sub(r"_rect(ified)?$", "", side), "stereo_narrow_left")
        return Sensor("stereo", model, "stereo", "gbrg", rect or side.endswith("_rect"))
    return Sensor(base, base, base, "rggb", rect)


def read_extrinsics(path: Path) -> np.ndarray:
    """``x y z roll pitch yaw`` -> ``(4, 4)`` (``build_se3_transform``), the matrix as the file
    gives it: ``T_vehicle_sensor`` for the INS and the lasers, ``G_camera_vehicle`` for a camera
    (``read_T_vehicle_camera``)."""
    lines = read_lines(path, what="extrinsics file")
    if not lines:
        raise CalibrationError("empty extrinsics file", path=path)
    v = numbers(path, lines[0][1], lines[0][0], 6)
    return se3_xyzrpy(v[:3], v[3:])


def read_T_vehicle_camera(path: Path) -> np.ndarray:
    """A camera's extrinsics file (vehicle to camera, ``G_camera_vehicle``, as
    ``project_laser_into_camera.py`` reads it) -> the camera's pose in the vehicle frame
    ``T_vehicle_camera`` ``(4, 4)`` (SDK camera axes: x along the optical axis, y right, z down)."""
    return se3_inverse(read_extrinsics(path))


def read_timestamps(path: Path) -> np.ndarray:
    """A ``<camera>.timestamps`` file (``<us> <chunk>`` per line) -> the stamps ``(N,)`` int64
    in microseconds, read streaming: each a non-negative integer, increasing, else a
    ``SourceError`` naming the line."""
    stamps, lines = Growing((), np.int64), Growing((), np.int64)
    for b in file_blocks(path, MAX_STAMPS_BYTES, "timestamps file"):
        nums: list[int] = []
        v = None
        if b.plain:
            toks = []
            for n, ln in zip(b.numbers(), b.lines, strict=True):
                if ln.strip():
                    nums.append(n)
                    toks.append(ln.split(None, 1)[0])
            v = integer_tokens(toks, INT64_MAX // 1000)
        if v is None:
            nums, got = [], []
            for n, line in decoded(b, path, "timestamps file"):
                if line.strip():
                    got.append(integer_stamp(line.split()[0], path, n, "the stamp"))
                    nums.append(n)
            v = np.array(got, np.int64)
        stamps.extend(v)
        lines.extend(np.asarray(nums, np.int64))
    t = stamps.take()
    increasing_lines(t, lines.take(), path)
    return t


#: The most distinct ``ins_status`` values counted by name (the SDK's INS writes a handful);
#: rows of further ones are counted together as ``(other statuses)``.
MAX_INS_STATUSES = 32


def read_ins(
    path: Path, stream: PoseStream, statuses: Counter[str]
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``gps/ins.csv`` read streaming (``zjhvo.textarrays``), a block at a time: ``(timestamp
    int64 (m,) microseconds, northing easting down roll pitch yaw (m, 6))``. The header (line
    1) names the columns; a row of another field count (not blank) or with a number column
    that is no number is malformed (counted in ``stream.rejected``, skipped); NaN, infinities,
    numbers beyond ``MAX_POSE_VALUE`` and timestamps that are no integer are refused naming
    their line. ``statuses``: the rows by ``ins_status`` (``_STATUS``; other text apart)."""
    idx: list[int] = []
    width = 0
    status_at: int | None = None
    for b in file_blocks(path, MAX_POSE_FILE_BYTES, "INS file", max_lines=MAX_POSE_LINES):
        if not idx:  # the first block: line 1 is the header
            head = next(decoded(Block(b.first, b.lines[:1], b.plain), path, "INS file"))[1]
            cols = [c.strip() for c in head.split(",")]
            try:
                idx = [cols.index(c) for c in INS_COLUMNS]
            except ValueError:
                raise SourceError(
                    f"ins.csv lacks some of the columns {list(INS_COLUMNS)} (header: {cols[:20]})",
                    path=path,
                ) from None
            width = len(cols)
            status_at = cols.index("ins_status") if "ins_status" in cols else None
            b = Block(b.first + 1, b.lines[1:], b.plain)
        got = _ins_fast(b, idx, width, status_at) if b.plain else None
        if got is None:
            got = _ins_slow(b, path, idx, width, status_at)
        t_us, vals, malformed, seen = got
        if malformed:
            stream.rejected["malformed_row"] += malformed
        for status, n in seen.items():
            if status not in statuses and len(statuses) >= MAX_INS_STATUSES:
                status = "(other statuses)"
            statuses[status] += n
        if t_us.size:
            yield t_us, vals
    if not idx:
        raise SourceError(
            f"ins.csv lacks some of the columns {list(INS_COLUMNS)} (header: [''])", path=path
        )


def _status_counts(found: Counter[str]) -> Counter[str]:
    out: Counter[str] = Counter()
    for status, n in found.items():
        out[status if _STATUS.fullmatch(status) else "(other text)"] += n
    return out


def _ins_fast(
    b: Block, idx: list[int], width: int, status_at: int | None
) -> tuple[np.ndarray, np.ndarray, int, Counter[str]] | None:
    """A plain block parsed with numpy; ``None`` when any row needs ``_ins_slow``."""
    good, malformed = [], 0
    for ln in b.lines:
        f = ln.split(b",")
        if len(f) == width:
            good.append(f)
        elif ln.strip():
            malformed += 1
    num = idx[1:]
    x = floats(b" ".join(f[i] for f in good for i in num), len(num) * len(good))
    if x is None:
        return None
    x = x.reshape(-1, len(num))
    with np.errstate(invalid="ignore"):
        if not (np.abs(x) <= MAX_POSE_VALUE).all():  # NaN too
            return None
    t_us = integer_tokens([f[idx[0]] for f in good], INT64_MAX // 1000)
    if t_us is None:
        return None
    seen: Counter[str] = Counter()
    if status_at is not None:
        seen = _status_counts(Counter(f[status_at].strip().decode() for f in good))
    return t_us, x, malformed, seen


def _ins_slow(
    b: Block, path: Path, idx: list[int], width: int, status_at: int | None
) -> tuple[np.ndarray, np.ndarray, int, Counter[str]]:
    """A block read line by line (the rules of ``read_ins``)."""
    t_list: list[int] = []
    vals = array.array("d")
    malformed = 0
    found: Counter[str] = Counter()
    for k, line in decoded(b, path, "INS file"):
        f = line.split(",")
        if len(f) != width:
            if line.strip():
                malformed += 1
            continue
        try:
            row = finite_numbers(path, k, [f[i] for i in idx[1:]])
        except ValueError:
            malformed += 1
            continue
        t_list.append(integer_stamp(f[idx[0]], path, k, "the timestamp"))
        vals.extend(row)
        if status_at is not None:
            found[f[status_at].strip()] += 1
    a = np.frombuffer(vals, dtype=np.float64).reshape(-1, len(idx) - 1)
    return np.array(t_list, np.int64), a, malformed, _status_counts(found)


class OxfordSource(PublishedSource):
    """One RobotCar run."""

    kind = "oxford"

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        super().__init__(path, profile, options)
        self.ins_file = self.add_file(
            self.path / "gps" / "ins.csv", MAX_POSE_FILE_BYTES, "INS file"
        )
        # the SDK's folders: in the run folder or above it, up to the folder the run was found
        # in; a run given itself (``zjhvo convert oxford/<run>``) has them beside it, in its
        # parent or above (as KITTI's poses/ are searched)
        given = self.given_itself
        start = self.path.absolute() if given else self.path
        stop = Path(start.anchor) if given else options.tree_root
        self.models = search_up(start, stop, ["models", "robotcar-dataset-sdk/models"])
        self.extrinsics = search_up(start, stop, ["extrinsics", "robotcar-dataset-sdk/extrinsics"])
        self.widen_tree([self.models, self.extrinsics])  # the SDK beside a run given itself
        self.ins_extrinsics = self._sdk(self.extrinsics, "ins.txt", "extrinsics")
        self.model: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
        missing = 0
        for cam in profile.cameras:
            folder = camera_dir(cam)
            d = self.camera_folder(cam)
            sensor = sensor_of(folder)
            ts = self.path / f"{sensor.timestamps}.timestamps"
            if os.path.lexists(ts):
                self.add_file(ts, MAX_STAMPS_BYTES, "timestamps file")
                stamps = read_timestamps(ts).tolist()
                have = {p.stem for p in d.iterdir() if p.suffix.lower() == ".png"}
                items = [
                    ImageFile(cam.name, t * 1000, d / f"{t}.png") for t in stamps if str(t) in have
                ]
                missing += len(stamps) - len(items)
            else:
                items = [
                    ImageFile(cam.name, int(p.stem) * 1000, p)
                    for p in d.iterdir()
                    if p.suffix.lower() == ".png" and _US_RE.match(p.stem)
                ]
            items.sort(key=lambda r: r.stamp_ns)
            if not items:
                raise SourceError(f"camera folder {d.name} holds no <us>.png images", path=d)
            self.lists[cam.name] = items
            remap = None
            bayer = None
            if not sensor.rect:
                bayer = sensor.bayer
                remap = self._lut(sensor, items[0].path) if not options.calibration else None
            if not options.calibration:
                self.model[cam.name] = self._intrinsics(sensor)
            self.plans[cam.name] = ImagePlan(cam, bayer=bayer, remap=remap)
        if missing:
            self.warnings.append(
                f"{missing} images listed in the .timestamps files are not in the camera "
                "folders (a chunk not downloaded?): skipped"
            )
            self.counts["images_listed_missing"] = missing
        self.topics = {"localisation": {"file": "gps/ins.csv", "type": "oxford-ins"}}
        self.frames = {
            "ego": "the vehicle frame (x forward, y right, z down) turned half a turn about x",
            "map": "NED (northing, easting, down) turned half a turn about x: x north, y west",
            "T_map_ego": "F @ T_ned_ins @ inv(T_vehicle_ins) @ F, F = diag(1, -1, -1)",
            "T_ego_cam": "F @ T_vehicle_camera @ G_camera_image, "
            "T_vehicle_camera = inv(G_camera_vehicle)",
            "extrinsics": "ins.txt: the INS's pose in the vehicle frame (p_vehicle = T p_ins, "
            "as build_pointcloud.py); <camera>.txt: vehicle to camera, G_camera_vehicle "
            "(p_camera = G p_vehicle, as project_laser_into_camera.py)",
            OXFORD_CAMERA_EXTRINSICS_KEY: OXFORD_CAMERA_EXTRINSICS,
        }

    # ------------------------------------------------------------------ SDK files
    def _sdk(self, folder: Path | None, name: str, what: str) -> Path:
        p = folder / name if folder is not None else None
        if p is None or not os.path.lexists(p):
            raise CalibrationError(
                f"the RobotCar SDK's {what} {name} was not found (looked for models/ and "
                "extrinsics/ in the run folder and the folders above it)",
                path=self.path,
                hint="put the SDK's models/ and extrinsics/ folders beside the runs, or pass "
                "--calibration FILE",
            )
        return self.add_file(p, None if name.endswith(".bin") else 1 << 20, what)

    def _intrinsics(self, sensor: Sensor) -> tuple[np.ndarray, np.ndarray, str]:
        p = self._sdk(self.models, f"{sensor.model}.txt", "camera model")
        lines = read_lines(p, what="camera model")
        if not lines:
            raise CalibrationError("empty camera model file", path=p)
        fx, fy, cx, cy = numbers(p, lines[0][1], lines[0][0], 4)
        G = np.array([numbers(p, ln, k, 4) for k, ln in lines[1:5]])
        if G.shape != (4, 4):
            raise CalibrationError("expected fx fy cx cy, then 4 rows of G_camera_image", path=p)
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        ext = self._sdk(self.extrinsics, f"{sensor.extrinsics}.txt", "extrinsics")
        return K, G, str(ext)

    def _lut(self, sensor: Sensor, first: Path) -> tuple[np.ndarray, np.ndarray]:
        """The undistortion maps ``(x, y)`` ``(H, W)`` of the images (the size of the first)."""
        p = self._sdk(self.models, f"{sensor.model}_distortion_lut.bin", "distortion LUT")
        size = image_size(self.image(first), "png")
        if isinstance(size, str):
            raise SourceError(f"not a sound PNG: {size}", path=first)
        w, h = size
        n = p.stat().st_size // 16
        if p.stat().st_size != 16 * w * h or w * h > MAX_IMAGE_PIXELS:
            raise CalibrationError(
                f"the LUT holds {n} pixels, the images are {w}x{h}",
                path=p,
                hint="use the models/ of the RobotCar SDK that belongs to this camera",
            )
        lut = np.frombuffer(file_bytes(p, 16 * w * h, "distortion LUT"), dtype=np.float64)
        if lut.size != 2 * w * h or not np.isfinite(lut).all():
            raise CalibrationError(
                "the LUT changed while read or holds numbers that are not finite", path=p
            )
        maps = lut.reshape(2, h, w).astype(np.float32)
        return maps[0], maps[1]

    def localisation(self) -> PoseStream:
        """``gps/ins.csv``, read streaming (``read_ins``) into the localisation stream."""
        stream = PoseStream(source="gps/ins.csv")
        T_vehicle_ins = read_extrinsics(self.ins_extrinsics)
        self.frames["T_ego_gt"] = (FLIP_X @ T_vehicle_ins).tolist()
        statuses: Counter[str] = Counter()
        rows = 0
        for t_us, a in read_ins(self.ins_file, stream, statuses):
            T_ned_ins = se3_xyzrpy(a[:, 0:3], a[:, 3:6])
            T_map_ego = FLIP_X @ T_ned_ins @ se3_inverse(T_vehicle_ins) @ FLIP_X
            add_poses(stream, t_us * 1000, T_map_ego)
            rows += t_us.size
        self._note_statuses(statuses)
        self.counts["ins_rows"] = rows
        return stream

    def _note_statuses(self, statuses: Counter[str]) -> None:
        """Count the INS rows by ``ins_status``. Rows whose status is not ``INS_SOLUTION_GOOD``
        (the INS aligning, a poor GPS agreement) are published among the others and read as the
        RobotCar SDK's ``interpolate_ins_poses`` reads them, like any other row; a warning says
        how many there were."""
        if not statuses:
            return
        self.counts["ins_status"] = dict(sorted(statuses.items()))
        other = sum(n for s, n in statuses.items() if s != GOOD_STATUS)
        if other:
            kinds = ", ".join(f"{s}: {n}" for s, n in sorted(statuses.items()) if s != GOOD_STATUS)
            self.warnings.append(
                f"{other} of {sum(statuses.values())} rows of gps/ins.csv are not "
                f"{GOOD_STATUS} ({kinds}); read like the others, as the RobotCar SDK reads them"
            )

    def calibration(self, sizes: Mapping[str, tuple[int, int]] | None = None) -> RigCalibration:
        if self.options.calibration:
            return read_release_calibration(
                Path(self.options.calibration), self.profile.camera_names, sizes or (0, 0)
            )
        cams = []
        for cam in self.profile.camera_names:
            K, G_camera_image, ext = self.model[cam]
            T_ego_cam = FLIP_X @ read_T_vehicle_camera(Path(ext)) @ G_camera_image
            w, h = (sizes or {}).get(cam, (0, 0))
            try:
                cams.append(CameraCalibration(cam, w, h, K, np.zeros(0), "none", T_ego_cam))
            except CalibrationError as err:
                raise CalibrationError(err.problem, path=ext) from err
        return RigCalibration(
            tuple(cams), source=f"{OXFORD_SDK_CALIBRATION} {relpath(Path(ext), self.path)}"
        )
