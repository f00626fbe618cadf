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
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calibration import CameraCalibration, RigCalibration, read_release_calibration
from ..errors import CalibrationError, SourceError
from ..geometry import se3_inverse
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
    increasing,
    integer_stamp,
    text_lines,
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
                stamps, lines = [], []
                for k, line in read_lines(ts, MAX_STAMPS_BYTES, "timestamps file"):
                    stamps.append(integer_stamp(line.split()[0], ts, k, "the stamp"))
                    lines.append(k)
                for j in range(1, len(stamps)):
                    if stamps[j] <= stamps[j - 1]:
                        increasing([stamps[j - 1], stamps[j]], ts, "the stamp", lines[j] - 1)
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
        stream = PoseStream(source="gps/ins.csv")
        lines = text_lines(self.ins_file, MAX_POSE_FILE_BYTES, "INS file")
        head = next(lines, (1, ""))[1]
        cols = [c.strip() for c in head.split(",")]
        try:
            idx = [cols.index(c) for c in INS_COLUMNS]
        except ValueError:
            raise SourceError(
                f"ins.csv lacks some of the columns {list(INS_COLUMNS)} (header: {cols[:20]})",
                path=self.ins_file,
            ) from None
        t_list: list[int] = []
        vals = array.array("d")
        status_at = cols.index("ins_status") if "ins_status" in cols else None
        statuses: Counter[str] = Counter()
        for k, line in lines:
            f = line.split(",")
            if len(f) != len(cols):
                if line.strip():
                    stream.rejected["malformed_row"] += 1
                continue
            try:
                row = finite_numbers(self.ins_file, k, [f[i] for i in idx[1:]])
            except ValueError:
                stream.rejected["malformed_row"] += 1
                continue
            t_list.append(integer_stamp(f[idx[0]], self.ins_file, k, "the timestamp"))
            vals.extend(row)
            if status_at is not None:
                status = f[status_at].strip()
                statuses[status if _STATUS.fullmatch(status) else "(other text)"] += 1
        self._note_statuses(statuses)
        a = np.frombuffer(vals, dtype=np.float64).reshape(-1, 6)
        T_ned_ins = se3_xyzrpy(a[:, 0:3], a[:, 3:6])
        T_vehicle_ins = read_extrinsics(self.ins_extrinsics)
        self.frames["T_ego_gt"] = (FLIP_X @ T_vehicle_ins).tolist()
        T_map_ego = FLIP_X @ T_ned_ins @ se3_inverse(T_vehicle_ins) @ FLIP_X
        self.counts["ins_rows"] = len(t_list)
        return add_poses(stream, np.array(t_list, np.int64) * 1000, T_map_ego)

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
