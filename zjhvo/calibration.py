"""Calibration files of other programs, read tolerantly: the published release's
``calibration.yaml`` (key names are not published) and the files a profile names
(``read_release_calibration``). The rig itself, as a sequence stores it, is
``zjhvo.layout.calibration`` (``RigCalibration``, ``CameraCalibration``), re-exported here.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import CalibrationError
from .geometry import make_T
from .inputs import read_text
from .layout.calibration import ROTATION_TOL, CameraCalibration, RigCalibration
from .layout.names import shown
from .yamlio import safe_load

DEFAULT_CAMERAS: tuple[str, ...] = ("cam_front_left", "cam_front_right", "cam_left", "cam_right")

__all__ = [
    "DEFAULT_CAMERAS",
    "ROTATION_TOL",
    "CameraCalibration",
    "RigCalibration",
    "read_release_calibration",
    "release_camera_entry",
    "release_camera_names",
]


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
