"""KITTI odometry as a Source: ``dataset/sequences/NN/`` with ``image_0`` .. ``image_3``
(``NNNNNN.png``), ``calib.txt`` and ``times.txt``, and the ground truth ``dataset/poses/NN.txt``.

Conventions (KITTI odometry devkit, ``readme.txt``):

- ``calib.txt``: ``P0`` .. ``P3`` (3x4) project a point in rectified camera-0 coordinates into
  camera ``i``'s image: ``P_i = K_i [I | t_i]`` (the rectified cameras share camera 0's rotation);
  ``Tr`` (3x4) maps velodyne coordinates into camera-0 coordinates.
- ``times.txt``: one stamp per frame, seconds since the start of the sequence.
- ``poses/NN.txt``: per frame, 12 numbers (3x4, row-major): camera 0 at frame k in the frame of
  camera 0 at frame 0 (``T_cam0(0)_cam0(k)``). Sequences 11-21 have none.

zjhvo's frames: **ego = the velodyne frame** (x forward, y left, z up: REP-103), so
``T_ego_cam_i = inv(Tr) @ [I | -t_i]`` and ``T_map_ego(k) = inv(Tr) @ pose(k) @ Tr``, with the
map the velodyne frame at frame 0. The stored images are the PNG files as published (``codec:
png``), or JPEG at the profile's quality on request (``--topic image_2.codec=jpeg``).
"""

from __future__ import annotations

import array
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..calibration import CameraCalibration, RigCalibration
from ..errors import CalibrationError, SourceError
from ..geometry import MAX_POSE_VALUE, se3_inverse
from ..poses import PoseStream
from ..profiles import Profile
from ..read.release import MAX_POSE_FILE_BYTES, MAX_STAMPS_BYTES, increasing_lines, stamp_ns
from ..textarrays import (
    MAX_POSE_LINES,
    Block,
    Growing,
    decimal_stamps,
    decoded,
    file_blocks,
    floats,
)
from .base import OpenOptions
from .published import (
    ImageFile,
    ImagePlan,
    PublishedSource,
    add_poses,
    camera_dir,
    find_folders,
    numbers,
    read_lines,
    relpath,
    search_up,
)

_FRAME_RE = re.compile(r"^(\d{6})\.png$")


def is_sequence(path: Path, profile: Profile) -> bool:
    return (
        path.is_dir()
        and os.path.lexists(path / "calib.txt")  # a FIFO too: the reader refuses it, naming it
        and os.path.lexists(path / "times.txt")
        and any((path / camera_dir(c)).is_dir() for c in profile.cameras)
    )


def find(path: Path, profile: Profile) -> list[Path]:
    """A sequence folder, ``sequences/``, or the ``dataset`` folder above it."""
    bases = (path / "sequences", path / "dataset" / "sequences", path)
    return find_folders(path, lambda p: is_sequence(p, profile), bases)


def name_of(path: Path) -> str:
    return f"kitti_{path.name}"


def open_source(path: Path, profile: Profile, options: OpenOptions) -> KittiSource:
    return KittiSource(path, profile, options)


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """``calib.txt`` -> name -> ``(3, 4)``."""
    out: dict[str, np.ndarray] = {}
    for k, line in read_lines(path, what="calibration file"):
        key, sep, rest = line.partition(":")
        if not sep:
            raise SourceError(f"line {k} is not 'NAME: 12 numbers'", path=path)
        out[key.strip()] = np.array(numbers(path, rest, k, 12)).reshape(3, 4)
    return out


def read_times(path: Path) -> np.ndarray:
    """``times.txt`` -> int64 ns, one stamp a line, increasing (read streaming,
    ``zjhvo.textarrays``; a line of another field count, a stamp that is no time or one that
    does not increase is named)."""
    stamps, lines = Growing((), np.int64), Growing((), np.int64)
    for b in file_blocks(path, MAX_STAMPS_BYTES, "times file"):
        got = _times_fast(b) if b.plain else None
        nums, t = got if got is not None else _times_slow(b, path)
        stamps.extend(t)
        lines.extend(np.asarray(nums, np.int64))
    t = stamps.take()
    increasing_lines(t, lines.take(), path)
    return t


def _times_fast(b: Block) -> tuple[list[int], np.ndarray] | None:
    nums, toks = [], []
    for n, ln in zip(b.numbers(), b.lines, strict=True):
        if ln.strip():
            parts = ln.split()
            if len(parts) != 1:
                return None
            nums.append(n)
            toks.append(parts[0])
    st = decimal_stamps(toks)
    if st is None or not st.fits.all() or (st.ns < 0).any():
        return None
    return nums, st.ns


def _times_slow(b: Block, path: Path) -> tuple[list[int], np.ndarray]:
    nums, stamps = [], []
    for k, line in decoded(b, path, "times file"):
        if not line.strip():
            continue
        tokens = line.split()
        if len(tokens) != 1:
            raise SourceError(f"line {k} has {len(tokens)} fields, expected one stamp", path=path)
        stamps.append(stamp_ns(tokens[0], path, k))
        nums.append(k)
    return nums, np.array(stamps, dtype=np.int64)


def read_matrices(path: Path, max_rows: int | None = None) -> np.ndarray:
    """A KITTI pose file -> ``(N, 4, 4)``, read streaming (``zjhvo.textarrays``): 12 numbers a
    line, finite and within ``MAX_POSE_VALUE``, else a ``SourceError`` naming the line. With
    ``max_rows``, a file of more poses is refused once a block read shows it (its rows are
    never all held)."""
    rows = Growing((12,), np.float64)
    for b in file_blocks(path, MAX_POSE_FILE_BYTES, "pose file", max_lines=MAX_POSE_LINES):
        x = _matrices_fast(b) if b.plain else None
        rows.extend(x if x is not None else _matrices_slow(b, path))
        if max_rows is not None and len(rows) > max_rows:
            raise SourceError(
                f"more than {max_rows} poses for {max_rows} frames (times.txt)",
                path=path,
                hint="the pose file belongs to another sequence",
            )
    m = rows.take()
    T = np.zeros((len(m), 4, 4))
    T[:, :3, :] = m.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    return T


def _matrices_fast(b: Block) -> np.ndarray | None:
    texts = [t for ln in b.lines if (t := ln.replace(b",", b" ")).strip()]
    if any(len(t.split()) != 12 for t in texts):
        return None
    x = floats(b"\n".join(texts), 12 * len(texts))
    if x is None:
        return None
    with np.errstate(invalid="ignore"):
        if not (np.abs(x) <= MAX_POSE_VALUE).all():  # NaN too
            return None
    return x.reshape(-1, 12)


def _matrices_slow(b: Block, path: Path) -> np.ndarray:
    vals = array.array("d")
    for k, line in decoded(b, path, "pose file"):
        if line.strip():
            vals.extend(numbers(path, line, k, 12))
    return np.frombuffer(vals, dtype=np.float64).reshape(-1, 12)


def camera_model(P: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """``P = K [I | t]`` -> ``(K (3, 3), t (3,))``."""
    K = P[:, :3].copy()
    if abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or K[2, 2] != 1:
        raise CalibrationError(
            "the projection matrix is not K [I | t] with an upper-triangular K", where=where
        )
    return K, np.linalg.solve(K, P[:, 3])


class KittiSource(PublishedSource):
    """One KITTI odometry sequence folder."""

    kind = "kitti"

    def __init__(self, path: Path, profile: Profile, options: OpenOptions) -> None:
        super().__init__(path, profile, options)
        self.seq = self.path.name
        self.calib_file = self.add_file(self.path / "calib.txt", what="calibration file")
        self.calib = read_calib(self.calib_file)
        times = self.add_file(self.path / "times.txt", what="times file")
        self.t_ns = read_times(times)
        for cam in profile.cameras:
            d = self.camera_folder(cam)
            items = []
            for p in d.iterdir():
                m = _FRAME_RE.match(p.name)
                if m:
                    items.append((int(m.group(1)), p))
            items.sort()
            idx = [k for k, _ in items]
            if idx != list(range(len(idx))) or len(idx) != self.t_ns.size:
                raise SourceError(
                    f"camera folder {d.name} holds {len(idx)} images NNNNNN.png (frames "
                    f"{idx[:1]}..{idx[-1:]}), times.txt {self.t_ns.size} stamps",
                    path=d,
                    hint="every frame 000000.png .. of times.txt must be there, once",
                )
            self.lists[cam.name] = [ImageFile(cam.name, int(self.t_ns[k]), p) for k, p in items]
            self.plans[cam.name] = ImagePlan(cam)
        stop = options.tree_root or self.path
        self.pose_file = search_up(self.path.parent, stop, [f"poses/{self.seq}.txt"])
        self.widen_tree([self.pose_file])  # dataset/poses/ beside a sequence given itself
        if self.pose_file is not None:
            self.add_file(self.pose_file, MAX_POSE_FILE_BYTES, "pose file")
        self.topics = {
            "localisation": {
                "file": relpath(self.pose_file, self.path) if self.pose_file else None,
                "type": "kitti",
            },
        }
        self.frames = {
            "ego": "the velodyne frame (x forward, y left, z up)",
            "map": "the velodyne frame at frame 0",
            "T_map_ego": "inv(Tr) @ pose @ Tr (pose: camera 0 in camera 0 at frame 0)",
            "T_ego_cam": "inv(Tr) @ [I | -t_i], P_i = K_i [I | t_i]",
        }

    def _tr(self, calib: dict[str, np.ndarray]) -> np.ndarray:
        tr = calib.get("Tr", calib.get("Tr_velo_to_cam"))
        if tr is None:
            raise CalibrationError(
                "calib.txt has no Tr (velodyne -> camera 0)",
                path=self.calib_file,
                hint="use the calib.txt of data_odometry_calib (P0..P3 and Tr) for each sequence",
            )
        T = np.eye(4)
        T[:3] = tr
        return T

    def localisation(self) -> PoseStream:
        stream = PoseStream(source=self.pose_file.name if self.pose_file else "none")
        if self.pose_file is None:
            stream.absent = (
                f"no poses/{self.seq}.txt (KITTI publishes ground truth for sequences 00-10 only; "
                "for those it is the separate download data_odometry_poses)"
            )
            return stream
        T = read_matrices(self.pose_file, self.t_ns.size)
        if len(T) != self.t_ns.size:
            raise SourceError(
                f"{len(T)} poses for {self.t_ns.size} frames (times.txt)",
                path=self.pose_file,
                hint="the pose file belongs to another sequence",
            )
        tr = self._tr(self.calib)
        self.frames["Tr"] = tr.tolist()
        self.frames["T_ego_gt"] = se3_inverse(tr).tolist()
        T_map_ego = se3_inverse(tr) @ T @ tr
        self.counts["ground_truth_poses"] = len(T)
        return add_poses(stream, self.t_ns, T_map_ego)

    def calibration(self, sizes: Mapping[str, tuple[int, int]] | None = None) -> RigCalibration:
        calib = self.calib
        T_ego_cam0 = se3_inverse(self._tr(calib))
        cams = []
        for cam in self.profile.cameras:
            folder = Path(cam.image_dir or cam.name).name
            m = re.fullmatch(r"image_(\d)", folder)
            key = f"P{m.group(1)}" if m else None
            if key is None or key not in calib:
                raise CalibrationError(
                    f"camera {cam.name} (folder {folder}) has no projection matrix in calib.txt",
                    path=self.calib_file,
                    hint="KITTI's camera folders are image_0 .. image_3, with P0 .. P3",
                )
            K, t = camera_model(calib[key], f"{key} of {self.calib_file}")
            T_cam_cam0 = np.eye(4)
            T_cam_cam0[:3, 3] = t
            w, h = (sizes or {}).get(cam.name, (0, 0))
            try:
                cams.append(
                    CameraCalibration(
                        cam.name,
                        w,
                        h,
                        K,
                        np.zeros(0),
                        "none",
                        T_ego_cam0 @ se3_inverse(T_cam_cam0),
                    )
                )
            except CalibrationError as err:
                raise CalibrationError(err.problem, path=self.calib_file, where=key) from err
        return RigCalibration(tuple(cams))
