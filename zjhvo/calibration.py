"""Camera calibration as read-only values named by frames.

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
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import CalibrationError
from .geometry import is_rotation, make_T, rotmat_to_quat
from .inputs import read_text
from .layout.names import CAMERA_NAME_RULE, is_camera_name, shown
from .layout.schema import SCHEMA_VERSION, check_version
from .yamlio import safe_load

#: Rotations printed with a few decimals are orthonormal only to ~1e-6: accept them as given (so
#: values stay equal to the file's) up to this tolerance; readers warn above 1e-9.
ROTATION_TOL = 1e-4

DEFAULT_CAMERAS: tuple[str, ...] = ("cam_front_left", "cam_front_right", "cam_left", "cam_right")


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
        from .layout import atomic_write_text

        atomic_write_text(Path(path), yaml.safe_dump(self.to_dict(), sort_keys=False, width=120))

    @classmethod
    def load(cls, path: str | Path, versions: tuple[int, ...] | None = None) -> RigCalibration:
        """Read a calibration.yaml written by zjhvo (strict; see ``read_release_calibration``);
        ``versions``: older schema versions accepted too (the document is the same in 1 and 2)."""
        path = Path(path)
        try:
            doc = safe_load(read_text(path))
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


# ---------------------------------------------------------------------------------------------
# Tolerant reader for the published release's calibration.yaml (key names are not published).

_K_KEYS = ("K", "k", "camera_matrix", "intrinsics", "intrinsic", "intrinsic_matrix", "cam_matrix")
_D_KEYS = (
    "D",
    "d",
    "dist_coeffs",
    "distortion_coefficients",
    "distortion",
    "dist",
    "distortion_coeffs",
)
_MODEL_KEYS = ("distortion_model", "model", "camera_model")
_T_KEYS = (
    "T_ego_cam",
    "T_base_cam",
    "T_baselink_cam",
    "T_base_link_cam",
    "extrinsic",
    "extrinsics",
    "T_cam_to_ego",
    "T_cam2ego",
    "T_cam_to_base",
    "transform",
    "T",
)
_T_INV_KEYS = (
    "T_cam_ego",
    "T_cam_base",
    "T_cam_base_link",
    "T_cam_imu",
    "T_cam_body",
)  # ego -> camera: inverted
_Q_KEYS = ("quaternion", "rotation", "q", "orientation", "rotation_quaternion")
_TR_KEYS = ("translation", "t", "position", "xyz")
_SIZE_KEYS = ("image_size", "resolution", "size")


def _first(d: Mapping[str, Any], keys: Iterable[str]) -> tuple[str | None, Any]:
    for k in keys:
        if k in d:
            return k, d[k]
    return None, None


def _matrix(v: Any) -> Any:
    """Accept nested lists, flat lists and OpenCV ``{rows, cols, data}`` mappings."""
    if isinstance(v, Mapping) and "data" in v:
        rows, cols = int(v.get("rows", 0)), int(v.get("cols", 0))
        data = np.asarray(v["data"], dtype=np.float64)
        return data.reshape(rows, cols) if rows and cols else data
    return v


def _intrinsics(v: Any, where: str) -> np.ndarray:
    v = _matrix(v)
    if isinstance(v, Mapping):
        try:
            return np.array(
                [[v["fx"], v.get("skew", 0.0), v["cx"]], [0, v["fy"], v["cy"]], [0, 0, 1]], float
            )
        except KeyError as err:
            raise CalibrationError(f"intrinsics mapping lacks {err}", where=where) from None
    arr = np.asarray(v, dtype=np.float64).reshape(-1)
    if arr.size == 4:  # fx fy cx cy
        return np.array([[arr[0], 0, arr[2]], [0, arr[1], arr[3]], [0, 0, 1]])
    return arr.reshape(3, 3)


def _quaternion(v: Any, where: str) -> tuple[np.ndarray, bool]:
    """Quaternion as xyzw; returns (q, ambiguous_order)."""
    if isinstance(v, Mapping):
        try:
            return np.array([v["x"], v["y"], v["z"], v["w"]], float), False
        except KeyError as err:
            raise CalibrationError(f"quaternion mapping lacks {err}", where=where) from None
    arr = np.asarray(v, dtype=np.float64).reshape(-1)
    if arr.size != 4:
        raise CalibrationError(f"quaternion has {arr.size} values, expected 4", where=where)
    return arr, True


def _release_document(path: Path) -> Mapping[str, Any]:
    """A release calibration file as a mapping (OpenCV FileStorage's directive and tags dropped)."""
    try:
        text = read_text(path)
        if text.lstrip().startswith("%YAML:1.0"):  # OpenCV FileStorage: drop the directive and tags
            text = text.split("\n", 1)[1] if "\n" in text else ""
            text = text.replace("!!opencv-matrix", "")
        doc = safe_load(text)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise CalibrationError(f"cannot read calibration: {err}", path=path) from err
    if not isinstance(doc, Mapping):
        raise CalibrationError("calibration is not a YAML mapping", path=path)
    return doc


def _camera_entries(doc: Mapping[str, Any], path: Path) -> Mapping[str, Any]:
    """The camera entries of a release calibration: at the top level or under ``cameras:``."""
    root = doc.get("cameras", doc)
    if not isinstance(root, Mapping):
        raise CalibrationError(
            f"'cameras' must be a mapping of camera name -> entry, got {type(root).__name__}",
            path=path,
        )
    return root


def release_camera_entry(path: str | Path, name: str) -> str | None:
    """The entry of a release calibration file that belongs to camera or folder ``name`` (the
    same name, or the same in another spelling: ``front_left`` for ``cam_front_left``), if
    exactly one does; what ``read_release_calibration`` would read for it."""
    root = _camera_entries(_release_document(Path(path)), Path(path))
    if isinstance(root.get(name), Mapping):
        return name
    return _alias(name, root)


def release_camera_names(path: str | Path) -> list[str]:
    """The names of the camera entries of a release calibration file."""
    root = _camera_entries(_release_document(Path(path)), Path(path))
    return [str(k) for k, v in root.items() if isinstance(v, Mapping)]


def _alias(name: str, entries: Mapping[str, Any]) -> str | None:
    """An entry naming the same camera in another spelling (``front_left`` for ``cam_front_left``)."""

    def norm(x: str) -> str:
        x = re.sub(r"[^a-z0-9]", "", str(x).lower())
        return re.sub(r"^(camera|cam)", "", x)

    hits = [k for k in entries if isinstance(entries[k], Mapping) and norm(k) == norm(name)]
    return hits[0] if len(hits) == 1 else None


def read_release_calibration(
    path: str | Path,
    cameras: Iterable[str] = DEFAULT_CAMERAS,
    default_size: tuple[int, int] | Mapping[str, tuple[int, int]] = (1152, 720),
) -> RigCalibration:
    """Read a release-style calibration.yaml tolerantly.

    Accepts cameras at the top level or under ``cameras:``; ``K`` as 3x3, flat 9, ``fx fy cx cy``
    or an OpenCV ``{rows, cols, data}`` mapping; extrinsics as a 4x4 (``T_ego_cam`` and common
    aliases) and/or a quaternion + translation. Missing optional keys become warnings on the
    returned calibration (``.warnings``) naming the key; missing essentials raise
    ``CalibrationError`` naming the file and camera. ``default_size``: the ``(width, height)`` to
    assume where the file gives none (a warning says so), for all cameras or per camera (conversion
    passes the size of the images themselves).
    """
    path = Path(path)
    doc = _release_document(path)
    if doc.get("schema_version") is not None and "cameras" in doc and "source" in doc:
        return RigCalibration.load(path)
    root = _camera_entries(doc, path)
    warnings: list[str] = []
    size_key, size = _first(doc, _SIZE_KEYS)
    cams = []
    for name in cameras:
        where = f"camera {name}"
        c = root.get(name)
        if c is not None and not isinstance(c, Mapping):
            raise CalibrationError(
                f"entry {name!r} must be a mapping of keys (K, D, T_ego_cam, ...), "
                f"got {type(c).__name__}",
                path=path,
            )
        if c is None:
            alias = _alias(name, root)
            if alias is None:
                raise CalibrationError(
                    f"no entry for camera {name!r} (found {shown(sorted(map(str, root)), 200)})",
                    path=path,
                    hint="rename the entry or the profile's camera",
                )
            warnings.append(f"{name}: read from entry {alias!r}")
            c = root[alias]
        step = {"key": "?"}
        try:
            cams.append(_camera(name, c, where, path, size, default_size, warnings, step))
        except CalibrationError:
            raise
        except (ValueError, TypeError, AttributeError, KeyError, IndexError) as err:
            raise CalibrationError(
                f"key {step['key']!r} is malformed ({type(err).__name__}: {err})",
                path=path,
                where=where,
                hint="see the README's calibration section for the accepted forms",
            ) from err
    return RigCalibration(tuple(cams), source=str(path), warnings=tuple(warnings))


def _camera(
    name: str,
    c: Mapping[str, Any],
    where: str,
    path: Path,
    size: Any,
    default_size: tuple[int, int] | Mapping[str, tuple[int, int]],
    warnings: list[str],
    step: dict[str, str],
) -> CameraCalibration:
    """One camera entry of a release calibration (``step["key"]``: the key being read)."""
    e = _Entry(name, c, where, path, warnings, step)
    k = _entry_intrinsics(e)
    dv = _entry_distortion(e)
    model = _entry_model(e)
    w, h = _entry_size(e, size, default_size)
    t_mat = _entry_extrinsics(e)
    r = np.asarray(t_mat)[:3, :3]
    ortho = float(np.abs(r @ r.T - np.eye(3)).max())
    if ortho > 1e-9:
        warnings.append(
            f"{name}: extrinsic rotation is orthonormal only to {ortho:.1e}; used as given"
        )
    step["key"] = "width/height"
    w_i, h_i = int(w), int(h)
    try:
        return CameraCalibration(name, w_i, h_i, k, dv, str(model), t_mat)
    except CalibrationError as err:
        raise CalibrationError(err.problem, path=path, where=where) from err


@dataclass(frozen=True, slots=True)
class _Entry:
    """One camera entry being read by ``_camera``, with where its warnings and key go."""

    name: str
    c: Mapping[str, Any]
    where: str
    path: Path
    warnings: list[str]
    step: dict[str, str]


def _entry_intrinsics(e: _Entry) -> np.ndarray:
    """The entry's ``K`` (3, 3)."""
    kk, kv = _first(e.c, _K_KEYS)
    e.step["key"] = kk or "K"
    if kk is None:
        raise CalibrationError(
            f"no intrinsics (looked for {list(_K_KEYS)})", path=e.path, where=e.where
        )
    try:
        return _intrinsics(kv, e.where)
    except ValueError as err:
        raise CalibrationError(
            f"intrinsics {kk!r} malformed: {err}", path=e.path, where=e.where
        ) from err


def _entry_distortion(e: _Entry) -> Any:
    """The entry's distortion coefficients (zero, with a warning, where it has none)."""
    dk, dv = _first(e.c, _D_KEYS)
    e.step["key"] = dk or "D"
    if dk is None:
        e.warnings.append(
            f"{e.name}: no distortion key (looked for {list(_D_KEYS)}); assuming zero"
        )
        dv = [0.0] * 5
    return _matrix(dv)


def _entry_model(e: _Entry) -> Any:
    """The entry's distortion model (``plumb_bob``, with a warning, where it has none)."""
    mk, model = _first(e.c, _MODEL_KEYS)
    e.step["key"] = mk or "distortion_model"
    if mk is None:
        model = "plumb_bob"
        e.warnings.append(f"{e.name}: no distortion model key; assuming 'plumb_bob'")
    return model


def _entry_size(
    e: _Entry, size: Any, default_size: tuple[int, int] | Mapping[str, tuple[int, int]]
) -> tuple[Any, Any]:
    """The entry's image ``(width, height)``: its own, else the file's ``size``, else the default
    (with a warning)."""
    csk, csize = _first(e.c, _SIZE_KEYS)
    e.step["key"] = csk or "width/height"
    w = e.c.get("width", e.c.get("image_width"))
    h = e.c.get("height", e.c.get("image_height"))
    if w is None or h is None:
        s = csize if csk is not None else size
        if s is not None:
            w, h = (s["width"], s["height"]) if isinstance(s, Mapping) else (s[0], s[1])
        else:
            w, h = default_size[e.name] if isinstance(default_size, Mapping) else default_size
            e.warnings.append(f"{e.name}: no image size key; assuming {w}x{h}")
    return w, h


def _entry_extrinsics(e: _Entry) -> np.ndarray:
    """The entry's ``T_ego_cam`` (4, 4), from a 4x4 and/or a quaternion + translation."""
    tk, tv = _first(e.c, _T_KEYS)
    e.step["key"] = tk or "T_ego_cam"
    inverted = False
    if tk is None:
        tk, tv = _first(e.c, _T_INV_KEYS)
        inverted = tk is not None
    qk, qv = _first(e.c, _Q_KEYS)
    trk, trv = _first(e.c, _TR_KEYS)
    t_mat = None
    if tk is not None:
        t_mat = _entry_matrix(e, tk, tv, inverted)
    if qk is not None and trk is not None:
        e.step["key"] = f"{qk} + {trk}"
        t_mat = _entry_quaternion(e, (qk, qv), (trk, trv), tk, t_mat)
    elif t_mat is not None:
        e.warnings.append(f"{e.name}: no quaternion/translation keys; using the 4x4 {tk!r} alone")
    if t_mat is None:
        raise CalibrationError(
            f"no extrinsics (looked for a 4x4 in {list(_T_KEYS)} or quaternion+translation)",
            path=e.path,
            where=e.where,
        )
    return t_mat


def _entry_matrix(e: _Entry, tk: str, tv: Any, inverted: bool) -> np.ndarray:
    """The entry's 4x4 extrinsics under key ``tk`` as ``T_ego_cam`` (inverted, with a warning,
    when the key names the ego-to-camera transform)."""
    try:
        t_mat = np.asarray(_matrix(tv), dtype=np.float64).reshape(4, 4)
    except ValueError as err:
        raise CalibrationError(f"extrinsics {tk!r} is not 4x4", path=e.path, where=e.where) from err
    if inverted:
        from .geometry import se3_inverse

        t_mat = se3_inverse(t_mat)
        e.warnings.append(f"{e.name}: {tk!r} read as ego-to-camera and inverted to T_ego_cam")
    return t_mat


def _entry_quaternion(
    e: _Entry,
    q_item: tuple[str, Any],
    tr_item: tuple[str, Any],
    tk: str | None,
    t_mat: np.ndarray | None,
) -> np.ndarray:
    """``T_ego_cam`` from the quaternion + translation items (key, value): ``t_mat`` if given and
    they agree with it (else ``CalibrationError``), else theirs."""
    (qk, qv), (trk, trv) = q_item, tr_item
    q, ambiguous = _quaternion(qv, e.where)
    xyz = np.asarray(_matrix(trv), dtype=np.float64).reshape(3)
    t_q = make_T(xyz, q)
    if t_mat is None:
        if ambiguous:
            e.warnings.append(f"{e.name}: quaternion {qk!r} read as x,y,z,w (ROS order)")
        return t_q
    if not np.allclose(t_q, t_mat, atol=1e-6):
        alt = make_T(xyz, np.roll(q, -1)) if ambiguous else None  # wxyz -> xyzw
        if alt is not None and np.allclose(alt, t_mat, atol=1e-6):
            e.warnings.append(f"{e.name}: quaternion {qk!r} is in w,x,y,z order")
        else:
            raise CalibrationError(
                f"quaternion {qk!r} + {trk!r} disagree with 4x4 {tk!r}",
                path=e.path,
                where=e.where,
            )
    return t_mat
