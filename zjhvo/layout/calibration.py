"""Camera calibration as read-only values named by frames: ``calibration.yaml`` of a sequence
(``RigCalibration.load`` / ``save``). The tolerant reader of other programs' calibration files
is ``zjhvo.calibration.read_release_calibration``, above this package.

Convention
----------
- Camera frames are optical (OpenCV): x right, y down, z forward.
- ``T_ego_cam`` ``(4, 4)`` maps camera coordinates into ego coordinates (REP-103: x forward,
  y left, z up).
- ``K`` ``(3, 3)`` uses the pixel-centre convention of OpenCV: pixel (0, 0) is centred at (0, 0).
  Resizing by ``s`` maps ``c -> (c + 0.5) s - 0.5`` and ``f -> f s``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import CalibrationError
from ..geometry import is_rotation, rotmat_to_quat
from ..inputs import read_text
from ..yamlio import safe_load
from .names import CAMERA_NAME_RULE, is_camera_name, shown
from .schema import SCHEMA_VERSION, check_version

#: Rotations printed with a few decimals are orthonormal only to ~1e-6: accept them as given (so
#: values stay equal to the file's) up to this tolerance; readers warn above 1e-9.
ROTATION_TOL = 1e-4


def _frozen_array(a: Any, shape: tuple[int, ...], what: str, where: str) -> np.ndarray:
    try:
        arr = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{what} is not numeric: {a!r}", where=where) from err
    if arr.size == math.prod(shape) and arr.shape != shape:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise CalibrationError(f"{what} has shape {arr.shape}, expected {shape}", where=where)
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{what} has NaN or infinite entries", where=where)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class CameraCalibration:
    """One camera: image size, intrinsics ``K`` (3, 3), distortion ``D``, extrinsics ``T_ego_cam``."""

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    T_ego_cam: np.ndarray

    def __post_init__(self) -> None:
        where = f"camera {self.name}"
        object.__setattr__(self, "K", _frozen_array(self.K, (3, 3), "K", where))
        try:
            d = np.array(self.D, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as err:
            raise CalibrationError(f"D is not numeric: {self.D!r}", where=where) from err
        if not np.all(np.isfinite(d)):
            raise CalibrationError("D has NaN or infinite entries", where=where)
        d.setflags(write=False)
        object.__setattr__(self, "D", d)
        object.__setattr__(
            self, "T_ego_cam", _frozen_array(self.T_ego_cam, (4, 4), "T_ego_cam", where)
        )
        for key, v in (("width", self.width), ("height", self.height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise CalibrationError(f"{key} must be an integer, got {v!r}", where=where)
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(
                f"image size {self.width}x{self.height} is not positive", where=where
            )
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        if fx <= 0 or fy <= 0:
            raise CalibrationError(
                f"focal lengths must be positive, got fx={fx}, fy={fy}", where=where
            )
        if not (0 <= cx < self.width and 0 <= cy < self.height):
            raise CalibrationError(
                f"principal point ({cx}, {cy}) lies outside the {self.width}x{self.height} image",
                where=where,
            )
        if not np.allclose(self.K[2], [0, 0, 1]):
            raise CalibrationError(
                f"K's last row must be [0, 0, 1], got {self.K[2].tolist()}", where=where
            )
        if self.K[1, 0] != 0:
            raise CalibrationError(f"K[1][0] must be 0, got {self.K[1, 0]}", where=where)
        if not is_rotation(self.T_ego_cam[:3, :3], tol=ROTATION_TOL):
            raise CalibrationError(
                f"T_ego_cam's rotation is not orthonormal with det +1 (to {ROTATION_TOL:g})",
                where=where,
            )
        if not np.allclose(self.T_ego_cam[3], [0, 0, 0, 1]):
            raise CalibrationError("T_ego_cam's last row must be [0, 0, 0, 1]", where=where)

    # ------------------------------------------------------------------ conversions
    _KEYS = ("width", "height", "K", "D", "distortion_model", "T_ego_cam")

    def to_dict(self) -> dict[str, Any]:
        q = rotmat_to_quat(self.T_ego_cam[:3, :3])
        return {
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "D": self.D.tolist(),
            "distortion_model": self.distortion_model,
            "T_ego_cam": self.T_ego_cam.tolist(),
            "T_ego_cam_xyz_qxyzw": [*self.T_ego_cam[:3, 3].tolist(), *q.tolist()],
        }

    @classmethod
    def from_dict(cls, name: str, d: Mapping[str, Any]) -> CameraCalibration:
        if not isinstance(d, Mapping):
            raise CalibrationError(
                f"is {type(d).__name__} {d!r}, not a mapping of width, height, K, D, "
                "distortion_model and T_ego_cam",
                where=f"camera {name}",
            )
        allowed = set(cls._KEYS) | {"T_ego_cam_xyz_qxyzw"}
        unknown = set(d) - allowed
        if unknown:
            raise CalibrationError(f"unknown keys {sorted(unknown)}", where=f"camera {name}")
        missing = [k for k in cls._KEYS if k not in d]
        if missing:
            raise CalibrationError(f"missing keys {missing}", where=f"camera {name}")
        return cls(
            name,
            d["width"],
            d["height"],
            d["K"],
            d["D"],
            str(d["distortion_model"]),
            d["T_ego_cam"],
        )

    # ------------------------------------------------------------------ image geometry
    def resized(self, width: int, height: int) -> CameraCalibration:
        """The calibration of this camera's image resized to ``width x height``."""
        sx, sy = width / self.width, height / self.height
        k = self.K.copy()
        k[0, 0] *= sx
        k[0, 1] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return CameraCalibration(
            self.name, width, height, k, self.D, self.distortion_model, self.T_ego_cam
        )

    def cropped(self, x0: int, y0: int, width: int, height: int) -> CameraCalibration:
        """The calibration of the crop ``[y0:y0+height, x0:x0+width]`` of this camera's image."""
        k = self.K.copy()
        k[0, 2] -= x0
        k[1, 2] -= y0
        return CameraCalibration(
            self.name, width, height, k, self.D, self.distortion_model, self.T_ego_cam
        )

    def allclose(self, other: CameraCalibration, atol: float = 1e-9) -> bool:
        return (
            self.name == other.name
            and (self.width, self.height) == (other.width, other.height)
            and np.allclose(self.K, other.K, atol=atol, rtol=0)
            and self.D.shape == other.D.shape
            and np.allclose(self.D, other.D, atol=atol, rtol=0)
            and np.allclose(self.T_ego_cam, other.T_ego_cam, atol=atol, rtol=0)
        )


@dataclass(frozen=True, slots=True)
class RigCalibration:
    """All cameras of a rig, in profile order."""

    cameras: tuple[CameraCalibration, ...]
    source: str = ""
    warnings: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        bad = [n for n in names if not is_camera_name(n)]
        if bad:
            raise CalibrationError(
                f"camera name {shown(bad[0])} is not allowed (camera names are {CAMERA_NAME_RULE})"
            )
        if len(set(names)) != len(names):
            raise CalibrationError(f"camera names repeat: {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def __getitem__(self, name: str) -> CameraCalibration:
        for c in self.cameras:
            if c.name == name:
                return c
        raise CalibrationError(f"no camera {name!r}; cameras are {list(self.names)}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "source": self.source,
            "cameras": {c.name: c.to_dict() for c in self.cameras},
        }

    def save(self, path: str | Path) -> None:
        from .files import atomic_write_text

        atomic_write_text(Path(path), yaml.safe_dump(self.to_dict(), sort_keys=False, width=120))

    @classmethod
    def load(
        cls, path: str | Path, versions: tuple[int, ...] | None = None, follow: bool = True
    ) -> RigCalibration:
        """Read a calibration.yaml written by zjhvo (strict; see ``read_release_calibration``);
        ``versions``: older schema versions accepted too (the document is the same in 1 and 2);
        ``follow=False`` (a root's own): a symbolic link is refused, never opened."""
        path = Path(path)
        try:
            doc = safe_load(read_text(path, follow=follow))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
            raise CalibrationError(f"cannot read calibration: {err}", path=path) from err
        if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), dict):
            raise CalibrationError("not a zjhvo calibration (no 'cameras' mapping)", path=path)
        if versions is None or doc.get("schema_version") not in versions:
            check_version(doc.get("schema_version"), path)
        unknown = set(doc) - {"schema_version", "source", "cameras"}
        if unknown:
            raise CalibrationError(f"unknown top-level keys {sorted(unknown)}", path=path)
        try:
            cams = tuple(CameraCalibration.from_dict(n, d) for n, d in doc["cameras"].items())
            return cls(cams, source=str(doc.get("source", "")))
        except CalibrationError as err:
            raise CalibrationError(err.problem, path=path, where=err.where) from err

    def allclose(self, other: RigCalibration, atol: float = 1e-9) -> bool:
        return self.names == other.names and all(
            a.allclose(b, atol) for a, b in zip(self.cameras, other.cameras, strict=True)
        )
